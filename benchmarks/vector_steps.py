"""Robot-steps per second of ``formation_np.vector.vector_env`` against the bare engine underneath.

    python benchmarks/vector_steps.py [--worlds 1 64 256] [--blocks 10] [--rounds 5] [--preset horizon]

One round times, for each number of worlds W, the vector environment (random actions in
[-1, 1], float32) in ``blocks`` blocks of one whole episode each (60 steps and the NEXT_STEP
autoreset step after them), and then the bare ``FormationEnv`` of the same world in blocks of
60 ``step`` calls with ``FormationEnv.reset(mask=ended)`` after each, as the training loop
does. A block's time is the sum, over its steps, of each step's median over the blocks
(robust to the scheduler's interruptions of a shared machine); a robot-step is one robot advanced by one control step, W N a vector step.
It prints every round, the median over rounds and the vector environment's share of the
engine's speed (same-round ratios), and one JSON line at the end. Alternating the two in
every round is what makes the ratio fair on a loaded machine.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from formation_np.world.env import FormationEnv
from formation_np.vector import vector_env


def _median_rate(step, robots: int, blocks: int, block: int, counted: int) -> float:
    """Robot-steps/s, ``robots`` x ``counted`` robot-steps a block of ``block`` calls of
    ``step``. Every call is timed alone; the time of a block is the sum over its positions of
    the median over ``blocks`` blocks: a call that the scheduler interrupts (the machine is
    shared) is an outlier the median drops, while the block still pays for its reset steps."""
    times = np.empty((blocks, block))
    for b in range(blocks):
        for i in range(block):
            t0 = time.perf_counter()
            step()
            times[b, i] = time.perf_counter() - t0
    return robots * counted / float(np.median(times, 0).sum())


def time_vector(W: int, blocks: int, preset: str, seed: int = 0) -> float:
    """Robot-steps/s of ``vector_env(W, preset)``, its NEXT_STEP autoresets included."""
    env = vector_env(W, preset=preset)
    env.reset(seed=seed)
    acts = np.random.default_rng(seed).uniform(-1, 1, (64, env.num_envs, 2)).astype(np.float32)
    k = iter(range(10 ** 12))
    step = lambda: env.step(acts[next(k) % 64])
    for _ in range(10):                                   # warm the caches
        step()
    # a block of max_steps + 1 vector steps: one whole episode and its autoreset step, which
    # moves no robot (NEXT_STEP) and so counts no robot-step but costs its time
    return _median_rate(step, env.num_envs, blocks, env.max_steps + 1, env.max_steps)


def time_engine(W: int, blocks: int, preset: str, seed: int = 0) -> float:
    """Robot-steps/s of the bare ``FormationEnv`` with the same world, with
    ``FormationEnv.reset(mask=ended)`` after every step (the training loop's way)."""
    env = vector_env(1, preset=preset)                    # only for the preset's EnvConfig
    world = FormationEnv(env.scenario, env.config, n_envs=W)
    rng = np.random.default_rng(seed)
    world.reset(rng)
    acts = rng.uniform(-1, 1, (64, W, world.N, 2))
    k = iter(range(10 ** 12))

    def step():
        _, _, _, ended, _ = world.step(acts[next(k) % 64])
        if ended.any():
            world.reset(rng, mask=ended)
    for _ in range(10):
        step()
    return _median_rate(step, W * world.N, blocks, env.max_steps, env.max_steps)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 64, 256])
    ap.add_argument("--blocks", type=int, default=10, help="timed blocks (episodes) a measurement")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--preset", default="horizon")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.blocks < 1 or min(args.worlds) < 1:
        ap.error("--rounds, --blocks and --worlds must be >= 1")
    vec = {W: [] for W in args.worlds}
    eng = {W: [] for W in args.worlds}
    for r in range(1, args.rounds + 1):
        for W in args.worlds:
            vec[W].append(time_vector(W, args.blocks, args.preset))
            eng[W].append(time_engine(W, args.blocks, args.preset))
        print(f"round {r}: " + ", ".join(f"W={W}: vector {vec[W][-1]:,.0f} engine {eng[W][-1]:,.0f}"
                                         for W in args.worlds), flush=True)
    out = {"preset": args.preset, "blocks": args.blocks, "rounds": args.rounds, "worlds": {}}
    print(f"\n{'worlds':>6} {'robots':>6} {'vector robot-steps/s':>21} {'engine':>10} {'vector / engine':>16}")
    for W in args.worlds:
        v, e = statistics.median(vec[W]), statistics.median(eng[W])
        ratio = statistics.median(a / b for a, b in zip(vec[W], eng[W]))
        n = W * vector_env(1, preset=args.preset).n_agents
        print(f"{W:>6} {n:>6} {v:>21,.0f} {e:>10,.0f} {ratio:>16.2f}")
        out["worlds"][str(W)] = {"vector_median": v, "engine_median": e, "ratio_median": ratio,
                                 "vector": vec[W], "engine": eng[W]}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
