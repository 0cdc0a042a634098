"""What a resumable checkpoint's metadata must hold, checked when a run resumes from it.

A resume continues *one* task: the same scenario (:func:`task_fingerprint`, stored in every
checkpoint a training writes, as meta ``"task"``) and the same seed (meta ``"seed"``); the
configuration is compared by :mod:`formation_np.train`. Every other key of the metadata is
checked for its type and range here, so that a damaged or crafted ``resume.npz`` is refused at
load with a message naming the key, never with a KeyError or a TypeError at the first
evaluation (or after the whole run).

The keys (all optional unless said; an older run's ``final.npz`` holds a subset):

| key | what | check |
|---|---|---|
| transitions, episodes | counters at the save (required) | integers >= 0 |
| seed | ``--seed`` of the run | integer >= 0, equal to this run's |
| task | :func:`task_fingerprint` of the scenario | 64 hex digits, equal to this run's |
| rng_state, env_generators | NumPy bit-generator states | objects (their content is checked when set) |
| next_eval | transitions at the next evaluation | integer >= 1 |
| n_envs, replay_ptr, replay_size | sizes | integers (>= 1, >= 0, >= 0) |
| replay_saved | whether the replay is stored | true or false |
| best, first_success | evaluations (:func:`formation_np.training.harness.evaluate_agent`) | null or an object with the evaluation's numbers |
| last | the last update's losses | an object of numbers or nulls (a null becomes NaN) |

:func:`check_progress` then checks the counters against this run's configuration: n_envs
equal to the configuration's; transitions a whole number of vector steps, not beyond the budget
(``--transitions``), at least the episodes and the replay's rows; next_eval no more than two
evaluation periods ahead (and, when a period is at least a vector step, ahead of transitions);
replay_ptr inside the buffer.
"""
from __future__ import annotations

import hashlib
import json
import math

import numpy as np

#: the numbers every stored evaluation must hold (what ranks and reports it)
EVAL_KEYS = ("paper_final_error_max", "paper_min_pair", "paper_success", "paper_strict",
             "transitions", "seconds")


def task_fingerprint(scenario) -> str:
    """A SHA-256 (hex) of everything that defines the task of :class:`~formation_np.world.scenario.Scenario`
    ``scenario``: its starts, headings, offsets, reference and its velocity, graph, safe
    distance and speed limit. Two scenarios with equal fingerprints pose the same task."""
    parts = {"initial_positions": scenario.initial_positions, "offsets": scenario.offsets,
             "initial_headings": scenario.initial_headings, "reference": scenario.reference,
             "reference_velocity": scenario.reference_velocity,
             "safe_distance": scenario.safe_distance, "v_max": scenario.v_max}
    canon = {k: np.asarray(v, float).round(12).tolist() for k, v in parts.items()}
    g = scenario.graph
    canon["graph"] = g if isinstance(g, str) else np.asarray(g, int).tolist()
    return hashlib.sha256(json.dumps(canon, sort_keys=True).encode()).hexdigest()


def _int(meta, key, low, path) -> None:
    v = meta[key]
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        raise ValueError(f"{path}: meta {key!r} must be an integer >= {low}, got {v!r}"[:300])


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _evaluation(meta, key, path, eval_keys=EVAL_KEYS) -> None:
    ev = meta[key]
    if ev is None:
        return
    if not isinstance(ev, dict):
        raise ValueError(f"{path}: meta {key!r} must be an evaluation (a JSON object) or null, "
                         f"got {type(ev).__name__}")
    missing = [k for k in eval_keys if not _number(ev.get(k))]
    if missing:
        raise ValueError(f"{path}: meta {key!r} is not an evaluation: {', '.join(missing)} "
                         "missing or not a finite number")
    bad = [k for k, v in ev.items() if not (v is None or _number(v))]
    if bad:
        raise ValueError(f"{path}: meta {key!r}: {', '.join(map(str, bad))} must be numbers or null")


