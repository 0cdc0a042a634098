"""The resumable training state: everything a run needs to continue exactly where it stopped.

``resume.npz`` (written by :func:`formation_np.training.harness.train` at every evaluation, on SIGTERM
and Ctrl-C, and at the end) holds the networks, targets and Adam moments, every counter, the
random generators, the state of every environment (positions, headings, velocities, estimates,
step counters, episode returns and collisions, the current observations) and the replay buffer's filled part,
so a run stopped and resumed ends with bit-identical weights to the run that was never stopped.
The replay is the large part: 704 bytes a transition at the default (unicycle) settings, 422 MB
after the 600k transitions of the default preset, written uncompressed in about 0.35 s per 100k
transitions (measured; deflate took 15x longer for a 10 % smaller file). ``save_replay="auto"``
(the default) saves it only when the whole buffer (``buffer_size`` transitions) fits
``REPLAY_AUTO_BYTES`` = 256 MiB (e.g. ``smoke``, or ``--set buffer_size=300000`` for the default
robot); ``"always"`` saves it anyway; ``"never"`` does not. **Without the replay, a resumed run
is not exact**: the buffer starts empty and is refilled by ``warmup`` transitions of the current
noisy policy before updates resume, so the resumed run takes fewer updates and its weights
differ from the uninterrupted run's.

A run stops at a consistent state: :class:`StopSignals` turns SIGTERM and the first Ctrl-C into
a request the training loop reads after a whole vector step; :class:`TrainingStopped` says where
the state it then saved stands.
"""
from __future__ import annotations

import signal
import threading
from dataclasses import fields
from pathlib import Path

import numpy as np

from formation_np.training import checkpoint, resume_checks
from formation_np.config import TrainConfig
from formation_np.learners import LearnerSpec, World
from formation_np.training.loop import LoopState
from formation_np.ml.replay import ReplayBuffer

#: ``save_replay="auto"`` saves the replay buffer in resume.npz when its capacity fits this, bytes
REPLAY_AUTO_BYTES = 256 << 20


def replay_decision(save_replay, buf: ReplayBuffer) -> bool:
    """Whether resume.npz holds the replay: ``save_replay`` "auto" | "always" | "never" (or
    True / False); "auto" when the buffer's capacity fits ``REPLAY_AUTO_BYTES``."""
    if save_replay in (True, "always"):
        return True
    if save_replay in (False, "never"):
        return False
    if save_replay not in (None, "auto"):
        raise ValueError(f"save_replay must be 'auto', 'always' or 'never', got {save_replay!r}")
    return buf.rows.nbytes <= REPLAY_AUTO_BYTES


def resume_file(out: Path) -> Path:
    """The file a resumed run continues from: ``out/resume.npz``, else an older run's final.npz."""
    for name in ("resume.npz", "final.npz"):
        if (out / name).exists():
            return out / name
    raise ValueError(f"--resume needs {out}/resume.npz (or final.npz) from an earlier run")


#: environment arrays of format 1 (saved from the attributes) and their names in ``env.state()``
_ENV_FORMAT_1 = {"_heading.0": "heading_cos", "_heading.1": "heading_sin", "_frame.0": "frame_cos",
                 "_frame.1": "frame_sin", "_last_obs": "last_obs"}
#: Adam's exact moments in format-1 files, saved beside Algorithm 1's m and v
_ADAM_FORMAT_1 = {f"exact.{net}.adam.{k}": f"{net}.adam.{k}" for net in checkpoint.NETWORKS
                  for k in ("M", "V")}


def _obs_shape(env: World) -> tuple:
    """The shape of the world's observations: its actions' with O in place of A."""
    return tuple(env.action_shape[:-1]) + (env.obs_dim,)


def _resume_specs(agent, env: World, buf: ReplayBuffer) -> dict:
    """The extra arrays of resume.npz with their shapes and dtype kinds (for checkpoint.load),
    the names of format-1 files included."""
    state = env.state()
    specs = {}
    for k, shape in env.state_shapes().items():
        kind = state[k].dtype.kind if k in state else "f"
        specs[f"env.{k}"] = (shape, "f" if kind == "f" else kind)
    for old, new in _ENV_FORMAT_1.items():
        if f"env.{new}" in specs:
            specs[f"env.{old}"] = specs[f"env.{new}"]
    specs["loop.obs"] = (_obs_shape(env), "f")
    specs["loop.ep_ret"] = ((env.B,), "f")
    specs["loop.ep_col"] = ((env.B,), "b")
    specs["loop.recent"] = ((None, 2), "f")
    specs["replay.rows"] = ((None, buf.rows.shape[1]), "f")
    learner = agent.arrays()
    specs["average.actor"] = (learner["actors.params"].shape, "f")     # the averaged actor (average_from)
    for old, new in _ADAM_FORMAT_1.items():
        if new in learner:
            specs[old] = (learner[new].shape, "f")
    return specs


