"""How the ORCA baseline's step time grows with the number of robots N (benchmarks/README.md).

    python benchmarks/orca_scaling.py [--sizes 16 64 256] [--envs 4] [--steps 20] [--repeats 3]

For each N: a formation of N robots on a square grid 1.2 m apart, started from the same grid
turned by 180 degrees (every robot crosses the formation: the crowded case), ``--envs``
environments at once, ``--steps`` control steps of the unicycle. It prints one JSON line per N:
the median over ``--repeats`` of the seconds ORCA's policy took (``policy_s``) and of the whole
rollout (environment included, ``rollout_s``), the vector steps per second of each, and the
peak of the memory NumPy allocated in the policy (``tracemalloc``, in MiB, one extra rollout).
``--max-neighbors`` sets ORCA's bound (default 10, the shipped value).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's formation_np

from formation_np.evaluation.baselines import orca
from formation_np.config import EnvConfig
from formation_np.evaluation.rollouts import rollout
from formation_np.world.scenario import Scenario


def grid_scenario(n: int, spacing: float = 1.2) -> Scenario:
    """N robots: offsets on a square grid ``spacing`` m apart, centred; start on the grid turned
    by 180 degrees (and moved 0.05 m, so that no start sits on its own target)."""
    side = int(np.ceil(np.sqrt(n)))
    ij = np.stack(np.divmod(np.arange(n), side), -1).astype(float)
    f = (ij - ij.mean(0)) * spacing
    return Scenario(initial_positions=-f + 0.05, offsets=f, graph="ring")


def measure(n: int, envs: int, steps: int, repeats: int, max_neighbors: int) -> dict:
    cfg = EnvConfig(robot="unicycle")
    sc = grid_scenario(n)
    starts = np.broadcast_to(sc.initial_positions, (envs, n, 2))
    inner = orca(cfg, max_neighbors=max_neighbors)
    spent = [0.0]

    def timed(obs):
        t = time.perf_counter()
        a = inner(obs)
        spent[0] += time.perf_counter() - t
        return a

    pol, tot = [], []
    for _ in range(repeats):
        spent[0] = 0.0
        t0 = time.perf_counter()
        rollout(timed, sc, cfg, steps, starts)
        tot.append(time.perf_counter() - t0)
        pol.append(spent[0])
    obs = None

    def keep(o):
        nonlocal obs
        obs = o
        return inner(o)
    rollout(keep, sc, cfg, 1, starts)
    tracemalloc.start()
    inner(obs)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    p, r = statistics.median(pol), statistics.median(tot)
    return {"N": n, "envs": envs, "steps": steps, "max_neighbors": max_neighbors,
            "policy_s": round(p, 4), "rollout_s": round(r, 4),
            "policy_steps_per_s": round(steps / p, 2), "rollout_steps_per_s": round(steps / r, 2),
            "policy_peak_MiB": round(peak / 2 ** 20, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--envs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-neighbors", type=int, default=10)
    args = ap.parse_args(argv)
    for n in args.sizes:
        print(json.dumps(measure(n, args.envs, args.steps, args.repeats, args.max_neighbors)),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
