# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 11 · Making it fast: from the plain update to the one that trains
#
# Chapters 02-05 read the plain reference `formation_np.learners.plain`: one network at a time, a Python
# loop over agents. It is correct, and slow. `formation_np.learners.maddpg.MADDPG` computes the *same
# numbers* (`tests/test_plain.py`: 20 updates, float64, agreement to $10^{-10}$) faster: in
# float64 (step 0 below), more in float32 as training runs it, and more again on two cores
# (step 7); the last cell of the chapter measures all three against the plain update, here. This
# chapter takes the steps between them one at a time, each with an A/B measured here, in this
# kernel: each version runs in *blocks* of back-to-back calls, the blocks of the two versions
# alternating (A-block, B-block, A-block, ...), and the median call of each version is
# compared. Blocks, because a call right after the other version's can pay for its switch (a
# BLAS thread waking up, a worker process that slept, a cold cache); alternating blocks, so that
# a busy machine slows both alike. In smoke mode the blocks are tiny, so the numbers are noisy.
# `benchmarks/README.md` holds the project's careful measurements of each step.
#
# The rule of every step: measure, keep it only if it pays, and check the numbers still agree.

# %%
import time

import numpy as np

from formation_np.book import chapter as book
from formation_np.learners import plain
from formation_np import blas_threads as runtime
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG
from formation_np.ml.replay import Batch

ROUNDS, BLOCK = book.budget(5, 2), book.budget(40, 3)


def median_us(*fns, rounds=ROUNDS, block=BLOCK, setups=None):
    """Median wall time of one fn() in microseconds, for each fn: ``rounds`` rounds, in each a
    block of ``block`` back-to-back calls of every fn in turn. The first call of each block is a
    warm-up and not timed (it pays for the switch from the other fn); ``setups[k]()``, if given,
    runs before fn k's block (e.g. to set the BLAS threads)."""
    times = [[] for _ in fns]
    for _ in range(rounds):
        for k, (fn, t) in enumerate(zip(fns, times)):
            if setups is not None:
                setups[k]()
            fn()                                               # warm-up, not timed
            for _ in range(block):
                t0 = time.perf_counter()
                fn()
                t.append(time.perf_counter() - t0)
    return [1e6 * float(np.median(t)) for t in times]


results = {}


def ab(name, slow, fast, setups=None):
    a, b = median_us(slow, fast, setups=setups)
    results[name] = a / b
    print(f"{name:40s} {a:9.1f} us -> {b:8.1f} us   {a / b:5.2f}x")

# %% [markdown]
# ## 0. The whole update: plain against fast
# Four agents, observation 12, batch 130, two hidden layers of 64 (the benchmark's reference
# size), float64 for both so that they agree exactly.

# %%
N, O, A, S = 4, 12, 2, 130
cfg = preset("unicycle").replace(batch_size=S, dtype="float64")
rng = np.random.default_rng(0)
fast = MADDPG(N, O, A, cfg, rng)
ref = plain.Agents.from_fast(fast)
batch = Batch(rng.standard_normal((S, N, O)), rng.uniform(-1, 1, (S, N, A)), -rng.random((S, N)),
              rng.standard_normal((S, N, O)), (rng.random((S, N)) < 0.02).astype(float))
ab("one update: plain.update -> MADDPG.update", lambda: plain.update(ref, *batch),
   lambda: fast.update(batch))

# %% [markdown]
# ## 1. Stack K networks in one parameter block
# Four actors of one shape become one array of weights $(K, \text{in}, \text{out})$, and one
# batched `matmul` evaluates all of them: one NumPy call instead of $K$, and one Adam step, one
# clipping and one soft update over a single flat `(K, P)` block instead of $K \cdot 2L$
# small arrays ($L$ layers, each a weight matrix and a bias). The products themselves barely
# gain at batch 130 (NumPy's stacked `matmul` still calls BLAS once per matrix, ~30 us of
# arithmetic against ~1 us of call); stacking pays in the many small elementwise passes (the
# second line) and at small batches.

# %%
K, B, H = 12, 130, 64
Ws = [rng.standard_normal((H, H)) for _ in range(K)]
W = np.stack(Ws)
hs = rng.standard_normal((K, B, H))
ab("12 matmuls -> one batched matmul", lambda: [hs[k] @ Ws[k] for k in range(K)], lambda: hs @ W)
params = [rng.standard_normal((H, H)) for _ in range(4 * K)]
flat = np.concatenate([p.ravel() for p in params])
ab("scale 48 arrays -> one flat block",
   lambda: [p.__imul__(0.99) for p in params], lambda: flat.__imul__(0.99))