def _from_format_1(arrays: dict) -> dict:
    """A format-1 resume file's arrays under today's names (Adam's exact moments from their
    ``exact.*`` copies, the environment's cos/sin caches and last observation renamed)."""
    out, legacy = dict(arrays), "env._heading.0" in arrays
    for old, new in {**_ADAM_FORMAT_1, **{f"env.{o}": f"env.{n}" for o, n in _ENV_FORMAT_1.items()}}.items():
        if old in out:
            out[new] = out.pop(old)
    if legacy and "env.last_obs" not in out and "loop.obs" in out:
        out["env.last_obs"] = out["loop.obs"]
    return out


def save_state(path: Path, spec: LearnerSpec, agent, cfg: TrainConfig, env: World,
               buf: ReplayBuffer, rng: np.random.Generator, loop: LoopState, res, seed: int,
               with_replay: bool) -> Path:
    """Write the resumable state (see the module docstring) to ``path``, atomically.

    ``spec`` is the learner's (:mod:`formation_np.learners`: its checkpoint metadata); ``res``
    the run's result so far (its ``best`` and ``first_success`` evaluations)."""
    env_state = env.state()
    arrays = {**agent.arrays(), "loop.obs": loop.obs, "loop.ep_ret": loop.ep_ret,
              "loop.ep_col": loop.ep_col,
              "loop.recent": np.array(loop.recent, float).reshape(-1, 2)}
    arrays.update({f"env.{k}": v for k, v in env_state.items() if isinstance(v, np.ndarray)})
    gens = {k: v for k, v in env_state.items() if not isinstance(v, np.ndarray)}
    rep = buf.state()
    if with_replay:
        arrays["replay.rows"] = rep["rows"]
    avg_arrays, avg_meta = res.average.state() if res.average is not None else ({}, {})
    arrays.update(avg_arrays)
    info = spec.meta(env, {
        **avg_meta,
        "transitions": loop.transitions, "episodes": loop.episodes, "seed": seed,
        "next_eval": loop.next_eval, "rng_state": rng.bit_generator.state,
        "env_generators": gens, "best": res.best, "first_success": res.first_success,
        "last": loop.last_losses, "n_envs": env.B, "replay_saved": bool(with_replay),
        "replay_ptr": rep["ptr"], "replay_size": len(buf)})
    # uncompressed: trained floats barely compress (70 MB -> 64 MB for 100k unicycle transitions)
    # and deflating them took 5.2 s against 0.34 s
    return checkpoint.save(path, arrays, cfg, info, compress=False)


def _config_differences(a: TrainConfig, b: TrainConfig) -> list:
    # the budget may grow on resume; the processes do not change the numbers
    out = [f.name for f in fields(a) if f.name not in ("env", "total_transitions", "processes") and getattr(a, f.name) != getattr(b, f.name)]
    return out + [f"env.{f.name}" for f in fields(a.env) if getattr(a.env, f.name) != getattr(b.env, f.name)]


