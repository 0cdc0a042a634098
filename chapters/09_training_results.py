# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 09 · Training and results (Table I, Figs. 2-7)
#
# Table I of the paper: actor learning rate $10^{-4}$, critic $10^{-5}$, batch 130,
# $\gamma = 0.001$, 60 steps an episode. The `paper` preset is that table verbatim; the
# `unicycle` and `point` presets are what this project measured to learn in minutes:

# %%
import json
from pathlib import Path

import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.config import PRESETS, TrainConfig
from formation_np.evaluation.rollouts import (EVAL_SECONDS, load_policy, metrics, random_starts,
                                              rollout, shipped_checkpoint)
from formation_np.reproduce import shipped_log
from formation_np.training.harness import episode_rewards
from formation_np.world.scenario import paper_scenario

keys = ("actor_lr", "critic_lr", "batch_size", "gamma", "n_envs", "updates_per_step", "total_transitions")
print(f"{'preset':>9} " + " ".join(f"{k:>17}" for k in keys))
for name in ("paper", "point", "unicycle"):
    print(f"{name:>9} " + " ".join(f"{getattr(PRESETS[name], k)!s:>17}" for k in keys))

# %% [markdown]
# Train from scratch with `python -m formation_np.train --preset unicycle` (a progress line
# every 5 s; `OPENBLAS_NUM_THREADS=1` is faster on 2 cores). Here we use the shipped policy.
#
# ## Figs. 3-7 from the shipped weights

# %%
policy, cfg, meta = load_policy(shipped_checkpoint("unicycle"))
sc = paper_scenario()
ro = rollout(policy, sc, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)))
m = metrics(ro)
print({k: round(v, 3) if isinstance(v, float) else v for k, v in m.items()})
for q in ("x", "y", "vx", "vy"):
    print(book.save(plots.time_series(ro, q), f"09_{q}.png"))
print(book.save(plots.trajectories(ro), "09_trajectories.png"))

# %% [markdown]
# ## Fig. 2: the learning curve of the shipped run
# **What the "episode reward" is.** Training (`formation_np.train`) logs one number per
# finished episode in `episodes.csv`: the sum, over the steps of that episode, of the mean of
# the four robots' rewards (16),
#
# $$R_{ep} = \sum_{t=1}^{T_{ep}} \frac1N \sum_{i=1}^N r_i^t, \qquad T_{ep} \le 60,$$
#
# undiscounted, with the raw rewards of (16) (not the critic's scaled ones). A 60-step episode
# that stands still at the paper's start scores $60 \cdot (-6.161) = -369.7$ (the four robots'
# L1 errors average 6.161 m); one that ends in a collision after a few steps scores only those
# few steps. The stand-still episode, stepped:

# %%
from formation_np.world.env import FormationEnv

still = FormationEnv(config=cfg.env)
still.reset(np.random.default_rng(0), random_prob=0.0)
R_still = sum(float(still.step(np.zeros((1, 4, 2)))[1][0].mean()) for _ in range(cfg.env.episode_steps))
print(f"standing still for {cfg.env.episode_steps} steps from the paper's start: R_ep = {R_still:.1f}")
assert abs(R_still - (-369.675)) < 1e-6

# %%
import csv

import matplotlib.pyplot as plt

log = shipped_log("unicycle")
rewards = episode_rewards(log)
with open(log) as f:
    ep_rows = list(csv.DictReader(f))
collided = np.array([int(r["collided"]) for r in ep_rows])
ep_transitions = np.array([int(r["transitions"]) for r in ep_rows])
n_first = int((ep_transitions == ep_transitions[0]).sum())
print(f"the first {n_first} episodes all end at the first vector step, {collided[:n_first].mean():.0%} "
      f"in a collision, mean reward {rewards[:n_first].mean():.1f}")
early = slice(0, 400)
print(f"first 400 episodes: median reward {np.median(rewards[early][collided[early] == 1]):.0f} if it ended in a "
      f"collision, {np.median(rewards[early][collided[early] == 0]):.0f} if it ran to 60 steps")
print(book.save(plots.learning_curve({"unicycle preset": [rewards]}, window=200), "09_learning_curve.png"))

# %% [markdown]
# The paper's curve climbs from about −250 to near 0 over 5000 episodes. Ours first **falls**:
# the first episodes to finish are the ones that collide within a few steps (random actions
# during the warm-up, random starts), and they score little because they are short; the
# trailing mean sinks as the full-length random episodes (about −300) arrive. Then it climbs
# within ~600 episodes as the robots learn to cross, and stays near −55 to −60. It does not
# climb further because most of the L1 error is paid *on the way* across the arena, which no
# policy can avoid, and because every collision that training removes makes an episode longer,
# hence more negative. So the reward curve is an honest sum but a poor progress bar. What a
# reader wants is the periodic deterministic evaluation (`evals.csv`, written every
# `eval_every` = 10,000 transitions): the success rate on 50 fixed random starts, and whether
# the paper's start passes the strict criterion (every robot within 0.1 m, no pair below 0.4 m):

