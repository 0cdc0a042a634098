# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 07 · Consensus on the formation reference (Eq. 15)
#
# Where is the formation? The paper describes it by a reference $s^r = [x^r_c, y^r_c, \theta^r_c]$,
# the centre and orientation of the square, and robot $i$'s desired position is
#
# $$\begin{bmatrix}x_i^d\\ y_i^d\end{bmatrix} = \begin{bmatrix}x_{ci}\\ y_{ci}\end{bmatrix} +
# \begin{bmatrix}\cos\theta_{ci} & -\sin\theta_{ci}\\ \sin\theta_{ci} & \cos\theta_{ci}\end{bmatrix}
# \begin{bmatrix}\tilde x_i^f\\ \tilde y_i^f\end{bmatrix} \tag{15}$$
#
# where $s^r_i = [x_{ci}, y_{ci}, \theta_{ci}]$ is robot $i$'s *own estimate* of the reference,
# kept in agreement with its neighbours' by consensus on a communication graph $G$.

# %%
import matplotlib.pyplot as plt
import numpy as np

from formation_np.book import chapter as book
from formation_np.world.consensus import Consensus, desired_positions

book.show(desired_positions)

# %% [markdown]
# ## Pinned consensus
# A leader (robot 1 here) sees the reference; everyone mixes its estimate with its neighbours':
# $s^r_i \leftarrow s^r_i + \varepsilon\big[\sum_j a_{ij}(s^r_j - s^r_i) + g_i(s^r - s^r_i)\big]$. The
# estimates' errors $\tilde s_i = s^r_i - s^r$, stacked as $\tilde s$, obey
# $\tilde s \leftarrow (I - \varepsilon(L + G))\tilde s$: it converges iff every connected
# part of the graph holds a leader and $\varepsilon < 2/\lambda_{max}(L+G)$, shrinking by
# $\rho = \max_k |1 - \varepsilon\lambda_k|$ a step. Here $a_{ij} = 1$ if robots $i$ and $j$ are
# linked in $G$ (0 otherwise), $L = \operatorname{diag}(\sum_j a_{ij}) - [a_{ij}]$ is the graph
# Laplacian and $G = \operatorname{diag}(g_i)$ holds the leaders' gains ($g_i = 1$ for a leader).
#
# **One step by hand.** The 4-ring (links 1-2, 2-3, 3-4, 4-1), robot 1 the leader,
# $\varepsilon = 0.25$, reference $x^r = 0$, and the $x$ estimates $(0.4, 0.8, 0.0, -0.4)$:
#
# * robot 1: neighbours 2, 4: $(0.8 - 0.4) + (-0.4 - 0.4) = -0.4$, leader term $0 - 0.4 = -0.4$;
#   $0.4 + 0.25\cdot(-0.8) = 0.2$
# * robot 2: neighbours 1, 3: $(0.4 - 0.8) + (0 - 0.8) = -1.2$; $0.8 - 0.3 = 0.5$
# * robot 3: neighbours 2, 4: $(0.8 - 0) + (-0.4 - 0) = 0.4$; $0 + 0.1 = 0.1$
# * robot 4: neighbours 3, 1: $(0 + 0.4) + (0.4 + 0.4) = 1.2$; $-0.4 + 0.3 = -0.1$
#
# so the estimates become $(0.2, 0.5, 0.1, -0.1)$: their distance to the reference,
# $\lVert \tilde s\rVert$, fell from $\sqrt{0.96} = 0.980$ to $\sqrt{0.31} = 0.557$. The code does
# the same (its $y$ and heading columns are all zero here):

