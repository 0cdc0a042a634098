"""The ablation the paper's claim rests on: what estimating the others' policies buys (Eq. 13).

``python -m formation_np.ablation [--seeds 3] [--transitions T] [--jobs 2] [--preset NAME]
[--out runs/ablation] [--figure figures/ablation.png]``

Trains the preset (default ``horizon``, 1.2M transitions: about 45 min on 2 cores) in three
arms, for each seed, as parallel subprocesses (``OPENBLAS_NUM_THREADS=1`` each): "estimated"
(critic targets from agent i's approximations of the others, Eq. 13), "true" (the others' true
target policies, plain MADDPG) and "independent" (independent DDPG: critic i sees only o_i and
a_i, nothing of the others). Then it draws the learning curves (band over seeds), the
paper-start error of the periodic evaluations, and the approximators' error |mu^_i^j - mu_j|,
and writes a JSON summary that also gives, per run, the share of the critic target that is
bootstrapped (:func:`bootstrap_share`): at the paper's gamma = 0.001 it is about 0.1 %, so an
ablation there (``--preset point --transitions 300000``, kept in
``figures/ablation_gamma0.001.json``) cannot show what estimation buys. Runs already finished in
``--out`` are reused. The figure and the JSON go to ``figures/ablation.{png,json}`` for the
documented run (the defaults of ``--preset``, ``--seeds`` and ``--transitions``) and into
``--out`` for any other, so that a trial never replaces the shipped results (``--figure`` and
``--json`` choose otherwise).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from formation_np import cli
from formation_np.training.resume import StopSignals, TrainingStopped
from formation_np.training.harness import episode_rewards, read_log

#: estimated policies (Eq. 13), the others' true target policies (plain MADDPG), and no knowledge
#: of the others at all (independent DDPG: critic i sees only o_i and a_i)
#: the bounds of --seeds and --jobs
MAX_SEEDS, MAX_JOBS = 100, 64
VARIANTS = {"estimated": [], "true": ["--no-estimation"],
            "independent": ["--no-estimation", "--set", "critic_input=own"]}


def bootstrap_share(checkpoint, n_envs: int = 64, steps: int = 60, seed: int = 0) -> dict:
    """How much of the critic target (13) comes from bootstrapping, and how much the estimated
    policies move it, on transitions of the checkpoint's own policy (exploration noise at its
    final level, random starts).

    Returns ``bootstrap_share`` = mean |gamma (1 - d) Q'(s', a')| / mean |y| over agents and
    transitions, and ``estimation_shift`` = mean |y(estimated) - y(true policies)| / mean |y|
    (0 when the checkpoint does not estimate). At gamma = 0.001 the first is about 0.001: no
    ablation there can show what estimation buys."""
    from formation_np.training import checkpoint as ck
    from formation_np.world.env import FormationEnv
    from formation_np.learners.maddpg import MADDPG
    arrays, cfg, meta = ck.load(checkpoint)
    rng = np.random.default_rng(seed)
    env = FormationEnv(None, cfg.env.replace(random_start_prob=1.0), n_envs)
    agent = MADDPG(env.N, env.obs_dim, env.act_dim, cfg, rng)
    agent.load_arrays(arrays)
    obs = env.reset(rng)
    rows = []
    for _ in range(steps):
        a = agent.act(obs, cfg.noise_end, rng)
        nxt, r, term, ended, _ = env.step(a)
        rows.append((nxt, r, term.astype(float)))
        obs = env.reset(rng, mask=ended) if ended.any() else nxt
    nxt, r, d = (np.concatenate(x) for x in zip(*rows))
    y = agent.critic_target(nxt, r, d)
    boot = agent.critic_target(nxt, np.zeros_like(r), d)           # the same target without c r
    scale = float(np.abs(y).mean())
    out = {"bootstrap_share": float(np.abs(boot).mean()) / scale, "estimation_shift": 0.0,
           "gamma": cfg.gamma}
    if cfg.policy_estimation and cfg.critic_input == "joint":
        true = MADDPG(env.N, env.obs_dim, env.act_dim, cfg.replace(policy_estimation=False), rng)
        true.load_arrays(arrays)
        out["estimation_shift"] = float(np.abs(y - true.critic_target(nxt, r, d)).mean()) / scale
    return out


#: what ``formation_np.train`` writes in its ``--out`` (and the log this module writes there): a
#: symlink or a folder at any of them is refused before the first training starts
RUN_FILES = ("train.log", ".lock", "resume.npz", "final.npz", "best.npz", "episodes.csv", "evals.csv")


def check_arm(preset: str, transitions: int, flags) -> None:
    """Refuse, as ``formation_np.train`` would but before any run starts, a training of
    ``preset`` for ``transitions`` with the extra train flags ``flags`` (``--no-estimation``,
    ``--set F=V``, ``--scenario FILE``): the configuration's ranges (:mod:`formation_np.config`)
    and the memory and evaluation bounds (the learner's ``check_bounds``, :mod:`formation_np.learners`)."""
    from formation_np import learners
    from formation_np.training.harness import build_config
    ap = cli.ArgumentParser(prog="formation_np.train flags", add_help=False)
    ap.add_argument("--no-estimation", action="store_true")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--scenario", default="paper")
    try:
        args = ap.parse_args(list(flags))
    except SystemExit:
        raise ValueError(f"not flags this module passes to formation_np.train: {flags}") from None
    args.preset, args.transitions = preset, transitions
    cfg, scenario = build_config(args)
    learners.get(cfg.learner).check_bounds(cfg, scenario)


def check_runs(preset: str, seeds, transitions: int, out: Path, variants=None) -> None:
    """What :func:`run_all` checks before its first training: every arm's configuration
    (:func:`check_arm`) and every run folder's files (``RUN_FILES``); ValueError naming the arm
    or the file. Call it for every batch of runs a command will start, before the first."""
    variants = VARIANTS if variants is None else variants
    for name, flags in variants.items():
        try:
            check_arm(preset, transitions, flags)
        except ValueError as e:
            raise ValueError(f"the {name!r} training (preset {preset}, {transitions} transitions): {e}") from None
        for seed in seeds:
            d = out / f"{name}_s{seed}"
            if d.exists() and not d.is_dir():
                raise ValueError(f"run folder {d} is a file; remove it or choose another --out")
            for f in RUN_FILES:
                cli.check_writable_target(d / f)


def run_all(preset: str, seeds, transitions: int, jobs: int, out: Path, variants=None) -> None:
    """Train every (variant, seed) not yet finished, ``jobs`` (>= 1) at a time; ``variants`` maps a
    name to extra ``formation_np.train`` flags (default: estimated vs true policies). Before the
    first training starts, :func:`check_runs`."""
    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    check_runs(preset, seeds, transitions, out, variants)
    todo = []
    for name, flags in (VARIANTS if variants is None else variants).items():
        for seed in seeds:
            d = out / f"{name}_s{seed}"
            if (d / "final.npz").exists() and (d / "evals.csv").exists():
                continue
            cmd = [sys.executable, "-m", "formation_np.train", "--preset", preset, "--seed", str(seed),
                   "--out", str(d), "--transitions", str(transitions), *flags]
            if jobs > 1:
                # trainings side by side share the cores: one process each (the same numbers;
                # measured 2 x 2,440 transitions/s against 2 x 2,250 with two processes each)
                cmd += ["--set", "processes=1"]
            if (d / "resume.npz").exists():           # an interrupted run continues where it stopped
                cmd.append("--resume")
            todo.append((d, cmd))
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    running = []
    stop = StopSignals()         # SIGTERM / the first Ctrl-C: stop the trainings, which save
    try:
        with stop:
            while (todo or running) and stop.requested is None:
                while todo and len(running) < jobs:
                    d, cmd = todo.pop(0)
                    d.mkdir(parents=True, exist_ok=True)
                    log = cli.open_nofollow(d / "train.log", "w")
                    running.append((d, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), log))
                    print(f"started {d.name}", flush=True)
                for _ in range(20):                      # 2 s, cut short by a stop
                    if stop.requested is not None:
                        break
                    time.sleep(0.1)
                for item in list(running):
                    d, proc, log = item
                    if proc.poll() is not None:
                        log.close()
                        running.remove(item)
                        print(f"finished {d.name} (exit {proc.returncode})", flush=True)
                        if proc.returncode - 128 in (signal.SIGINT, signal.SIGTERM):
                            stop.requested = proc.returncode - 128    # a Ctrl-C to the whole group
                        elif proc.returncode != 0:
                            raise RuntimeError(f"training {d.name} failed; see {d / 'train.log'}")
            if stop.requested is not None:    # (finally stops them before this reaches the caller)
                name = signal.Signals(stop.requested).name
                raise TrainingStopped(f"{name}: the trainings saved their state and stopped; the "
                                      "same command goes on where they stood", None, None, stop.requested)
    finally:
        _stop_all(running)       # an error or a second Ctrl-C: no training is left running


