"""The formation world as a BenchMARL task: ``formation_np.pettingzoo.parallel_env`` through TorchRL's PettingZoo wrapper.

An optional recipe: BenchMARL, TorchRL and torch run only here, in their own virtual
environment; the package never imports them. Pins known to work together (CPU only)::

    python3 -m venv marl-venv
    marl-venv/bin/pip install torch==2.13.0 --index-url <PyTorch's CPU wheel index>   # first: the CPU build
    marl-venv/bin/pip install torch==2.13.0 torchvision==0.28.0 torchrl==0.11.1 benchmarl==1.5.2 \\
        gymnasium==1.4.0 pettingzoo==1.28.0 numpy
    marl-venv/bin/pip install -e .          # or run with PYTHONPATH set to the repository

Install torch first, from the CPU index, and name ``torch==2.13.0`` again with the others:
benchmarl asks for torchvision without a version, and pip then replaces the CPU torch with the
default index's CUDA build (about 4 GB). ``pip list`` must show ``torch 2.13.0+cpu`` and no
``nvidia-*`` package.

Use::

    from benchmarl_task import FormationTask
    task = FormationTask("horizon", {"preset": "horizon"})     # any parallel_env keyword in the dict
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), ...)

(``benchmarks/benchmarl_mappo.py`` runs MAPPO with it.) One group, "robot", of N agents
``robot_0 .. robot_{N-1}``; the observation is the adapter's (``formation_np.world.env``'s table),
the global state of a centralised critic its ``state()`` (every robot's observation joined),
the action the world's: two numbers in [-1, 1] (in the ``horizon`` world a velocity set-point
in units of v_max). An episode ends by truncation after ``max_steps`` steps (60), or by a
collision where the world ends episodes on one (not in ``horizon``).

**The per-worker seed offset.** BenchMARL gives every environment it builds the experiment's
seed: its test environment and each of the ``n_envs_per_worker`` training environments of a
``SerialEnv``. With the same seed, every worker would draw the same random starts, the
collected batch ten copies of one episode. ``get_env_fun`` therefore gives the k-th
environment it builds the seed ``seed + k`` (k = 0 the test environment, 1, 2, ... the
workers). The count lives in this object, so it holds for BenchMARL's default serial
collection; with ``parallel_collection=True`` each process would count from the same place.
"""
from __future__ import annotations

import itertools
from typing import Callable, Optional

from benchmarl.environments.pettingzoo.common import PettingZooClass
from torchrl.envs import EnvBase, PettingZooWrapper

from formation_np.pettingzoo import parallel_env


class FormationTask(PettingZooClass):
    """A BenchMARL ``TaskClass`` over ``parallel_env(**config)`` (continuous actions, a global
    state, no rendering). ``config``: keywords of :func:`formation_np.pettingzoo.parallel_env`
    (e.g. ``{"preset": "horizon"}``)."""

    def __init__(self, name: str = "horizon", config: Optional[dict] = None):
        super().__init__(name=name, config=dict(config or {"preset": "horizon"}))
        self._built = itertools.count()      # environments made so far: the seed offset

    def make(self, seed: Optional[int] = None, device="cpu") -> EnvBase:
        """One TorchRL environment of the task, seeded with ``seed`` (None: unseeded)."""
        return PettingZooWrapper(env=parallel_env(**self.config), return_state=True,
                                 categorical_actions=True, seed=seed, device=device)

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: Optional[int],
                    device) -> Callable[[], EnvBase]:
        def build():
            k = next(self._built)
            return self.make(None if seed is None else seed + k, device)
        return build

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False                         # (the adapter draws frames with matplotlib: slow)

    def max_steps(self, env: EnvBase) -> int:
        return parallel_env(**self.config).max_steps        # the time limit, control steps

    @staticmethod
    def env_name() -> str:
        return "formation_np"
