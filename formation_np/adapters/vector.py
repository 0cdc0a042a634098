"""The formation world as a Gymnasium ``VectorEnv``: W worlds stepped at once, one sub-environment per robot.

``vector_env(W, preset="horizon")`` steps W :class:`formation_np.world.env.FormationEnv` worlds of N
robots as ONE batched NumPy step and shows them as W·N single-robot sub-environments, the
interface of parameter-sharing learners (one policy for every robot, CleanRL's PPO, SB3-style
loops): observations (W N, O) float32, actions (W N, 2), rewards (W N,) float32,
``terminations`` and ``truncations`` (W N,) bool kept apart. Sub-environment k is robot
k mod N of world k // N; a world's robots start and end their episodes together. The two
counts differ: ``vector_env``'s argument ``num_envs`` is W, the *worlds*; the returned
environment's ``num_envs`` attribute is W N, the *robots* (Gymnasium's sub-environments).

An action is two numbers in [-1, 1] in the frame of the robot's reference estimate: in the
``horizon`` world (the default) and the ``general`` one a velocity set-point in units of v_max,
in the ``unicycle``, ``paper`` and ``point`` worlds the acceleration of Eq. (1) in units of
a_max. The observation space's bounds are finite, those the world guarantees
(:func:`observation_bounds`: velocities from v_max, positions from the farthest start and the
time limit), so sampling it never gives NaN.

A training-loop skeleton, after ``pip install -e '.[gymnasium]'``::

    from formation_np.adapters.vector import vector_env
    envs = vector_env(64, preset="horizon")          # 64 worlds, 256 robots
    obs, infos = envs.reset(seed=0)
    for step in range(1000):
        actions = policy(obs)                         # (256, 2) in [-1, 1]
        obs, rewards, terminations, truncations, infos = envs.step(actions)

**Autoreset: Gymnasium's ``AutoresetMode.NEXT_STEP``** (its default; ``metadata["autoreset_mode"]``),
implemented as ``gymnasium.vector.SyncVectorEnv`` does it. The step that ends a world's episode
returns that episode's last observation, its reward and flags. The *next* step ignores the
action for that world's robots and starts it anew: it returns the new episode's first
observation, reward 0 and both flags False. A learner must drop that one transition
(last observation -> first observation) from its batch; to bootstrap a truncated robot it uses
the observation returned with ``truncations`` True, which is the real last state. NEXT_STEP is
the mode Gymnasium's observation wrappers (``NormalizeObservation``, ...) accept.

How an episode ends, as in the training loop (``formation_np.train``) and the PettingZoo adapter:
``terminations[k]``: robot k collided and ``EnvConfig.collision_ends_episode`` is on;
``truncations[k]``: the episode of robot k's world ended (time limit ``max_steps``, or another
robot's collision) and robot k did not collide. In the ``horizon`` world collisions never end
an episode, so every episode ends by truncation after ``max_steps`` steps.

``infos`` (Gymnasium's dict of arrays, each with its ``"_key"`` mask): "nearest" (W N,) m,
distance to the nearest other robot; "error" (W N,) m, Euclidean distance to the robot's
desired position of Eq. (15); "collided" (W N,) bool, the world's collision under its
``collision_rule`` (``deepening``: the nearest robot inside the safe distance, 0.6 m, and
closing; ``literal``: inside it) — not the evaluation's failure, which is any pair ever below
0.4 m in a 200-step (40 s) rollout (:func:`formation_np.evaluation.rollouts.evaluate_policy`; training
episodes last ``max_steps`` = 60); "state" (W N, N O) float32, the joint
observation of the robot's world (every robot's observation joined), the input of a centralised
critic (MAPPO); :meth:`FormationVectorEnv.state` returns the same.

Worlds by name: ``preset`` is one of the training presets of ``formation_np.config.PRESETS``
and builds exactly its ``EnvConfig`` (``horizon``: velocity action, progress reward, collisions
that do not end the episode; ``unicycle`` and ``paper``: the paper's world, reward (16) and
episode-ending collisions; ``point``: the double integrator). Any ``EnvConfig`` field given by
name overrides the preset's. Resets draw a random start with probability
``random_start_prob`` (0.75 in every preset) and the scenario's start otherwise.

This module also holds the argument checks the PettingZoo adapter (``formation_np.pettingzoo``)
shares: :func:`world_config`, :func:`checked_scenario`, :func:`checked_seed`,
:func:`checked_options`, :func:`start_state`, :func:`checked_actions`, :func:`observation_bounds`,
:func:`step_memory`.

Gymnasium is optional: importing ``formation_np`` never imports it, and this module fails with
one line saying what to install when it is missing.
"""
from __future__ import annotations

