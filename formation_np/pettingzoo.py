"""The formation world as a PettingZoo ``ParallelEnv`` (optional extra ``.[pettingzoo]``):
``from formation_np.pettingzoo import parallel_env``.

The public face of :mod:`formation_np.adapters.pettingzoo`, where the code is.
"""
from formation_np.adapters.pettingzoo import (DEFAULT_PRESET, RENDER_MODES,  # noqa: F401
                                              FormationParallelEnv, parallel_env)
