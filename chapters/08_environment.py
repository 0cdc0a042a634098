# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 08 · The environment, the reward, and every choice the paper leaves open (Eq. 16, Table II)
#
# The reward of robot $i$, with $D_i$ the distance to its nearest neighbour (the paper writes
# $L$; here $L$ is the graph Laplacian of chapter 07) and the safe distance $d_i = 0.6$ m:
#
# $$r_i = \begin{cases} -\big(|x_i - x_i^d| + |y_i - y_i^d|\big) & D_i > d_i\\ -10 \text{ and the episode ends} & D_i < d_i\end{cases} \tag{16}$$
#
# `formation_np.world.env.FormationEnv` steps B environments at once (arrays $(B, N, \dots)$):
# actions → accelerations → velocity state → point or unicycle → consensus → Eq. (15) → Eq. (16).
# In formulas, for robot $i$ with action $a_i \in [-1, 1]^2$ (the $a_i = \tanh u_i$ of
# chapter 05, $u_i$ the actor's pre-tanh output, plus exploration noise in training), given in
# the frame of its reference estimate, angle $\theta_{ci}$, the acceleration $\dot q_i$ of
# Eq. (1) is the action scaled and turned into the world frame:
#
# $$\dot q_i = a_{max} R(\theta_{ci})\,\operatorname{clip}(a_i, -1, 1),\qquad
# q_i \leftarrow \operatorname{clip}_{v_{max}}(q_i + \dot q_i \Delta t),$$
#
# then the point moves by $q_i\Delta t$ (chapter 01) or the unicycle is driven by
# $(v, w) = M(\theta_i) q_i$ within (17), (18) (chapter 06); the estimates take one consensus
# step (chapter 07), $p^d_i$ follows from (15), and the reward (16) is computed on the *new*
# positions. An episode ends when any robot collides or after `episode_steps` = 60 steps.

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.config import EnvConfig, field_docs
from formation_np.world.env import FormationEnv

book.show(FormationEnv.step)

# %% [markdown]
# ## The collision rule
# Robots 2 and 4 start 0.49 m apart. With (16) read literally, every episode from the paper's
# start ends at step 1 — nothing can be learned from it:

# %%
rng = np.random.default_rng(0)
for rule in ("literal", "deepening"):
    env = FormationEnv(config=EnvConfig(robot="point", collision_rule=rule, random_headings=False))
    env.reset(rng, random_prob=0.0)
    _, r, term, ended, _ = env.step(np.zeros((1, 4, 2)))
    hit = (np.flatnonzero(r[0] == env.config.collision_reward) + 1).tolist()
    print(f"{rule:>9}: episode ended at step 1? {bool(ended[0])}; robots given the collision reward: {hit}")

# %% [markdown]
# **One reward of (16) by hand.** From the paper's start, with zero actions on the point model,
# nobody moves in the first step. Robot 1 stands at $(-1.83, -1.82)$ and its target is
# $(1.5, 1.5)$, so $r_1 = -(|{-1.83} - 1.5| + |{-1.82} - 1.5|) = -(3.33 + 3.32) = -6.65$. Its
# nearest neighbour, robot 3 at $(-2.01, 2.135)$, is 3.96 m away, far outside $d_i$. The
# environment agrees (rewards are indexed from 0):

# %%
env = FormationEnv(config=EnvConfig(robot="point", random_headings=False))
env.reset(rng, random_prob=0.0)
_, r, _, _, info = env.step(np.zeros((1, 4, 2)))
print(f"r_1 = {r[0, 0]:.2f}; robot 1's nearest neighbour at {info['nearest'][0, 0]:.2f} m")
assert np.isclose(r[0, 0], -(abs(-1.83 - 1.5) + abs(-1.82 - 1.5)))

# %% [markdown]
# > **What the paper does not say.** How (16) treats a start inside the safe distance. The
# > default rule, "deepening", counts a collision only when $D_i < d_i$ *and* $D_i$ shrank since
# > the last step: robots may separate from a close start, but every approach into the safe zone
# > is still punished (`EnvConfig.collision_rule`; `chapters/paper.md`, open decision 4). Only
# > the colliding robots get −10 (`collision_reward`); the episode ends for all. With $D_{i,t}$ robot
# > $i$'s nearest-neighbour distance after step $t$, the rule is
# > $\text{collided}_i = (D_{i,t} < d_i) \wedge (D_{i,t} < D_{i,t-1})$.
#
# A head-on pair triggers it:

# %%
from formation_np.world.scenario import Scenario
sc = Scenario(initial_positions=[[-1.0, 0.0], [1.0, 0.0]], offsets=[[1.0, 0.0], [-1.0, 0.0]])
env = FormationEnv(sc, EnvConfig(robot="point", random_headings=False))
env.reset(rng, random_prob=0.0)
for k in range(20):
    _, r, term, ended, info = env.step(np.array([[[1.0, 0.0], [-1.0, 0.0]]]))
    if ended[0]:
        print(f"collision at step {k + 1}: distance {info['nearest'][0, 0]:.2f} m, rewards {r[0]}")
        break

# %% [markdown]
# ## What a robot observes
# Every vector is expressed in the frame of the robot's reference estimate, so a policy works
# for a shifted or rotated formation (the test suite checks the observations are identical
# under a rigid motion of the whole task). The tables are the docstring of `formation_np.world.observation`,
# the module that computes them; a robot model adds its own entries (`formation_np.world.robots.Entry`):

# %%
import formation_np.world.observation as observation_module
print(observation_module.__doc__[observation_module.__doc__.index("Observation of robot i"):])