def load_state(path: Path, spec: LearnerSpec, cfg: TrainConfig, agent, env: World,
               buf: ReplayBuffer, rng: np.random.Generator, res, seed: int | None = None,
               eval_keys=resume_checks.EVAL_KEYS) -> LoopState:
    """Restore a resumable state written by :func:`save_state` (or an older run's final.npz,
    which holds no environment or replay: then the environments restart and the replay
    refills). Returns the loop state; ValueError if the checkpoint does not fit ``cfg``, the
    world's sizes (``spec.size_keys`` of ``spec.meta``) or its task. ``eval_keys``: the numbers
    a stored evaluation must hold."""
    arrays, saved_cfg, meta = checkpoint.load(path, extra=_resume_specs(agent, env, buf))
    arrays = _from_format_1(arrays)
    diff = _config_differences(cfg, saved_cfg)
    if diff:
        raise ValueError(f"{path} was trained with another configuration; resume with the same "
                         f"--preset and --set (differences: {', '.join(diff)})")
    want = spec.meta(env, {})
    if any(meta.get(k) != want[k] for k in spec.size_keys):
        sizes = ", ".join(f"{k} = {{}}" for k in spec.size_keys)
        raise ValueError(f"{path} is for {sizes.format(*(meta.get(k) for k in spec.size_keys))}; "
                         f"this world has {sizes.format(*(want[k] for k in spec.size_keys))}")
    # every meta key and the task, after the configuration and size checks (their messages first)
    meta = resume_checks.check_resume_meta(meta, path, seed=seed, task=want.get("task"),
                                           eval_keys=eval_keys)
    resume_checks.check_progress(meta, path, cfg, env.rows_per_step)
    agent.load_arrays(arrays)
    try:
        rng.bit_generator.state = meta["rng_state"]
    except (TypeError, ValueError, KeyError) as e:
        raise ValueError(f"{path}: unusable rng_state ({e})") from None
    res.best, res.first_success = meta.get("best"), meta.get("first_success")
    if res.average is not None:
        res.average.load_state(arrays, meta, path)
    loop = LoopState(obs=None, ep_ret=np.zeros(env.B), transitions=meta["transitions"],
                     episodes=meta["episodes"])
    loop.next_eval = meta.get("next_eval") or (loop.transitions // cfg.eval_every + 1) * cfg.eval_every
    exact = "loop.obs" in arrays and "n_envs" in meta      # (check_progress: n_envs == env.B)
    if exact:
        state = {k[4:]: v for k, v in arrays.items() if k.startswith("env.")}
        state.update(meta.get("env_generators") or {})
        try:
            env.load_state(state)
        except ValueError as e:
            raise ValueError(f"{path}: {e} (its arrays 'env.*' and meta 'env_generators')") from None
        loop.obs = np.array(arrays["loop.obs"])
        loop.ep_ret = np.array(arrays["loop.ep_ret"], float)
        if "loop.ep_col" in arrays:          # (older files: the running episodes' collisions unknown)
            loop.ep_col = np.array(arrays["loop.ep_col"], bool)
        loop.recent = [tuple(r) for r in arrays["loop.recent"].tolist()]
        loop.last_losses = meta.get("last") or {}
    else:
        loop.obs = env.reset(rng)
    if meta.get("replay_saved") and "replay.rows" in arrays:
        try:
            buf.load_state(arrays["replay.rows"], meta.get("replay_ptr", len(arrays["replay.rows"])))
        except ValueError as e:
            raise ValueError(f"{path}: array 'replay.rows' and meta 'replay_ptr': {e}") from None
    return loop


class TrainingStopped(KeyboardInterrupt):
    """Training was stopped by a signal (SIGTERM, or Ctrl-C). ``saved`` is the path of the
    resumable checkpoint written at the stop, or None if nothing could be saved (a second
    Ctrl-C, or no output folder); ``transitions`` where the saved state stands."""

    def __init__(self, message: str, saved: Path | None, transitions: int | None, signum: int):
        super().__init__(message)
        self.saved, self.transitions, self.signum = saved, transitions, signum


class StopSignals:
    """While active (in the main thread only), SIGTERM and the first Ctrl-C (SIGINT) set
    ``requested`` instead of killing the process, so the loop can stop after a whole vector step
    and save a consistent state; a second Ctrl-C raises KeyboardInterrupt at once."""

    def __init__(self):
        self.requested, self._old = None, {}

    def _handler(self, signum, frame):
        if self.requested is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


class StopAtOnce(StopSignals):
    """Around a whole training, outside its loop (building the learner, starting the worker,
    taking the output folder's lock): SIGTERM and Ctrl-C raise :class:`TrainingStopped` at once,
    so that ``finally`` blocks stop the worker and release the lock (by default SIGTERM killed
    the process there, leaving both behind, and Ctrl-C printed a traceback). Inside, the loop's
    :class:`StopSignals` takes over and stops after a whole vector step, saving."""

    def _handler(self, signum, frame):
        raise TrainingStopped(f"{signal.Signals(signum).name}: stopped outside the training loop "
                              "(before its first step or after its last); nothing saved by this stop",
                              None, None, signum)
