"""The formation world as a PettingZoo ``ParallelEnv``: one world, N robots, any learner.

``parallel_env(...)`` wraps ONE :class:`formation_np.world.env.FormationEnv` (``n_envs=1``) in the
``ParallelEnv`` interface that multi-agent tools (MAPPO, QMIX-style critics, BenchMARL, EPyMARL)
speak. Nothing here changes the world: every number comes from ``FormationEnv.step``, so a
policy driven through the adapter moves the robots exactly as ``formation_np.evaluation.rollouts.rollout``
does (``tests/test_pettingzoo.py`` checks the final positions to 1e-9).

A random agent, from the repository root after ``pip install -e '.[pettingzoo]'``::

    from formation_np.adapters.pettingzoo import parallel_env
    env = parallel_env(max_steps=60)
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)

Worlds by name: ``parallel_env(preset="horizon")`` builds exactly the world (``EnvConfig``) of
that training preset of ``formation_np.config.PRESETS``; the default, "unicycle" (the same
world as "paper"), is the paper's: reward (16) and collisions that end the episode, the world
the shipped policies and ``formation_np.evaluate`` use. A learner with a long horizon
(gamma near 1) should ask for "horizon" (README, "Plug in another learner", says why). Any
``EnvConfig`` field given by name overrides the preset's. For a batched interface at the
engine's speed, ``formation_np.adapters.vector.vector_env`` shows W worlds as one Gymnasium
``VectorEnv``; this module shares its argument checks.

How the episode ends, exactly as the training loop (``formation_np.train``) treats it:

* ``terminations[agent]`` is ``FormationEnv.step``'s ``terminal``: the robot collided and
  ``EnvConfig.collision_ends_episode`` is on (its value target must not bootstrap);
* ``truncations[agent]`` is True for every other robot when the episode ends: at the time
  limit ``max_steps``, or because another robot's collision ended the shared episode (the
  robot's own state is not terminal; the training harness bootstraps it);
* after that step ``agents`` is empty, as PettingZoo requires; call ``reset`` again.

Spaces (gymnasium ``Box``, float32): actions [-1, 1]^2, the policy output in the frame of the
robot's reference estimate (values outside are clipped by the world): in the ``horizon`` and
``general`` worlds (``action="velocity"``) a velocity set-point in units of v_max, in the
``unicycle``, ``paper`` and ``point`` worlds the acceleration of Eq. (1) in units of
``a_max``. Observations of length O, the table in ``formation_np.world.env``, with finite bounds
the world guarantees (:func:`formation_np.adapters.vector.observation_bounds`): velocities from v_max
and the turn-rate limit (m/s), the heading's cos / sin within +-1, the mask within [0, 1],
positions from the farthest start and the time limit (kilometres: the world has no walls).
Sampling a space never gives NaN.
``infos[agent]``: "nearest" (m, distance to the nearest other robot), "error" (m, Euclidean
distance to the desired position of Eq. (15)), "collided" (bool).
``state()``: the joint observation (N O,) float32, for centralised critics (MAPPO, QMIX).

Copies are independent: the random generator is made at the first ``reset`` (as Gymnasium
does), so copies made before it (``copy.deepcopy``, pickle, SuperSuit's ``concat_vec_envs_v1``)
draw different starts unless seeded; a Scenario passed in is copied and checked again.

PettingZoo and gymnasium are optional: importing ``formation_np`` never imports them, and this
module fails with one line saying what to install when they are missing.
"""
from __future__ import annotations

try:
    import gymnasium
    from pettingzoo import ParallelEnv
except ImportError:                      # one clear line, no chained traceback
    raise ImportError("formation_np.pettingzoo needs pettingzoo and gymnasium: "
                      "pip install -e '.[pettingzoo]'") from None

import numpy as np

from formation_np.world.env import FormationEnv, nearest_distances
from formation_np.adapters.vector import (checked_actions, checked_options, checked_scenario,
                                          checked_seed, new_generator, observation_bounds,
                                          start_state, world_config)

RENDER_MODES = ("rgb_array",)
#: the world of ``parallel_env()`` when no preset is named: the paper's (``formation_np.config``)
DEFAULT_PRESET = "unicycle"