# %%
evals_csv = log.with_name("unicycle_evals.csv")
with open(evals_csv) as f:
    ev = list(csv.DictReader(f))
ev_t = np.array([int(e["transitions"]) for e in ev])
random_success = np.array([float(e["random_success"]) for e in ev])
paper_strict = np.array([float(e["paper_strict"]) for e in ev])
fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(6.5, 5.5), sharex=True)
ax0.plot(ep_transitions, plots.moving_average(rewards, 200))
ax0.set_ylabel("episode reward\n(mean of 200)"); ax0.grid(alpha=0.3)
ax1.plot(ev_t, random_success, "o-", ms=3, label="success on 50 random starts")
ax1.step(ev_t, paper_strict, where="mid", color="k", alpha=0.6, label="paper start passes (strict)")
ax1.set_xlabel("transitions"); ax1.set_ylabel("evaluation"); ax1.set_ylim(-0.05, 1.05)
ax1.grid(alpha=0.3); ax1.legend(fontsize=8, loc="lower right")
fig.tight_layout()
print(book.save(fig, "09_learning_curve_with_evals.png"))
first = int(ev_t[np.argmax(paper_strict > 0)])
print(f"first strict pass from the paper start after {first} transitions; "
      f"{paper_strict[ev_t >= first].mean():.0%} of the evaluations from then on pass; "
      f"best random-start success {random_success.max():.0%}")
assert paper_strict.max() == 1.0

# %% [markdown]
# ## Random starts and a shifted, rotated formation

# %%
k = book.budget(100, 10)
p, th = random_starts(np.random.default_rng(0), k, sc, cfg.env)
rnd = metrics(rollout(policy, sc, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)), p, th))
print(f"{k} random starts: success {rnd['success_rate']:.0%}, collision rate {rnd['collision_rate']:.0%}, "
      f"final error mean {rnd['final_error_mean']:.3f} m")
x, y, t = 1.0, -0.5, 0.6
R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
moved = sc.with_reference([x, y, t])
sh = metrics(rollout(policy, moved, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)),
                     sc.initial_positions[None] @ R.T + [x, y], sc.initial_headings[None] + t))
print(f"shifted by ({x}, {y}) m, turned {t} rad: final error max {sh['final_error_max']:.3f} m, "
      f"min pair {sh['min_pair_distance']:.2f} m")

# %% [markdown]
# ## γ = 0.001, Table I's rates, and the ablation
# Measured runs are summarised in `figures/README.md` and `figures/study.md` with the commands
# that made them. In short: **γ = 0.001 works** because the reward (16) is computed on the next
# state, so a nearly myopic critic is a one-step look-ahead of the very quantity to minimise,
# including the −10 a step would cause; a standard γ must learn a long-horizon value from a
# sparse collision signal (what longer horizons did here: `chapters/paper.md`, open decision 3).
#
# **Why the ablation at γ = 0.001 cannot show what estimation buys.** The critic target is
# $y_i = c\,r_i + \gamma(1 - \delta_i)\,Q'_i(s', a')$ (plus the absorbing term of chapter 05), and the other robots' policies, true or
# estimated, enter it *only* through $a'$ inside the bootstrap term. Where the reward changes
# slowly, $Q' \approx c\,r/(1-\gamma)$, so the bootstrap term is a fraction $\gamma$ of $y$:

# %%
c, r = PRESETS["unicycle"].reward_scale, -6.0            # a typical step's reward of (16)
for gamma in (0.001, 0.9, 0.95):
    q_next = c * r / (1 - gamma)                          # the fixed point of y = c r + gamma Q'
    y = c * r + gamma * q_next
    print(f"gamma = {gamma}: bootstrap term {gamma * q_next:.4f} of the target {y:.4f} "
          f"({gamma * q_next / y:.1%})")
    assert np.isclose(gamma * q_next / y, gamma)

# %% [markdown]
# At the paper's γ the bootstrap term is about 0.1 % of the target: replacing the estimated
# policies by the true ones moves $y$ by about $10^{-5}$ (relative), measured here. **So the
# ablation below, run at γ = 0.001, cannot show what policy estimation buys**: whatever
# difference its two arms show cannot come from the targets' use of the estimates. It is shown
# because it is the paper's setting, not as evidence for the paper's claim.
#
# The ablation at the paper's discount — estimated against true policies in (13), the `point`
# preset, three seeds an arm — is kept in `figures/ablation_gamma0.001.json`
# (`python -m formation_np.ablation --preset point --transitions 300000`):

# %%
import formation_np