def _stop_all(running: list, grace: float = 60.0) -> None:
    """SIGTERM to every training still running (each saves its resume.npz and stops after a
    vector step: see formation_np.train), then wait up to ``grace`` seconds, then SIGKILL."""
    for _, proc, _ in running:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    end = time.monotonic() + grace
    for _, proc, log in running:
        try:
            proc.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
    running.clear()


def _finite_or_none(text):
    v = float(text)
    return v if np.isfinite(v) else None


def summarise(out: Path, seeds) -> dict:
    """Per variant: first strict paper-start success, best evaluation, approximator error."""
    res = {}
    for name in VARIANTS:
        runs = []
        for seed in seeds:
            d = out / f"{name}_s{seed}"
            evals = read_log(d / "evals.csv")
            first = next((e for e in evals if float(e["paper_strict"]) == 1.0), None)
            runs.append({
                "seed": seed,
                "first_success_transitions": int(first["transitions"]) if first else None,
                "first_success_seconds": float(first["seconds"]) if first else None,
                "best_random_success": max(float(e.get("random_success", 0)) for e in evals),
                "final_paper_error_max": float(evals[-1]["paper_final_error_max"]),
                "strict_fraction_of_evals": float(np.mean([float(e["paper_strict"]) for e in evals])),
                "approx_error_last": _finite_or_none(evals[-1]["approx_error"]),
                **bootstrap_share(d / "final.npz"),
            })
        res[name] = runs
    return res