# %% [markdown]
# ## 2. The bias trick
# $z = hW + b$ is a product and a broadcast add, and $\partial L/\partial b = \sum_B \delta$ is one
# more pass. Store $[W; b]$ as one matrix and give every activation a column of ones:
# $[h, 1][W; b] = hW + b$ in *one* product, and $[h, 1]^\top \delta = [\partial L/\partial W;
# \partial L/\partial b]$ in one more. The ones column is written once, when the buffer is
# made (`nn.ones_column_buffer`), and the layer's output lands in the buffer's other columns.

# %%
b_ = rng.standard_normal((K, 1, H))
Wb = np.concatenate([W, b_], axis=1)
h1 = np.concatenate([hs, np.ones((K, B, 1))], axis=2)
assert np.allclose(h1 @ Wb, hs @ W + b_)
dz = rng.standard_normal((K, B, H))
ab("forward: hW + b -> [h, 1][W; b]", lambda: hs @ W + b_, lambda: h1 @ Wb)
ab("backward: h^T dz, sum dz -> [h, 1]^T dz",
   lambda: (hs.swapaxes(1, 2) @ dz, dz.sum(axis=1)), lambda: h1.swapaxes(1, 2) @ dz)

# %% [markdown]
# ## 3. Gathers by `np.take`
# The 12 approximators read the observations of the agents they model, `obs[:, modelled]`.
# Fancy indexing and `np.take` make the same array; in NumPy 2.x `take` is the faster path.

# %%
obs = rng.standard_normal((S, N, O + 1))
modelled = fast.modelled
assert np.array_equal(obs[:, modelled], np.take(obs, modelled, axis=1))
ab("obs[:, idx] -> np.take(obs, idx, axis=1)", lambda: obs[:, modelled],
   lambda: np.take(obs, modelled, axis=1))

# %% [markdown]
# ## 4. Fused passes and scratch buffers
# Each NumPy expression makes a temporary, and each temporary is a pass over memory. Writing
# into a preallocated array (`out=`) and reusing spent arrays (the gradients, once Adam has
# taken its step, serve as the soft update's scratch) saves allocations and passes. Also: keep
# scalars in the arrays' dtype. A plain Python float is harmless, but a NumPy float64 scalar
# (`np.float64`, what a NumPy reduction returns) turns a float32 operation into a float64 one:
# a slower loop with `out=`, and a float64 result without it.

# %%
src, tgt, buf = (rng.standard_normal((K, 10_000)).astype(np.float32) for _ in range(3))


def soft_new():
    tgt[...] = 0.01 * src + 0.99 * tgt                 # three temporaries


def soft_buf():
    np.subtract(src, tgt, out=buf)                     # tgt += tau (src - tgt), no temporary
    np.multiply(buf, np.float32(0.01), out=buf)
    np.add(tgt, buf, out=tgt)


ab("soft update: temporaries -> scratch buffer", soft_new, soft_buf)

# %% [markdown]
# ## 5. BLAS threads
# OpenBLAS splits each product over all cores. For these small matrices the threads' start-up
# and synchronisation cost more than they save, and on a busy machine a thread that waits for a
# core stalls the whole product. `formation_np.book.chapter` (and every CLI) asks for one thread. Here
# the float32 update, as training runs it, with two threads and with one, in blocks (the thread
# count is set before each block, and the block's first update, which wakes or parks the
# threads, is not timed). What it shows depends on the machine's load: on a busy machine two
# threads can be several times slower, on a quiet one the two are close.

# %%
learner32 = MADDPG(N, O, A, cfg.replace(dtype="float32"), np.random.default_rng(2))

if runtime.get_threads() is not None:
    try:
        ab("update, BLAS 2 threads -> 1 thread", lambda: learner32.update(batch),
           lambda: learner32.update(batch),
           setups=[lambda: runtime.set_threads(2), lambda: runtime.set_threads(1)])
    finally:
        runtime.set_threads(1)                  # what the rest of the chapter needs
else:
    print("this numpy's BLAS is not OpenBLAS; the thread count is left alone")

# %% [markdown]
# ## 6. One optimiser pass? Measured, and not kept
# Adam and the soft updates run once per *bank* (actors, critics, approximators). The actors'
# step cannot join the others: their loss reads the critics *after* the critics' step. The
# critics and the 12 approximators could share one flat block, so that their Adam step is one
# pass instead of two. In isolation that saves the overhead of one pass:

# %%
from formation_np.ml.optim import Adam

