# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 03 · From Q-learning to DQN: Adam, the replay buffer, target networks (Eq. 6)
#
# DQN fits $Q(s, a \mid \theta)$ by regression on a moving target,
#
# $$L(\theta) = \mathbb{E}\big[(Q(s,a\mid\theta) - y)^2\big], \qquad
# y = r + \gamma \max_{a'} \bar Q(s', a'), \tag{6}$$
#
# and three tools make that regression stable. Each is one small module here.
#
# ## 1. Adam
# Kingma & Ba's Algorithm 1: running means of the gradient and of its square, bias-corrected.
# With gradient $g_t$ at step $t$:
#
# $$m_t = \beta_1 m_{t-1} + (1-\beta_1) g_t, \quad v_t = \beta_2 v_{t-1} + (1-\beta_2) g_t^2, \quad
# \hat m_t = \frac{m_t}{1-\beta_1^t}, \quad \hat v_t = \frac{v_t}{1-\beta_2^t}, \quad
# \theta_t = \theta_{t-1} - \alpha \frac{\hat m_t}{\sqrt{\hat v_t} + \epsilon}.$$
#
# Here it is line by line, from the plain reference `formation_np.learners.plain`. The `formation_np.ml.optim.Adam`
# that trains is the *same* algorithm rearranged (it keeps $m/(1-\beta_1)$ and $v/(1-\beta_2)$
# and folds both bias corrections into one scalar, Kingma & Ba's "efficient" form, fewer passes
# over the parameters); `tests/test_plain.py` and `tests/test_optim.py` check that both give the
# same steps and moments.

# %%
import matplotlib.pyplot as plt
import numpy as np

from formation_np.book import chapter as book
from formation_np.learners import plain
from formation_np.ml.nn import MLP, mse
from formation_np.ml.optim import Adam, soft_update
from formation_np.ml.replay import ReplayBuffer

book.show(plain.Adam)

# %% [markdown]
# The first step with a constant gradient $g$ moves every parameter by $-\alpha\,\mathrm{sign}(g)$,
# whatever $|g|$: Adam is scale-free, which is why one learning rate serves networks whose
# gradients differ by orders of magnitude.

# %%
theta = np.zeros(3)
Adam(theta, lr=0.01).step(np.array([1e-3, -5.0, 200.0]))
print(theta)

# %% [markdown]
# Adam against plain gradient descent on the same regression:

# %%
def fit(use_adam, steps, lr=1e-2, betas=(0.9, 0.999)):
    """The loss curve of fitting sin(2x) with Adam (lr, betas) or plain gradient descent (lr 0.05)."""
    net = MLP((1, 32, 32, 1), rng=np.random.default_rng(0), final_init=0.1)
    opt = Adam(net.params, lr, betas=betas)
    xs = np.linspace(-3, 3, 128)[:, None]
    out = []
    for _ in range(steps):
        pred, cache = net.forward(xs)
        loss, d = mse(pred, np.sin(2 * xs))
        net.backward(cache, d)
        if use_adam:
            opt.step(net.grads)
        else:
            net.params -= 0.05 * net.grads
        out.append(loss)
    return out

steps = book.budget(2000, 200)
fig, ax = plt.subplots(figsize=(5, 3.2))
ax.semilogy(fit(False, steps), label="gradient descent, lr 0.05")
ax.semilogy(fit(True, steps), label="Adam, lr 0.01")
ax.set_xlabel("step"); ax.set_ylabel("MSE"); ax.legend(); fig.tight_layout()
print(book.save(fig, "03_adam.png"))

# %% [markdown]
# Adam gets 100x lower than gradient descent, but its curve jumps back up by two orders of
# magnitude every 200-300 steps. Not a bug: near a minimum the gradients shrink, and $v$, a
# running mean of $g^2$ over about $1/(1-\beta_2) = 1000$ steps, shrinks with them, so the step
# $\alpha\,\hat m/\sqrt{\hat v}$ does *not* shrink to zero as plain gradient descent's does.
# Once $v$ has forgotten the last large gradients, a step of about $\alpha$ overshoots the
# narrow direction of the valley; the loss jumps, its large gradients refill $v$, the steps
# shrink, the loss settles — and the cycle repeats. Two predictions of that story, measured:
# a shorter memory ($\beta_2 = 0.99$) spikes more often, and a smaller step ($\alpha = 0.003$)
# does not spike at all (it also settles higher, at the same 2000 steps):

