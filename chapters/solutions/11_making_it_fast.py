"""Solutions of chapter 11's exercises (run: python chapters/solutions/11_making_it_fast.py)."""
import time

import numpy as np

from formation_np.learners import plain
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG
from formation_np.learners.worker import ParallelMADDPG, worker_arrays
from formation_np.ml.replay import Batch

N, O, A = 4, 12, 2


def _setup(S, dtype="float64", cls=MADDPG, seed=0):
    cfg = preset("unicycle").replace(batch_size=S, dtype=dtype)
    rng = np.random.default_rng(seed)
    agent = cls(N, O, A, cfg, rng)
    batch = Batch(rng.standard_normal((S, N, O)), rng.uniform(-1, 1, (S, N, A)), -rng.random((S, N)),
                  rng.standard_normal((S, N, O)), (rng.random((S, N)) < 0.02).astype(float))
    return agent, batch


def _median_s(fn, reps):
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def exercise_1(batches=(32, 1024), reps=20):
    """plain.update / MADDPG.update at two batch sizes. The fast update saves NumPy calls (one
    per stack instead of one per network); their cost is fixed, the arithmetic grows with the
    batch, so the advantage shrinks as the batch grows (at 1024 most of the time is the same
    matrix products in both)."""
    out = {}
    for S in batches:
        fast, batch = _setup(S)
        ref = plain.Agents.from_fast(fast)
        out[S] = _median_s(lambda: plain.update(ref, *batch), reps) / _median_s(lambda: fast.update(batch), reps)
    return out


def exercise_2(S=16):
    """The four plain critics stacked by hand: W_l (4, in, out), b_l (4, 1, out); one batched
    forward against the four plain ones. Returns the largest difference: 0.0 exactly, since
    the stacked matmul makes the same BLAS call for each network as the plain one does (step
    1's point); the bias added after the product, in both, rounds alike too.
    """
    fast, batch = _setup(S)
    ref = plain.Agents.from_fast(fast)
    D = N * (O + A)
    x = np.random.default_rng(1).standard_normal((N, S, D))
    W = [np.stack([c.W[l] for c in ref.critic]) for l in range(len(ref.critic[0].W))]
    b = [np.stack([c.b[l] for c in ref.critic])[:, None, :] for l in range(len(W))]
    h = x
    for l in range(len(W)):
        z = h @ W[l] + b[l]
        h = z if l == len(W) - 1 else np.maximum(z, 0.0)
    one_by_one = np.stack([plain.forward(c, x[i])[0] for i, c in enumerate(ref.critic)])
    return float(np.abs(h - one_by_one).max())


def wait_early(agent: ParallelMADDPG) -> None:
    """Make ``agent`` wait for the target means right after "go", before its forward passes."""
    w = agent.worker
    go, wait_means, got = w.go, w.means, {}

    def go_then_wait(inputs, S, *args, means):
        go(inputs, S, *args, means=means)
        if means:
            got["m"] = wait_means(worker_arrays(agent, S).outputs["m_next"])
    w.go = go_then_wait
    w.means = lambda shape: got.pop("m")       # the means, already waited for


def exercise_3(updates=300, S=130):
    """The numbers agree (the order of reads that touch no written array does not matter), and
    the update is slower by about the time the worker needs for the means (~0.3-0.5 ms here,
    the target forward pass of 12 networks), during which this process now waits instead of
    running the three forward passes. The two learners alternate update by update, so that
    the machine's load hits both alike. Returns (identical, early / as shipped, the difference
    in ms)."""
    normal, batch = _setup(S, "float32", ParallelMADDPG, seed=1)
    early, _ = _setup(S, "float32", ParallelMADDPG, seed=1)
    wait_early(early)
    try:
        same = all(normal.update(batch) == early.update(batch) for _ in range(5))
        same &= all(np.array_equal(a, b) for a, b in zip(normal.arrays().values(), early.arrays().values()))
        times = {"normal": [], "early": []}
        for _ in range(updates):
            for name, agent in (("normal", normal), ("early", early)):
                t0 = time.perf_counter()
                agent.update(batch)
                times[name].append(time.perf_counter() - t0)
    finally:
        normal.close()
        early.close()
    t_normal, t_early = (float(np.median(times[k])) for k in ("normal", "early"))
    return same, t_early / t_normal, 1e3 * (t_early - t_normal)


if __name__ == "__main__":
    # one BLAS thread, as the CLIs and the chapters use: with two, this process's products
    # would take the worker's core
    from formation_np import blas_threads as runtime
    runtime.set_threads(1)
    print("11.1 plain / fast by batch size:", {k: round(v, 2) for k, v in exercise_1().items()})
    err = exercise_2()
    print(f"11.2 stacked critics vs the plain ones: largest difference {err:.1e}")
    assert err < 1e-12
    same, ratio, ms = exercise_3()
    print(f"11.3 waiting early: numbers identical {same}, time early / as shipped {ratio:.2f} "
          f"({ms:+.2f} ms an update)")
    assert same and ratio > 1
