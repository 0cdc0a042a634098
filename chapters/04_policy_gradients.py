# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 04 · Policy gradients, DPG and DDPG (Eqs. 7-8)
#
# For continuous actions, $\max_{a'}$ in (6) is itself an optimisation. Policy methods learn
# the policy directly. The stochastic policy gradient
#
# $$\nabla_\theta J = \mathbb{E}\big[\nabla_\theta \log \pi_\theta(a\mid s)\, Q(s,a)\big] \tag{7}$$
#
# becomes, for a *deterministic* policy $a = \mu_\theta(s)$ (Silver et al. 2014),
#
# $$\nabla_\theta J = \mathbb{E}_{s\sim D}\big[\nabla_\theta \mu_\theta(s)\, \nabla_a Q(s,a)\big|_{a=\mu_\theta(s)}\big]. \tag{8}$$
#
# DDPG is (8) with deep networks, a replay buffer and target networks (chapter 03). The
# actor climbs the critic: back-propagate $-Q$ through the critic to its action input, then
# through the actor. With the hand-written MLP that is two `backward` calls:

# %%
import matplotlib.pyplot as plt
import numpy as np

from formation_np import book
from formation_np.nn import MLP, mse
from formation_np.optim import Adam

rng = np.random.default_rng(0)
# a one-step task: state s in [-1, 1], reward r(s, a) = -(a - sin(3 s))^2, the best action sin(3 s)
actor = MLP((1, 32, 1), rng=rng, output="tanh", final_init=0.1)
critic = MLP((2, 64, 64, 1), rng=rng, final_init=0.1)
opt_a, opt_c = Adam(actor.params, 1e-3), Adam(critic.params, 3e-3)
err = []
for step in range(book.budget(3000, 300)):
    s = rng.uniform(-1, 1, (128, 1))
    a = np.clip(actor(s) + 0.3 * rng.standard_normal((128, 1)), -1, 1)    # explore
    r = -(a - np.sin(3 * s)) ** 2
    # critic: regression of Q(s, a) on r (gamma = 0: a one-step problem), Eq. (6) without max
    q, cache = critic.forward(np.concatenate([s, a], 1))
    _, dq = mse(q, r)
    critic.backward(cache, dq, input_grad=False)
    opt_c.step(critic.grads)
    # actor, Eq. (8): d(-Q(s, mu(s)))/d theta = -dmu/dtheta * dQ/da
    mu, cache_mu = actor.forward(s)
    q, cache_q = critic.forward(np.concatenate([s, mu], 1))
    dx = critic.backward(cache_q, np.full_like(q, -1.0 / len(s)), param_grads=False)
    actor.backward(cache_mu, dx[:, 1:], input_grad=False)
    opt_a.step(actor.grads)
    err.append(float(np.abs(mu - np.sin(3 * s)).mean()))

fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
ax[0].plot(err); ax[0].set_xlabel("update"); ax[0].set_ylabel("mean |mu(s) - a*(s)|")
grid = np.linspace(-1, 1, 100)[:, None]
ax[1].plot(grid, np.sin(3 * grid), "k--", label="best action"); ax[1].plot(grid, actor(grid), label="actor")
ax[1].set_xlabel("s"); ax[1].legend(); fig.tight_layout()
print(book.save(fig, "04_dpg.png"), f"final error {err[-1]:.3f}")
assert err[-1] < err[0]

# %% [markdown]
# The actor never sees the reward: it only follows the critic's slope $\partial Q/\partial a$.
# Where the critic is wrong, the actor is wrong in the same way — which is why the critic's
# learning rate, the exploration noise and the target networks matter so much in practice.
#
# > **What the paper does not say.** The exploration noise $\mathcal N_t$ of Algorithm 1. This
# > project adds Gaussian noise to the tanh action, its standard deviation decaying linearly
# > from 0.5 to 0.05 over 300,000 transitions (`TrainConfig.noise_start`, `noise_end`,
# > `noise_decay`), and clips the sum to $[-1, 1]$.
#
# ## Exercises
# 1. Remove the exploration noise. Why does the critic's slope at $a = \mu(s)$ become unreliable?
# 2. Replace the critic by the true $Q(s,a) = -(a - \sin 3s)^2$: how fast does the actor learn now?
# 3. Write the stochastic gradient (7) for a Gaussian policy with the same task and compare the variance.