banks = [np.zeros((n, 5_000), np.float32) for n in (4, 12)]       # critics, approximators
grads = [rng.standard_normal(b.shape).astype(np.float32) for b in banks]
opts = [Adam(b, 1e-3) for b in banks]
one_block = np.zeros((16, 5_000), np.float32)
one_grad = np.concatenate(grads)
one_opt = Adam(one_block, 1e-3)
ab("Adam: two banks -> one flat block", lambda: [o.step(g) for o, g in zip(opts, grads)],
   lambda: one_opt.step(one_grad))

# %% [markdown]
# Inside a real update the saving vanishes. This chapter does not measure that (it would need a
# second version of the learner); the benchmark did: the same change (all three banks' soft
# updates and the critics' and approximators' Adam steps in one block) timed **1.006** new/old,
# with the A/A (the same code against itself) at 1.001, i.e. no faster (`benchmarks/README.md`,
# "Tried and reverted"). The optimiser's time is its elementwise arithmetic over 115k numbers,
# not its calls, and the merged step has to wait for the critics' gradients, by which time the
# approximators' have left the cache. Not kept; the picture below marks it so.
#
# ## 7. Both cores: the approximators in a worker process
# One update runs on one core; the machine has two. The approximators (agent $i$'s models of
# agent $j$'s policy, $N(N-1) = 12$ networks, chapter 05) can learn beside the rest:
#
# * their fit, Eq. (12), reads only replayed $(o_j, a_j)$ and writes only the approximators;
# * the rest of the update reads no approximator but the *target* approximators, once: their
#   mean actions are the $a'_j$ of the critic target, Eq. (13).
#
# So `formation_np.learners.worker.ParallelMADDPG` gives the approximators' whole part to a second
# process, the means of Eq. (13) included: it computes them first and hands them back, and
# after that this process reads no approximator array at all, so the worker may step and
# soft-update them whenever it likes. Meanwhile this process runs the critics and the actors.
#
# How the two processes share the arrays: one buffer (a file in `/dev/shm`, mapped into both
# processes' memory with `mmap`), and on each side NumPy arrays that are views into it
# (`np.ndarray(shape, dtype, buffer, offset)`): what one process writes, the other reads,
# with no copy. Messages say *when* something is ready: a few numbers on a pipe (the command,
# the batch size, Adam's step count and learning rate, ...), "go", "means ready", "done"; a
# process waiting on a pipe sleeps instead of spinning. Why a process and not a thread: each of
# NumPy's hundreds of small calls in an update holds Python's global interpreter lock, so two
# threads mostly take turns; the benchmark measured the same split with a thread slower than
# with a process, 3.84 against 2.88 ms an update (`benchmarks/README.md`).
#
# The update as this process runs it (the worker's loop is `formation_np.learners.worker.serve`):

# %%
from formation_np.learners.worker import ParallelMADDPG

book.show(ParallelMADDPG.update)

# %% [markdown]
# Each side does exactly the one-process arithmetic on the same arrays, so the numbers agree to
# the last bit, whichever side finishes first. Here the worker is also slowed down on purpose
# (`FORMATION_NP_WORKER_DELAY`, seconds of sleep before each of its steps, a hook for the
# tests): the numbers do not change.

# %%
import os

cfg32 = cfg.replace(dtype="float32")
single = MADDPG(N, O, A, cfg32, np.random.default_rng(1))
os.environ["FORMATION_NP_WORKER_DELAY"] = "0.003"
slowed = ParallelMADDPG(N, O, A, cfg32, np.random.default_rng(1))
del os.environ["FORMATION_NP_WORKER_DELAY"]
dual = ParallelMADDPG(N, O, A, cfg32, np.random.default_rng(1))
for _ in range(5):
    out = single.update(batch)
    assert out == slowed.update(batch) == dual.update(batch)      # every loss, bit for bit
assert all(np.array_equal(a, b) and np.array_equal(a, c) for a, b, c in
           zip(single.arrays().values(), slowed.arrays().values(), dual.arrays().values()))
slowed.close()
print(f"this machine has {os.cpu_count()} cores")
ab("update: one process -> two processes", lambda: single.update(batch), lambda: dual.update(batch))
dual.close()

# %% [markdown]
# Two processes pay only if a second core is free: on a busy machine they can be slower than
# one. Two details make the difference (`benchmarks/README.md` has the A/Bs). First, while the
# worker makes the means, this process runs the forward passes whose inputs no step of this
# update has changed yet (the critics' of Eq. (11), the target actors', the actors' of
# Eq. (10)), so neither side waits for the other (without them, this process waited ~0.25 ms
# for the means). Second, the worker keeps freed memory as the CLIs do
# (`runtime.keep_freed_memory`): without that, at batch 256 it faulted its activations' memory
# pages in afresh every update, and this process waited 0.5 ms for it. Training uses two
# processes by default (`TrainConfig.processes`); `processes=1` gives the same numbers in one.
#
# ## The measured steps, in one picture