def check_resume_meta(meta: dict, path, scenario=None, seed=None, task: str | None = None,
                      eval_keys=EVAL_KEYS) -> dict:
    """Check the metadata ``meta`` of the resumable checkpoint ``path`` (see the module's table)
    against this run's ``scenario`` (or its fingerprint ``task``) and ``seed`` (None: not
    compared). ``eval_keys``: the numbers a stored evaluation must hold (the learner's columns
    among :data:`EVAL_KEYS`). Returns the metadata to use (a copy, the nulls of ``last`` as NaN);
    ValueError naming the key otherwise."""
    if task is None and scenario is not None:
        task = task_fingerprint(scenario)
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: the metadata must be a JSON object")
    for key in ("transitions", "episodes", "rng_state"):
        if key not in meta:
            raise ValueError(f"{path} has no {key!r}: not a resumable checkpoint")
    for key, low in (("transitions", 0), ("episodes", 0), ("seed", 0), ("next_eval", 1),
                     ("n_envs", 1), ("replay_ptr", 0), ("replay_size", 0)):
        if key in meta and not (key == "next_eval" and meta[key] is None):
            _int(meta, key, low, path)
    for key in ("rng_state", "env_generators"):
        if key in meta and meta[key] is not None and not isinstance(meta[key], dict):
            raise ValueError(f"{path}: meta {key!r} must be a JSON object, got "
                             f"{type(meta[key]).__name__}")
    gens = meta.get("env_generators") or {}
    if any(not isinstance(v, dict) for v in gens.values()):
        raise ValueError(f"{path}: meta 'env_generators' must map names to generator states")
    if "replay_saved" in meta and not isinstance(meta["replay_saved"], bool):
        raise ValueError(f"{path}: meta 'replay_saved' must be true or false, got "
                         f"{meta['replay_saved']!r}"[:300])
    for key in ("best", "first_success"):
        if key in meta:
            _evaluation(meta, key, path, eval_keys)
    last = meta.get("last")
    if last is not None:
        if not isinstance(last, dict) or not all(v is None or _number(v) for v in last.values()):
            raise ValueError(f"{path}: meta 'last' must be an object of losses (numbers or null)")
    if "task" in meta:
        t = meta["task"]
        if not (isinstance(t, str) and len(t) == 64 and all(c in "0123456789abcdef" for c in t)):
            raise ValueError(f"{path}: meta 'task' must be a task fingerprint (64 hex digits)")
        if task is not None and t != task:
            raise ValueError(f"{path} was trained on another scenario (other starts, offsets, "
                             "reference, graph or limits); resume with the run's own --scenario")
    if seed is not None and "seed" in meta and meta["seed"] != seed:
        raise ValueError(f"{path} was trained with --seed {meta['seed']}; resume with the same "
                         f"--seed (got {seed})")
    out = dict(meta)
    if last is not None:
        out["last"] = {k: float("nan") if v is None else v for k, v in last.items()}
    return out


def check_progress(meta: dict, path, cfg, rows_per_step: int | None = None) -> None:
    """The counters of the checked metadata ``meta`` (:func:`check_resume_meta`) against this
    run's :class:`~formation_np.config.TrainConfig` ``cfg`` (see the module docstring): a
    damaged or crafted file, or a budget below the work done, is refused naming the key.
    ``rows_per_step``: the transitions a vector step adds (the world's; default n_envs)."""
    t, ep = meta["transitions"], meta["episodes"]
    rows = cfg.n_envs if rows_per_step is None else int(rows_per_step)
    if "n_envs" in meta and meta["n_envs"] != cfg.n_envs:
        raise ValueError(f"{path}: meta 'n_envs' is {meta['n_envs']}, the configuration steps "
                         f"n_envs = {cfg.n_envs} environments (a damaged or crafted file)")
    if t % rows:
        raise ValueError(f"{path}: meta 'transitions' ({t}) is not a whole number of vector steps "
                         f"of {rows} transitions (n_envs = {cfg.n_envs}; a damaged or crafted file)")
    if t > cfg.total_transitions:
        raise ValueError(f"{path} has done {t} transitions, beyond this run's budget of "
                         f"{cfg.total_transitions}: resume with --transitions above {t}")
    if ep > t:
        raise ValueError(f"{path}: meta 'episodes' ({ep}) exceeds its transitions ({t}): "
                         "a damaged or crafted file")
    if meta.get("replay_size", 0) > t:
        raise ValueError(f"{path}: meta 'replay_size' ({meta['replay_size']}) exceeds its "
                         f"transitions ({t}): a damaged or crafted file")
    if meta.get("replay_ptr", 0) >= cfg.buffer_size:
        raise ValueError(f"{path}: meta 'replay_ptr' ({meta['replay_ptr']}) lies outside the "
                         f"replay buffer of buffer_size = {cfg.buffer_size}")
    nxt = meta.get("next_eval")
    if nxt is not None:
        # the loop moves next_eval on by eval_every at each evaluation once it has passed it, and
        # once more at the budget's end (the last evaluation), wherever it stood
        behind = cfg.eval_every >= rows and nxt <= t
        if behind or nxt > t + 2 * cfg.eval_every:
            raise ValueError(f"{path}: meta 'next_eval' ({nxt}) must lie in ({t}, {t + 2 * cfg.eval_every}]"
                             f" (after its transitions, within two eval_every): a damaged or crafted file")
