"""The ``general`` preset's learning curve on the PPO baseline's curve starts.

    nice -n 10 python benchmarks/general_curve.py --snapshots DIR [--seed 0] [--set FIELD=VALUE ...] [--out benchmarks/general_curve.json]
    nice -n 10 python benchmarks/general_curve.py --snapshots DIR --resume [--set ...] [--out ...]
    python benchmarks/general_curve.py --snapshots DIR --evaluate-only [--out ...]

Trains the ``general`` preset (``formation_np.training.harness.train`` with its ``snapshots`` folder: the
policy of every periodic evaluation, every ``eval_every`` = 200k robot-transitions, saved as
``DIR/snapshot_<robot-transitions>.npz``; the run's own files, ``best.npz``, ``final.npz``,
the logs, go to ``DIR`` too), then evaluates every snapshot exactly as
``benchmarks/ppo_baseline.py`` evaluates its current policy along the way:
``formation_np.evaluation.rollouts.evaluate_policy`` on the 50 random starts of seed 1 (40 s rollouts,
the square of the paper; success: every robot within 0.1 m at 40 s, no pair ever below
0.4 m), each snapshot in its own checkpoint's world. ``--set`` takes the overrides of
``python -m formation_np.train --set`` (e.g. ``--set env.own_state=false``), so the curve
follows a changed preset; ``--resume`` continues a run stopped by SIGTERM or Ctrl-C from
``DIR/resume.npz`` (the same ``--set``; snapshots go on being saved); ``--evaluate-only``
skips the training and evaluates the snapshots already in ``DIR`` (e.g. a run made
elsewhere, or one stopped early). A robot-transition of the shared learner is a
robot-step, the unit of the PPO curve (``figures/study.md`` puts the two side by side).

Writes the curve as JSON (``--out``): ``{"what", "command", "settings", "curve_starts",
"curve": [{"robot_steps", "success_rate", "final_error_mean", "collision_rate"}, ...]}``.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

from formation_np import blas_threads as runtime, cli
from formation_np.evaluation.rollouts import load_policy
from formation_np.training.harness import build_config, train

sys.path.insert(0, str(Path(__file__).parent))
from learning_curves import CURVE_STARTS_TEXT, curve_point, git_commit, write_json  # noqa: E402

SNAPSHOT = re.compile(r"snapshot_(\d+)\.npz")


def snapshots(folder: Path) -> list[tuple[int, Path]]:
    """The snapshots in ``folder``, (robot-transitions, path), in training order."""
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := SNAPSHOT.fullmatch(p.name))]
    return sorted(found)


@cli.one_line_errors("benchmarks/general_curve.py")
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="benchmarks/general_curve.py", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--snapshots", type=cli.nonempty, required=True, metavar="DIR",
                    help="the run's folder: its snapshots and files")
    ap.add_argument("--seed", type=cli.seed, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a preset field changed, as python -m formation_np.train --set")
    ap.add_argument("--resume", action="store_true", help="continue the run in DIR from its resume.npz")
    ap.add_argument("--evaluate-only", action="store_true", help="evaluate the snapshots already in DIR")
    ap.add_argument("--out", type=Path, default=None, help="write the curve JSON here")
    args = ap.parse_args(argv)
    if args.resume and args.evaluate_only:
        raise ValueError("--resume trains and --evaluate-only does not: give one of them")
    folder = Path(args.snapshots)
    runtime.set_threads(1)     # as the CLIs do: one BLAS thread beside the approximator's worker
    t0 = time.perf_counter()
    if args.evaluate_only:
        if not folder.is_dir() or not snapshots(folder):
            raise ValueError(f"--snapshots {folder}: no snapshot_<steps>.npz there to evaluate")
    else:
        cfg, scenario = build_config(argparse.Namespace(preset="general", scenario="paper", transitions=None,
                                                        no_estimation=False, set=args.set))
        train(cfg, scenario, seed=args.seed, out_dir=folder, resume=args.resume, snapshots=folder)
    train_seconds = time.perf_counter() - t0
    curve = []
    for steps, path in snapshots(folder):
        policy, cfg, _ = load_policy(path)
        curve.append(curve_point(policy, cfg.env, steps))
        print(json.dumps(curve[-1]), flush=True)
    out = {"what": "the general preset (formation_np.train), its policy at every periodic evaluation",
           "command": "benchmarks/general_curve.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "settings": {"preset": "general", "seed": args.seed, "set": args.set, "resume": args.resume},
           "train_seconds": None if args.evaluate_only else train_seconds,
           "curve_starts": CURVE_STARTS_TEXT,
           "curve": curve, "commit": git_commit()}
    if args.out is not None:
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
