"""Training fingerprints: a short training run of each preset, hashed, to guard refactors.

    python benchmarks/fingerprints.py [--presets smoke,unicycle,horizon,general] [--json FILE]

Each preset is trained from seed 0 for a short budget (``BUDGETS``, past the warm-up so that
updates happen) in one process, and the SHA-256 of every array of the learner (weights, targets,
Adam state, in name order) is printed with the episode log's. A refactor that claims to change
no number must leave every line unchanged: run this before and after, and compare
(``--json`` writes the lines to a file for ``diff``). It takes about a minute on two cores.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

#: robot-transitions (shared learner) or transitions (per-agent) of each preset's short run
BUDGETS = {"smoke": 2_000, "unicycle": 12_000, "horizon": 12_000, "general": 40_000, "point": 12_000}


def digest(arrays: dict) -> str:
    """SHA-256 of the arrays (name order, dtype, shape and bytes)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def fingerprint(name: str) -> dict:
    """Train preset ``name`` for its short budget; the digests of the learner and of the log."""
    from formation_np.config import preset
    from formation_np.training.harness import train
    base = preset(name)
    cfg = base.replace(total_transitions=BUDGETS[name], processes=1,
                       warmup=min(base.warmup, BUDGETS[name] // 2),
                       eval_every=BUDGETS[name])
    res = train(cfg, seed=0, progress=lambda *_: None)
    log = json.dumps([[e["episode"], e["transitions"], round(e["reward"], 6), bool(e["collided"])]
                      for e in res.episodes])
    return {"preset": name, "weights": digest(res.agent.arrays()),
            "log": hashlib.sha256(log.encode()).hexdigest()[:16], "episodes": len(res.episodes)}


def main(argv=None) -> int:
    from formation_np import blas_threads as runtime
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", default="smoke,unicycle,horizon,general",
                   help="comma-separated presets (default: smoke,unicycle,horizon,general)")
    p.add_argument("--json", default=None, help="also write the lines to this file")
    args = p.parse_args(argv)
    names = [x.strip() for x in args.presets.split(",") if x.strip()]
    bad = [x for x in names if x not in BUDGETS]
    if bad:
        print(f"error: --presets: unknown {bad}; choose from {sorted(BUDGETS)}", file=sys.stderr)
        return 2
    runtime.set_threads(1)
    rows = []
    for name in names:
        row = fingerprint(name)
        rows.append(row)
        print(f"{row['preset']:9s} weights {row['weights']}  log {row['log']}  ({row['episodes']} episodes)",
              flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
