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
# > framework. Here NumPy alone reaches about 1.3x the time of its bare matrix products
# > (`python -m formation_np.bench`, "update_over_floor").
#
# ## Exercises
# 1. Time `plain.update` and `MADDPG.update` at batch 32 and at batch 1024. Where does the
#    fast update's advantage shrink, and why? *Hint:* per-call overhead against arithmetic.
# 2. Stack the plain reference's four critics by hand (`np.stack` of their weights) and check
#    one batched forward against the four plain ones.
