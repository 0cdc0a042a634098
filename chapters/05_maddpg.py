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
# Agent $i$ thus has three kinds of networks, each with a slowly moving target copy: its actor
# $\mu_i$, its critic $Q_i$, and $N - 1$ approximators $\hat\mu_i^j$. Who reads whom in one
# update, and whose output is whose regression target:

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.learners import plain
from formation_np.evaluation import plots
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG

print(book.save(plots.maddpg_data_flow(), "05_data_flow.png"))

# %% [markdown]
# Read it from the top: every network learns from the *same* replayed transitions. The
# approximators fit the other agents' replayed actions (12); the critic regresses on the target
# $y_i$ (13), which only *target* networks compute; the actor climbs the critic's slope (10). The
# live approximators never enter a critic target: only their target copies do.
#
# ## The gradients of (12), derived
# Each approximator is a diagonal Gaussian over the squashed action: its network outputs
# $m$ and $\ell$ ($A$ numbers each), the mean is $\mu = \tanh m$ and the standard deviation
# $\sigma = e^{\ell}$ (with $\ell$ clamped to $[-5, 2]$). For one action component and one sample,
#
# $$\log \mathcal N(a;\mu,\sigma^2) = -\frac{(a-\mu)^2}{2\sigma^2} - \ell - \tfrac12\log 2\pi,
# \qquad H = \ell + \tfrac12\log(2\pi e).$$
#
# With $z = (a - \mu)/\sigma$, so that $(a-\mu)^2/(2\sigma^2) = z^2/2$:
#
# * $\partial \log\mathcal N/\partial\mu = (a - \mu)/\sigma^2 = z/\sigma$;
# * $\partial \log\mathcal N/\partial \ell$: $\sigma^{-2} = e^{-2\ell}$ gives
#   $\partial_\ell\big[-\tfrac12 (a-\mu)^2 e^{-2\ell}\big] = (a-\mu)^2 e^{-2\ell} = z^2$, and
#   $\partial_\ell(-\ell) = -1$: together $z^2 - 1$;
# * $\partial H/\partial \ell = 1$, $\partial H/\partial\mu = 0$ (a Gaussian's entropy does not
#   depend on where it sits);
# * the squashing: $\partial\mu/\partial m = 1 - \tanh^2 m = 1 - \mu^2$.
#
# The loss (12) over a minibatch of $S$ samples, $L = -\frac1S\sum_{n=1}^{S}[\log\mathcal N + \lambda H]$,
# summed over the $A$ components, therefore has the gradients
#
# $$\frac{\partial L}{\partial m} = -\frac1S\,\frac{z}{\sigma}\,(1 - \mu^2),\qquad
# \frac{\partial L}{\partial \ell} = -\frac1S\,\big(z^2 - 1 + \lambda\big)\quad
# (0 \text{ where the clamp is active}),$$
#
# which back-propagation carries into the approximator's weights — the lines `dmean`, `dls` and
# `dout` of `plain.update` below. Read them: a sample far from the mean ($|z| > 1$) pulls $\ell$ up
# (widen), one close to it ($|z| < 1$) pushes $\ell$ down (narrow). Where $\partial L/\partial \ell = 0$,
# $\mathbb E[z^2] = 1 - \lambda$, i.e. $\sigma^2 = \mathbb E[(a-\mu)^2]/(1-\lambda)$: the
# entropy bonus keeps the fitted Gaussian a little wider than the actions' spread. A
# finite-difference check of both formulas, through `formation_np.ml.distributions`:

# %%
from formation_np.ml.distributions import gaussian_entropy, gaussian_log_prob

rng = np.random.default_rng(0)
S, A_, lam = 5, 2, 1e-3
m, ell, a = rng.standard_normal((S, A_)), rng.uniform(-1, 0, (S, A_)), rng.uniform(-1, 1, (S, A_))


def loss12(m, ell):
    return -np.mean(gaussian_log_prob(a, np.tanh(m), ell) + lam * gaussian_entropy(ell))


