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

from formation_np.book import chapter as book
from formation_np.ml.nn import MLP, mse
from formation_np.ml.optim import Adam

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

# %% [markdown]
# ## Many agents: the policy gradient with centralised action-values (9)
# With N agents, agent $i$'s reward depends on everyone's actions. The paper (Sec. III) writes
# agent $i$'s policy gradient as (7) with one change, the action-value takes **all** actions:
#
# $$\nabla_{\theta_i} J(\theta_i) = \mathbb{E}_{s\sim\mu,\ a_i\sim\pi_i}\big[\nabla_{\theta_i} \log \pi_i(a_i\mid s_i)\,
# Q_i^\pi(s, a_1, \dots, a_N)\big] \tag{9}$$
#
# and its deterministic form is (10) of chapter 05, $\nabla_{\theta_i}\mu_i\,\nabla_{a_i}Q_i(s, a_1..a_N)$.
# Why every action? A critic $Q_i(s, a_i)$ of agent $i$'s own action alone averages over what the
# others happened to do while its data were collected; when they change their policies, its
# slope in $a_i$ goes stale. With the others' actions as inputs the slope is right for whatever
# they do. This is the **centralised critic**; the actor $\mu_i(o_i)$ stays local.
#
# By hand: two agents, one shared reward $r = -(a_1 + a_2 - 1)^2$. At $a_1 = 0.2$ with agent 2
# playing $a_2 = 0.5$, the true slope is $\partial r / \partial a_1 = -2(0.2 + 0.5 - 1) = +0.6$:
# push $a_1$ up. Now agent 2 learns and plays $a_2 = 0.9$; the slope is $-2(0.1) = -0.2$: push
# $a_1$ *down*. A critic fitted to the old data without $a_2$ still says $+0.6$:

# %%
rng9 = np.random.default_rng(9)
a1 = rng9.uniform(-1, 1, 2000)
a2_old = 0.5 + 0.1 * rng9.standard_normal(2000)                 # agent 2's old policy, with noise
r = -(a1 + a2_old - 1) ** 2
# decentralised critic Q(a_1): a quadratic in a_1 alone, least squares
own = np.polyfit(a1, r, 2)
# centralised critic Q(a_1, a_2): least squares on the features (a1^2, a2^2, a1 a2, a1, a2, 1)
def feats(x, y):
    return np.stack([x * x, y * y, x * y, x, y, np.ones_like(x)], -1)
joint = np.linalg.lstsq(feats(a1, a2_old), r, rcond=None)[0]
h = 1e-4
for a2_now in (0.5, 0.9):
    true = -2 * (0.2 + a2_now - 1)
    slope_own = (np.polyval(own, 0.2 + h) - np.polyval(own, 0.2 - h)) / (2 * h)
    slope_joint = float((feats(np.array(0.2 + h), np.array(a2_now)) - feats(np.array(0.2 - h), np.array(a2_now))) @ joint) / (2 * h)
    print(f"agent 2 plays {a2_now}: true dQ/da1 {true:+.2f}, critic of a1 alone {slope_own:+.2f}, "
          f"centralised critic {slope_joint:+.2f}")
assert abs(slope_joint - (-0.2)) < 0.05 and slope_own > 0.4     # the critic of a_1 alone has the stale sign

# %% [markdown]
# (The centralised fit is exact here because its quadratic features contain the true reward;
# a network needs the others' actions to vary in its replay data, which their exploration noise
# provides.) Policy *estimation* (chapter 05) then supplies the others' actions at the next
# state, $a'_j$, without knowing their policies.
#
# > **What the paper does not say.** The exploration noise $\mathcal N_t$ of Algorithm 1. This
# > project adds Gaussian noise to the tanh action, its standard deviation decaying linearly
# > from 0.5 to 0.05 over 300,000 transitions (`TrainConfig.noise_start`, `noise_end`,
# > `noise_decay`), and clips the sum to $[-1, 1]$:
# > $a_i = \operatorname{clip}\big(\tanh u_i + \sigma_n \epsilon,\ -1, 1\big)$, $\epsilon \sim \mathcal N(0, I)$,
# > $\sigma_n = 0.5 + \min(1, n / 300000)\,(0.05 - 0.5)$ after $n$ transitions (`TrainConfig.noise`;
# > `chapters/paper.md`, open decision 8).
#
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/04_policy_gradients.py` (its
# function `train_one_step_task` is this chapter's loop with switches); exercises 1-3 are checked
# by `tests/test_exercises.py`, which runs the solutions; check 4 with
# `formation_np.book.exercises.check`. `tests/test_nn.py::test_actor_gradient_through_critic` checks
# the two `backward` calls of (8) against finite differences.
# 1. Remove the exploration noise. Compare the actor's final error with and without it, and say
#    why the critic's slope at $a = \mu(s)$ becomes unreliable.
#    *Hint:* without noise, which actions does the critic ever see for a given $s$?
# 2. Replace the learned critic by the true slope $\partial Q/\partial a = -2(a - \sin 3s)$.
#    Is the actor faster at first? Better at the end?
#    *Hint:* compare the errors after 100, 1000 and 3000 updates; think of what limits an Adam
#    step.
# 3. Write the stochastic gradient (7) for the Gaussian policy $a \sim \mathcal N(w s, \sigma^2)$
#    on the same task and compare its per-sample variance with that of (8) at $w = 0.5$,
#    $\sigma = 0.3$.
#    *Hint:* $\partial \log\pi/\partial w = (a - ws)\,s/\sigma^2$; (8) is $s \cdot \partial Q/\partial a$.
# 4. In the two-agent example, let agent 2 play $a_2 \sim \mathcal N(0.3, 0.2^2)$ and refit the
#    critic of $a_1$ alone on fresh data. What slope does it give at $a_1 = 0.5$? Then explain
#    the number without the fit. `check("04.4", slope)`. Why must such a critic be refitted
#    every time agent 2 changes?
#    *Hint:* reuse the cell's `np.polyfit` on new samples. For the explanation: what does a
#    least-squares fit of $r$ on $a_1$ alone converge to when $a_2$ varies from sample to sample?
