"""The formation world as one Gymnasium ``VectorEnv``, a sub-environment per robot (optional extra
``.[gymnasium]``): ``from formation_np.vector import vector_env``.

The public face of :mod:`formation_np.adapters.vector`, where the code is.
"""
from formation_np.adapters.vector import (MAX_WORLDS, RESET_OPTIONS,  # noqa: F401
                                          FormationVectorEnv, observation_bounds, robot_speed,
                                          vector_env, world_config)