mu, sigma = np.tanh(m), np.exp(ell)
z = (a - mu) / sigma
dm = -(z / sigma) * (1 - mu * mu) / S                 # the derived gradients
dl = -(z * z - 1 + lam) / S
h = 1e-6
num_m, num_l = np.zeros_like(m), np.zeros_like(ell)
for idx in np.ndindex(m.shape):
    e = np.zeros_like(m); e[idx] = h
    num_m[idx] = (loss12(m + e, ell) - loss12(m - e, ell)) / (2 * h)
    num_l[idx] = (loss12(m, ell + e) - loss12(m, ell - e)) / (2 * h)
print(f"largest difference to finite differences: dL/dm {np.abs(dm - num_m).max():.1e}, "
      f"dL/dl {np.abs(dl - num_l).max():.1e}")
assert np.allclose(dm, num_m, atol=1e-8) and np.allclose(dl, num_l, atol=1e-8)

# %% [markdown]
# ## Eq. (13) as implemented, and the actor's penalty
# The code applies (13) with three more terms, each a setting of `TrainConfig`: the reward is
# scaled by $c$ = `reward_scale` (0.1), a terminal transition ($\delta_i = 1$, robot $i$ collided)
# does not bootstrap, and with `absorbing_collision` a collision is valued as if it lasted for
# ever, $c\,r_i/(1-\gamma)$:
#
# $$y_i = c\,r_i + \gamma\,(1 - \delta_i)\, Q'_i\big(s', a'_1, \dots, a'_N\big)
#   + \delta_i\,\frac{\gamma}{1-\gamma}\, c\, r_i,\qquad
#   a'_i = \tanh \mu'_i(o'_i),\quad a'_j = \tanh m'_j .$$
#
# Here $m'_j$ is the first $A$ outputs of agent $i$'s target approximator of $j$ at $o'_j$: the
# approximator is the Gaussian $\hat\mu'^j_i(\cdot\mid o'_j) = \mathcal N\big(\tanh m'_j,
# \operatorname{diag}(e^{2 \ell'_j})\big)$, its other $A$ outputs $\ell'_j$ the log-std, so $a'_j$ is
# the Gaussian's mean itself (it is already squashed; there is no second tanh).
#
# Notation in this book: $u_i = \mu_i(o_i)$ is actor $i$'s pre-tanh output and
# $a_i = \tanh u_i \in [-1, 1]^A$ its action (chapter 08 turns the action into the
# acceleration $a_{max} R\,a_i$). (10) is taken as the gradient of the loss, with
# $\rho$ = `action_reg` ($10^{-3}$) keeping $\tanh$ unsaturated:
#
# $$L_{\text{actor},i} = -\frac1S \sum_s Q_i(s, a_1, \dots, \tanh u_i, \dots, a_N)
#   + \frac{\rho}{S A} \sum_s \lVert u_i \rVert^2 .$$
#
# Every network's gradient is clipped to norm `grad_clip` (0.5) before its Adam step, and all
# targets move by $\theta' \leftarrow \tau\theta + (1-\tau)\theta'$. The approximators'
# log-std is clamped to $[-5, 2]$ (no gradient outside).
#
# ## The update, line by line
# Here is one whole update from the plain reference `formation_np.learners.plain`: a Python loop over
# the agents, each step one of the equations above. The learner that trains,
# `formation_np.learners.maddpg.MADDPG`, stacks all 4 actors, 4 critics and 12 approximators into three
# networks and has no loop over agents (chapter 11 shows how); `tests/test_plain.py` runs both
# on the same batches for 20 updates and requires the same numbers to $10^{-10}$.

# %%
book.show(plain.update)

# %% [markdown]
# In the stacked learner, approximator number $n = i(N-1) + t$ is agent $i$'s model of agent
# `others[i][t]` (the $t$-th of the agents other than $i$, in order), and `slot[i, j]` says which
# network gives $a'_j$ in critic $i$'s target: below $N$ the target actor $j$, $N + n$ the target
# approximator number $n$.

# %%
rng = np.random.default_rng(0)
agent = MADDPG(4, 16, 2, preset("point"), rng)
print("others:", agent.others.tolist())
print("slot table (rows: critic i, columns: agent j):")
print(agent.slot)

# %% [markdown]
# ## One critic target by hand
# Agent 0, the first transition of a random batch: its own target actor for $a'_0$, its three
# target approximators' means for $a'_1, a'_2, a'_3$, the target critic, then the formula above.

# %%
from formation_np.ml.replay import Batch

