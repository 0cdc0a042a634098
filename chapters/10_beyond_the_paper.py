# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 10 · Beyond the paper: is learning worth it?
#
# The paper compares its learned controller with nothing. This chapter puts it next to two
# classical controllers on the *same* world, observation and metrics (`formation_np.evaluation.baselines`):
#
# * **PD + artificial potentials** — the rule-based approach the paper cites,
#
#   $$a_i = k_p e_i - k_d q_i + \sum_{j:\ d_{ij} < d_0} k_r \Big(\frac1{d_{ij}} - \frac1{d_0}\Big)\frac{1}{d_{ij}^2}\,\hat n_{ij},
#   \qquad \hat n_{ij} = \frac{p_i - p_j}{d_{ij}},\quad d_{ij} = \lVert p_i - p_j\rVert,$$
#
#   with $e_i = p^d_i - p_i$ the error to the target of (15) and $\hat n_{ij}$ the unit vector
#   from robot $j$ to robot $i$ (so the push is *away* from $j$). Only robots closer than the
#   influence distance $d_0$ push; the term is zero at $d_{ij} = d_0$ and grows without bound as
#   $d_{ij} \to 0$. Defaults (`baselines.pd_potential`): $k_p = 1$, $k_d = 1.6$, $k_r = 0.6$,
#   $d_0 = 1$ m; the sum is divided by $a_{max}$ and clipped to $[-1, 1]$ like any action. By
#   hand, a robot at rest on its target with one neighbour 0.5 m to its left: the push is
#   $0.6\,(2 - 1)/0.25 = 2.4$ m/s² to the right, i.e. the action $(0.8, 0)$ at $a_{max} = 3$;
#   at 1.2 m nothing pushes.
# * **ORCA** (reciprocal velocity obstacles) — each robot takes the velocity closest to its
#   preferred one among those that avoid every neighbour for a time horizon, each taking half the
#   avoidance.
#
# The full study (`python -m formation_np.study`, tables in `figures/study.md`) also varies
# sensing and actuation noise, moves the reference, breaks communication links, and changes N
# and the shape. Here is a small version you can run in seconds.

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.evaluation.baselines import orca, pd_potential
from formation_np.evaluation.rollouts import (load_policy, metrics, random_starts, rollout,
                                              shipped_checkpoint)
from formation_np.world.scenario import paper_scenario
from formation_np.evaluation.conditions import with_noise

book.show(orca)
from formation_np.config import EnvConfig
from formation_np.world.observation import observation_slices
point_cfg = EnvConfig(robot="point", random_headings=False)
sl = observation_slices(4, "all", "point")
for gap in (0.5, 1.2):
    obs = np.zeros((1, 4, 4 + 4 * 3))
    obs[0, 0, sl["rel_pos"]] = [-gap, 0.0, 5.0, 5.0, 5.0, -5.0]     # robot 2 to the left, the others far
    action = pd_potential(point_cfg)(obs)
    print(f"neighbour {gap} m to the left: action {action[0, 0]}")
    assert np.allclose(action[0, 0], [0.8 if gap < 1 else 0.0, 0.0])
    # robots 2-4's rows are all zeros (every neighbour at distance 0): no direction to push
    # along, so no push, and no NaN (tests/test_baselines.py)
    assert np.allclose(action[0, 1:], 0.0)
learned, cfg, _ = load_policy(shipped_checkpoint("unicycle"))
sc = paper_scenario()
k = book.budget(100, 10)
p, th = random_starts(np.random.default_rng(0), k, sc, cfg.env)
results = {}
for name, pol in {"learned": learned, "pd_potential": pd_potential(cfg.env), "orca": orca(cfg.env)}.items():
    m = metrics(rollout(pol, sc, cfg.env, 200, p, th))
    results[name] = m
    print(f"{name:>13}: success {m['success_rate']:.0%}, collisions {m['collision_rate']:.0%}, "
          f"closest pair {m['min_pair_distance']:.2f} m, settling {m['settling_time_mean']} s")

# %% [markdown]
# ## Noise
# The learned policy never saw noise in training. Add Gaussian noise to every position a robot
# observes:

# %%
import matplotlib.pyplot as plt

sigmas = (0.0, 0.02, 0.05)
fig, ax = plt.subplots(figsize=(5, 3.5))
for name, make in {"learned": lambda: learned, "pd_potential": lambda: pd_potential(cfg.env), "orca": lambda: orca(cfg.env)}.items():
    rates = [metrics(rollout(with_noise(make(), 4, "unicycle", np.random.default_rng(1), s), sc, cfg.env, 200, p, th))["success_rate"]
             for s in sigmas]
    ax.plot(sigmas, rates, "o-", label=name)
