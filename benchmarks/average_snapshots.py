"""Averaged weights against the swings: the deployed actors of a run's last snapshots, averaged.

    python benchmarks/average_snapshots.py DIR [--last K ...] [--end T] [--write FILE]

``DIR`` holds a shared-learner run's ``snapshot_T.npz`` files (``python benchmarks/general_curve.py
--snapshots DIR``, or ``train(snapshots=DIR)``: one each evaluation). For every K of ``--last``
the deployed actors (``actors.target`` under ``deploy_target_actor``, else ``actors.params``) of
the K snapshots ending at ``--end`` (default: the last) are averaged, weight by weight (the
stochastic weight averaging of Izmailov et al. 2018, tried against deep RL's swings by Nikishin
et al. 2018), and the averaged policy is validated exactly as training validates
(:func:`formation_np.learners.shared.evaluate_shared` on its fixed set). One line per K.
``--write FILE`` saves the average of the first K given as a policy file (the actor alone), which
``python -m formation_np.evaluate --checkpoint FILE`` and the target benchmarks read.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np

from formation_np import blas_threads, learners
from formation_np.learners.shared import evaluate_shared, validation_tasks
from formation_np.training import checkpoint
from formation_np.training.averaging import ActorAverage, deployed_key

SHOWN = ("val_success", "val_steady_speed_rms_static", "val_action_sign_flip_rate",
         "val_final_error_mean", "paper_strict")


def snapshots(folder: Path) -> list:
    """(T, path) of the folder's snapshot files in the order of T (robot-transitions)."""
    found = [(int(m.group(1)), p) for p in folder.glob("snapshot_*.npz")
             if (m := re.fullmatch(r"snapshot_(\d+)\.npz", p.name))]
    return sorted(found)


def averaged_actor(paths: list) -> tuple[ActorAverage, object, dict]:
    """The files' deployed actors averaged as training averages them
    (:class:`formation_np.training.averaging.ActorAverage`), and the last file's (config, meta)."""
    avg = ActorAverage(start=0)
    for path in paths:
        arrays, cfg, meta = checkpoint.load(path)
        avg.add(arrays[deployed_key(cfg)])        # ValueError if the shapes differ: not one run
    return avg, cfg, meta


def averaged_policy(paths: list):
    """The policy whose deployed actor is the mean of the files' deployed actors, and its config."""
    avg, cfg, meta = averaged_actor(paths)
    return avg.learner(learners.get(cfg.learner), cfg, meta).policy, cfg


def write_policy(paths: list, dst) -> None:
    """A policy file of the averaged actor (as :func:`formation_np.training.checkpoint.export_policy`
    writes one: the actor alone, the last snapshot's config and sizes), for ``evaluate --checkpoint``."""
    avg, cfg, meta = averaged_actor(paths)
    checkpoint.save_policy(dst, avg.mean, cfg, meta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--last", type=int, nargs="+", default=[1, 2, 4, 8, 12, 16])
    ap.add_argument("--end", type=int, default=None, help="the last snapshot's T (default: the last)")
    ap.add_argument("--write", type=Path, default=None, metavar="FILE",
                    help="also write the average of the first --last K as a policy file")
    args = ap.parse_args(argv)
    found = snapshots(args.folder)
    if not found:
        print(f"error: {args.folder}: no snapshot_T.npz files", file=sys.stderr)
        return 2
    if args.end is not None:
        found = [(t, p) for t, p in found if t <= args.end]
    bad = [k for k in args.last if not 1 <= k <= len(found)]
    if bad:
        print(f"error: --last {bad[0]}: give 1..{len(found)} (the snapshots up to --end)", file=sys.stderr)
        return 2
    blas_threads.set_threads(1)
    if args.write is not None:
        write_policy([p for _, p in found[-args.last[0]:]], args.write)
    val = None
    for k in args.last:
        chosen = found[-k:]
        policy, cfg = averaged_policy([p for _, p in chosen])
        val = val or validation_tasks(cfg.tasks, cfg.env, cfg.eval_random_starts)
        ev = evaluate_shared(policy, cfg, val)
        print(f"K {k:3d} ({chosen[0][0]}..{chosen[-1][0]}): "
              + "  ".join(f"{name} {ev[name]:.3f}" for name in SHOWN), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