def parallel_env(scenario=None, robot: str | None = None, max_steps: int | None = None,
                 render_mode: str | None = None, *, preset: str = DEFAULT_PRESET,
                 **env_settings) -> "FormationParallelEnv":
    """A PettingZoo ``ParallelEnv`` over one formation world (see the module docstring).

    Parameters
    ----------
    scenario : a scenario JSON path (str or Path) or a :class:`formation_np.world.scenario.Scenario`
        (copied: changing it later does not reach the world); default the paper's task
        (4 robots, the square of Fig. 2)
    robot : "unicycle" or "point" (``EnvConfig.robot``); default the preset's
    max_steps : the time limit in control steps of ``dt`` s (default the preset's
        ``episode_steps``, 60 = 12 s); the same as ``episode_steps``, so give one of the two
    render_mode : None or "rgb_array" (``render()`` then returns an (H, W, 3) uint8 frame)
    preset : the world of this training preset (``formation_np.config.PRESETS``): "unicycle"
        (default) and "paper" are the paper's world, reward (16) with collisions that end the
        episode; "horizon" the velocity action, progress reward and non-terminal collisions
        (the well-posed task for a long-horizon learner); "general" that world with the
        "local" observation of the shared policy and the literal collision rule (one formation
        here, not the preset's task distribution); "point" (and "smoke") the double integrator
    **env_settings : any other ``EnvConfig`` field by name, overriding the preset's and
        validated by ``EnvConfig`` (e.g. ``a_max=3.0, collision_ends_episode=False``)
    """
    return FormationParallelEnv(scenario, robot, max_steps, render_mode, preset=preset, **env_settings)