S = 4
b = Batch(rng.standard_normal((S, 4, 16)), rng.uniform(-1, 1, (S, 4, 2)), np.array([[-2.0] * 4] * S),
          rng.standard_normal((S, 4, 16)), np.array([[0.0] * 4, [1.0] * 4] * 2))
ref = plain.Agents.from_fast(agent)
o2 = b.next_obs[:1]                                            # s' of transition 0
a2 = [np.tanh(plain.forward(ref.actor_t[0], o2[:, 0])[0])]     # a'_0 = tanh mu'_0(o'_0)
for j in (1, 2, 3):                                            # a'_j = tanh(m'), the Gaussian's mean
    a2.append(np.tanh(plain.forward(ref.approx_t[0][j], o2[:, j])[0][:, :2]))
q2 = plain.forward(ref.critic_t[0], plain.critic_input(agent.config, 0, o2, a2))[0][0, 0]
c, g = agent.config.reward_scale, agent.config.gamma
y_live = c * -2.0 + g * q2                                     # d = 0: bootstraps
y_crash = c * -2.0 + g / (1 - g) * c * -2.0                    # d = 1: absorbing, no Q'
print(f"Q'_0 = {q2:.6f}; y (no collision) = {c} * -2 + {g} * {q2:.6f} = {y_live:.7f}")
print(f"y (collision) = {c} * -2 + {g}/(1 - {g}) * {c} * -2 = {y_crash:.7f}")
y_fast = agent.critic_target(b.next_obs, b.rew, b.done)        # (N, S, 1)
assert np.isclose(y_fast[0, 0, 0], y_live, atol=1e-6) and np.isclose(y_fast[0, 1, 0], y_crash, atol=1e-6)
print("MADDPG.critic_target agrees:", y_fast[0, :2, 0])

# %% [markdown]
# At $\gamma = 0.001$ (Table I) the bootstrap term $\gamma Q'$ is about 0.1 % of the target:
# the critic is almost a one-step reward model, and *which* actions enter $Q'_i$ barely moves
# $y$. So the ablation estimated vs. true target policies (`policy_estimation=False`, chapter
# 09) cannot show what estimation buys at this discount; it can only show that estimation does
# no harm. A longer horizon is needed for that: at the `horizon` preset's γ = 0.9 the bootstrap
# term is most of the target, and chapter 09 shows the ablation there (estimated policies, the
# true ones, and independent critics that see no other agent), with the bootstrapped share of
# each run's target measured (`formation_np.evaluation.ablation.bootstrap_share`).

# %% [markdown]
# ## Algorithm 1, the loop
# The whole of Algorithm 1 is `formation_np.training.loop`: one *vector step* acts in all B environments
# (uniform actions during the warm-up, then the actors plus Gaussian noise), stores the
# transitions, restarts the environments whose episode ended, and updates the learner.
# `formation_np.training.harness.train` runs this same step and adds evaluations, logs and checkpoints;
# `tests/test_loop.py` checks that both end with the same weights, bit for bit.

# %%
from formation_np.training import loop
from formation_np.world.env import FormationEnv
from formation_np.ml.replay import ReplayBuffer

book.show(loop.vector_step)

cfg = preset("smoke").replace(total_transitions=book.budget(4_000, 1_000))
rng = np.random.default_rng(0)
env = FormationEnv(config=cfg.env, n_envs=cfg.n_envs)
learner = MADDPG(env.N, env.obs_dim, env.act_dim, cfg, rng)
buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim)
state = loop.run(learner, env, buf, rng, cfg)
print(f"{state.transitions} transitions, {state.episodes} episodes, {learner.updates} updates; "
      f"last losses: {', '.join(f'{k} {v:.3f}' for k, v in state.last_losses.items())}")

# %% [markdown]
# ## A short training run
# 60,000 transitions of the `point` preset, 15 % of its 400,000 (about a minute on two busy
# cores; in smoke mode a few seconds that learn nothing). **What to expect: not a solved task.**
# In the run made for this text (seed 0) the paper's start reached its targets at the
# evaluation after 30,000 transitions and lost them again; random-start success went 0, 0, 32,
# 0, 26 % and ended at 20 % after 60,000, and the paper start at 0 %. The shipped `point`
# policy's own log (`formation_np/weights/point_evals.csv`) shows the same early stage: 40-68 %
# of random starts between 40,000 and 90,000 transitions, above 80 % only after about 200,000.
# Early policies swing from one evaluation to the next; that is why training keeps the best
# evaluation (chapter 09).

