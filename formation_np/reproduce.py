"""Reproduce the paper's figures: ``python -m formation_np.reproduce --fig {1..10,all}``.

``[--out DIR] [--train [--resume]] [--seed S] [--window W]``. By default everything comes from
the weights and training log shipped in the package (seconds, headless). ``--train`` first
retrains the policy from scratch (minutes) into ``OUT/reproduce_run`` and draws from that
instead, as ``python -m formation_np.train`` would (one BLAS thread unless
``OPENBLAS_NUM_THREADS`` says otherwise; SIGTERM or Ctrl-C saves the run's ``resume.npz`` and
exits with 128 + the signal's number, 143 or 130, the line saying how to go on); ``--train
--resume`` continues that stopped run. ``--seed`` is an integer in [0, 2**63 - 1], ``--window``
in [1, ``MAX_WINDOW``] = [1, 10**7] episodes (a window longer than the log is its running mean).
``--policy horizon`` draws them from the gamma = 0.9 policy of the ``horizon`` preset instead of
the paper-recipe (gamma = 0.001) ``unicycle`` policy.

| fig | what | data |
|---|---|---|
| 1 | desired formation around its reference | Table II, Eq. (15) |
| 2 | learning curve, moving average of episode reward | training log |
| 3-6 | x(t), y(t), v_x(t), v_y(t) of the robots from the paper's start | 40 s rollout, unicycle |
| 7 | x-y trajectories with the limits (17), (18), heading arrows | same rollout |
| 8-10 | snapshots at the start, mid-crossing, final formation | same rollout |
| gif | an animation of the crossing (written with ``all``) | same rollout |
"""
from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np

from formation_np import cli

FIGURES = [str(k) for k in range(1, 11)] + ["gif", "all"]
#: the longest moving-average window of Fig. 2 (episodes)
MAX_WINDOW = 10 ** 7
#: the file each figure is written to, in --out
FILES = {"1": "fig1_formation.png", "2": "fig2_learning_curve.png", "3": "fig3_x.png",
         "4": "fig4_y.png", "5": "fig5_vx.png", "6": "fig6_vy.png", "7": "fig7_trajectories.png",
         "8": "fig8_snapshot.png", "9": "fig9_snapshot.png", "10": "fig10_snapshot.png",
         "gif": "crossing.gif"}


def shipped_log(robot: str = "unicycle") -> Path:
    return Path(__file__).parent / "weights" / f"{robot}_episodes.csv"


def closest_approach_step(ro) -> int:
    """The 'avoiding each other' moment of Fig. 9: the smallest pair distance while the robots
    are under way, among pairs that did not *start* inside the safe distance (robots 2 and 4 of
    the paper start 0.49 m apart, which would otherwise win at t = 0)."""
    from formation_np.world.env import pair_distances
    d = pair_distances(ro.p[:, 0])                                     # (T+1, N, N)
    d = np.where(d[0] < 0.6, np.inf, d).min(axis=(1, 2))
    moving = np.linalg.norm(ro.vel[:, 0], axis=-1).max(1) > 0.1
    d = np.where(moving, d, np.inf)
    return int(np.argmin(d)) if np.isfinite(d).any() else len(d) // 2


def _train(args, run_dir: Path, argv) -> int:
    """--train: the policy's preset trained into ``run_dir`` as the train CLI does it (BLAS
    threads, exit codes 3 / 4 / 128 + signal, the line saying how to go on); 0 when done."""
    from formation_np.config import preset
    from formation_np.blas_threads import cli_default
    from formation_np.training.harness import train_for_cli
    cli_default(None)                # one BLAS thread: the approximators' worker has the other core
    words = list(sys.argv[1:] if argv is None else argv)
    again = shlex.join(["python", "-m", "formation_np.reproduce", *words]
                       + ([] if args.resume else ["--resume"]))
    _, code = train_for_cli(f"go on with {again}", run_dir, preset(args.policy), seed=args.seed,
                            out_dir=run_dir, resume=args.resume, progress=lambda s: print(s, flush=True))
    return code


