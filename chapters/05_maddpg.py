# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 05 · MADDPG and estimating the other agents' policies (Sec. III, Algorithm 1, Eqs. 10-13)
#
# With several learners, each agent's world changes as the others learn. MADDPG (Lowe et al.
# 2017) keeps the *policies* local, $a_i = \mu_i(o_i)$, but gives every agent a *centralised
# critic* $Q_i(s, a_1, \dots, a_N)$ that sees everyone's actions, so the others' learning no
# longer looks like noise. The actor of agent $i$ climbs its own critic:
#
# $$\nabla_{\theta_i} J = \mathbb{E}_{s,a\sim D}\big[\nabla_{\theta_i}\mu_i(o_i)\,
# \nabla_{a_i} Q_i(s, a_1, \dots, a_N)\big|_{a_i=\mu_i(o_i)}\big] \tag{10}$$
#
# and the critic regresses on a target built with target networks:
#
# $$L(\theta_i) = \mathbb{E}\big[(Q_i(s, a_1..a_N) - y)^2\big],\quad
# y = r_i + \gamma\, Q'_i(s', a'_1, \dots, a'_N)\big|_{a'_j = \mu'_j(o'_j)}. \tag{11}$$
#
# (11) needs every other agent's *policy* $\mu'_j$. The paper removes that assumption: agent
# $i$ fits its own approximation $\hat\mu_i^j$ of each other agent's policy from the actions it
# has seen, by maximum likelihood with an entropy bonus,
#
# $$L(\hat\mu_i^j) = -\mathbb{E}_{o_j, a_j}\big[\log \hat\mu_i^j(a_j\mid o_j) + \lambda H(\hat\mu_i^j)\big], \tag{12}$$
#
# and uses the (target) approximations in its critic target:
#
# $$\hat y = r_i + \gamma\, Q'_i\big(s', \hat\mu'^1_i(o'_1), \dots, \mu'_i(o'_i), \dots, \hat\mu'^N_i(o'_N)\big). \tag{13}$$
#
# ## The update, piece by piece
# All 4 actors are one stacked network, as are the 4 critics and the 12 approximators, so each
# piece below is one batched forward and backward — no loop over agents. The `has_ones=True`
# arguments are chapter 02's bias trick: a network's input carries a column of ones, and the
# update adds it to the observations once (`_with_ones`) rather than in every forward pass.

# %%
import numpy as np

from formation_np import book, plots
from formation_np.maddpg import MADDPG

book.show(MADDPG.update)

# %% [markdown]
# **Eq. (12)**: the approximators are diagonal Gaussians $\mathcal N(\tanh m, e^{2\ell})$ over the
# other agent's replayed (noisy, squashed) action; the gradients of the log-density and the
# entropy come from `formation_np.distributions`.

# %%
book.show(MADDPG.approx_loss)

# %% [markdown]
# **Eq. (13)**: `slot[i, j]` says which network supplies $a'_j$ in critic $i$'s target: agent $i$'s
# own target actor when $j = i$, else its target approximator of $j$ (or, for the plain-MADDPG
# ablation, $j$'s true target actor).

# %%
book.show(MADDPG.critic_target)
rng = np.random.default_rng(0)
from formation_np.config import preset
agent = MADDPG(4, 16, 2, preset("point"), rng)
print("slot table (rows: critic i, columns: agent j; < 4 = a target actor, >= 4 = an approximator):")
print(agent.slot)

# %% [markdown]
# **Eq. (10)**: agent $i$'s action is replaced by $\tanh(\mu_i(o_i))$ in *its own* critic's input,
# the others' come from the replay sample; $-Q_i$ is back-propagated through the critic (whose
# weights stay) into the actor.

# %%
book.show(MADDPG.actor_loss)

# %% [markdown]
# ## A short training run
# In smoke mode this is a few seconds and learns nothing much; the full budget of chapter 09
# (`python -m formation_np.train`) learns the crossing in a few minutes.

# %%
from formation_np.train import train

cfg = preset("smoke") if book.SMOKE else preset("point").replace(total_transitions=60_000)
res = train(cfg, seed=0, progress=lambda s: None)
rewards = np.array([e["reward"] for e in res.episodes])
print(f"{len(rewards)} episodes in {res.seconds:.1f} s; last evaluation: {res.evals[-1]}")
fig = plots.learning_curve({"MADDPG + policy estimation": [rewards]}, window=book.budget(100, 10))
print(book.save(fig, "05_learning_curve.png"))

# %% [markdown]
# > **What the paper does not say.** The density of $\hat\mu_i^j$ and $\lambda$: a diagonal
# > Gaussian over the squashed action, $\lambda = 10^{-3}$ (`TrainConfig.entropy_weight`), the
# > log-std clamped to $[-5, 2]$; the critic target uses the approximators' *means*. Also:
# > the critic sees the joint observation $s = (o_1, \dots, o_N)$; one minibatch serves all
# > agents; gradients are clipped to norm 0.5 per network; rewards are scaled by 0.1.
#
# ## Exercises
# 1. Give one target approximator a constant output and predict $\hat y$ by hand; check with `critic_target`.
# 2. Train with `policy_estimation=False` (plain MADDPG). Is the learning curve different? (Chapter 09 measures it.)
# 3. Why must the actor update leave the critic's weights alone? What goes wrong if both move on $-Q$?