# %%
book.show(Consensus.step)
hand = Consensus.build(4, "ring", leaders=[0], eps=0.25)
est = np.zeros((1, 4, 3)); est[0, :, 0] = [0.4, 0.8, 0.0, -0.4]
after = hand.step(est, np.zeros(3))
print("x estimates after one step:", after[0, :, 0])
assert np.allclose(after[0, :, 0], [0.2, 0.5, 0.1, -0.1])
print(f"distance to the reference: {np.linalg.norm(est):.3f} -> {np.linalg.norm(after):.3f}")
assert np.isclose(np.linalg.norm(est), np.sqrt(0.96)) and np.isclose(np.linalg.norm(after), np.sqrt(0.31))
rng = np.random.default_rng(0)
ref = np.array([0.0, 0.0, 0.0])
fig, ax = plt.subplots(figsize=(6, 3.5))
for graph in ("path", "ring", "complete"):
    cons = Consensus.build(4, graph, leaders=[0], eps=0.2)
    est = ref + rng.uniform(-1, 1, (1, 4, 3))
    e0, errs = np.linalg.norm(est - ref), []
    for _ in range(60):
        est = cons.step(est, ref)
        errs.append(np.linalg.norm(est - ref))
    k = np.arange(1, 61)
    line, = ax.semilogy(k, errs, label=f"{graph}: rate {cons.rate:.3f}")
    ax.semilogy(k, e0 * cons.rate ** k, ls=":", color=line.get_color())
ax.set_xlabel("consensus step"); ax.set_ylabel("||estimates - reference||"); ax.legend()
ax.set_title("measured (solid) and the spectral bound (dotted)")
fig.tight_layout()
print(book.save(fig, "07_consensus.png"))

# %% [markdown]
# A graph with a part no leader reaches cannot agree with the reference, and a step too large
# diverges; both are refused with a message:

# %%
for kwargs in ({"graph": [[0, 1], [2, 3]], "leaders": [0]}, {"graph": "complete", "leaders": [0], "eps": 0.9}):
    try:
        Consensus.build(4, **kwargs)
    except ValueError as e:
        print("ValueError:", e)

# %% [markdown]
# ## Headings across ±π, and a trap
# Averaging 179° and −179° naively gives 0°. Consensus here mixes headings as *unit vectors*
# $(\cos\theta_i, \sin\theta_i)$ with the same linear step and reads them back as angles, so the
# estimates meet at 180°. Mixing wrapped angle *differences* instead looks as natural and fails:
# on the 4-ring, from random initial headings, about a third of the starts settle in "twisted"
# states — neighbours a quarter turn apart, their wrapped differences cancelling — and never
# agree with the leader (measured in the cell below).

# %%
cons = Consensus.build(2, "path", leaders=(), eps=0.25)
est = np.zeros((1, 2, 3)); est[0, :, 2] = np.deg2rad([179.0, -179.0])
for _ in range(50):
    est = cons.step(est)
print("agreed heading (deg):", np.rad2deg(est[0, :, 2]))

# the twisted trap: headings 0, 90, 180, -90 degrees on a ring, perturbed a little (not symmetrically:
# an exactly symmetric twisted start is an equilibrium of any such rule)
cons = Consensus.build(4, "ring", leaders=[0], eps=0.25)
est = np.zeros((1, 4, 3)); est[0, :, 2] = np.deg2rad([0.0, 93.0, 178.0, -88.0])
for _ in range(300):
    est = cons.step(est, np.zeros(3))
print("from a near-twisted start, final headings (deg):", np.round(np.rad2deg(est[0, :, 2]), 3))
assert np.abs(est[0, :, 2]).max() < 1e-2

# the same 1000 random starts, 500 steps: wrapped differences against unit vectors
wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi
start = np.random.default_rng(0).uniform(-np.pi, np.pi, (1000, 4))
th = start.copy()
for _ in range(500):
    diff = wrap(th[:, None, :] - th[:, :, None])               # [b, i, j] = theta_j - theta_i
    th = th + cons.eps * ((cons.A * diff).sum(-1) + cons.gains * wrap(0.0 - th))
est = np.zeros((1000, 4, 3)); est[:, :, 2] = start
for _ in range(500):
    est = cons.step(est, np.zeros(3))