def figure(out: Path, seeds, window: int = 200):
    from formation_np.evaluation import plots
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for k, name in enumerate(VARIANTS):
        color = plots.COLORS[k]
        curves, evals = [], []
        for seed in seeds:
            d = out / f"{name}_s{seed}"
            curves.append(plots.moving_average(episode_rewards(d / "episodes.csv"), window))
            evals.append(read_log(d / "evals.csv"))
        n = min(len(c) for c in curves)
        y = np.array([c[:n] for c in curves])
        axes[0].plot(y.mean(0), color=color, label=f"{name} policies ({len(seeds)} seeds)")
        axes[0].fill_between(np.arange(n), y.min(0), y.max(0), color=color, alpha=0.2)
        for j, ev in enumerate(evals):
            t = [int(e["transitions"]) for e in ev]
            axes[1].semilogy(t, [float(e["paper_final_error_max"]) for e in ev], color=color, alpha=0.7,
                             label=name if j == 0 else None)
            if name == "estimated":
                axes[2].plot(t, [float(e["approx_error"]) for e in ev], color=color, alpha=0.8,
                             label=f"seed {seeds[j]}")
    axes[0].set(xlabel="episode", ylabel=f"episode reward (moving average of {window})", title="learning curves")
    axes[1].axhline(0.05, color="k", ls=":", lw=1)
    axes[1].set(xlabel="transitions", ylabel="paper start: max final error (m)", title="periodic evaluations")
    axes[2].set(xlabel="transitions", ylabel="mean |mu^_i^j(o_j) - mu_j(o_j)|", title="policy estimation error")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


@cli.one_line_errors("python -m formation_np.ablation")
def main(argv=None) -> int:
    from formation_np.config import PRESETS, TRAIN_RANGES
    ap = cli.ArgumentParser(prog="python -m formation_np.ablation", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="horizon", choices=sorted(PRESETS))
    ap.add_argument("--seeds", type=cli.positive_int, default=3, help=f"seeds 0 .. N-1 (N <= {MAX_SEEDS})")
    ap.add_argument("--transitions", type=cli.int_in(*TRAIN_RANGES["total_transitions"]), default=1_200_000,
                    help="each training's budget (train's --transitions: 1 .. 2**40)")
    ap.add_argument("--jobs", type=cli.int_in(1, MAX_JOBS), default=2, help=f"trainings at once (1 .. {MAX_JOBS})")
    ap.add_argument("--out", default="runs/ablation")
    ap.add_argument("--figure", default=None,
                    help="default: figures/ablation.png for the documented run, else in --out")
    ap.add_argument("--json", default=None,
                    help="default: figures/ablation.json for the documented run, else in --out")
    args = ap.parse_args(argv)
    documented = all(getattr(args, k) == ap.get_default(k) for k in ("preset", "seeds", "transitions"))
    for key, ext in (("figure", "png"), ("json", "json")):
        if getattr(args, key) is None:
            setattr(args, key, f"figures/ablation.{ext}" if documented
                    else str(Path(args.out) / f"ablation.{ext}"))
    if args.seeds > MAX_SEEDS:
        raise ValueError(f"--seeds must be at most {MAX_SEEDS}, got {args.seeds}")
    if args.figure.strip() and Path(args.figure).resolve() == Path(args.json).resolve():
        raise ValueError(f"--figure and --json name the same file {args.json}: one would replace "
                         "the other; give two names")
    cli.file_backend()   # files only, chosen here and not at import (notebooks keep inline)
    out, seeds = cli.output_dir(args.out), list(range(args.seeds))
    cli.output_file(args.figure, "--figure")
    cli.figure_format(args.figure, "--figure")
    cli.output_file(args.json, "--json")
    try:
        run_all(args.preset, seeds, args.transitions, args.jobs, out)
    except RuntimeError as e:               # a training failed: its log says why
        print(f"python -m formation_np.ablation: {e}", file=sys.stderr)
        return 1
    summary = {"command": "python -m formation_np.ablation " + " ".join(argv if argv is not None else sys.argv[1:]),
               "preset": args.preset, "transitions": args.transitions, "runs": summarise(out, seeds)}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    cli.write_atomic(args.json, cli.dumps(summary, indent=1), "--json")
    fig = figure(out, seeds)
    cli.save_figure(fig, args.figure, dpi=100, arg="--figure")
    print(args.figure)
    print(args.json)
    print(cli.dumps(summary["runs"], indent=1))
    return 0
