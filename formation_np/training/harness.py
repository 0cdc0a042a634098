"""A training run around Algorithm 1 (:mod:`formation_np.training.loop`), for every learner, and its CLI.

``python -m formation_np.train [--preset NAME] [--seed S] [--out DIR] [--scenario paper|random|FILE]
[--resume | --init CKPT] [--transitions T] [--set FIELD=VALUE] [--save-replay auto|always|never]``

Each vector step (:func:`formation_np.training.loop.vector_step`): every one of ``n_envs`` environments
acts (random actions during the warm-up, then the actors plus Gaussian noise), the transitions
go into the replay buffer, ended environments restart, and all agents take ``updates_per_step``
updates. Around it this module adds what a long run needs. Every ``eval_every``
transitions the noise-free policy is rolled out for 40 s from the paper's start and from a fixed
set of random starts; the best evaluation so far is saved as ``DIR/best.npz``, because a policy's
quality swings from one evaluation to the next. With ``average_from`` > 0 the deployed actor is
also averaged over the evaluations from that fraction of the budget on, and the average,
evaluated alike, is a candidate for ``best.npz`` too (:mod:`formation_np.training.averaging`). The last state is ``DIR/final.npz``.

Files in DIR: ``episodes.csv`` (one row per finished episode: the learning curve of Fig. 2),
``evals.csv`` (one row per evaluation; both headers are written when the run starts),
``best.npz``, ``final.npz`` (written when the budget is spent), ``resume.npz`` (the resumable
state, rewritten atomically at every evaluation, on SIGTERM and on Ctrl-C, and at the end), and
``.lock`` (held while a run writes: a second run into the same DIR is refused). A new run
(without ``--resume``) into a folder replaces an earlier run's files.

Faults. A run killed at any moment (even by SIGKILL) loses at most the ``eval_every``
transitions since its last ``resume.npz``; the next start removes the temporary files a killed
write left behind. SIGTERM or one Ctrl-C finishes the current vector step, saves
``resume.npz`` and stops; a second Ctrl-C stops at once and saves nothing (the message says
where the last checkpoint stands).

``--resume`` continues from ``DIR/resume.npz`` (or an older run's ``final.npz``), with the same
configuration (a larger ``--transitions`` budget is allowed). The logs are cut back to the
checkpoint, so no episode appears twice. The resume is exact (bit-identical weights to the run
that was never stopped) when the checkpoint holds the replay buffer: ``--save-replay auto``
(the default) keeps it when the buffer fits 256 MiB, ``always`` anyway, ``never`` not; what the
checkpoint holds and what an inexact resume does are in :mod:`formation_np.training.resume`.

``--init CKPT`` starts a new run from the networks of another run's ``best.npz`` or
``final.npz`` (weights, target networks and Adam's state): the second stage of a curriculum,
as Long et al. (2018) train 58 robots from the policy trained on 20. The replay buffer, the
schedules (exploration noise, learning rates) and the counters start anew; the configuration
may differ in anything but the networks' shapes (say, larger teams in ``tasks.large_sizes``),
and the learner must be the same. One change of shape is allowed: more neighbour slots
(``--set env.k_nearest=6`` from a checkpoint of 3), for which the learner's ``widen_init``
(:func:`formation_np.learners.parameter_sharing.widen_neighbours`) gives the new inputs zero
weights, so the run starts from the checkpoint's policy exactly.

The logs are :mod:`formation_np.training.logs`; ``--set`` is parsed by :mod:`formation_np.training.overrides`.

The learner is ``TrainConfig.learner``, looked up in :mod:`formation_np.learners`: its world,
replay, evaluation (columns, score), checkpoint metadata and bounds are its own
(:mod:`formation_np.learners.per_agent` for the per-agent learner, :mod:`formation_np.learners.shared`
for the shared one); everything in this module is the same for every learner.

Bounds: before allocating, the run's memory (replay buffer, networks and Adam state, one
minibatch) is estimated and refused beyond :func:`formation_np.cli.memory_bound` (80 % of the
physical memory, at most 16 GiB), and the periodic evaluation's rollouts are bounded by
:func:`formation_np.evaluation.rollouts.check_rollout_budget` (e.g. ``--set env.dt=1e-9`` is refused); every
file the run writes is checked before its first step.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation_np.training import checkpoint
from formation_np.training.averaging import ActorAverage, deployed_key
from formation_np import cli, learners
from formation_np.ml.actor_critic import NonFiniteLossError
from formation_np.config import DEFAULT_PRESET, PRESETS, TRAIN_RANGES, TrainConfig, preset
# the logs, the resumable state and --set parsing live in modules of their own; their names
# stay importable from here
from formation_np.training.logs import (EPISODE_COLUMNS, CsvLog, episode_rewards,  # noqa: F401
                                        read_log)
from formation_np.training.loop import LoopState, vector_step
from formation_np.training.overrides import parse_override, parse_value  # noqa: F401
from formation_np.learners.worker import WorkerError
from formation_np.training.resume import (REPLAY_AUTO_BYTES, StopAtOnce, StopSignals,  # noqa: F401
                                          TrainingStopped, load_state, replay_decision, resume_file,
                                          save_state)
from formation_np.training.resume_checks import EVAL_KEYS
from formation_np.world.scenario import Scenario, load_scenario, paper_scenario
# the per-agent learner's parts, importable from here as before (formation_np.learners.per_agent)
from formation_np.learners.per_agent import (EVAL_SEED, RANDOM_QUALITY, STRICT_PAIR,  # noqa: F401
                                             STRICT_TOL, _score, _sizes, check_bounds,
                                             checkpoint_meta, eval_columns, estimate_memory,
                                             evaluate_agent)
from formation_np.learners.per_agent import LOOP_COLUMNS

#: the files a run writes into its folder (each checked before the first step)
RUN_FILES = ("resume.npz", "final.npz", "best.npz", "episodes.csv", "evals.csv")


@dataclass
class TrainResult:
    agent: object                                   # the learner (formation_np.learners.Learner)
    episodes: list = field(default_factory=list)    # dicts: episode, transitions, reward, collided
    evals: list = field(default_factory=list)       # dicts: transitions, seconds, metrics...
    best: dict | None = None
    seconds: float = 0.0
    first_success: dict | None = None
    average: ActorAverage | None = None             # the deployed actor's running mean (average_from)
    average_evals: list = field(default_factory=list)   # the average's evaluations, as ``evals``


def _evaluate(agent, evaluation, loop: LoopState, res: TrainResult, t0: float) -> dict:
    ev = evaluation.run(agent)
    ev.update(transitions=loop.transitions, updates=agent.updates,
              seconds=round(time.perf_counter() - t0, 2),
              approx_error=loop.last_losses.get("approx_error", float("nan")),
              critic_loss=loop.last_losses.get("critic", float("nan")))
    res.evals.append(ev)
    if evaluation.success(ev) and res.first_success is None:
        res.first_success = ev
    return ev


def _evaluate_average(spec, agent, cfg, env, evaluation, loop: LoopState, res: TrainResult,
                      t0: float) -> dict | None:
    """Add the deployed actor to the run's average (from ``average_from`` of the budget on) and
    evaluate the average as the live policy was (:mod:`formation_np.training.averaging`)."""
    avg = res.average
    if avg is None or loop.transitions < avg.start:
        return None
    avg.add(agent.arrays()[deployed_key(cfg)])
    ev = evaluation.run(avg.learner(spec, cfg, spec.meta(env, {})))
    ev.update(transitions=loop.transitions, updates=agent.updates,
              seconds=round(time.perf_counter() - t0, 2), averaged=avg.count)
    res.average_evals.append(ev)
    return ev


def _progress_line(cfg, spec, loop: LoopState, rate: float) -> str:
    eta = (cfg.total_transitions - loop.transitions) / max(rate, 1e-9)
    mean_r = np.mean([x[0] for x in loop.recent]) if loop.recent else float("nan")
    col = np.mean([x[1] for x in loop.recent]) if loop.recent else float("nan")
    return (f"episode {loop.episodes:6d} | {loop.transitions:8d} {spec.unit} | {rate:7.0f}/s | "
            f"reward {mean_r:8.2f} | collisions {col:5.1%} | approx err "
            f"{loop.last_losses.get('approx_error', float('nan')):.3f} | ETA {eta:5.0f} s")


def train(cfg: TrainConfig, scenario: Scenario | None = None, seed: int = 0, out_dir=None,
          resume: bool = False, progress=print, progress_every: float = 5.0,
          save_replay="auto", init=None, snapshots=None) -> TrainResult:
    """Train the learner ``cfg.learner``; see the module docstring. Returns a TrainResult.

    ``scenario`` is the task of a learner that takes one (default the paper's; the shared
    learner draws its own). ``save_replay``: "auto" | "always" | "never" (or True / False):
    whether ``resume.npz`` holds the replay buffer (needed for an exact resume; see the module
    docstring). ``init``: a training checkpoint (another run's ``best.npz`` or ``final.npz``)
    whose networks the run starts from (see the module docstring). ``snapshots``: a folder that
    receives the policy of every periodic evaluation as ``snapshot_<transitions>.npz`` (a
    learning curve evaluated later on other starts; it changes nothing in the run). Raises
    :class:`TrainingStopped` after SIGTERM or Ctrl-C (having saved ``resume.npz`` if it could)."""
    spec = learners.get(cfg.learner)
    scenario = paper_scenario() if scenario is None else scenario
    out = Path(out_dir) if out_dir is not None else None
    if resume and out is None:
        raise ValueError("resume needs an output folder (out_dir) holding resume.npz")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if resume and init is not None:
        raise ValueError("init starts a new run and resume continues one: give one of them")
    init_arrays = None if init is None else _init_arrays(init, cfg, spec)
    rng = np.random.default_rng(seed)
    snaps = cli.output_dir(snapshots, "snapshots") if snapshots is not None else None
    spec.check_bounds(cfg, scenario)
    env = spec.world(cfg, scenario, seed)
    with StopAtOnce():
        lock = None
        if out is not None:
            out = cli.output_dir(out)
            lock = cli.FolderLock(out).acquire()
        try:
            return _train_locked(spec, cfg, scenario, seed, out, resume, progress, progress_every,
                                 save_replay, rng, env, init_arrays, snaps)
        finally:
            if lock is not None:
                lock.release()


def _init_arrays(path, cfg: TrainConfig, spec) -> dict:
    """The learner's arrays in the training checkpoint ``path``, checked against ``cfg`` (and
    widened by the learner's ``widen_init`` when ``cfg`` sees more neighbours or a crowd map)."""
    arrays, icfg, _ = checkpoint.load(path)
    if icfg.learner != cfg.learner:
        raise ValueError(f"init: {path} holds a {icfg.learner!r} learner, this run trains {cfg.learner!r}")
    if not any(k.startswith("critics.") for k in arrays):
        raise ValueError(f"init: {path} holds only a policy (a shipped or exported file); give a "
                         "training checkpoint (a run's best.npz or final.npz)")
    seen = lambda c: (c.env.k_nearest, c.env.crowd_sectors)       # noqa: E731
    if seen(icfg) != seen(cfg) and cfg.env.observation == "nearest":
        if spec.widen_init is None:
            raise ValueError(f"init: {path} sees {icfg.env.k_nearest} neighbours and "
                             f"{icfg.env.crowd_sectors} crowd sectors, this run {cfg.env.k_nearest} and "
                             f"{cfg.env.crowd_sectors}; the {cfg.learner!r} learner cannot widen its networks")
        try:
            arrays = spec.widen_init(arrays, icfg, cfg)
        except ValueError as e:
            raise ValueError(f"init: {e}") from None
    return arrays


def _train_locked(spec, cfg, scenario, seed, out, resume, progress, progress_every, save_replay, rng, env,
                  init_arrays=None, snaps=None):
    if out is not None:
        for tmp in [*out.glob(".*.tmp.npz"), *out.glob(".*.tmp.csv")]:   # left by a killed writer
            tmp.unlink()
        if not resume:    # a new run replaces an earlier run's files (a stale resume.npz would
            for name in ("resume.npz", "final.npz", "best.npz"):     # not match the new logs)
                if (out / name).is_file() or (out / name).is_symlink():
                    (out / name).unlink()
        for name in RUN_FILES:
            cli.check_writable_target(out / name)    # a folder or link there: refused before the work
    agent = spec.learner(env, cfg, rng)
    if init_arrays is not None:
        try:
            agent.load_arrays(init_arrays)      # shapes checked against this configuration
        except ValueError as e:
            raise ValueError(f"init: {e}") from None
        agent.updates = 0                       # a new run: its counters start anew
    try:
        return _train_agent(spec, agent, cfg, scenario, seed, out, resume, progress,
                            progress_every, save_replay, rng, env, snaps)
    finally:
        if hasattr(agent, "close"):
            agent.close()           # a worker stops; the agent stays usable in this process


def _train_agent(spec, agent, cfg, scenario, seed, out, resume, progress, progress_every,
                 save_replay, rng, env, snaps=None):
    res = TrainResult(agent, average=ActorAverage.from_config(cfg))
    buf = spec.replay(env, cfg)
    with_replay = replay_decision(save_replay, buf)
    evaluation = spec.evaluation(cfg, scenario)
    columns = list(evaluation.columns) + LOOP_COLUMNS
    if resume:
        loop = load_state(resume_file(out), spec, cfg, agent, env, buf, rng, res, seed,
                          eval_keys=tuple(k for k in EVAL_KEYS if k in columns))
        progress(f"resumed at {loop.transitions} {spec.unit}, {loop.episodes} episodes"
                 + ("" if len(buf) else " (no replay saved: refilling it, the resume is not exact)"))
    else:
        loop = LoopState.start(env, rng)
        loop.next_eval = cfg.eval_every
    start_fill = loop.transitions
    ep_log = ev_log = None
    if out is not None:
        at = loop.transitions if resume else None
        ep_log = CsvLog(out / "episodes.csv", EPISODE_COLUMNS, at)
        if resume and ep_log.kept != loop.episodes:          # a log deleted or cut short by hand
            progress(f"note: episodes.csv holds {ep_log.kept} episodes up to the checkpoint, which "
                     f"counts {loop.episodes}: the learning curve has a gap there")
        try:
            ev_log = CsvLog(out / "evals.csv", columns, at)
        except BaseException:
            ep_log.close()
            raise
    t0 = t_print = time.perf_counter()
    saved_at = loop.transitions if resume else None      # where the newest resume.npz stands

    def save_resume():
        nonlocal saved_at
        if out is None:
            return None
        for log in (ep_log, ev_log):
            log.flush()
        path = save_state(out / "resume.npz", spec, agent, cfg, env, buf, rng, loop, res, seed,
                          with_replay)
        saved_at = loop.transitions
        return path

    stop = StopSignals()
    if hasattr(agent, "stop_when"):          # a stop cuts short a wait on a stuck worker
        agent.stop_when(lambda: stop.requested is not None)
    try:
        with stop:
            while loop.transitions < cfg.total_transitions:
                for row in vector_step(agent, env, buf, rng, cfg, loop):     # Algorithm 1
                    res.episodes.append(row)
                    if ep_log is not None:
                        ep_log.write([row["episode"], row["transitions"], f"{row['reward']:.4f}",
                                      int(row["collided"])])
                if loop.transitions >= loop.next_eval or loop.transitions >= cfg.total_transitions:
                    loop.next_eval += cfg.eval_every
                    ev = _evaluate(agent, evaluation, loop, res, t0)
                    if ev_log is not None:
                        ev_log.write([ev.get(k, float("nan")) for k in ev_log.columns])
                    if res.best is None or evaluation.score(ev) > evaluation.score(res.best):
                        res.best = ev
                        if out is not None:
                            checkpoint.save(out / "best.npz", agent.arrays(), cfg,
                                            spec.meta(env, {"eval": ev, "seed": seed}))
                    ev_avg = _evaluate_average(spec, agent, cfg, env, evaluation, loop, res, t0)
                    if ev_avg is not None and evaluation.score(ev_avg) > evaluation.score(res.best):
                        res.best = ev_avg
                        if out is not None:
                            checkpoint.save(out / "best.npz", res.average.arrays(agent.arrays()), cfg,
                                            spec.meta(env, {"eval": ev_avg, "seed": seed,
                                                            "averaged": res.average.count}))
                    if snaps is not None:
                        checkpoint.save(snaps / f"snapshot_{loop.transitions}.npz", agent.arrays(), cfg,
                                        spec.meta(env, {"eval": ev, "seed": seed,
                                                        "transitions": loop.transitions}))
                    save_resume()
                    progress(f"  eval @ {loop.transitions}: {evaluation.describe(ev)}"
                             + ("  <- best" if res.best is ev else ""))
                    if ev_avg is not None:
                        progress(f"  averaged over {res.average.count}: {evaluation.describe(ev_avg)}"
                                 + ("  <- best" if res.best is ev_avg else ""))
                if stop.requested is not None:
                    break
                now = time.perf_counter()
                if now - t_print >= progress_every:
                    t_print = now
                    progress(_progress_line(cfg, spec, loop, (loop.transitions - start_fill) / (now - t0)))
            if stop.requested is not None:
                name = signal.Signals(stop.requested).name
                path = save_resume() if saved_at != loop.transitions else (out / "resume.npz" if out else None)
                where = f"saved {path}" if path is not None else "nothing saved (no output folder)"
                raise TrainingStopped(f"{name}: stopped at {loop.transitions} {spec.unit}; {where}",
                                      path, loop.transitions if path is not None else None, stop.requested)
            res.seconds = time.perf_counter() - t0
            if out is not None:
                save_resume() if saved_at != loop.transitions else None
                checkpoint.save(out / "final.npz", agent.arrays(), cfg, spec.meta(env, {
                    "transitions": loop.transitions, "episodes": loop.episodes, "seed": seed,
                    "rng_state": rng.bit_generator.state, "best": res.best}))
    except KeyboardInterrupt as e:
        if isinstance(e, TrainingStopped):
            raise
        # a second Ctrl-C: stopped mid-step, the state in memory is not consistent: save nothing
        where = (f"the last checkpoint, {out / 'resume.npz'}, stands at {saved_at} transitions"
                 if saved_at is not None else "no checkpoint was saved")
        raise TrainingStopped(f"interrupted twice: nothing saved now; {where}",
                              out / "resume.npz" if saved_at is not None else None, saved_at,
                              signal.SIGINT) from None
    finally:
        res.seconds = time.perf_counter() - t0
        for log in (ep_log, ev_log):
            if log is not None:
                log.close()
    return res


# ---- CLI ---------------------------------------------------------------------------------------------
def parse_scenario(text: str) -> tuple[Scenario, float | None]:
    """--scenario: 'paper' (the paper's start, with random starts mixed in as the preset says),
    'random' (random starts only) or a JSON file."""
    if text == "paper":
        return paper_scenario(), None
    if text == "random":
        return paper_scenario(), 1.0
    return load_scenario(text), None


def build_config(args) -> tuple[TrainConfig, Scenario]:
    """The configuration and scenario the CLI's arguments ask for."""
    cfg = preset(args.preset)
    scenario, rand = parse_scenario(args.scenario)
    changes = {}
    if rand is not None:
        changes["env"] = {"random_start_prob": rand}
    if args.transitions is not None:
        changes["total_transitions"] = args.transitions
    if args.no_estimation:
        changes["policy_estimation"] = False
    for item in args.set:
        key, value = parse_override(item)
        if key.startswith("env.") or key.startswith("tasks."):
            part, name = key.split(".", 1)
            changes.setdefault(part, {})[name] = value
        else:
            if key == "policy_estimation" and args.no_estimation and value:
                raise ValueError("--no-estimation and --set policy_estimation=true contradict each other: give one")
            changes[key] = value
    try:
        cfg = cfg.replace(**changes)
    except (TypeError, ValueError) as e:
        raise ValueError(f"--set: {e}") from None
    return cfg, scenario


def main(argv=None) -> int:
    prog = "python -m formation_np.train"
    ap = cli.ArgumentParser(prog=prog, description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=DEFAULT_PRESET, choices=sorted(PRESETS))
    ap.add_argument("--seed", type=cli.seed, default=0)
    ap.add_argument("--out", default="runs/latest", help="output folder (default runs/latest)")
    ap.add_argument("--scenario", type=cli.nonempty, default="paper", help="paper | random | path to a scenario JSON")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/resume.npz")
    ap.add_argument("--init", type=cli.nonempty, default=None, metavar="CKPT",
                    help="start a new run from the networks of a training checkpoint (a run's "
                         "best.npz or final.npz): a curriculum's next stage")
    ap.add_argument("--transitions", type=cli.int_in(*TRAIN_RANGES["total_transitions"]), default=None,
                    help="override the training budget (an integer in [1, 2**40])")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a TrainConfig field, e.g. --set gamma=0.5 --set env.a_max=2 (repeatable)")
    ap.add_argument("--blas-threads", type=cli.blas_threads, default=None,
                    help="BLAS threads (default 1 unless OPENBLAS_NUM_THREADS is set: faster for these small networks)")
    ap.add_argument("--no-estimation", action="store_true",
                    help="use the other agents' true target policies (plain MADDPG)")
    ap.add_argument("--save-replay", default="auto", choices=["auto", "always", "never"],
                    help="keep the replay buffer in resume.npz for an exact resume (auto: when the "
                         "buffer fits 256 MiB; see the module docstring)")
    args = ap.parse_args(argv)
    return cli.guard(prog, _run, args)


def train_for_cli(go_on: str, out: Path, *args, **kwargs):
    """:func:`train` ``(*args, **kwargs)`` as a command line runs it: (result, 0), or (None, exit
    code) after one line on stderr: 3 a non-finite loss, 4 a failed worker, 128 + the signal a
    stop. ``go_on`` (say, "resume with --resume --out DIR") ends the line when ``out`` holds a
    state to go on from."""
    try:
        return train(*args, **kwargs), 0
    except NonFiniteLossError as e:
        print(f"error: {e}", file=sys.stderr)
        return None, 3
    except WorkerError as e:
        # resume.npz, written at every evaluation, is a consistent state to go on from
        hint = f"; {go_on}" if (out / "resume.npz").is_file() else ""
        print(f"error: {e}{hint}", file=sys.stderr)
        return None, 4
    except TrainingStopped as e:
        hint = f"; {go_on}" if e.saved is not None else ""
        print(f"stopped: {e}{hint}", file=sys.stderr)
        return None, 128 + int(e.signum)


def _run(args) -> int:
    from formation_np.blas_threads import cli_default
    cfg, scenario = build_config(args)
    spec = learners.get(cfg.learner)
    if not spec.takes_scenario and args.scenario != "paper":
        raise ValueError(f"the {cfg.learner} learner trains on its own task distribution "
                         "(TrainConfig.tasks): --scenario does not apply")
    spec.check_bounds(cfg, scenario)                   # before anything is created or allocated
    out = cli.output_dir(args.out)
    cli_default(args.blas_threads)
    print(f"training preset {args.preset!r} (seed {args.seed}) into {out}: "
          f"{cfg.total_transitions} {spec.unit}, robot {cfg.env.robot}, learner {cfg.learner}", flush=True)
    res, code = train_for_cli(f"resume with --resume --out {out}", out, cfg, scenario, args.seed,
                              out, args.resume, progress=lambda s: print(s, flush=True),
                              save_replay=args.save_replay, init=args.init)
    if res is None:
        return code
    fs = res.first_success
    print(cli.dumps({"seconds": round(res.seconds, 1), "episodes": len(res.episodes),
                     "first_success_transitions": fs["transitions"] if fs else None,
                     "first_success_seconds": fs["seconds"] if fs else None,
                     "best": res.best}))
    return 0