twisted_wrapped = float((np.abs(wrap(th)).max(1) > 1e-2).mean())
twisted_vectors = float((np.abs(est[:, :, 2]).max(1) > 1e-2).mean())
print(f"starts that never agree with the leader: wrapped differences {twisted_wrapped:.0%}, "
      f"unit vectors (Consensus.step) {twisted_vectors:.0%}")
assert twisted_vectors == 0.0 < twisted_wrapped

# %% [markdown]
# > **What the paper does not say.** Which reference, which graph. Figures 3-4 end at
# > $x, y = \pm1.5$: a centre at the origin with $\theta_c = 0$, not the centroid of the starts.
# > This project pins robot 1 to that reference (`EnvConfig.leaders`) on a ring graph
# > (`Scenario.graph`), with every estimate starting at the reference (`initial_estimate`);
# > average consensus (`leaders=()`) and a moving reference (`Scenario.reference_velocity`,
# > fed forward to every robot) are the variations, both tested (`chapters/paper.md`, open
# > decision 6).
# >
# > **In the default task consensus is a no-op.** `EnvConfig.initial_estimate = "reference"`
# > starts every estimate *at* the true, fixed reference, so every difference in the step above
# > is zero and the estimates never move: the targets are $(\pm1.5, \pm1.5)$ from $t = 0$, as
# > the paper's Figs. 3-4 show. Consensus does work only with `initial_estimate="own"` (each
# > robot starts from its own pose), a moving reference, or failing links. The check:

# %%
from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv
for init in ("reference", "own"):
    env = FormationEnv(config=EnvConfig(robot="point", random_headings=False, initial_estimate=init))
    env.reset(np.random.default_rng(0), random_prob=0.0)
    start = env.est.copy()
    for _ in range(5):
        env.step(np.zeros((1, 4, 2)))
    moved = float(np.abs(env.est - start).max())
    print(f"initial_estimate={init!r}: estimates moved by at most {moved:.3f} in 5 steps")
    assert (moved == 0.0) == (init == "reference")

# %% [markdown]
#
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/07_consensus.py`; check with
# `from formation_np.book.exercises import check`. `tests/test_consensus.py` checks the spectral rate
# (`::test_rate_is_tight_for_the_slowest_mode`) and the refusals used above
# (`::test_unreached_component_and_unstable_step_are_rejected`).
# 1. Compute the spectrum of $L + G$ for the 4-ring with robot 1 as the leader by hand. Which
#    mode is slowest, and how fast does it shrink at $\varepsilon = 0.25$?
#    `check("07.1", eigenvalues)`.
#    *Hint:* $(0, 1, 0, -1)$ is an eigenvector; the other three live in the symmetric
#    vectors $(a, b, c, b)$, a 3×3 problem.
# 2. Let the reference move at 0.2 m/s along $x$ with `feedforward=False`
#    (`Consensus.build(..., feedforward=False)`, `step(est, ref, ref_velocity, dt)` with
#    $dt = 0.2$ s): how far does each robot's estimate lag behind at steady state?
#    `check("07.2", lags)` (estimate minus reference, shape (4,), m).
#    *Hint:* at steady state $\tilde s = (I - \varepsilon(L+G))\tilde s - v\,\Delta t\,\mathbf 1$.
# 3. Make the graph switch every step between the halves {1-2, 3-4} and {2-3, 4-1} (the
#    `links` argument of `Consensus.step`). Does consensus with the leader still converge, and
#    by what factor does the error shrink over one period of two steps (the spectral radius of
#    the product of the two step matrices)? `check("07.3", (converges, factor))`. Compare with
#    the fixed ring's factor over two steps, `rate ** 2`.
#    *Hint:* neither half connects everyone to the leader; their union does. A step is
#    $\tilde s \leftarrow (I - \varepsilon(L_{half} + G))\tilde s$ with the half's Laplacian.