# %%
import matplotlib.pyplot as plt

NOT_KEPT = {"Adam: two banks -> one flat block"}     # wins alone, measured no faster in the update
fig, ax = plt.subplots(figsize=(8, 4))
names = list(results)
ax.barh(names, [results[n] for n in names],
        color=["tab:gray" if n in NOT_KEPT else "tab:blue" for n in names])
ax.axvline(1.0, color="k", lw=0.8)
ax.set_xlabel("speed-up (slow time / fast time), this run")
ax.invert_yaxis()
# the title over the whole figure, left-aligned: centred over the axes it ran off the left edge
# (the long bar names push the axes to the right)
fig.suptitle("Each step's A/B, this run (grey: wins alone, no faster in the update, not kept)",
             fontsize=9, x=0.02, ha="left")
fig.tight_layout()
print(book.save(fig, "11_speedups.png"))

# %% [markdown]
# ## The headline, measured
# The plain update against the fast one as training runs it (float32), in one process and in
# two, in the same blocks as every A/B above:

# %%
fast32 = MADDPG(N, O, A, cfg32, np.random.default_rng(3))
dual32 = ParallelMADDPG(N, O, A, cfg32, np.random.default_rng(3))
t_plain, t_fast32, t_dual32 = median_us(lambda: plain.update(ref, *batch), lambda: fast32.update(batch),
                                        lambda: dual32.update(batch))
dual32.close()
headline = {"float64, one process (step 0)": results["one update: plain.update -> MADDPG.update"],
            "float32, one process": t_plain / t_fast32, "float32, two processes": t_plain / t_dual32}
print(f"plain.update {t_plain / 1e3:.2f} ms; MADDPG float32 {t_fast32 / 1e3:.2f} ms; "
      f"ParallelMADDPG float32 {t_dual32 / 1e3:.2f} ms ({os.cpu_count()} cores)")
for name, ratio in headline.items():
    print(f"speed-up over the plain update, {name:>30}: {ratio:4.1f}x")
assert all(r > 0 for r in headline.values())

# %% [markdown]
# In the fast update these steps are confined to `formation_np.ml.nn`, `formation_np.learners.maddpg` and
# (step 7) `formation_np.learners.worker`:
# the with-ones inputs go through the update's phases (`MADDPG.prepare`, `MADDPG.critic_gradient`
# and its siblings, on `MLP.forward_ones`), and the methods a user calls (`critic_loss`,
# `actor_loss`, ...) take plain observations. Two more tricks live
# there: the critic's input gradient is computed only for the $A$ columns of $a_i$
# (`backward(input_grad=columns)`), and spent activations are released during the backward
# pass so their memory is reused while still in the cache.
#
# > **What the paper does not say.** Nothing about speed: the paper trains with a deep-learning
# > framework. Here NumPy alone, on two cores, runs an update in less time than its bare matrix
# > products take on one (`python -m formation_np.bench`, "update_over_floor"), and faster
# > than a tuned PyTorch version of it (`benchmarks/README.md`).
#
# ## Exercises
# 1. Time `plain.update` and `MADDPG.update` at batch 32 and at batch 1024. Where does the
#    fast update's advantage shrink, and why? *Hint:* per-call overhead against arithmetic.
#    Keep float64 (`plain` always computes in float64), and make a new `cfg` with
#    `batch_size=S` for each size.
# 2. Stack the plain reference's four critics by hand (`np.stack` of their weights) and check
#    one batched forward against the four plain ones. *Hint:* `plain.Agents.from_fast(fast)`
#    gives them: `ref.critic[i].W[l]` is (in, out), `.b[l]` is (out,), the input width is
#    $D = N(O + A)$; the stacked bias is (4, 1, out) so that it broadcasts over the batch.
# 3. In `ParallelMADDPG.update` (listed in step 7), move `self.worker.means(...)` to just after
#    `go(...)`, ahead of the three forward passes. Do the numbers still agree? Is it slower,
#    and by about how much? *Hint:* `python -m formation_np.bench --quick` before and after
#    (and `git checkout formation_np/learners/worker.py` after), or, without editing the library,
#    wrap the worker's `go` so that it waits for the means at once, as the solution does. The
#    worker needs the time of one target forward pass of 12 networks to make the means.
#
# Solutions: `chapters/solutions/11_making_it_fast.py`.