# %%
def spikes(loss):
    """Steps (after the first 150) where the loss is 20x its low of the 30 steps before: the jumps."""
    loss = np.asarray(loss)
    return [k for k in range(150, len(loss) - 1) if loss[k] > 20 * loss[k - 30:k].min()
            and loss[k] >= loss[k - 1] and loss[k] >= loss[k + 1]]


for lr, betas in ((1e-2, (0.9, 0.999)), (1e-2, (0.9, 0.99)), (3e-3, (0.9, 0.999))):
    loss = fit(True, steps, lr, betas)
    print(f"lr {lr}, beta2 {betas[1]}: {len(spikes(loss))} jumps in {steps} steps, final MSE {loss[-1]:.1e}")

# %% [markdown]
# ## 2. The replay buffer
# Consecutive transitions are strongly correlated; a regression on them chases the latest
# episode. A ring buffer keeps the last $C$ transitions, and minibatches are drawn uniformly.
# Here every transition is *joint*: the observations, actions and rewards of all N agents.

# %%
book.show(ReplayBuffer.add)
buf = ReplayBuffer(capacity=5, n_agents=2, obs_dim=1, act_dim=1, dtype=np.float64)
for k in range(7):
    buf.add(np.full((1, 2, 1), k), np.zeros((1, 2, 1)), np.full((1, 2), k), np.zeros((1, 2, 1)), np.zeros((1, 2)))
print("stored rewards after 7 adds to a buffer of 5:", buf.rew[:, 0], "(oldest overwritten)")

# %% [markdown]
# ## 3. Target networks
# The target $y$ uses a slowly moving copy $\bar\theta \leftarrow \tau\theta + (1-\tau)\bar\theta$.
# With $\tau = 0.01$ it follows the live network with a lag of about $1/\tau = 100$ updates:

# %%
live, target, trace = np.array([1.0]), np.array([0.0]), []
for _ in range(500):
    soft_update(target, live, tau=0.01)
    trace.append(target[0])
k = int(np.searchsorted(trace, 1 - np.exp(-1)))
print(f"the target reaches 63% of a step change after {k + 1} updates (1/tau = 100)")
assert 95 <= k + 1 <= 105

# %% [markdown]
# > **What the paper does not say.** Replay size, $\tau$ and the number of updates per step.
# > This project uses the MADDPG defaults $10^6$ and $\tau = 0.01$, and 2 updates after each
# > step of 32 parallel environments (`TrainConfig.buffer_size`, `tau`, `n_envs`,
# > `updates_per_step`).
#
# ## Exercises
# Hints are below; solutions are in `chapters/solutions/03_dqn_tools.py`, run by
# `tests/test_chapters.py`.
# 1. `formation_np.ml.optim.Adam.step` is Algorithm 1 rearranged. Write the algebra that turns
#    $\alpha \hat m_t / (\sqrt{\hat v_t} + \epsilon)$ into its
#    $\alpha_t M_t / (\sqrt{V_t} + \epsilon c_t)$, then check numerically that `optim.Adam` and
#    `plain.Adam` take the same 50 steps on one gradient sequence.
#    *Hint:* put $M = m/(1-\beta_1)$, $V = v/(1-\beta_2)$, $c_t = \sqrt{(1-\beta_2^t)/(1-\beta_2)}$.
# 2. What happens to the replay buffer's sampling when `size < capacity`? Find the line that
#    handles it. *Hint:* `ReplayBuffer.sample` draws indices below what?
# 3. Set $\tau = 1$ (a hard copy every update): what does that do to the stability of Eq. (6)?
#    *Hint:* fit $Q$ to a target computed from the very network being fitted, on
#    $Q(s) = r + \gamma Q(s)$ with $\gamma$ near 1, and watch the iterates.
