"""Deterministic rollouts of a policy, their metrics, and the evaluation CLI.

``python -m formation_np.evaluate [--checkpoint PATH] [--scenario paper|random|FILE]
[--robot unicycle|point] [--episodes K] [--seed S] [--steps T] [--json]``

A rollout runs the noise-free policy for T steps (default 40 s of simulated time) and does not
stop at a collision, so the metrics see the whole path. Success of a rollout: every robot within
``SUCCESS_TOL`` (0.1 m) of its desired position at the end, and no pair ever below
``MIN_PAIR`` (0.4 m); the strict criterion of the paper's start (``STRICT_TOL``, ``STRICT_PAIR``:
0.05 m, 0.45 m) beside them.

What an evaluation changes (noise, links, a moving reference, a shift, the starts) is one
:class:`formation_np.evaluation.conditions.Condition`; :func:`run_condition` runs a policy under one, and
every evaluation of the package goes through it. From Python, :func:`evaluate_policy` evaluates any callable (observations (B, N, O) to actions
(B, N, 2), NumPy or torch-backed, float32 or float64) or a classical controller on the CLI's
starts, conditions and metrics; the CLI is a thin layer over it.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation_np import cli
from formation_np.evaluation.baselines import CONTROLLERS, baseline_world
# the conditions and their parts, importable from here as before they had their module
from formation_np.evaluation.conditions import (Condition, check_conditions,  # noqa: F401
                                                random_starts, shift_scenario, shift_starts,
                                                with_noise)
from formation_np.config import ENV_RANGES, MIN_CLIP, EnvConfig
from formation_np.world.consensus import Consensus
from formation_np.world.env import FormationEnv, nearest_distances
from formation_np.world.observation import observation_width
from formation_np.world.robots import ROBOTS
from formation_np.world.scenario import PAPER_OFFSETS, Scenario, load_scenario, paper_scenario

#: success of a rollout: every robot within SUCCESS_TOL (m) of its desired position at the end,
#: no pair ever below MIN_PAIR (m)
SUCCESS_TOL = 0.1
MIN_PAIR = 0.4
#: the strict criterion of the paper's start (the result the paper reports, what training's
#: periodic evaluation ranks first): every robot within STRICT_TOL (m), no pair below STRICT_PAIR (m)
STRICT_TOL, STRICT_PAIR = 0.05, 0.45
EVAL_SECONDS = 40.0


def strict(final_error_max: float, min_pair: float) -> float:
    """1.0 if a paper-start rollout meets the strict criterion (STRICT_TOL, STRICT_PAIR), else 0.0."""
    return float(final_error_max <= STRICT_TOL and min_pair >= STRICT_PAIR)


@dataclass
class Rollout:
    """What happened in B rollouts of T steps. Arrays are indexed [t, b, robot, ...]:
    p (T+1, B, N, 2) m, theta (T+1, B, N) rad, vel (T+1, B, N, 2) m/s (actual, of the off-axle
    point), desired (T+1, B, N, 2) m, action (T, B, N, 2) policy outputs, reward (T, B, N),
    collided (T, B, N) bool; dt in s; pair_min (T+1, B) m, the closest pair's distance at each
    step (recorded by :func:`rollout`; None: :func:`metrics` computes it from p, step by step).

    Memory: about ``ROLLOUT_BYTES_PER_ROBOT_STEP`` (81) bytes a robot and step, O(N) a step:
    nothing of size N^2 is kept (the robot-to-robot distances of a step live only in it)."""
    p: np.ndarray
    theta: np.ndarray
    vel: np.ndarray
    desired: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    collided: np.ndarray
    dt: float
    pair_min: np.ndarray | None = None


#: bytes a Rollout keeps per robot and step: p, vel, desired, action (2 float64 each), theta,
#: reward (float64), collided (bool); the closest pair (8 bytes a step, not a robot) comes on top
ROLLOUT_BYTES_PER_ROBOT_STEP = 4 * 16 + 2 * 8 + 1
#: the arrays of a Rollout that hold one row per step (T+1 of them) and those of T rows
_STATE_RECORDS = ("p", "theta", "vel", "desired", "pair_min")
_STEP_RECORDS = ("action", "reward", "collided")


#: bytes :func:`metrics` allocates per robot and step while it runs (its errors, path steps and
#: squared actions; measured with tracemalloc: 48-55)
METRICS_BYTES_PER_ROBOT_STEP = 64
#: bytes the per-episode terms of a batch keep per robot and step (the second half's squared
#: speeds and sign flips: 9 bytes for half the steps), while the hard suite runs its other batches
TERMS_BYTES_PER_ROBOT_STEP = 5


#: numbers a robot's policy step allocates beyond its observation, for the controllers that need
#: more than a few layers on it: ORCA's velocity obstacles and linear program over its 10
#: nearest (measured with tracemalloc: about 6,000 float64 a robot at N = 64)
POLICY_WORK = {"orca": 6000}


def rollout_memory(episodes: int, steps: int, n_agents: int, obs_dim: int, batch: int | None = None,
                   policy_work: int = 0) -> int:
    """Estimated peak memory, bytes, of ``episodes`` rollouts of ``steps`` steps of ``n_agents``
    robots observing ``obs_dim`` numbers each, run ``batch`` at a time (default: all at once;
    the hard suite runs one family at a time) and measured by :func:`metrics`: what is really
    kept, counted as it is allocated --

    * the records of one batch (``ROLLOUT_BYTES_PER_ROBOT_STEP`` a robot and step, and the
      closest pair: 8 bytes a step) and the work of :func:`metrics` on them
      (``METRICS_BYTES_PER_ROBOT_STEP``);
    * the per-episode terms of the other batches (``TERMS_BYTES_PER_ROBOT_STEP``);
    * one step's work for the batch, which lives only during the step: the larger of the
      world's step (the robot-to-robot distances, the nearest-neighbour sort, the observations:
      6 N + 6 O float64 a robot) and the policy's (its observation and ``policy_work`` W more,
      ``POLICY_WORK``). Measured with tracemalloc at N = 64 and 256 (B = 20), the peak of a
      step is 66-70 % of this term for the shared policy, 56-58 % for PD, 72-96 % for ORCA.
    """
    E, T1, N = int(episodes), int(steps) + 1, int(n_agents)
    B = E if batch is None else min(int(batch), E)
    records = B * T1 * (N * (ROLLOUT_BYTES_PER_ROBOT_STEP + METRICS_BYTES_PER_ROBOT_STEP) + 8)
    others = (E - B) * T1 * N * TERMS_BYTES_PER_ROBOT_STEP
    O = int(obs_dim)
    step = B * N * max(6 * N + 6 * O, O + int(policy_work)) * 8
    return records + others + step


def check_rollout_budget(episodes: int, steps: int, n_agents: int, what: str = "--episodes x --steps",
                         obs_dim: int | None = None, batch: int | None = None,
                         policy_work: int = 0) -> None:
    """Refuse rollouts whose estimated memory (:func:`rollout_memory`: the records and what the
    metrics and one step keep, with ``obs_dim`` numbers a robot's observation, default the widest
    one of N robots, ``batch`` rollouts run at once, default all, and ``policy_work`` of
    :data:`POLICY_WORK`) would exceed ``cli.MAX_ROLLOUT_BYTES`` (or :func:`formation_np.cli.memory_bound`,
    if lower), or whose work would exceed ``cli.MAX_AGENT_STEPS`` robot-steps (the bounds of
    :mod:`formation_np.cli`).
    ValueError names ``what``, what it would take and the bound."""
    robot_steps = int(episodes) * (int(steps) + 1) * int(n_agents)
    width = 4 * int(n_agents) + 4 if obs_dim is None else int(obs_dim)
    need = rollout_memory(episodes, steps, n_agents, width, batch, policy_work)
    bound = min(cli.MAX_ROLLOUT_BYTES, cli.memory_bound())
    if need > bound:
        runs = "" if batch is None or int(batch) >= int(episodes) else f", {batch} at a time"
        raise ValueError(f"{what}: {episodes} rollouts of {steps} steps of {n_agents} robots{runs} "
                         f"would take about {need / cli.GiB:.1f} GiB of memory; the bound is "
                         f"{bound / cli.GiB:.1f} GiB (formation_np.cli.MAX_ROLLOUT_BYTES): ask for "
                         "fewer rollouts or steps")
    if robot_steps > cli.MAX_AGENT_STEPS:
        raise ValueError(f"{what}: {robot_steps:.3g} robot-steps exceed the bound of "
                         f"{cli.MAX_AGENT_STEPS:.0e} (formation_np.cli.MAX_AGENT_STEPS)")


def rollout(policy, scenario: Scenario, config: EnvConfig, steps: int, starts=None,
            headings=None, references=None) -> Rollout:
    """Run ``policy(obs (B, N, O)) -> actions (B, N, 2)`` from ``starts`` (B, N, 2) (default: the
    scenario's start) with ``headings`` (B, N) (default: the scenario's) for ``steps`` steps,
    each rollout around its own reference [x_c, y_c, theta_c] at t = 0 if ``references`` (B, 3)
    is given (default: the scenario's).

    The records are written into arrays of their final size as the steps go (not stacked from
    lists at the end, which held every record twice), and the closest pair is kept as its
    distance only (the environment's nearest-neighbour distances of the step)."""
    starts = scenario.initial_positions[None] if starts is None else np.asarray(starts, float)
    B = starts.shape[0]
    T = int(steps)
    headings = (np.broadcast_to(scenario.initial_headings, (B, scenario.n_agents))
                if headings is None else np.asarray(headings, float))
    env = FormationEnv(scenario, config.replace(episode_steps=max(T, 1)), B)
    if references is not None:
        env.set_task(np.arange(B), reference=references)
    env.set_state(np.arange(B), starts, headings)
    rec = {}

    def keep(name, t, value):
        value = np.asarray(value)
        if name not in rec:                     # allocated at the first record (its dtype)
            rows = T + 1 if name in _STATE_RECORDS else T
            rec[name] = np.empty((rows, *value.shape), value.dtype)
        rec[name][t] = value

    def snap(t):
        for name, value in (("p", env.p), ("theta", env.theta), ("vel", env.vel),
                            ("desired", env.desired()), ("pair_min", env.prev_nearest.min(-1))):
            keep(name, t, value)

    obs = env.observe()
    snap(0)
    for t in range(T):
        a = policy(obs)
        obs, r, collided, _, _ = env.step(a)
        keep("action", t, a)
        keep("reward", t, r)
        keep("collided", t, collided)
        snap(t + 1)
    if T == 0:                                  # no step: empty per-step records
        N = scenario.n_agents
        rec.update(action=np.zeros((0, B, N, 2)), reward=np.zeros((0, B, N)),
                   collided=np.zeros((0, B, N), bool))
    return Rollout(**rec, dt=config.dt)


def metrics(ro: Rollout, success_tol: float = SUCCESS_TOL, min_pair: float = MIN_PAIR) -> dict:
    """The evaluation metrics of the rollouts in ``ro`` (units: m, s)."""
    return _summary(_episode_terms(ro, success_tol, min_pair))


def _closest_pairs(ro: Rollout) -> np.ndarray:
    """(T+1, B) m: the closest pair of every step, as recorded, or from p one step at a time
    (never all steps' N^2 distances at once)."""
    if ro.pair_min is not None:
        return ro.pair_min
    return np.array([nearest_distances(p).min(-1) for p in ro.p]).reshape(ro.p.shape[:2])


#: the terms of _episode_terms that are time-major, (T', B, N): episodes on axis 1
_TIME_MAJOR = ("speed2", "flips")


def _episode_terms(ro: Rollout, success_tol: float, min_pair: float) -> dict:
    """What :func:`metrics` needs of the rollouts in ``ro``, per episode: (B, ...) arrays, and
    the time-major second-half terms of ``_TIME_MAJOR``. Terms of several batches joined on
    the episode axis (:func:`_join_terms`) give the metrics of all their episodes at once,
    without keeping their rollouts."""
    err = np.linalg.norm(ro.p - ro.desired, axis=-1)                     # (T+1, B, N)
    final = err[-1]                                                      # (B, N)
    min_pair_per = _closest_pairs(ro).min(0)                             # (B,)
    inside = err.max(2) <= success_tol                                   # (T+1, B) all robots in
    # settling: first time after which every robot stays within the tolerance (inf if never)
    stays = np.flip(np.logical_and.accumulate(np.flip(inside, 0), 0), 0)
    settle = np.where(stays.any(0), stays.argmax(0) * ro.dt, np.inf)
    path = _path_lengths(ro)                                             # (B, N)
    return {"final": final, "min_pair": min_pair_per, "settle": settle, "path": path,
            "success": (final.max(1) <= success_tol) & (min_pair_per >= min_pair),
            "collision": min_pair_per < min_pair,
            "effort": (ro.action ** 2).sum(-1).sum(0) * ro.dt,                # (B, N)
            "speed2": _speeds_squared(ro), "flips": _sign_flips(ro),
            "path_ratio": _path_ratios(ro, path)}


def _join_terms(parts: list) -> dict:
    """The :func:`_episode_terms` of several batches as those of one (episodes side by side)."""
    return {k: np.concatenate([t[k] for t in parts], 1 if k in _TIME_MAJOR else 0) for k in parts[0]}


def _summary(t: dict) -> dict:
    """The metrics dict of :func:`_episode_terms`."""
    final, settle = t["final"], t["settle"]
    finite = settle[np.isfinite(settle)]
    return {
        "episodes": int(final.shape[0]),
        "success_rate": float(t["success"].mean()),
        "collision_rate": float(t["collision"].mean()),
        "final_error_mean": float(final.mean()),
        "final_error_max": float(final.max()),
        "settling_time_mean": float(finite.mean()) if finite.size else None,
        "settled_rate": float(np.isfinite(settle).mean()),
        "min_pair_distance": float(t["min_pair"].min()),
        "path_length_mean": float(t["path"].mean()),
        "control_effort_mean": float(t["effort"].mean()),
        "steady_speed_rms": float(np.sqrt(np.mean(t["speed2"]))),
        "action_sign_flip_rate": float(t["flips"].mean()) if t["flips"].shape[0] else 0.0,
        "path_length_ratio": float(np.median(t["path_ratio"])),
    }


# ---- quality: does it come to rest, does it chatter, does it detour? --------------------------
#: |a| below this (in units of the action's full scale) counts as no sign: an action of 1e-9
#: that turns into -1e-9 is rounding, not chatter
SIGN_DEADBAND = 1e-3
#: straight-line distances are floored at this (m), so a robot that starts on its target does not
#: score an unbounded path ratio for a few centimetres of turning
PATH_FLOOR = 0.3


def _second_half(x: np.ndarray) -> np.ndarray:
    return x[x.shape[0] // 2:]


def _speeds_squared(ro: Rollout) -> np.ndarray:
    """|v|^2 (T/2, B, N) of every robot over the second half of every rollout, (m/s)^2."""
    v = _second_half(ro.vel[1:])                                         # (T/2, B, N, 2)
    return np.sum(v * v, axis=-1)


def _sign_flips(ro: Rollout, deadband: float = SIGN_DEADBAND) -> np.ndarray:
    """(T/2 - 1, B, N) bool: an action component changed sign from the step before (both beyond
    ``deadband``), over the second half; no rows if the half has fewer than two steps."""
    a = _second_half(ro.action)                                          # (T/2, B, N, 2)
    if a.shape[0] < 2:
        return np.zeros((0, *a.shape[1:3]), bool)
    sign = np.where(np.abs(a) > deadband, np.sign(a), 0.0)
    return (sign[1:] * sign[:-1] < 0).any(-1)


def _path_lengths(ro: Rollout) -> np.ndarray:
    """(B, N) m: the length of every robot's path."""
    return np.linalg.norm(np.diff(ro.p, axis=0), axis=-1).sum(0)


def _path_ratios(ro: Rollout, path: np.ndarray, floor: float = PATH_FLOOR) -> np.ndarray:
    """(B, N): path over the straight line from the start to the final desired position."""
    straight = np.linalg.norm(ro.desired[-1] - ro.p[0], axis=-1)
    return path / np.maximum(straight, floor)


def steady_speed_rms(ro: Rollout) -> float:
    """RMS speed (m/s) of all robots over the second half of every rollout: 0 at rest."""
    return float(np.sqrt(np.mean(_speeds_squared(ro))))


def action_sign_flip_rate(ro: Rollout, deadband: float = SIGN_DEADBAND) -> float:
    """Fraction of robot-steps in the second half of the rollouts at which an action component
    changes sign from the step before (both beyond ``deadband``): 0 for a steady action, near 1
    for a bang-bang controller dithering about its target."""
    flip = _sign_flips(ro, deadband)
    return float(flip.mean()) if flip.shape[0] else 0.0


def path_length_ratio(ro: Rollout, floor: float = PATH_FLOOR) -> float:
    """Median over robots and rollouts of the path length over the straight line from the start
    to the final desired position (floored at ``floor`` m): 1 for a straight path."""
    return float(np.median(_path_ratios(ro, _path_lengths(ro), floor)))


def concat_rollouts(parts: list) -> Rollout:
    """Rollouts of the same length and dt side by side, as one Rollout of sum(B) environments."""
    if len({r.dt for r in parts}) != 1 or len({r.p.shape[0] for r in parts}) != 1:
        raise ValueError("concat_rollouts needs rollouts of one length and one dt")
    names = ("p", "theta", "vel", "desired", "action", "reward", "collided")
    pair = None if any(r.pair_min is None for r in parts) else \
        np.concatenate([r.pair_min for r in parts], 1)
    return Rollout(**{k: np.concatenate([getattr(r, k) for r in parts], 1) for k in names},
                   dt=parts[0].dt, pair_min=pair)


def evaluate_hard(policy, scenario: Scenario, config: EnvConfig, steps: int, seed: int = 0,
                  k: int = 20, policy_for=None) -> dict:
    """Success of ``policy`` on every family of :mod:`formation_np.world.hard_starts` (k starts each):
    ``{"families": {name: metrics}, "success_rate": over all starts}``. ``policy_for``: if
    given, ``policy_for(references (k, 3)) -> policy`` makes each family's policy for the
    references its starts run around (a baseline's feed-forward of a moving reference needs
    them, :class:`~formation_np.evaluation.baselines.ReferenceFeedForward`); ``policy`` is then unused."""
    from formation_np.world.hard_starts import hard_suite
    fams, terms = {}, []
    for fam in hard_suite(scenario, k, seed):
        # one batch of k rollouts, each around its own reference; only its per-episode terms
        # are kept for the overall metrics (one family's rollouts in memory at a time)
        pol = policy if policy_for is None else policy_for(fam.references)
        t = _episode_terms(rollout(pol, scenario, config, steps, fam.starts, fam.headings,
                                   fam.references), SUCCESS_TOL, MIN_PAIR)
        fams[fam.name] = _summary(t)
        terms.append(t)
    return {"families": fams, **_summary(_join_terms(terms))}


def run_condition(policy, scenario: Scenario, env_cfg: EnvConfig, condition: Condition = Condition(),
                  steps: int | None = None, names=lambda p: p) -> dict:
    """The metrics of ``policy`` in ``scenario`` and the world ``env_cfg`` under ``condition``
    (:class:`formation_np.evaluation.conditions.Condition`: the world, the task and the policy changed as
    it says, from its starts): :func:`metrics` of its rollouts of ``steps`` steps (default
    40 s), for "hard" starts :func:`evaluate_hard`'s (with "families"). Every evaluation of the
    package runs through here (``evaluate_policy``, the study, the learners' validation).

    ``policy``: a deterministic callable (B, N, O) -> (B, N, 2), or the name of a classical
    controller of :data:`formation_np.evaluation.baselines.CONTROLLERS`, which then runs with its own
    interface (:func:`formation_np.evaluation.baselines.baseline_world` of ``env_cfg``) and, with a moving
    reference, its feed-forward (``Condition.feedforward``). ``names``: how an error names a
    parameter (the CLI passes its flags)."""
    if isinstance(policy, str):
        env_cfg = baseline_world(env_cfg)
    scenario, env_cfg, starts, headings = condition.apply(scenario, env_cfg, names)
    steps = steps if steps is not None else int(round(EVAL_SECONDS / env_cfg.dt))
    rng = condition.noise_rng()                   # one stream for all batches of this evaluation

    def policy_for(references=None):
        """The policy of one batch of rollouts around ``references`` (None: the scenario's)."""
        return condition.policy(policy, scenario, env_cfg, rng, references)

    if isinstance(condition.starts, str) and condition.starts == "hard":
        return evaluate_hard(None, scenario, env_cfg, steps, condition.seed, condition.episodes or 20,
                             policy_for=policy_for)
    return metrics(rollout(policy_for(), scenario, env_cfg, steps, starts, headings))


# ---- CLI --------------------------------------------------------------------------------------
#: the policies shipped in ``formation_np/weights``: "unicycle" and "point" (gamma = 0.001, the
#: paper's recipe), "horizon" (the ``horizon`` preset, gamma = 0.9), "general" (the ``general``
#: preset: one shared policy for any formation and any N, formation_np.learners.parameter_sharing), "swarm" (the
#: ``swarm`` preset trained on from a general checkpoint: teams of 12-24 besides the 3-8)
SHIPPED = ("unicycle", "point", "horizon", "general", "swarm")


def with_error_clip(cfg, clip, flag: str = "--error-clip") -> EnvConfig:
    """The world a learned policy of configuration ``cfg`` is evaluated in, its target seen at
    most ``clip`` m away (``EnvConfig.error_clip``, the look-ahead; None: the policy file's own
    setting, 0: the exact error). ValueError, naming ``flag``, for a policy whose observation has
    no such setting, for one that caps its own view (``TrainConfig.actor_error_clip``: the cap
    is part of the policy, and a flag that seemed to change it would change nothing) and for a
    distance out of range."""
    if clip is None:
        return cfg.env
    if cfg.env.observation != "nearest":
        raise ValueError(f"{flag} is a setting of a learned policy of the 'nearest' observation "
                         f"(this one observes {cfg.env.observation!r})")
    if getattr(cfg, "actor_error_clip", 0.0):
        raise ValueError(f"{flag}: this policy was trained seeing its target at most "
                         f"{cfg.actor_error_clip:g} m away (actor_error_clip); that cap is part of "
                         f"the policy, and {flag} cannot change it")
    low, high = MIN_CLIP, ENV_RANGES["error_clip"][1]
    if not (clip == 0 or low <= clip <= high):
        raise ValueError(f"{flag} must be 0 (the exact error) or a distance in [{low:g}, {high:g}] m, "
                         f"got {clip:g}")
    return cfg.env.replace(error_clip=float(clip) + 0.0)        # (+ 0.0: -0 is 0)


def shared_policy(path, flag: str = "--checkpoint"):
    """``load_policy(path)`` for a policy for any formation (the shared learner's), refused in one
    line (naming ``flag``) for a per-agent policy, whose networks are built for one N."""
    pol, cfg, meta = load_policy(path)
    if cfg.learner != "shared":
        raise ValueError(f"{flag} {path} holds a per-agent policy (learner {cfg.learner!r}, for "
                         "one N); this compares one policy for every formation: give a "
                         "shared-learner checkpoint (train --preset general)")
    return pol, cfg, meta


def shipped_checkpoint(name: str) -> Path:
    """The policy shipped in the package under ``name`` (one of ``SHIPPED``)."""
    if name not in SHIPPED:
        raise ValueError(f"unknown shipped policy {name!r}; choose one of {SHIPPED}")
    return Path(__file__).parents[1] / "weights" / f"{name}.npz"


def load_policy(path):
    """A deterministic policy function and its TrainConfig from a checkpoint file."""
    from formation_np.training import checkpoint
    from formation_np import learners
    arrays, cfg, meta = checkpoint.load(path)
    spec = learners.get(cfg.learner)            # the shared policy needs no n_agents: it drives any N
    if not all(k in meta for k in spec.size_keys):
        raise ValueError(f"checkpoint {path} does not say its {' and '.join(spec.size_keys)}")
    agent = spec.from_meta(cfg, meta, np.random.default_rng(0))
    try:
        agent.load_arrays(arrays, policy_only=True)
    except ValueError as e:                     # ("checkpoint has no array ...": say which file)
        raise ValueError(f"{path}: {e}") from None
    return agent.policy, cfg, meta


#: the start kinds of :func:`evaluate_policy` and of ``evaluate --scenario``
START_KINDS = ("paper", "random", "hard")


def resolve_scenario(scenario="paper", formation=None):
    """(kind, Scenario) of ``evaluate --scenario X [--formation F]`` and of
    :func:`evaluate_policy`: ``scenario`` is "paper" (the paper's start, one rollout),
    "random" (random starts), "hard" (the families of :mod:`formation_np.world.hard_starts`), a
    :class:`Scenario` or a scenario file (its own start; kind "file"). ``formation`` (a Scenario
    or a file, which may leave ``initial_positions`` out) is the formation of "random" or
    "hard" (default: the paper's square)."""
    if isinstance(scenario, str) and scenario in START_KINDS:
        if formation is None:
            return scenario, paper_scenario()
        return scenario, (formation if isinstance(formation, Scenario)
                          else load_scenario(formation, start_required=False))
    if formation is not None:
        raise ValueError("formation goes with scenario 'random' or 'hard' (a scenario file or "
                         "Scenario given as scenario already holds its own formation)")
    if isinstance(scenario, Scenario):
        return "file", scenario
    if isinstance(scenario, (str, Path)):
        return "file", load_scenario(scenario)
    raise TypeError(f"scenario must be one of {START_KINDS}, a Scenario or a scenario file, "
                    f"got {type(scenario).__name__}")


def outside_training(tasks, scenario: Scenario) -> str | None:
    """Why ``scenario``'s formation lies outside the task distribution ``tasks``
    (:class:`formation_np.config.TaskConfig`, saved in a shared policy's checkpoint): its N
    outside [n_min, n_max], or the smallest distance between two targets outside the trained
    spacing (or, trained on the paper's square alone, ``tasks.formation="paper"``, any other
    formation: the same four offsets in any order, within 1 mm); None if it lies inside. The
    sizes are n_min..n_max and ``large_sizes`` (spacing ``large_spacing``), as
    :meth:`formation_np.config.TaskConfig.formation_kinds` draws them."""
    n = scenario.n_agents
    f = scenario.offsets
    gap = float(min(np.linalg.norm(f[i] - f[j]) for i in range(n) for j in range(i + 1, n)))
    spacing = tasks.formation_kinds(n)[1] if n in tasks.sizes else tasks.spacing
    lo, hi = spacing[0] / 100, spacing[1] / 100                             # cm -> m
    why = []
    if n not in tasks.sizes:
        sizes = f"{tasks.n_min}-{tasks.n_max}" + "".join(f", {b}" for b in tasks.large_sizes)
        why.append(f"{n} robots (trained on {sizes})")
    if tasks.formation == "paper":
        paper = np.array(PAPER_OFFSETS, float)
        d = np.linalg.norm(np.asarray(f, float)[:, None] - paper[None], axis=-1) if n == len(paper) else None
        if d is not None and not (d.min(0).max() < 1e-3 and d.min(1).max() < 1e-3):
            why.append("a formation other than the paper's square (trained on it alone)")
    elif not lo - 1e-9 <= gap <= hi + 1e-9:
        why.append(f"closest targets {gap:.2f} m apart (trained on {lo:g}-{hi:g} m)")
    return "; ".join(why) or None


def as_actions(policy, obs_dtype=None):
    """``policy`` as the world calls it: observations (B, N, O) float64 in (cast to
    ``obs_dtype`` first if given, e.g. np.float32 for a float32 network), actions (B, N, 2)
    float64 out. The policy may return a NumPy array of any float dtype or a CPU torch tensor
    (``.detach().cpu().numpy()`` is taken); any other shape is a ValueError."""
    def act(obs):
        a = policy(obs if obs_dtype is None else obs.astype(obs_dtype))
        if hasattr(a, "detach"):                               # a torch tensor, without importing torch
            a = a.detach().cpu().numpy()
        a = np.asarray(a, dtype=np.float64)
        if a.shape != obs.shape[:2] + (2,):
            raise ValueError(f"policy returned actions of shape {a.shape} for observations of shape "
                             f"{obs.shape}; expected (B, N, 2) = {obs.shape[:2] + (2,)}")
        return a
    return act


def evaluate_policy(policy, scenario="random", *, formation=None, env="horizon", episodes=None,
                    seed: int = 0, steps=None, sense_noise: float = 0.0, act_noise: float = 0.0,
                    reference_velocity=None, own_estimates: bool = False, link_dropout: float = 0.0,
                    switch_every: int = 0, shift=None, obs_dtype=None, start_box=None,
                    names=lambda p: p) -> dict:
    """Evaluate any policy exactly as ``python -m formation_np.evaluate`` does: the same starts,
    conditions and metrics (the CLI calls this function).

    policy : a callable from observations (B, N, O) to actions (B, N, 2) in [-1, 1] (NumPy of
        any float dtype, or a CPU torch tensor), deterministic (no exploration noise); or the
        name of a classical controller of :data:`formation_np.evaluation.baselines.CONTROLLERS` ("orca",
        "pd_potential"), which then runs with its own action and observation and, for a moving
        reference, the desired points' velocity fed forward. The observations are float64 (cast
        to ``obs_dtype``, e.g. np.float32, if given). A ``vector_env`` policy that maps (W N, O)
        to (W N, 2) is called as ``lambda obs: pi(obs.reshape(-1, O)).reshape(*obs.shape[:2], 2)``.
    scenario : "paper" | "random" | "hard" | a Scenario | a scenario file (its own start); see
        :func:`resolve_scenario`. ``formation``: the formation of "random" / "hard" (a Scenario
        or a file, ``initial_positions`` optional), default the paper's square.
    env : the world the policy acts in: an :class:`EnvConfig` or a training preset's name
        (default "horizon", as ``vector_env``); a checkpoint's is ``load_policy(path)[1].env``.
    episodes : rollouts (default 1 for the scenario's start, 100 random starts, 20 a hard family).
    seed : seeds the random starts (``random_starts(default_rng(seed), ...)``), the hard families,
        the link failures and the noise, as the CLI's ``--seed``.
    steps : steps a rollout (default 40 s of simulated time, 200 at dt = 0.2 s).
    sense_noise, act_noise, reference_velocity, own_estimates, link_dropout, switch_every,
    shift : the conditions of the CLI's flags of the same names (``evaluate --help``).
    start_box : with "random": draw the starts in [-w, w]^2 for this w (m) instead of the box of
        :func:`formation_np.world.scenario.start_box` (it holds the targets and grows with N).
    names : how an error names a parameter (the CLI passes its flags' names).

    Returns the dict ``evaluate --json`` prints, without its ``controller`` and ``checkpoint``:
    :func:`metrics` (with ``families`` for "hard") and the conditions, the seed included.
    """
    check_conditions(sense_noise, act_noise, link_dropout, switch_every, reference_velocity, shift)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    for param, v in (("episodes", episodes), ("steps", steps)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise ValueError(f"{param} must be a positive integer, got {v!r}")
    if isinstance(env, str):
        from formation_np.config import preset
        env = preset(env).env
    if not isinstance(env, EnvConfig):
        raise TypeError(f"env must be an EnvConfig or a preset name, got {type(env).__name__}")
    kind, scenario = resolve_scenario(scenario, formation)
    if isinstance(policy, str):
        if policy not in CONTROLLERS:
            raise ValueError(f"policy must be a callable or one of the controllers {sorted(CONTROLLERS)}, "
                             f"got {policy!r}")
    elif callable(policy):
        policy = as_actions(policy, obs_dtype)
    else:
        raise TypeError(f"policy must be a callable (B, N, O) -> (B, N, 2) or a controller's name, "
                        f"got {type(policy).__name__}")
    # the flags as one condition: the link failures drawn from the seed, the noise from [seed, 1]
    condition = Condition(own_estimates=bool(own_estimates), link_dropout=link_dropout,
                          switch_every=int(switch_every), link_seed=int(seed),
                          reference_velocity=reference_velocity, shift=shift, sense_noise=sense_noise,
                          act_noise=act_noise, starts=kind if kind in ("random", "hard") else "scenario",
                          episodes=episodes, seed=int(seed), start_box=start_box)
    steps = steps if steps is not None else int(round(EVAL_SECONDS / env.dt))
    m = run_condition(policy, scenario, env, condition, steps, names)
    m.update(robot=env.robot, scenario=kind if kind != "file" else scenario.source or "custom",
             seed=int(seed), steps=steps, sense_noise=sense_noise, act_noise=act_noise,
             own_estimates=bool(own_estimates), link_dropout=link_dropout, switch_every=int(switch_every),
             error_clip=None if isinstance(policy, str) else env.error_clip,
             reference_velocity=None if reference_velocity is None else [float(v) for v in reference_velocity])
    return m


@cli.one_line_errors("python -m formation_np.evaluate")     # bad input: one line, exit 2
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m formation_np.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", help="checkpoint .npz (overrides --policy)")
    ap.add_argument("--policy", default=None,
                    help=f"a shipped policy: {' | '.join(SHIPPED)} (default: unicycle, or --robot's)")
    ap.add_argument("--scenario", type=cli.nonempty, default="paper",
                    help="paper | random | hard (the families of formation_np.world.hard_starts) | a scenario JSON file")
    ap.add_argument("--formation", type=cli.nonempty, default=None, metavar="FILE",
                    help="with --scenario random or hard: the formation (offsets, graph, limits) of this "
                         "scenario file instead of the paper's, e.g. formation_np/scenarios/v5.json "
                         "(its initial_positions may be left out)")
    ap.add_argument("--robot", default=None, choices=sorted(ROBOTS),
                    help="the robot model (default: the one the policy was trained on)")
    ap.add_argument("--sense-noise", type=cli.finite_float, default=0.0, metavar="SIGMA",
                    help="Gaussian noise (m) on every position a robot observes (default 0)")
    ap.add_argument("--episodes", type=cli.positive_int, default=None,
                    help="rollouts (default: 1 for the paper start, 100 for random starts)")
    ap.add_argument("--seed", type=cli.seed, default=0, help="seed of the random starts")
    ap.add_argument("--start-box", type=cli.finite_float, default=None, metavar="W",
                    help="with --scenario random: draw the starts uniformly in [-W, W]^2 m (default: "
                         "the box that holds the targets with 0.5 m to spare and grows with N to at "
                         "most 0.32 robots per m^2, formation_np.world.scenario.start_box)")
    ap.add_argument("--steps", type=cli.positive_int, default=None, help="steps a rollout (default: 40 s)")
    ap.add_argument("--shift", type=cli.finite_float, nargs=3, metavar=("X", "Y", "THETA"), default=None,
                    help="move and turn the formation's reference to [x_c, y_c, theta_c]")
    ap.add_argument("--controller", default="learned", choices=["learned", *CONTROLLERS],
                    help="the learned policy (default) or a classical baseline (formation_np.evaluation.baselines), "
                         "which runs in --checkpoint's world if given (--policy does not apply)")
    ap.add_argument("--reference-velocity", type=cli.finite_float, nargs=3, metavar=("VX", "VY", "W"),
                    default=None, help="the formation's reference moves at (vx, vy) m/s and turns at "
                    "w rad/s (the baselines get the desired points' velocity fed forward)")
    ap.add_argument("--act-noise", type=cli.finite_float, default=0.0, metavar="SIGMA",
                    help="Gaussian noise on every action, std in units of its full scale (default 0)")
    ap.add_argument("--own-estimates", action="store_true",
                    help="every robot starts from its own estimate of the reference (its position "
                         "and heading) and must agree with the others by consensus")
    ap.add_argument("--link-dropout", type=cli.finite_float, default=0.0, metavar="P",
                    help="probability that a communication link fails in a step (default 0)")
    ap.add_argument("--switch-every", type=cli.nonnegative_int, default=0, metavar="K",
                    help="the graph switches between two halves of its edges every K steps (default 0: fixed)")
    ap.add_argument("--error-clip", type=cli.finite_float, default=None, metavar="M",
                    help="a learned policy of the 'nearest' observation sees its target at most M m "
                         "away, in its direction (EnvConfig.error_clip, the look-ahead; default: the "
                         "policy file's setting, 0.75 m for the shipped general and swarm policies; "
                         "0: the exact error)")
    ap.add_argument("--blas-threads", type=cli.blas_threads, default=None,
                    help="BLAS threads (default 1 unless OPENBLAS_NUM_THREADS is set, as in training)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    try:
        if args.policy is not None and args.policy not in SHIPPED:
            raise ValueError(f"--policy must be one of {', '.join(SHIPPED)}, got {args.policy!r}")
        if args.checkpoint is not None and not args.checkpoint.strip():
            raise ValueError("--checkpoint is empty (an unset variable?): give a checkpoint file")
        if args.controller != "learned" and args.policy is not None:
            # (a baseline runs in the world of --checkpoint's configuration if given, else in
            # --robot's shipped world, which is the world of every shipped policy of that robot)
            raise ValueError(f"--policy chooses a learned policy; with --controller {args.controller} "
                             "it does not apply: leave it out (the robot model is --robot's)")
        check_conditions(args.sense_noise, args.act_noise, args.link_dropout, args.switch_every,
                         args.reference_velocity, args.shift, name=lambda p: "--" + p.replace("_", "-"))
        path = args.checkpoint or shipped_checkpoint(args.policy or args.robot or "unicycle")
        policy, cfg, meta = load_policy(path)
        args.robot = args.robot or cfg.env.robot
        env_cfg = cfg.env.replace(robot=args.robot)
        if args.error_clip is not None:
            if args.controller != "learned":
                raise ValueError(f"--error-clip is a setting of a learned policy, not of {args.controller}")
            env_cfg = with_error_clip(cfg.replace(env=env_cfg), args.error_clip)
        if args.formation is not None and args.scenario not in ("random", "hard"):
            raise ValueError("--formation goes with --scenario random or hard (a file given to "
                             "--scenario already holds its own formation)")
        kind, scenario = resolve_scenario(args.scenario, args.formation)
        learned = args.controller == "learned"        # a baseline drives any number of robots
        from formation_np import learners  # ... and so does a policy for any N
        shared = learners.get(cfg.learner).any_formation
        if learned and not shared and scenario.n_agents != meta["n_agents"]:
            raise ValueError(f"the scenario has {scenario.n_agents} robots, the policy was trained for {meta['n_agents']}")
        steps = args.steps if args.steps is not None else int(round(EVAL_SECONDS / env_cfg.dt))
        most = ENV_RANGES["episode_steps"][1]          # a rollout is one episode of the world
        if not 1 <= steps <= most:
            given = (f"--steps {steps}" if args.steps is not None else
                     f"the default --steps ({EVAL_SECONDS:g} s at the policy's dt = {env_cfg.dt:g} s: {steps} steps)")
            raise ValueError(f"{given}: a rollout takes 1 to {most} steps (EnvConfig.episode_steps); "
                             "give --steps in that range")
        from formation_np.world.hard_starts import FAMILIES
        per_family = args.episodes or 20
        episodes = (len(FAMILIES) * per_family if args.scenario == "hard"
                    else args.episodes or (1 if args.scenario == "paper" else 100))
        # the world the rollouts run in observes this many numbers a robot (a baseline: the
        # "all" observation, set below)
        width = observation_width(scenario.n_agents, env_cfg.observation if learned else "all",
                                  args.robot, env_cfg.k_nearest, env_cfg.own_state if learned else True,
                                  env_cfg.crowd_sectors if learned else 0)
        check_rollout_budget(episodes, steps, scenario.n_agents,
                                 what="--episodes x --steps" + (" (x 6 families of --scenario hard)"
                                                                if args.scenario == "hard" else ""),
                                 obs_dim=width, batch=per_family if args.scenario == "hard" else None,
                                 policy_work=POLICY_WORK.get(args.controller, 0))
        if args.shift is not None and max(map(abs, args.shift)) > 1e4:
            raise ValueError(f"--shift must lie within +-1e4 (m, m, rad), got {args.shift}")
        if args.shift is not None:
            try:                                       # the moved task must still be a scenario
                shift_scenario(scenario, args.shift)
            except ValueError as e:
                raise ValueError(f"--shift {' '.join(f'{v:g}' for v in args.shift)} moves the task out "
                                 f"of the world's bounds ({e}): give a smaller shift") from None
        try:                                           # a graph this eps cannot settle on
            Consensus.build(scenario.n_agents, scenario.graph, env_cfg.leaders, env_cfg.consensus_eps)
        except ValueError as e:
            flag = "--formation" if args.formation is not None else "--scenario"
            raise ValueError(f"{flag} {scenario.source or args.scenario}: its graph {scenario.graph!r} "
                             f"does not work with the policy's consensus step "
                             f"env.consensus_eps = {env_cfg.consensus_eps:g} ({e}), which evaluate "
                             "takes from the checkpoint: give the file a graph with fewer links "
                             "(\"ring\" or \"path\"), or evaluate a checkpoint trained with a "
                             "smaller env.consensus_eps") from None
        if args.start_box is not None:
            if args.scenario != "random":
                raise ValueError("--start-box goes with --scenario random (the other scenarios "
                                 "have starts of their own)")
            if not 0.5 <= args.start_box <= 1e4:
                raise ValueError(f"--start-box must be a half-width in [0.5, 1e4] m, got {args.start_box}")
        env_probe = FormationEnv(scenario, env_cfg)
        if learned and env_probe.obs_dim != meta["obs_dim"]:
            raise ValueError(f"the policy observes {meta['obs_dim']} numbers, the {args.robot} "
                             f"world gives {env_probe.obs_dim}: use the checkpoint trained for it")
        rng = np.random.default_rng(args.seed)
        if args.scenario == "random":
            k = args.episodes or 100
            try:
                starts, headings = random_starts(rng, k, scenario, env_cfg, args.start_box)
            except ValueError as e:
                raise ValueError(f"--start-box {args.start_box:g}: {e}" if args.start_box is not None
                                 else str(e)) from None
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from formation_np.blas_threads import cli_default
    cli_default(args.blas_threads)                    # one BLAS thread, as train and bench
    if learned and shared:
        why = outside_training(cfg.tasks, scenario)
        if why:
            print(f"warning: this formation lies outside the policy's training distribution ({why}); "
                  "expect lower success", file=sys.stderr)
    m = evaluate_policy(policy if learned else args.controller,
                        kind if kind != "file" else scenario,
                        formation=scenario if kind in ("random", "hard") else None, env=env_cfg,
                        episodes=args.episodes, seed=args.seed, steps=steps, sense_noise=args.sense_noise,
                        act_noise=args.act_noise, reference_velocity=args.reference_velocity,
                        own_estimates=args.own_estimates, link_dropout=args.link_dropout,
                        switch_every=args.switch_every, shift=args.shift, start_box=args.start_box,
                        names=lambda p: "--" + p.replace("_", "-"))
    m.update(controller=args.controller, checkpoint=str(path) if learned else None,
             scenario=args.scenario)
    if args.scenario == "hard" and not args.json:
        fams = m.pop("families")
        print(f"{'family':>18}  success  final err max (m)  min pair (m)")
        for name, f in fams.items():
            print(f"{name:>18}  {f['success_rate']:7.2f}  {f['final_error_max']:17.3f}  {f['min_pair_distance']:12.3f}")
        print(f"{'overall':>18}  {m['success_rate']:7.2f}")
        return 0
    cli.print_report(m, args.json)
    return 0