try:
    import gymnasium
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError:                      # one clear line, no chained traceback
    raise ImportError("formation_np.vector needs gymnasium >= 1.1: "
                      "pip install -e '.[gymnasium]'") from None

import copy
from dataclasses import fields, replace
from numbers import Integral
from pathlib import Path

import numpy as np

from formation_np.cli import GiB, memory_bound
from formation_np.config import ENV_RANGES, PRESETS, ROBOTS, EnvConfig
from formation_np.world.env import FormationEnv, nearest_distances
from formation_np.world.observation import config_width, pair_distances
from formation_np.world.scenario import (MAX_COORD, MIN_START_SEPARATION, Scenario, load_scenario,
                                         paper_scenario)

ENV_FIELDS = tuple(f.name for f in fields(EnvConfig))
#: the option keys of ``reset``: explicit starts (m) and headings (rad)
RESET_OPTIONS = ("starts", "headings")
#: at most this many worlds in one vector environment (W N sub-environments, O(W N^2) memory)
MAX_WORLDS = 1 << 16


# ---- the arguments both adapters share ------------------------------------------------------
def world_config(preset: str, robot: str | None = None, max_steps: int | None = None,
                 **env_settings) -> EnvConfig:
    """The ``EnvConfig`` of training preset ``preset`` (``formation_np.config.PRESETS``), with
    ``robot``, the time limit ``max_steps`` (control steps; the same as ``episode_steps``) and
    any other ``EnvConfig`` field of ``env_settings`` overriding the preset's. Every value is
    validated by ``EnvConfig``; ValueError / TypeError name the parameter."""
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)} (the training presets of "
                         f"formation_np.config), got {preset!r}"[:300])
    if robot is not None and (not isinstance(robot, str) or robot not in ROBOTS):
        raise ValueError(f"robot must be one of {ROBOTS}, got {robot!r}"[:300])
    unknown = sorted(set(env_settings) - set(ENV_FIELDS))
    if unknown:
        raise ValueError(f"env_settings: {unknown} are not EnvConfig fields; "
                         f"choose from {list(ENV_FIELDS)}"[:600])
    steps = env_settings.pop("episode_steps", None)
    if max_steps is not None and steps is not None and steps != max_steps:
        raise ValueError(f"max_steps ({max_steps!r}) and episode_steps ({steps!r}) are the "
                         "same time limit: give one of them")
    name = "max_steps" if max_steps is not None else "episode_steps"
    steps = max_steps if max_steps is not None else steps
    if steps is not None:
        lo, hi = ENV_RANGES["episode_steps"]                 # EnvConfig's bound, named as given
        if isinstance(steps, bool) or not isinstance(steps, Integral) or not lo <= steps <= hi:
            raise ValueError(f"{name} must be an integer in [{lo}, {hi}] (control steps), got {steps!r}"[:300])
        env_settings["episode_steps"] = int(steps)
    if robot is not None:
        env_settings["robot"] = robot
    return PRESETS[preset].env.replace(**env_settings)      # EnvConfig checks every field by name


def checked_scenario(scenario) -> Scenario:
    """A private, checked copy of the task: ``None`` (the paper's), a Scenario, or a scenario JSON
    path (str or Path). A Scenario is rebuilt from copies of its arrays, so the checks of
    ``Scenario`` run again (an array changed after construction is caught) and a later change
    to the caller's arrays cannot reach the world; the copy's arrays are read-only."""
    if scenario is None:
        sc = paper_scenario()
    elif isinstance(scenario, Scenario):
        arrays = {name: np.array(getattr(scenario, name), float)
                  for name in ("initial_positions", "offsets", "initial_headings", "reference",
                               "reference_velocity")}
        try:
            sc = replace(scenario, graph=copy.deepcopy(scenario.graph), **arrays)
        except (ValueError, TypeError) as e:
            raise ValueError(f"scenario: {e}") from None
    elif isinstance(scenario, (str, Path)):
        sc = load_scenario(scenario)                          # its messages name the file
    else:
        raise TypeError(f"scenario must be None, a Scenario or a scenario JSON path, "
                        f"got {type(scenario).__name__}")
    for name in ("initial_positions", "offsets", "initial_headings", "reference", "reference_velocity"):
        getattr(sc, name).setflags(write=False)
    return sc