class FormationParallelEnv(ParallelEnv):
    """One :class:`FormationEnv` (n_envs = 1) behind PettingZoo's ``ParallelEnv``; build it with
    :func:`parallel_env`. Agents ``robot_0 .. robot_{N-1}``, robot i of the scenario."""

    metadata = {"render_modes": list(RENDER_MODES), "name": "formation_np_v0",
                "is_parallelizable": True}

    def __init__(self, scenario=None, robot: str | None = None, max_steps: int | None = None,
                 render_mode: str | None = None, *, preset: str = DEFAULT_PRESET, **env_settings):
        self.scenario = checked_scenario(scenario)          # a private copy, checked again
        if render_mode is not None and (not isinstance(render_mode, str) or render_mode not in RENDER_MODES):
            raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}"[:300])
        config = world_config(preset, robot, max_steps, **env_settings)   # every field by name
        self.config = config
        self.preset = preset
        self.max_steps = config.episode_steps
        self.render_mode = render_mode
        self.world = FormationEnv(self.scenario, config, n_envs=1)
        N = self.world.N
        self.possible_agents = [f"robot_{i}" for i in range(N)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        # the generator is made at the first reset (as Gymnasium does), not here: copies made
        # before it (deepcopy, pickle, SuperSuit's clones) then draw their own starts
        self._rng = None
        self.metadata = {**self.metadata, "render_fps": max(1, round(min(1.0 / config.dt, 1000.0)))}
        # one space object per agent, as PettingZoo's API test asks (seeding a space sticks)
        low, high = observation_bounds(self.world)
        self._obs_spaces = {a: gymnasium.spaces.Box(low, high, dtype=np.float32)
                            for a in self.possible_agents}
        self._act_spaces = {a: gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
                            for a in self.possible_agents}
        # the global state of centralised critics (MAPPO, QMIX): every robot's observation
        self.state_space = gymnasium.spaces.Box(np.tile(low, N), np.tile(high, N), dtype=np.float32)
        self._history = None

    # ---- spaces ---------------------------------------------------------------------------
    def observation_space(self, agent):
        """The Box of one robot's observation, (O,) float32 (table in ``formation_np.world.env``),
        bounded as :func:`formation_np.adapters.vector.observation_bounds` says (finite everywhere)."""
        return self._obs_spaces[self._agent(agent)]

    def action_space(self, agent):
        """The Box of one robot's action, [-1, 1]^2 float32, in the frame of the robot's
        reference estimate: in a world with ``action="velocity"`` (the ``horizon`` and
        ``general`` presets) a velocity set-point in units of v_max, otherwise (``unicycle``,
        ``paper``, ``point``) the acceleration of Eq. (1) in units of a_max."""
        return self._act_spaces[self._agent(agent)]

    def state(self) -> np.ndarray:
        """The global state for centralised critics, (N O,) float32: the observations of
        robot_0 .. robot_{N-1} joined, the observation part of MADDPG's critic input, Eq. (9).
        RuntimeError before the first ``reset()`` (there is no state yet)."""
        if self._history is None:
            raise RuntimeError("call reset() before state()")
        return self.world.observe()[0].astype(np.float32).reshape(-1)

    # ---- reset and step -------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new episode. Returns (observations, infos), dicts keyed by agent.

        Without options the start is drawn as in training (``FormationEnv.reset``: a random
        start with probability ``random_start_prob``, random headings if ``random_headings``)
        from a numpy Generator seeded by ``seed``, None or an integer >= 0 (a seeded reset also
        restarts the link-failure draws, so the whole episode repeats; an unseeded one continues
        the generator, made from fresh entropy at the first reset). ``options`` may give
        explicit "starts" (N, 2) m and "headings" (N,) rad (either one alone takes the
        scenario's other), checked as a scenario file's start is (real, finite, within
        +-1e4, no two robots closer than 0.1 m); robots then start at rest, as in
        ``formation_np.evaluation.rollouts.rollout``. Other keys are ignored (PettingZoo's API test passes some).
        """
        seed = checked_seed(seed)
        start = start_state(checked_options(options), self.scenario)    # before any change
        if seed is not None or self._rng is None:
            self._rng = new_generator(seed)[0]
        if seed is not None:
            self.world.link_rng = np.random.default_rng(self.config.link_seed)
        N = self.world.N
        if start is not None:
            self.world.set_state([0], *start)
            obs = self.world.observe()
        else:
            obs = self.world.reset(self._rng)
        self.agents = list(self.possible_agents)
        self._history = {"p": [], "theta": [], "vel": [], "desired": [], "action": [], "reward": [],
                         "collided": []}
        self._record()
        nearest = nearest_distances(self.world.p)[0]
        return self._per_agent(obs[0]), self._infos(nearest, np.zeros(N, bool))

    def step(self, actions: dict):
        """One control step of ``dt`` s. ``actions``: agent -> (2,) real numbers (int or float,
        not bool, complex or str) in [-1, 1] for every live agent. Returns (observations, rewards, terminations, truncations, infos), dicts keyed
        by the agents alive before the step (module docstring: how an episode ends)."""
        if not self.agents:
            raise RuntimeError("the episode is over (no agents left): call reset() first")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict agent -> (2,) action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self._index]
        if missing or extra:
            raise ValueError(f"actions must have one entry for each of {self.agents}; "
                             f"missing {missing}, unknown {extra}")
        a = np.zeros((1, self.world.N, 2))
        for agent in self.agents:           # the vector adapter's checks: no strings, bools, complex
            a[0, self._index[agent]] = checked_actions(actions[agent], f"actions[{agent!r}]", (2,), "(2,)")
        obs, reward, terminal, ended, info = self.world.step(a)
        nearest, collided = info["nearest"][0], info["collided"][0]
        live = self.agents
        out_obs = self._per_agent(obs[0])
        rewards = {ag: float(reward[0, self._index[ag]]) for ag in live}
        terminations = {ag: bool(terminal[0, self._index[ag]]) for ag in live}
        truncations = {ag: bool(ended[0]) and not terminations[ag] for ag in live}
        infos = self._infos(nearest, collided)
        if self.render_mode is not None:
            self._history["action"].append(a.copy())
            self._history["reward"].append(reward.copy())
            self._history["collided"].append(info["collided"].copy())
        self._record()
        if ended[0]:
            self.agents = []
        return out_obs, rewards, terminations, truncations, infos

    # ---- rendering ------------------------------------------------------------------------
    def render(self):
        """The current step as an (H, W, 3) uint8 RGB frame, drawn by
        ``formation_np.evaluation.plots.snapshot`` (trails since the reset, safe-distance circles, goals);
        None when ``render_mode`` is None (PettingZoo's convention)."""
        if self.render_mode is None:
            return None
        if self._history is None:
            raise RuntimeError("render() needs a state: call reset() first")
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        import matplotlib.pyplot as plt
        from formation_np.evaluation import plots
        from formation_np.evaluation.rollouts import Rollout
        h = self._history
        T = len(h["action"])
        # a Rollout of the episode so far; with no step yet the per-step arrays are empty
        empty = np.zeros((0, 1, self.world.N))
        ro = Rollout(p=np.array(h["p"]), theta=np.array(h["theta"]), vel=np.array(h["vel"]),
                     desired=np.array(h["desired"]),
                     action=np.array(h["action"]) if T else np.zeros((0, 1, self.world.N, 2)),
                     reward=np.array(h["reward"]) if T else empty,
                     collided=np.array(h["collided"]) if T else empty.astype(bool), dt=self.config.dt)
        fig = plots.snapshot(ro, T, safe_distance=self.scenario.safe_distance)
        try:
            canvas = FigureCanvasAgg(fig)        # Agg whatever the session's backend
            canvas.draw()
            frame = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        finally:
            plt.close(fig)
        return frame

    def close(self):
        """Nothing to release: render() closes every figure it draws."""

    # ---- helpers --------------------------------------------------------------------------
    def _agent(self, agent) -> str:
        if agent not in self._index:
            raise ValueError(f"agent must be one of {self.possible_agents}, got {agent!r}")
        return agent

    def _per_agent(self, obs: np.ndarray) -> dict:
        """(N, O) float64 -> {agent: (O,) float32}, for the agents alive before this step."""
        o32 = obs.astype(np.float32)
        return {ag: o32[self._index[ag]] for ag in self.agents}

    def _infos(self, nearest: np.ndarray, collided: np.ndarray) -> dict:
        err = np.linalg.norm(self.world.desired()[0] - self.world.p[0], axis=-1)
        return {ag: {"nearest": float(nearest[self._index[ag]]), "error": float(err[self._index[ag]]),
                     "collided": bool(collided[self._index[ag]])} for ag in self.agents}

    def _record(self) -> None:
        """Keep the state of this step for render()'s trails (only when there is a render_mode)."""
        if self.render_mode is None:
            return
        w, h = self.world, self._history
        h["p"].append(w.p.copy())
        h["theta"].append(w.theta.copy())
        h["vel"].append(w.vel.copy())
        h["desired"].append(w.desired().copy())