FIGURES = Path(formation_np.__file__).resolve().parent.parent / "figures"   # from any working directory
ablation = FIGURES / "ablation_gamma0.001.json"
if ablation.exists():
    data = json.loads(ablation.read_text())
    print("made by:", data["command"])
    for variant, runs in data["runs"].items():
        first = [r["first_success_transitions"] for r in runs]
        best = [r["best_random_success"] for r in runs]
        strict = [round(r["strict_fraction_of_evals"], 2) for r in runs]
        print(f"{variant:>9} policies: first paper-start success after {first} transitions; "
              f"best random-start success {best}; share of evaluations passing strict {strict}")
else:
    print(f"{ablation} not found (an installed copy without the repository's figures/; "
          "run python -m formation_np.ablation)")
from math import comb
print(f"chance that 3 runs of one arm all beat the 3 of the other when the arms do not differ: 1 in {comb(6, 3) // 2}")

# %% [markdown]
# **Reading it.** The best random-start success is higher for every estimated run (0.90-0.94)
# than for every true-policy run (0.82-0.86). That looks like an effect, and it cannot be the
# one the paper claims: the targets of the two arms differ by ~$10^{-5}$. What else it can be:
#
# * *chance*: if the arms did not differ, all three runs of one arm would beat all three of the
#   other in 2 of the $inom{6}{3} = 20$ equally likely orders, one time in ten (either arm
#   on top), and "best of 30 evaluations" is the noisiest summary of a run;
# * *a different run, not a different method*: training is chaotic (a change in the fifth digit
#   of one update sends two runs apart within a few thousand updates), so the two arms with the
#   same seed are two unrelated samples after the first update;
# * the other columns do not line up with it: the true-policy arm reaches its first success as
#   early or earlier (50-80k against 50-90k transitions), and the share of evaluations that pass
#   the strict test is 0.47-0.73 against 0.07-0.83, overlapping.
#
# Telling a real 8-point difference from these would need many more seeds an arm; at γ = 0.001
# it would still not be a difference in what (13) computes. The horizon ablation below is the
# test that can.

# %% [markdown]
# ## A learner that looks ahead: the `horizon` preset
# The γ = 0.001 policy reaches its targets but never comes to rest: its critic sees one step
# ahead, and one step of the L1 error (16) is best closed at full acceleration, so near the
# target it switches from +a_max to −a_max and back. The `horizon` preset learns at γ = 0.9
# (about 10 steps, 2 s, of look-ahead). Four changes from the `unicycle` preset (which keeps
# Table I's γ = 0.001) make that learn (`figures/horizon.md` has the A/B run behind each):
#
# - **a progress reward**: $r_i = k_p(\lVert e_{i,t}\rVert_1 - \lVert e_{i,t+1}\rVert_1)
#   - k_e\lVert e_{i,t+1}\rVert_1 - k_a\lVert a_i\rVert^2 - k_q\lVert \Delta q_i/(a_{max}\Delta t)\rVert^2$
#   with $k_p = 5$, $k_e = 0.5$, $k_a = 0.05$, $k_q = 0.5$ (−10 on a collision, as in (16)). With
#   (16)'s negative reward at every step, a long horizon makes an early end *attractive*;
#   the progress term pays for distance closed instead;
# - **collisions that do not end the episode** (the −10 stays), for the same reason;
# - **a velocity set-point action**: $q^{set}_i = v_{max} a_i$, reached through the same
#   acceleration-limited Eq. (1), so "stop" is the output 0; the $k_q$ term prices every change
#   of set-point, which is what brings the robots to rest;
# - **close-pair starts**: a quarter of the random training starts put one pair 0.45-0.6 m
#   apart, as robots 2 and 4 are at the paper's start, in any orientation.
#
# The two shipped unicycle policies from the paper's start, side by side:

# %%
import matplotlib.pyplot as plt

fig, axes = plt.subplots(1, 2, figsize=(11, 3.5), sharey=True)
for ax, name in zip(axes, ("unicycle", "horizon")):
    pol, cfg_p, _ = load_policy(shipped_checkpoint(name))
    ro_p = rollout(pol, sc, cfg_p.env, int(round(EVAL_SECONDS / cfg_p.env.dt)))
    m_p = metrics(ro_p)
    t = np.arange(ro_p.p.shape[0]) * ro_p.dt
    ax.plot(t, np.linalg.norm(ro_p.vel[:, 0], axis=-1), lw=1)
    ax.set(title=f"{name} (gamma = {cfg_p.gamma}): speed of each robot", xlabel="time (s)")
    ax.grid(alpha=0.3)
    print(f"{name:>9}: final error {m_p['final_error_max']:.3f} m, closest pair {m_p['min_pair_distance']:.3f} m, "
          f"speed RMS in the second half {m_p['steady_speed_rms']:.4f} m/s, action sign flips "
          f"{m_p['action_sign_flip_rate']:.0%}, path / straight line {m_p['path_length_ratio']:.2f}")