ax.set(xlabel="sensing noise sigma (m)", ylabel="success rate"); ax.legend(); ax.grid(alpha=0.3)
fig.tight_layout()
print(book.save(fig, "10_noise.png"))

# %% [markdown]
# ## ORCA's one weakness here: perfect symmetry
# Two point robots swapping places exactly head on stop facing each other — safe, but stuck.
# The slightest asymmetry resolves it: on the unicycle even float rounding in the heading does.

# %%
from formation_np.config import EnvConfig
from formation_np.world.scenario import Scenario
swap = Scenario(initial_positions=[[-2.0, 0.0], [2.0, 0.0]], offsets=[[2.0, 0.0], [-2.0, 0.0]], initial_headings=[0.0, np.pi])
env_cfg = EnvConfig(robot="point", random_headings=False)
ro = rollout(orca(env_cfg), swap, env_cfg, 200)
print("head-on swap with ORCA (point model): final error", round(metrics(ro)["final_error_max"], 2), "m")
print(book.save(plots.trajectories(ro, title="ORCA, exactly head on"), "10_deadlock.png"))

# %% [markdown]
# ## Parts that plug in
# Rewards, robot models and classical controllers are each one registry, a dict from a name to
# the implementation: `formation_np.world.rewards.REWARDS`, `formation_np.world.robots.ROBOTS` and
# `formation_np.evaluation.baselines.CONTROLLERS`. `EnvConfig(reward=..., robot=...)` checks names against
# them, so adding one is adding an entry. Here a reward that also charges the effort, and a
# controller that only steers to its target (the PD law above without the repulsion), run
# together from the paper's start (`tests/test_plugins.py` does the same). It arrives, but
# without the repulsion two robots pass a few centimetres apart (the closest pair printed
# below): what `pd_potential`'s potential term is for.

# %%
from formation_np.evaluation.baselines import CONTROLLERS
from formation_np.world.rewards import REWARDS


def effort(env, action, q_old, error):          # Eq. (16) plus an effort cost
    return -error - 0.5 * (action * action).sum(-1)


def pd_only(config, kp=1.0, kd=1.6):            # a_i = kp e_i - kd q_i, in units of a_max
    def policy(obs):                            # obs (B, N, O) -> actions (B, N, 2)
        sl = observation_slices(obs.shape[1], "all", config.robot)
        a = kp * obs[..., sl["error"]] - kd * obs[..., sl["q"]]
        return np.clip(a / config.a_max, -1.0, 1.0)
    return policy


REWARDS["effort"], CONTROLLERS["pd_only"] = effort, pd_only
plug_cfg = EnvConfig(robot="point", reward="effort", random_headings=False)
ro = rollout(CONTROLLERS["pd_only"](plug_cfg), paper_scenario(), plug_cfg, 200)
m = metrics(ro)
print(f"pd_only: final error {m['final_error_max']:.3f} m, closest pair {m['min_pair_distance']:.2f} m, "
      f"return with the effort reward {ro.reward.sum(0).mean():.1f}")

# %% [markdown]
# > **What the paper does not say.** Whether learning beats the classical answer. On this task,
# > measured here, it does not: ORCA reaches the formation from every random start we tried, on
# > both robot models, without any training, and degrades least under noise. The learned policy
# > is competitive (about 95 % of random starts) and handles the turn-rate limit without being
# > told about it — but a textbook should say plainly that a well-chosen classical controller
# > wins this benchmark. Where learning could pay off is where no model is at hand: unknown
# > dynamics, rewards that are hard to write as a velocity preference, or other agents that are
# > not reciprocal.
#
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/10_beyond_the_paper.py`, checked by
# `tests/test_exercises.py` (which runs them). `tests/test_baselines.py` checks both classical
# controllers (`::test_orca_keeps_head_on_pair_apart`: ORCA keeps a head-on pair apart).
# 1. Break ORCA's symmetry deadlock with a small bias (e.g. every robot prefers passing on the
#    right) and show that the exact head-on swap above then ends in formation.
#    *Hint:* wrap the policy: turn the error $e_i$ in the observation a little clockwise
#    before ORCA reads it (`observation_slices` gives its place).
# 2. Make robot 1 non-cooperative: it drives by the chapter-01 PD law and ignores the others,
#    while robots 2-4 run each controller. Which controller copes best on the same random
#    starts?
#    *Hint:* a policy is any function `obs (B, N, O) -> action (B, N, 2)`: call the
#    controller, then overwrite column 0 of its action.
# 3. Add *actuation* noise instead of sensing noise (`with_noise(..., act=sigma)`, sigma in
#    units of $a_{max}$) at sigma = 0, 0.1, 0.3. Which controller degrades most, and why might
#    it?
#    *Hint:* reuse the noise cell above with `act=` in place of the sensing argument.