# %%
from formation_np.training.harness import train

cfg = preset("smoke") if book.SMOKE else preset("point").replace(total_transitions=60_000)
res = train(cfg, seed=0, progress=lambda s: None)
rewards = np.array([e["reward"] for e in res.episodes])
print(f"{len(rewards)} episodes in {res.seconds:.1f} s")
for e in res.evals:
    print(f"after {e['transitions']:>6} transitions: paper start {'passes' if e['paper_success'] else 'fails'}, "
          f"random-start success {e['random_success']:.0%}, approx_error {e['approx_error']:.3f}")
fig = plots.learning_curve({"MADDPG + policy estimation": [rewards]}, window=book.budget(100, 10))
print(book.save(fig, "05_learning_curve.png"))

# %% [markdown]
# ## How well do the approximators know the others?
# Every update also measures `approx_error`, the mean $|\hat\mu_i^j(o_j) - \mu_j(o_j)|$ between
# agent $i$'s estimate of agent $j$'s action and $j$'s actual (noise-free) action on the
# batch, in action units of $[-1, 1]$; the periodic evaluations log its last value
# (`evals.csv`). The short run above moves it little (from about 0.65 to 0.45 in the run made
# for this text). The shipped `horizon` run's log covers 1.2 million transitions:

# %%
from formation_np.book.exercises import shipped_evals

hz = shipped_evals("horizon")
t_hz = np.array([int(e["transitions"]) for e in hz])
err_hz = np.array([float(e["approx_error"]) for e in hz])
fig = plots.approx_error_curve(t_hz, err_hz, [float(e["random_success"]) for e in hz], "shipped horizon run")
print(book.save(fig, "05_approx_error.png"))
print(f"approx_error: {err_hz[0]:.2f} at the first evaluation, {err_hz[t_hz <= 300_000][-1]:.2f} after "
      f"300,000 transitions, lowest {err_hz.min():.3f}")
assert err_hz[-10:].mean() < err_hz[:10].mean() / 4

# %% [markdown]
# The estimate improves fastest while the policies themselves change fastest (the first
# 300,000 transitions, where random-start success climbs) and then settles between 0.06 and
# 0.10: a few hundredths of the full action range, the floor of fitting a moving target.
# At the very end the success collapses and the error rises with it: when a policy changes
# abruptly, everyone's model of it is stale for a while, which is exactly the lag the paper's
# estimation must live with.

# %% [markdown]
# > **What the paper does not say.** The density of $\hat\mu_i^j$ and $\lambda$: a diagonal
# > Gaussian over the squashed action, $\lambda = 10^{-3}$ (`TrainConfig.entropy_weight`), the
# > log-std clamped to $[-5, 2]$; the critic target uses the approximators' *means*. Also:
# > the critic sees the joint observation $s = (o_1, \dots, o_N)$; one minibatch serves all
# > agents; gradients are clipped to norm 0.5 per network; rewards are scaled by 0.1.
#
# ## Exercises
# Hints are below; solutions are in `chapters/solutions/05_maddpg.py`, run by
# `tests/test_chapters.py`.
# 1. Give agent 0's target approximator of agent 2 a constant mean output (set its last layer's
#    weights to 0 and its mean biases to $m$) and predict critic 0's target $y_0$ by hand for one
#    transition; check it against `MADDPG.critic_target`. *Hint:* that approximator is number
#    $0\cdot(N-1) + 1 = 1$ of the stack (`others[0] = [1, 2, 3]`); its output's first $A$ columns
#    are the mean, so $a'_2 = \tanh m$; do not forget $c$, $(1 - \delta)$ and the absorbing term.
# 2. Train with `policy_estimation=False` (plain MADDPG). Is the learning curve different? Why,
#    at $\gamma = 0.001$, should you expect little difference? *Hint:* the paragraph above.
# 3. Why must the actor update leave the critic's weights alone? What goes wrong if both move on
#    $-Q$? *Hint:* what is the cheapest way for the critic to make $-Q$ small?