axes[0].set_ylabel("speed (m/s)")
fig.tight_layout()
print(book.save(fig, "09_horizon_vs_paper_recipe.png"))

# %% [markdown]
# **Where estimation can matter.** At γ = 0.9 the bootstrap term is most of the critic target,
# so the other agents' policies — estimated by (12) or known — do enter it. The ablation at the
# `horizon` preset (`python -m formation_np.ablation --preset horizon --transitions 1200000`)
# trains three arms, three seeds each: the estimated policies of (13); the others' true target
# policies (plain MADDPG); and no knowledge of the others at all (independent DDPG: critic $i$
# sees only $o_i$ and $a_i$). For each run it also measures, on transitions of its final
# policy, the share of the target that is bootstrapped and how far replacing the estimates by
# the true policies moves the target:

# %%
ablation = FIGURES / "ablation.json"
if not ablation.exists():
    print(f"{ablation} not found (an installed copy without the repository's figures/)")
else:
    data = json.loads(ablation.read_text())
    print("made by:", data["command"])
    for variant, runs in data["runs"].items():
        share = [r.get("bootstrap_share") for r in runs]
        shift = [r.get("estimation_shift") for r in runs]
        best = [r["best_random_success"] for r in runs]
        fmt = lambda xs: "[" + ", ".join("—" if x is None else f"{x:.3f}" for x in xs) + "]"
        print(f"{variant:>11}: bootstrap share {fmt(share)}, estimation shift {fmt(shift)}, "
              f"best random-start success {best}")

# %% [markdown]
# **What it shows** (measured; `figures/horizon.md` has every run's numbers on unseen starts):
# about 80 % of each critic target is bootstrapped, and the estimates move it by about 3 % —
# yet the three arms learn equally fast and all reach 96-100 % of random starts, calm. Even
# critics that see nothing of the other robots do as well. On this task, where every robot
# already observes the others' relative positions and velocities and all four solve the same
# symmetric problem, neither estimating nor knowing the others' policies buys anything
# measurable; estimation costs nothing either. **What it cannot show:** three seeds an arm
# resolve differences of about 5 points of success, not 1-2; and a task in which robots must
# coordinate on something they cannot observe would be the real test of the paper's claim.
#
# > **What the paper does not say.** How long training takes and which checkpoint to keep. The
# > paper reports 500,000 episodes; here a few hundred thousand transitions (a few thousand
# > episodes of 32 parallel environments) suffice. A policy's quality swings from one
# > evaluation to the next, so training keeps the best of its periodic deterministic
# > evaluations (`best.npz`), not the last weights.
#
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/09_training_results.py`; check
# with `from formation_np.book.exercises import check`; exercise 3 is checked by
# `tests/test_exercises.py`. `tests/test_shipped.py` checks the shipped policy's numbers quoted
# in this chapter.
# 1. The cell above read the unicycle run's log. Do the same for the `horizon` run,
#    `formation_np/weights/horizon_evals.csv`: after how many transitions did the paper's start
#    first pass the strict criterion, and what fraction of the *later* evaluations still passed?
#    `check("09.1", (transitions, fraction))`. What does that say about keeping the last
#    weights? (Going further, a few minutes of CPU: train the `paper` preset,
#    `python -m formation_np.train --preset paper`, and compare its curve with Fig. 2.)
#    *Hint:* the column `paper_strict` is 1.0 when it passed; "later" means strictly after the
#    first pass (the cell above counts the first pass too).
# 2. The bootstrap share above says how much of *one* target is look-ahead. How far does the
#    critic look? A reward $k$ steps ahead enters the return with weight $\gamma^k$: give the
#    first $k$ at which $\gamma^k < 1\,\%$, at $\gamma = 0.001$, $0.9$ and $0.95$, and compare
#    each with the 60-step episode. `check("09.2", (k_0001, k_09, k_095))`. (Going further:
#    train with `--set gamma=0.95`; where do the robots stop, and why? `chapters/paper.md`,
#    open decision 3, says what this project measured.)
#    *Hint:* solve $\gamma^k < 0.01$ for $k$ with logarithms; $1/(1-\gamma)$, the "about 10 steps"
#    of the `horizon` preset, is a different (the mean) measure of the same horizon.
# 3. Evaluate the shipped policy on 300 random starts
#    (`python -m formation_np.evaluate --scenario random --episodes 300 --json`, or `rollout` as
#    above). Sort the failures into collisions (a pair below 0.4 m) and robots that stopped
#    short (more than 0.1 m off at the end). Which kind dominates?
#    *Hint:* `formation_np.world.env.pair_distances(ro.p)` and `ro.desired[-1]`.