def checked_seed(seed) -> int | None:
    """``seed`` as Gymnasium takes it: None or an integer >= 0 (not a bool, not 1.5)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, Integral):
        raise TypeError(f"seed must be None or an integer >= 0, got {seed!r}"[:200])
    if seed < 0:
        raise ValueError(f"seed must be None or an integer >= 0, got {seed!r}"[:200])
    return int(seed)


def checked_options(options) -> dict:
    """``reset``'s options: None or a dict. Only the keys of ``RESET_OPTIONS`` are read; others
    are ignored, as PettingZoo's API test requires (it resets with ``{"options": 1}``)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    return options


def new_generator(seed: int | None):
    """(Generator, the seed's entropy) as Gymnasium's ``seeding.np_random`` makes them:
    ``seed`` None draws fresh entropy from the operating system."""
    seq = np.random.SeedSequence(seed)
    return np.random.Generator(np.random.PCG64(seq)), seq.entropy


def _real_array(x, name: str, shape: tuple, unit: str) -> np.ndarray:
    """x as a finite float array of ``shape`` within +-MAX_COORD (a scenario file's bound)."""
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):                           # ragged lists
        raise ValueError(f"{name} must be an array of shape {shape} ({unit}), got {x!r}"[:300]) from None
    if a.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers (int or float) of shape {shape} ({unit}), "
                        f"got dtype {a.dtype}"[:300])
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape} ({unit}), got shape {a.shape}")
    a = a.astype(float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite numbers ({unit})")
    if a.size and np.abs(a).max() > MAX_COORD:
        raise ValueError(f"{name} must lie within +-{MAX_COORD:g} {unit} (scenario.MAX_COORD), "
                         f"got {np.abs(a).max():.3g}")
    return a


def checked_actions(actions, name: str, shape: tuple, shape_text: str) -> np.ndarray:
    """``actions`` as an array of ``shape`` holding real, finite numbers (ints or floats; not
    bools, complex numbers or strings, which NumPy would cast silently). ``name`` is the
    parameter in the messages, ``shape_text`` the shape as the message spells it."""
    a = np.asarray(actions)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape_text}, got {a.shape}")
    if a.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers, got dtype {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite numbers in [-1, 1] (NaN or inf given)")
    return a


def start_state(options: dict, scenario: Scenario, worlds: int | None = None):
    """The explicit start of ``reset(options=...)``, checked as a scenario file's start is
    (real, finite, within +-MAX_COORD, no two robots closer than MIN_START_SEPARATION), or None
    when options give neither "starts" nor "headings" (either one alone takes the scenario's
    other). ``worlds`` None: "starts" (N, 2), "headings" (N,); else (worlds, N, 2), (worlds, N).
    Returns (p (W, N, 2) m, theta (W, N) rad) with W = 1 for ``worlds`` None."""
    if "starts" not in options and "headings" not in options:
        return None
    N = scenario.n_agents
    lead = () if worlds is None else (worlds,)
    W = 1 if worlds is None else worlds
    if "starts" in options:
        p = _real_array(options["starts"], "options['starts']", lead + (N, 2), "m").reshape(W, N, 2)
    else:
        p = np.broadcast_to(scenario.initial_positions, (W, N, 2)).copy()
    if "headings" in options:
        th = _real_array(options["headings"], "options['headings']", lead + (N,), "rad").reshape(W, N)
    else:
        th = np.broadcast_to(scenario.initial_headings, (W, N)).copy()
    d = pair_distances(p)                                           # (W, N, N), inf on the diagonal
    w, i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[w, i, j] < MIN_START_SEPARATION:
        where = "" if worlds is None else f" of world {w}"
        raise ValueError(f"options['starts']: robots {min(i, j)} and {max(i, j)}{where} start "
                         f"{d[w, i, j]:.3g} m apart, closer than {MIN_START_SEPARATION} m "
                         "(scenario.MIN_START_SEPARATION)")
    return p, th


def robot_speed(config: EnvConfig, v_max: float) -> float:
    """S, m/s: the largest speed of a robot's tracked point (its actual velocity, the "vel" and
    "rel_vel" entries). The point robot: |q| <= v_max (17). The unicycle's off-axle point
    moves with J(theta) (v, w), |v| <= v_max (17), |w| <= w_max (18): at most
    sqrt(v_max^2 + (d w_max)^2), d the off-axle distance (formation_np.world.kinematics)."""
    if config.robot == "unicycle":
        return float(np.hypot(v_max, config.off_axle * config.w_max))
    return float(v_max)


def observation_bounds(world: FormationEnv):
    """Low and high (O,) float32 of one robot's observation in ``world`` (a FormationEnv; its
    ``obs_slices()`` give the layout, so the space has the observation's width whatever
    ``k_nearest``, the observation kind or ``own_state``). Every bound is finite and one the
    world guarantees (sampling the space never gives NaN), per component:

    - "q", the own velocity state: +-v_max (|q| <= v_max, limit (17));
    - "vel", the own actual velocity: +-S, S = :func:`robot_speed`; "rel_vel": +-2 S for
      v_j - v_i, +-S for ``neighbour_velocity="absolute"``;
    - the robot model's other entries as it declares them (``formation_np.world.robots.Entry.high``;
      the unicycle's "heading", cos and sin: +-1; an entry that declares none stays
      unbounded); "mask": [0, 1];
    - the crowd map (``EnvConfig.crowd_sectors`` S): "crowd" [0, 4 (N - 1) / S], "crowd_closing"
      +-4 (N - 1) / S times the "rel_vel" bound (every other robot at contact in one sector);
    - "ref_vel", the desired point's velocity: +-(|v_xy| + |omega| max_i |f_i|) of the
      scenario's reference velocity (vx, vy, omega) and offsets f_i (m/s);
    - positions ("error", "rel_pos", "pos"; m): the world has no walls, so a position is
      bounded only by where an episode can start and how far a robot moves in it. Every start
      has its coordinates within +-P0 = max(MAX_COORD, w) (the adapters refuse explicit starts
      beyond ``MAX_COORD``, 10 km; random starts lie in the box [-w, w]^2 of
      :func:`formation_np.world.scenario.start_box`), and in the T = ``episode_steps`` steps of an
      episode a robot moves at most S T dt: |p| <= P = sqrt(2) P0 + S T dt. The estimates start
      at the reference (within MAX_COORD) or at the robots' own positions, mix as convex
      combinations and move with the reference, so a desired point p^d = c + R f has
      |p^d| <= D = sqrt(2) P0 + |v_xy| T dt + max|f|. The observation turns these vectors
      into the robot's frame, so each component is bounded by the vector's length: "rel_pos"
      +-2 P, "error" (p^d - p) and "pos" (p - c) +-(P + D) ("error" +-``error_clip`` if set).
      These bounds are loose (kilometres): they say what cannot happen, not where a robot usually is (metres)."""
    cfg, sc = world.config, world.scenario
    slices = world.obs_slices()
    S = robot_speed(cfg, sc.v_max)
    T = cfg.episode_steps * cfg.dt                          # the longest episode, s
    v = np.asarray(sc.reference_velocity, float)
    f = float(np.abs(sc.offsets).max(initial=0.0)) * np.sqrt(2.0)      # max |f_i|
    P0 = max(MAX_COORD, float(world.start_half_width))
    P = np.sqrt(2.0) * P0 + S * T
    D = np.sqrt(2.0) * P0 + float(np.hypot(v[0], v[1])) * T + f
    bound = {"q": sc.v_max, "vel": S, "mask": 1.0,
             "rel_vel": S if cfg.neighbour_velocity == "absolute" else 2 * S,
             "ref_vel": float(np.hypot(v[0], v[1])) + abs(float(v[2])) * f,
             "rel_pos": 2 * P, "error": P + D, "pos": P + D}
    if cfg.error_clip:          # the observed error's length is capped
        bound["error"] = cfg.error_clip
    if "crowd" in slices:       # each of the N - 1 others adds at most 4 / S (w <= 1) to a sector
        most = 4.0 / cfg.crowd_sectors * (world.N - 1)
        bound.update(crowd=most, crowd_closing=most * bound["rel_vel"])
    # the robot model's own entries declare their bounds (formation_np.world.robots.Entry.high; the
    # unicycle's heading: +-1); its velocity "vel" keeps the kinematic bound S above
    for entry in ROBOTS[cfg.robot].observation:
        bound.setdefault(entry.name, entry.high)
    O = max(sl.stop for sl in slices.values())
    high = np.full(O, np.nan, np.float32)
    low = np.full(O, np.nan, np.float32)
    for name, sl in slices.items():
        high[sl] = bound[name]                               # (a new entry without a bound: KeyError)
        low[sl] = 0.0 if name in ("mask", "crowd") else -bound[name]
    return low, high


def step_memory(worlds: int, n_agents: int, config: EnvConfig) -> int:
    """Estimated memory, bytes, of one step of ``worlds`` worlds of ``n_agents`` robots behind
    the vector environment: the world's step (distances, the nearest-neighbour sort and the
    observations, 6 N + 6 O float64 a robot, as :func:`formation_np.evaluation.rollouts.rollout_memory`
    counts it), the observations handed out (float32) and ``infos["state"]``, the joint
    observation repeated for every robot: W N x N O float32, O(W N^2 O)."""
    W, N = int(worlds), int(n_agents)
    O = config_width(N, config)
    return W * N * (6 * N + 6 * O) * 8 + W * N * O * 4 + W * N * N * O * 4


# ---- the vector environment -----------------------------------------------------------------
def vector_env(num_envs: int, preset: str = "horizon", scenario=None, robot: str | None = None,
               max_steps: int | None = None, **env_settings) -> "FormationVectorEnv":
    """A Gymnasium ``VectorEnv`` of ``num_envs`` formation worlds, one sub-environment per robot
    (see the module docstring).

    Parameters
    ----------
    num_envs : W, the formation worlds stepped at once (FormationEnv's ``n_envs``); the vector
        environment has ``num_envs`` = W N sub-environments, one per robot
    preset : the world of this training preset (``formation_np.config.PRESETS``): "horizon"
        (default: the well-posed task for a learner with a long horizon), "unicycle" / "paper"
        (the paper's world), "point", "general" (the ``horizon`` world with the "local"
        observation of the shared policy and the literal collision rule; one formation here,
        not the preset's task distribution), "smoke" (the point robot, for tests)
    scenario : a scenario JSON path or a :class:`formation_np.world.scenario.Scenario`; default the
        paper's task (4 robots, the square of Fig. 2)
    robot : "unicycle" or "point"; default the preset's
    max_steps : the time limit in control steps of ``dt`` s (default the preset's
        ``episode_steps``, 60 = 12 s); the same as ``episode_steps``, so give one of the two
    **env_settings : any other ``EnvConfig`` field by name, overriding the preset's
    """
    return FormationVectorEnv(num_envs, preset, scenario, robot, max_steps, **env_settings)


class FormationVectorEnv(VectorEnv):
    """W :class:`FormationEnv` worlds behind Gymnasium's ``VectorEnv``, one sub-environment per
    robot; build it with :func:`vector_env`. Attributes: ``world`` (the FormationEnv),
    ``config``, ``scenario``, ``num_worlds`` (W), ``n_agents`` (N), ``max_steps``,
    ``single_state_space`` (the Box of one row of :meth:`state`)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, preset: str = "horizon", scenario=None,
                 robot: str | None = None, max_steps: int | None = None, **env_settings):
        if (isinstance(num_envs, bool) or not isinstance(num_envs, Integral)
                or not 1 <= num_envs <= MAX_WORLDS):
            raise ValueError(f"num_envs must be an integer in [1, {MAX_WORLDS}] (formation "
                             f"worlds), got {num_envs!r}"[:300])
        self.scenario = checked_scenario(scenario)
        self.config = world_config(preset, robot, max_steps, **env_settings)
        self.preset = preset
        W, N = int(num_envs), self.scenario.n_agents
        need = step_memory(W, N, self.config)               # before any array of that size
        if need > memory_bound():
            raise ValueError(f"num_envs: {W} worlds of {N} robots would take about "
                             f"{need / GiB:.1f} GiB a step (the joint state of infos['state'] is "
                             f"W N x N O numbers); the bound is {memory_bound() / GiB:.1f} GiB "
                             "(formation_np.cli.memory_bound): ask for fewer worlds")
        self.world = FormationEnv(self.scenario, self.config, n_envs=W)
        self.num_worlds, self.n_agents = W, N
        self.num_envs = W * N
        self.max_steps = self.config.episode_steps
        low, high = observation_bounds(self.world)
        self.single_observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_state_space = gymnasium.spaces.Box(np.tile(low, N), np.tile(high, N),
                                                       dtype=np.float32)
        self.metadata = {**self.metadata, "preset": preset}
        self._autoreset = np.zeros(W, bool)   # worlds whose episode ended at the last step
        self._obs = None                      # the last observations, (W, N, O) float32
        # the generator is made at the first reset (as Gymnasium does), not here: copies made
        # before it (deepcopy, pickle, SuperSuit's clones) then draw their own starts
        self._np_random, self._np_random_seed = None, None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start every world anew. Returns (observations (W N, O) float32, infos).

        ``seed``: None or an integer >= 0; a seeded reset repeats (it also restarts the
        link-failure draws of ``EnvConfig.link_seed``), an unseeded one continues the
        generator (made from fresh entropy at the first reset). Without options each world's
        start is drawn as in training (``FormationEnv.reset``); ``options`` may give "starts"
        (W, N, 2) m and "headings" (W, N) rad, robots then start at rest there (either one
        alone takes the scenario's other), checked as a scenario file's start is; other keys
        are ignored."""
        seed = checked_seed(seed)
        start = start_state(checked_options(options), self.scenario, self.num_worlds)
        if seed is not None or self._np_random is None:
            self._np_random, self._np_random_seed = new_generator(seed)
        if seed is not None:
            self.world.link_rng = np.random.default_rng(self.config.link_seed)
        if start is None:
            obs = self.world.reset(self._np_random)
        else:
            self.world.set_state(np.arange(self.num_worlds), *start)
            obs = self.world.observe()
        self._autoreset[:] = False
        W, N = self.num_worlds, self.n_agents
        return self._observations(obs), self._infos(nearest_distances(self.world.p), np.zeros((W, N), bool))

    def step(self, actions):
        """One control step of ``dt`` s in every world; ``actions`` (W N, 2) in [-1, 1] (the
        policy outputs of the module docstring; values outside are clipped by the world).
        Returns (observations (W N, O) float32, rewards (W N,) float32, terminations (W N,),
        truncations (W N,), infos); a world that ended at the last step starts anew instead
        (NEXT_STEP autoreset: its robots' actions are ignored, rewards 0, flags False)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a = checked_actions(actions, "actions", (self.num_envs, 2),
                            f"(num_envs, 2) = ({self.num_envs}, 2)")
        W, N = self.num_worlds, self.n_agents
        obs, reward, terminal, ended, info = self.world.step(a.reshape(W, N, 2))
        nearest, collided = info["nearest"], info["collided"]
        restart = self._autoreset
        if restart.any():
            # NEXT_STEP: these worlds ended at the last step; the step just taken in them is
            # discarded and they start anew (one batched reset; FormationEnv.reset's mask)
            obs = self.world.reset(self._np_random, mask=restart)
            keep = ~restart[:, None]
            reward = np.where(keep, reward, 0.0)
            terminal = terminal & keep
            collided = collided & keep
            ended = ended & ~restart
            nearest = nearest.copy()
            nearest[restart] = nearest_distances(self.world.p[restart])
        truncated = ended[:, None] & ~terminal
        self._autoreset = ended.copy()
        return (self._observations(obs), reward.astype(np.float32).reshape(-1), terminal.reshape(-1),
                truncated.reshape(-1), self._infos(nearest, collided))

    def state(self) -> np.ndarray:
        """The joint state for centralised critics, (W N, N O) float32: row k is the
        observations of every robot of world k // N joined (the observation part of MADDPG's
        critic input, Eq. (9)), the same for the N robots of a world."""
        if self._obs is None:
            raise RuntimeError("call reset() before state()")
        W, N, O = self._obs.shape
        return np.repeat(self._obs.reshape(W, N * O), N, axis=0)

    def close_extras(self, **kwargs):
        """Nothing to release (no processes, no files)."""

    # ---- helpers --------------------------------------------------------------------------
    def _observations(self, obs: np.ndarray) -> np.ndarray:
        self._obs = obs.astype(np.float32)
        return self._obs.reshape(self.num_envs, -1)

    def _infos(self, nearest: np.ndarray, collided: np.ndarray) -> dict:
        err = self.world.desired() - self.world.p
        ex, ey = err[..., 0], err[..., 1]
        out = {"nearest": nearest.reshape(-1), "error": np.sqrt(ex * ex + ey * ey).reshape(-1),
               "collided": collided.reshape(-1), "state": self.state()}
        for key in list(out):                 # Gymnasium's masks: every sub-environment has each key
            out["_" + key] = np.ones(self.num_envs, bool)
        return out
