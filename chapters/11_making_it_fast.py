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
# Chapters 02-05 read the plain reference `formation_np.plain`: one network at a time, a Python
# loop over agents. It is correct, and slow. `formation_np.maddpg.MADDPG` computes the *same
# numbers* (`tests/test_plain.py`: 20 updates, float64, agreement to $10^{-10}$) several times
# faster. This chapter takes the steps between them one at a time, each with an A/B measured
# here, in this kernel (small sizes, medians of repeated runs; in smoke mode tiny and noisy).
# `benchmarks/README.md` holds the project's careful measurements of each step.
#
# The rule of every step: measure, keep it only if it pays, and check the numbers still agree.

# %%
import time

import numpy as np

from formation_np import book, plain, runtime
from formation_np.config import preset
from formation_np.maddpg import MADDPG
from formation_np.replay import Batch

REPS = book.budget(200, 5)


def median_us(fn, reps=REPS):
    """Median wall time of fn() in microseconds, after one warm-up call."""
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(times))


results = {}


def ab(name, slow, fast):
    a, b = median_us(slow), median_us(fast)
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
# small arrays. With 20 networks of 64 units the per-call overhead (~1-5 us) is a large share.

# %%
K, B, H = 12, 130, 64
Ws = [rng.standard_normal((H, H)) for _ in range(K)]
W = np.stack(Ws)
hs = rng.standard_normal((K, B, H))
ab("12 matmuls -> one batched matmul", lambda: [hs[k] @ Ws[k] for k in range(K)], lambda: hs @ W)
params = [rng.standard_normal((H, H)) for _ in range(4 * K)]
flat = np.concatenate([p.ravel() for p in params])
ab("soft update: 48 arrays -> one flat block",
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
# scalars in the arrays' dtype; a float64 scalar pushes a float32 array through a slower loop.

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
# core stalls the whole product. `formation_np.book` (and every CLI) asks for one thread. Here
# the same update with two threads and with one:

# %%
if runtime.get_threads() is not None:
    runtime.set_threads(2)
    two = median_us(lambda: fast.update(batch))
    runtime.set_threads(1)
    one = median_us(lambda: fast.update(batch))
    results["BLAS 2 threads -> 1"] = two / one
    print(f"{'update, BLAS 2 threads -> 1 thread':40s} {two:9.1f} us -> {one:8.1f} us   {two / one:5.2f}x")
else:
    print("this numpy's BLAS is not OpenBLAS; the thread count is left alone")

# %% [markdown]
# ## 6. One optimiser pass? Measured, and not kept
# Adam and the soft updates run once per *bank* (actors, critics, approximators). Putting all
# three banks in one flat block makes each of them one pass instead of three. In isolation that
# saves the call overhead of two passes:

# %%
from formation_np.optim import Adam

banks = [np.zeros((n, 5_000), np.float32) for n in (4, 4, 12)]
grads = [rng.standard_normal(b.shape).astype(np.float32) for b in banks]
opts = [Adam(b, 1e-3) for b in banks]
one_block = np.zeros((20, 5_000), np.float32)
one_grad = np.concatenate(grads)
one_opt = Adam(one_block, 1e-3)
ab("Adam: three banks -> one flat block", lambda: [o.step(g) for o, g in zip(opts, grads)],
   lambda: one_opt.step(one_grad))

# %% [markdown]
# Inside a real update the same change measured **1.006** (new/old, 1,600 interleaved
# updates: no faster; `benchmarks/README.md`, "Tried and reverted"): the optimiser's time is
# its elementwise arithmetic over 115k numbers, not its three calls, and a merged step has to
# wait for the last bank's gradients, which by then have left the cache. The actors' step
# cannot join anyway: their loss reads the critics *after* the critics' step.
#
# ## 7. Both cores: the approximators in a worker process
# One update runs on one core; the machine has two. The approximators' fit, Eq. (12), reads
# only replayed $(o_j, a_j)$ and writes only the approximators, and the rest of the update reads
# only the *target* approximators (in Eq. (13)), which change in the soft update at the very
# end. So `formation_np.parallel.ParallelMADDPG` hands the approximators' whole part to a
# second process that shares their arrays (a memory-mapped block), and meanwhile runs the
# critics and actors here. Messages of 16 bytes say "go", "the target means are ready" and
# "done". Each side does exactly the one-process arithmetic on the same arrays, so the numbers
# agree to the last bit, whichever side finishes first:

# %%
from formation_np.parallel import ParallelMADDPG

cfg32 = cfg.replace(dtype="float32")
one = MADDPG(N, O, A, cfg32, np.random.default_rng(1))
two = ParallelMADDPG(N, O, A, cfg32, np.random.default_rng(1))
for _ in range(5):
    assert one.update(batch) == two.update(batch)               # every loss, bit for bit
assert all(np.array_equal(a, b) for a, b in zip(one.arrays().values(), two.arrays().values()))
ab("update: one process -> two processes", lambda: one.update(batch), lambda: two.update(batch))
two.close()

# %% [markdown]
# Two details made the difference (`benchmarks/README.md` has the A/Bs). The worker also
# makes the target approximators' means that Eq. (13) needs; while it does, this process runs
# the forward passes that read no step of this update (the critics' of Eq. (11), the target
# actors', the actors' of Eq. (10)), so neither side waits for the other. And the worker keeps
# freed memory as the CLIs do (`runtime.keep_freed_memory`): without that, at batch 256 it
# re-faulted its activations' pages every update and the main process waited 0.5 ms for it.
# Training uses two processes by default (`TrainConfig.processes`); `processes=1` gives the
# same numbers in one.
#
# ## The measured steps, in one picture

# %%
import matplotlib.pyplot as plt

fig, ax = plt.subplots(figsize=(7, 3.2))
names = list(results)
ax.barh(names, [results[n] for n in names], color="tab:blue")
ax.axvline(1.0, color="k", lw=0.8)
ax.set_xlabel("speed-up (slow time / fast time), this run")
ax.invert_yaxis()
fig.tight_layout()
print(book.save(fig, "11_speedups.png"))

# %% [markdown]
# In the fast update these steps are confined to `formation_np.nn` and `formation_np.maddpg`:
# the with-ones inputs go through private methods (`MLP._forward_ones`, `MADDPG._critic_loss`
# and its siblings), and the public methods take plain observations. Two more tricks live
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
# 2. Stack the plain reference's four critics by hand (`np.stack` of their weights) and check
#    one batched forward against the four plain ones. *Hint:* `plain.Agents.from_fast(fast)`
#    gives them; the stacked bias is (4, 1, out) so that it broadcasts over the batch.
# 3. In `ParallelMADDPG.update`, move `self.worker.means(...)` to just after `go(...)`, ahead
#    of the three forward passes. Do the numbers still agree? Is it slower, and by about how
#    much? *Hint:* `python -m formation_np.bench --quick` before and after; the worker needs the
#    time of one target forward pass of 12 networks to make the means.
#
# Solutions: `chapters/solutions/11_making_it_fast.py`.