@cli.one_line_errors("python -m formation_np.reproduce")
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m formation_np.reproduce", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fig", required=True, help="figure number 1..10, 'gif' or 'all'")
    ap.add_argument("--out", default="reproduced",
                    help="output folder (default reproduced/, which git ignores; the committed figures: --out figures)")
    ap.add_argument("--policy", default="unicycle", choices=["unicycle", "horizon"],
                    help="the shipped policy to draw: unicycle (gamma = 0.001, the paper's recipe; "
                         "default) or horizon (gamma = 0.9)")
    ap.add_argument("--train", action="store_true", help="retrain from scratch first (minutes)")
    ap.add_argument("--resume", action="store_true",
                    help="with --train: continue the stopped run in OUT/reproduce_run")
    ap.add_argument("--seed", type=cli.seed, default=0, help="seed of --train (0 .. 2**63 - 1)")
    ap.add_argument("--window", type=cli.int_in(1, MAX_WINDOW), default=200,
                    help="moving-average window of Fig. 2 (episodes, 1 .. 10**7)")
    args = ap.parse_args(argv)
    if args.fig not in FIGURES:
        print(f"error: unknown figure {args.fig!r}; valid: {', '.join(FIGURES)}", file=sys.stderr)
        return 2
    if args.resume and not args.train:
        ap.error("--resume goes with --train (it continues the stopped training run)")
    cli.file_backend()   # files only, chosen here and not at import (notebooks keep inline)
    import matplotlib.pyplot as plt

    from formation_np.evaluation import plots
    from formation_np.evaluation.rollouts import (EVAL_SECONDS, load_policy, rollout,
                                                  shipped_checkpoint)
    from formation_np.world.scenario import paper_scenario
    from formation_np.training.harness import episode_rewards

    out = cli.output_dir(args.out)
    wanted = FIGURES[:-1] if args.fig == "all" else [args.fig]
    for f in wanted:                         # refused before the work, not after it
        cli.check_writable_target(out / FILES[f])
    ckpt, log = shipped_checkpoint(args.policy), shipped_log(args.policy)
    if args.train:
        run_dir = out / "reproduce_run"          # under --out, like everything this command writes
        code = _train(args, run_dir, argv)
        if code:
            return code
        ckpt, log = run_dir / "best.npz", run_dir / "episodes.csv"
    try:
        policy, cfg, meta = load_policy(ckpt)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    scenario = paper_scenario()
    ro = None
    if any(f not in ("1", "2") for f in wanted):
        ro = rollout(policy, scenario, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)))
    sd = scenario.safe_distance

    def save(fig, name):
        path = cli.save_figure(fig, out / name, dpi=110)    # atomic, never through a link
        plt.close(fig)
        print(path)

    for f in wanted:
        if f == "1":
            save(plots.formation_diagram(scenario.offsets, scenario.reference, scenario.initial_positions, sd),
                 FILES["1"])
        elif f == "2":
            save(plots.learning_curve({"MADDPG + policy estimation": [episode_rewards(log)]}, args.window),
                 FILES["2"])
        elif f in ("3", "4", "5", "6"):
            q = {"3": "x", "4": "y", "5": "vx", "6": "vy"}[f]
            save(plots.time_series(ro, q), FILES[f])
        elif f == "7":
            save(plots.trajectories(ro, title="Trajectories with the unicycle limits (17), (18)"),
                 FILES["7"])
        elif f in ("8", "9", "10"):
            step = {"8": 0, "9": closest_approach_step(ro), "10": ro.p.shape[0] - 1}[f]
            label = {"8": "start", "9": "avoiding each other", "10": "final formation"}[f]
            save(plots.snapshot(ro, step, sd, title=f"{label}, t = {step * ro.dt:.1f} s"),
                 FILES[f])
        elif f == "gif":
            # drawn in a private temporary folder, then written like every other file
            with tempfile.TemporaryDirectory() as tmp:
                plots.save_animation(ro, Path(tmp) / "crossing.gif", sd)
                gif = (Path(tmp) / "crossing.gif").read_bytes()
            print(cli.write_atomic(out / FILES["gif"], gif))
    return 0


if __name__ == "__main__":
    sys.exit(main())