# %% [markdown]
# Every planar entry of the table is a fixed combination of the robots' planar states
# $(p, v, q, p^d, c)$ — "$p_j - p_i$" is $+1$ on $p_j$ and $-1$ on $p_i$. `observe()` gathers,
# for every entry, the two states it subtracts (`observation_terms`: O(N²) numbers), for all $B$
# environments at once, then rotates into each robot's frame. Written as a matrix, the same
# combinations are `observation_map` (O(N³) numbers: the product with it was the observation
# until 256-robot worlds needed gigabytes for it). Robot 0's rows for the paper's four robots:

# %%
from formation_np.world.observation import observation_map
obs_map = observation_map(4, "all")
names = [f"{f}{j}" for f in ("p", "v", "q", "pd", "c") for j in range(4)]
print("      " + " ".join(f"{n:>3s}" for n in names))
for k, row in enumerate(obs_map[:9]):
    print(f"e0{k}:  " + " ".join(f"{x:3.0f}" if x else "  ." for x in row))

# %% [markdown]
# ## Every open choice, as a named setting
# `chapters/paper.md` (its last section) lists what the paper leaves open. Each is a field of
# `EnvConfig` or `TrainConfig` with its reason in the docstring:

# %%
for name, doc in field_docs(EnvConfig).items():
    print(f"EnvConfig.{name} = {getattr(EnvConfig(), name)!r}\n    {doc[:160]}{'...' if len(doc) > 160 else ''}")

# %% [markdown]
# | open decision (`chapters/paper.md`) | setting |
# |---|---|
# | 1 time step | `EnvConfig.dt = 0.2` s, `episode_steps = 60` |
# | 2 linearisation input | `EnvConfig.robot`: policy → $a_i$ → $q_i$ → $(v,w) = M(\theta)q_i$ → limits; `a_max`, `w_max` |
# | 3 $\gamma = 0.001$ | `TrainConfig.gamma` (Table I kept; chapter 09 compares) |
# | 4 the 0.49 m start | `EnvConfig.collision_rule = "deepening"` |
# | 5 observations | `EnvConfig.observation = "all"` (or `"paper"`) |
# | 6 the reference | `Scenario.reference` at the origin, `EnvConfig.leaders = (0,)`, `initial_estimate` |
# | 7 the approximators' density | diagonal Gaussian, `TrainConfig.entropy_weight` |
# | 8 noise, sizes, τ, replay, updates | `TrainConfig.noise_*`, `hidden`, `tau`, `buffer_size`, `updates_per_step` |
#
# A random start (training draws one in 75% of resets, `random_start_prob`):

# %%
env = FormationEnv(config=EnvConfig(robot="point"), n_envs=1)
env.reset(np.random.default_rng(3), random_prob=1.0)
fig = plots.formation_diagram(env.scenario.offsets, starts=env.p[0])
print(book.save(fig, "08_random_start.png"))

# %% [markdown]
# ## Plugging in another learner
# Other multi-agent learners (MAPPO, QMIX-style critics, BenchMARL, EPyMARL) speak PettingZoo's
# `ParallelEnv` interface: dicts keyed by agent instead of $(B, N, \dots)$ arrays.
# `formation_np.pettingzoo.parallel_env` wraps one world ($B = 1$) in it without changing a
# number: the observation is the table above (float32), the action $a_i \in [-1, 1]^2$, the
# reward Eq. (16). The end of an episode maps onto PettingZoo's two flags as training treats it:
# `terminations` is `step`'s `terminal` (robot $i$ collided, its target does not bootstrap),
# `truncations` holds for every other robot once the episode ends (at `max_steps`, or by another
# robot's collision: its own state is not terminal), and then `env.agents` is empty. It is
# optional (`pip install -e '.[pettingzoo]'`); a random agent in ten lines:

# %%
try:
    from formation_np.pettingzoo import parallel_env
except ImportError as e:      # pettingzoo is optional: say what to install and go on
    print(e)
else:
    pz_env = parallel_env(max_steps=60)               # the paper's 4 unicycles, 12 s episodes
    rng = np.random.default_rng(0)                    # the random agent's own draws
    for episode in range(3):
        obs, infos = pz_env.reset(seed=episode)       # a start drawn as in training
        total = 0.0
        while pz_env.agents:                          # empty once the episode ends
            actions = {a: rng.uniform(-1, 1, 2) for a in pz_env.agents}
            obs, rewards, terminations, truncations, infos = pz_env.step(actions)
            total += sum(rewards.values())
        print(f"episode {episode}: return {total:.1f}, collision: {any(terminations.values())}")

# %% [markdown]
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/08_environment.py`; check with
# `from formation_np.book.exercises import check`. The test suite answers related questions:
# `tests/test_env.py::test_reward_on_hand_worked_case` and
# `::test_head_on_approach_triggers_collision_and_ends_episode`.
# 1. Write the rewards of robots 2 and 3 after one zero-action step from the paper's start by
#    hand, and check them against `env.step`: `check("08.1", (r2, r3))`. Why does robot 2 not
#    get −10, although its nearest neighbour is only 0.49 m away?
#    *Hint:* the worked example above does robot 1; read the deepening rule.
# 2. Drive the chapter-01 PD controller from the paper's start under each `collision_rule`.
#    At which step does each rule end the episode by a collision (None if it survives 60
#    steps)? `check("08.2", {"literal": k, "deepening": k, "radius": k})`. Which rule would be
#    easiest to learn under, and what would the learned robots then be allowed to do?
#    *Hint:* the PD action is `clip((obs[..., 2:4] - 1.6 * obs[..., 0:2]) / a_max, -1, 1)`;
#    stop at the first step whose `terminal` has a True.
# 3. Write a scenario file for a line of 3 robots whose two end robots must swap places (the
#    middle one stays), and step it with random actions: `check("08.3", path)`.
#    *Hint:* a target is an offset from the reference at the origin, Eq. (15).
