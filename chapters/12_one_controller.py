# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 12 · One learned controller for any formation
#
# Chapter 10 ended with an uncomfortable fact: ORCA, a page of geometry, drives *any*
# formation of *any* number of robots, while each learned policy of chapters 05-09 knows one
# task. This chapter builds a learner whose one set of weights drives 3 or 8 robots, into a
# square or a V, towards a reference that stands still or moves — and keeps the paper's
# structure: deterministic actors, centralised critics, and critic targets built from
# *estimated* policies, Eqs. (10)-(13).
#
# Four ideas, each a module:
#
# | idea | module | why |
# |---|---|---|
# | an observation that does not depend on N or on the robots' numbering | `world/observation.py` (`observation="nearest"`) | a network's input width cannot change with N |
# | one actor for all robots (parameter sharing) | `learners/parameter_sharing.py` | identical robots can share one policy |
# | a critic over the robot's neighbourhood, and one shared approximator of a neighbour's policy | `learners/parameter_sharing.py`, `learners/plain_shared.py` | the joint critic's input grows with N, and N(N-1) approximators with N² |
# | training over a distribution of tasks | `world/tasks.py` | a network only generalises over what its data varies |
#
# First, what goes wrong without them.

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.evaluation.rollouts import evaluate_policy, load_policy, shipped_checkpoint
from formation_np.world.scenario import Scenario, paper_scenario

horizon, hcfg, _ = load_policy(shipped_checkpoint("horizon"))
n_starts = book.budget(40, 8)                          # random starts per formation (seed 0)
square = paper_scenario()
diamond = Scenario(offsets=[[0.0, 2.0], [2.0, 0.0], [0.0, -2.0], [-2.0, 0.0]])   # the same four robots
for name, sc in (("square", square), ("diamond", diamond)):
    res = evaluate_policy(horizon, "random", formation=sc, env=hcfg.env, episodes=n_starts, seed=0)
    print(f"horizon policy, {name:8s}: success {res['success_rate']:.0%} of {n_starts} random starts, "
          f"closest pair {res['min_pair_distance']:.2f} m")

# %% [markdown]
# The `horizon` policy sees its own error, so a new target is in reach — but it learned where
# the *other* robots stand in the square: its observation lists robot 1, robot 2, robot 3 in a
# fixed order, 2(N - 1) numbers each, and a network of that input cannot even be asked about
# five robots.
#
# ## 1. The local observation
#
# Robot $i$ sees, in the frame of its reference estimate (angle $\theta_{ci}$, Eq. (15)):
# its velocity state $q_i$; its error $p^d_i - p_i$; **the velocity of its desired point**
# $v^d_i$; and its $k$ nearest neighbours $j_1, \dots, j_k$, nearest first — relative position
# $p_j - p_i$, relative *actual* velocity $v_j - v_i$ and a mask bit $b_l$ per slot $l$, with
# empty slots zero and $b_l = 0$ when $N - 1 < k$. (For the unicycle: its actual velocity and
# heading, as before.) The desired point's velocity is Eq. (15) differenced over one step while
# the reference moves at the task's $(v_x, v_y, \omega)$, turned into the robot's own frame:
#
# $$v^d_i = R(-\theta_{ci})\,v_{xy} + \frac{\big(R(\omega\,\Delta t) - I\big) f_i}{\Delta t},$$
#
# the *feed-forward* that chapter 10's ORCA needed to follow a moving reference: a law that
# sees only its error must lag to move at all. The rate is the task's, given to every robot
# with its offset $f_i$, not read off the robot's consensus estimate: once consensus has
# converged the two are the same, and before that the estimate's rate carries the consensus
# transient, an error the robot already sees in $p^d_i - p_i$. Only the turn into the robot's
# frame uses its estimate.
#
# A hand-made scene, $k = 3$: three point robots on the x-axis, robot 1 in the middle with its
# neighbours at equal distances on either side, robot 2 pushed up and robot 3 down for one
# step, and a reference moving at 0.1 m/s along x. Every entry of robot 1's observation:

# %%
from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv
from formation_np.world.observation import observation_slices

three = Scenario(initial_positions=[[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0]],
                 offsets=[[0.0, 1.0], [1.5, 1.0], [-1.5, 1.0]], reference_velocity=[0.1, 0.0, 0.0])
env = FormationEnv(three, EnvConfig(observation="nearest", robot="point", random_headings=False))
env.set_state([0], three.initial_positions[None], np.zeros((1, 3)))
push = np.array([[[0.0, 0.0], [0.0, 0.5], [0.0, -0.5]]])          # robot 2 up, robot 3 down
o = env.step(push)[0][0, 0]                                         # robot 1's observation after it
sl = observation_slices(3, "nearest", "point", 3)
meaning = {"q": ("m/s", "q_1, own velocity state (robot 1 was not pushed)"),
           "error": ("m", "p^d_1 - p_1, where to go"),
           "ref_vel": ("m/s", "v^d_1, the desired point's velocity (the reference's 0.1 m/s)"),
           "rel_pos": ("m", "p_j - p_1 of slots 1, 2, 3 (x, y each)"),
           "rel_vel": ("m/s", "v_j - v_1 of the same slots (actual velocities)"),
           "mask": ("1", "b_1, b_2, b_3: 1 where the slot holds a robot")}
print(f"{'entries':>8}  {'name':8} {'units':5} {'robot 1 sees':40} meaning")
for name, (units, what) in meaning.items():
    print(f"{sl[name].start:>3}:{sl[name].stop:<4}  {name:8} {units:5} {str(np.round(o[sl[name]], 3)):40} {what}")
print("slots hold robots", (env.neighbours[0, 0] + 1).tolist(), "with mask", env.neighbour_mask[0, 0].tolist(),
      f"(robots 2 and 3 are both {np.linalg.norm(env.p[0, 1] - env.p[0, 0]):.3f} m away: the tie goes in index "
      "order; the empty third slot points at the first robot, index 0, here robot 1 itself, and its "
      "mask hides it)")

# %% [markdown]
# Nothing in it names or counts the robots, so renumbering them only permutes the rows
# (`tests/test_shared.py` checks it for N = 2..8 over random scenes):

# %%
rng = np.random.default_rng(1)
five = Scenario(initial_positions=rng.uniform(-3, 3, (5, 2)) + [[0, 0], [1.5, 0], [3, 0], [0, 1.5], [1.5, 1.5]],
                offsets=1.3 * np.array([[0, 0], [1, 0], [2, 0], [0, 1], [1, 1]], float))
perm = np.array([3, 0, 4, 1, 2])
renumbered = Scenario(initial_positions=five.initial_positions[perm], offsets=five.offsets[perm])
obs = []
for sc in (five, renumbered):
    e = FormationEnv(sc, EnvConfig(observation="nearest", robot="point", random_headings=False))
    e.set_state([0], sc.initial_positions[None], np.zeros((1, 5)))
    obs.append(e.observe()[0])
print("renumbered observation == permuted rows:", np.allclose(obs[1], obs[0][perm]))

# %% [markdown]
# **What the `general` preset leaves out.** The table above is the observation with every entry.
# The preset trains without the robot's own motion: `own_state=False` drops $q_i$ (and the
# unicycle's own velocity and heading), and `neighbour_velocity="absolute"` gives the
# neighbours' velocities $v_j$ instead of $v_j - v_i$, which carry $v_i$ too. So nothing a robot
# sees changes *because it moves*; only its error and its neighbours do. With its own motion in
# the input, the learned policy circled its target at a few cm/s (the feedback loop through its
# own velocity; `figures/general.md`, "Why `general` moves at its target", measures it by
# zeroing inputs of a trained policy); without it, the shipped policy stands still there.

# %%
from formation_np.config import preset

g = preset("general").env
full = observation_slices(3, "nearest", g.robot, g.k_nearest)
used = observation_slices(3, "nearest", g.robot, g.k_nearest, own_state=g.own_state)
print(f"own_state={g.own_state}, neighbour_velocity={g.neighbour_velocity!r}")
print("entries left out:", sorted(set(full) - set(used)),
      f"- width {max(s.stop for s in full.values())} -> {max(s.stop for s in used.values())}")

# %% [markdown]
# ## 2. One actor, a neighbourhood critic, one approximator
#
# **Parameter sharing** (Gupta, Egorov & Kochenderfer 2017): identical robots share one actor
# $\mu(o)$, trained on every robot's experience. The **critic** stays centralised in the sense
# of MADDPG (it reads the others' actions, so their learning does not look like noise), but over
# the robot's **neighbourhood**, the $k$ robots nearest to it, in the distance order of its
# observation, with the mask bits $b = (b_1, \dots, b_k)$:
#
# $$Q\big(o_i, a_i,\ o_{j_1}, a_{j_1}, \dots, o_{j_k}, a_{j_k},\ b\big).$$
#
# This follows the localised critics of Qu, Wierman & Li (2020), which show that a robot's
# value depends mostly on its κ-hop neighbourhood, and the mean-field critics of Yang et al.
# (2018). The alternatives — a permutation-invariant mean embedding of the neighbours
# (Hüttenrauch, Šošić & Neumann 2019, after the deep sets of Zaheer et al. 2017) or an
# attention critic (Iqbal & Sha 2019) — are more general; with $k = 3$ the order by distance
# already is a canonical numbering, the nearest robot (the one that decides a collision) always
# sits in the first slot, and the critic remains the plain MLP of chapter 02.
#
# **Policy estimation is kept.** One shared approximator $\hat\mu(a_j \mid o_j)$, the diagonal
# Gaussian $\mathcal N(\tanh \hat m, e^{2\hat\ell})$ of chapter 05 (mean output $\hat m$,
# log-std output $\hat\ell$), is fitted to the neighbours' replayed actions (12), and the
# neighbours' target actions in (13) are its means. The target is chapter 05's, with the same
# three terms of `TrainConfig` — the reward scale $c$, the terminal flag $\delta_i$ (1 when the
# transition ended the episode in a collision) and the absorbing term:
#
# $$y_i = c\,r_i + \gamma (1 - \delta_i)\, Q'\big(o'_i, \tanh\mu'(o'_i),\ \{o'_{j_l}, \tanh \hat m'(o'_{j_l})\}_{l=1}^{k},\ b'\big)
#   + \delta_i\,\frac{\gamma}{1-\gamma}\, c\, r_i .$$
#
# The robot still never reads another robot's policy: it predicts it from what it observes.
# In the `general` preset (read from it here) a collision costs a reward but does not end the
# episode, so $\delta_i$ is always 0 there and the absorbing term never fires:

# %%
from formation_np.config import preset

general_cfg = preset("general")
print(f"c = reward_scale = {general_cfg.reward_scale}, gamma = {general_cfg.gamma}, "
      f"absorbing_collision = {general_cfg.absorbing_collision}, "
      f"a collision ends the episode: {general_cfg.env.collision_ends_episode}")

# %% [markdown]
# Here is the whole update, written plainly (`formation_np/learners/plain_shared.py`; the fast
# `formation_np.learners.parameter_sharing.SharedMADDPG` computes the same numbers to 1e-10, `tests/test_shared.py`):

# %%
from formation_np.learners import plain_shared

book.show(plain_shared.critic_input)
book.show(plain_shared.update)

# %% [markdown]
# What one update costs. The per-agent learner at N robots has N actors, N critics reading the
# joint $N(O + A)$ numbers and $N(N-1)$ approximators, all on one minibatch of 256 joint
# transitions; the shared learner has one actor, one critic reading $(k + 1)(O + A) + k$ numbers
# and one approximator, on a minibatch of $256\,N$ robot-rows, so both see the same data per
# update. Timed at the paper's size
# (`python -m formation_np.bench --learner shared|per_agent --agents N` prints the full table):

# %%
from formation_np.training.bench import time_learner
from formation_np.learners.parameter_sharing import critic_width

steps = book.budget(40, 5)
t = {L: time_learner(L, 4, steps, warmup=5)["update_ms_median"] for L in ("per_agent", "shared")}
verdict = "slower" if t["shared"] > t["per_agent"] else "faster"
print(f"N = 4: per-agent learner {t['per_agent']:.1f} ms, shared learner {t['shared']:.1f} ms an update: "
      f"the shared one is {verdict} here ({t['shared'] / t['per_agent']:.2f}x)")
O_joint = FormationEnv(square, preset("horizon").env).obs_dim
O_local = FormationEnv(square, general_cfg.env).obs_dim
print(f"a critic row: per-agent {4 * (O_joint + 2)} numbers (N (O + A), O = {O_joint}), "
      f"shared {critic_width(O_local, 2, 3)} ((k + 1)(O + A) + k, O = {O_local})")

# %% [markdown]
# At the paper's size sharing buys no clear speed: the two updates are close, and which one is
# faster changes from run to run (three runs of this cell's timing at full budget on the busy 2-core
# development machine: the shared update took 0.88x, 1.11x and 1.38x the per-agent one's
# time). Its critic reads more numbers a row than a per-agent critic does at N = 4, and its
# 256 N critic rows are as many as the N per-agent critics' 256 each. Sharing is for what comes
# next — one set of weights for any N. How each learner's cost grows with N is exercise 3.

# %% [markdown]
# ## 3. Training over a distribution of tasks
#
# The observation *can* express any formation; the data must *show* it many.
# `formation_np.world.tasks` draws, for every episode of every environment: N; a shape (random
# points, a polygon, a line, a grid, a wedge), centred, scaled to a random spacing between its
# closest targets and turned by any angle; a start (uniform, one close pair, or a hard family
# of chapter 10: antipodal, abreast, cluster, permuted targets); a reference that moves in some
# of the episodes; sensing and actuation noise in some; consensus from the robots' own
# estimates over lossy switching links in some. Every randomisation is a field of `TaskConfig`
# (`formation_np/config.py`); the `general` preset's values, read from it:

# %%
tasks = general_cfg.tasks
print(f"N = {tasks.n_min}..{tasks.n_max}; shapes {tasks.shapes}; spacing {tasks.spacing[0] / 100:g}-"
      f"{tasks.spacing[1] / 100:g} m between the closest targets")
print(f"hard starts in {tasks.hard_start_prob:.0%} of the episodes (close-pair starts in "
      f"{general_cfg.env.close_pair_prob:.0%} of the uniform ones)")
print(f"a moving reference in {tasks.moving_prob:.0%} (up to {tasks.speed_max} m/s, {tasks.turn_max} rad/s)")
print(f"noise in {tasks.noise_prob:.0%} (sensing up to {tasks.sense_noise_max} m, actuation up to "
      f"{tasks.act_noise_max}); own estimates over lossy links in {tasks.lossy_fraction:.0%}")

# %% [markdown]
# The lossy links are left out of the preset and the noise kept to a quarter of the episodes
# because, measured, more of either slowed learning within the budget (`figures/general.md`,
# its A/B rows); the policies trained without lossy links still hold up under them (the
# targets of `figures/general.md`, `python benchmarks/general_targets.py`). Six of the
# formations it draws:

# %%
import matplotlib.pyplot as plt

from formation_np.world.tasks import random_offsets

fig, axes = plt.subplots(1, 6, figsize=(13, 2.5))
draw = np.random.default_rng(4)
for ax, n in zip(axes, (3, 4, 5, 6, 7, 8)):
    f, kind = random_offsets(draw, n, tasks)
    ax.plot(*f.T, "s", mfc="none", mew=2)
    ax.set(title=f"{kind}, N = {n}", aspect="equal", xticks=[], yticks=[])
fig.tight_layout()
print(book.save(fig, "12_random_formations.png"))

# %% [markdown]
# The loop is Algorithm 1 on robots instead of agents (`formation_np/training/loop.py`, the same as the
# per-agent learner's; this learner's parts are `formation_np/learners/shared.py`): act
# with the one actor plus noise, step every world, store each robot's transition with its
# neighbourhood, start ended worlds on new tasks, update. Budgets count robot-transitions.
# A short run of it here (its time printed; 20 s on the busy development machine at full budget);
# the shipped policy is `python -m formation_np.train --preset general --seed 0`
# (see `figures/general.md`).

# %%
from formation_np.training.harness import train

smoke = general_cfg.replace(total_transitions=book.budget(30_000, 3_000), warmup=2_000,
                            batch_size=256, hidden=(32, 32), eval_every=10**9, n_envs=6)
res = train(smoke, seed=0, progress=lambda s: None)
print(f"{len(res.episodes)} episodes of random tasks, {res.agent.updates} updates, "
      f"{smoke.total_transitions:,} robot-transitions in {res.seconds:.1f} s")

# %% [markdown]
# ## 4. One policy, three formations
#
# The shipped `general` policy (`evaluate --policy general`) drives a triangle of three, a plus
# of five and an octagon of eight robots — formations of this project's `scenarios/` folder that
# it was never trained on specifically — from their own starts:

# %%
from pathlib import Path

from formation_np.evaluation.rollouts import metrics, random_starts, rollout
from formation_np.world.scenario import load_scenario

general, gcfg, _ = load_policy(shipped_checkpoint("general"))
folder = Path(shipped_checkpoint("general")).parent.parent / "scenarios"
named = {name: load_scenario(folder / f"{name}.json") for name in ("triangle3", "plus5", "octagon8")}
ros = [rollout(general, sc, gcfg.env, 200) for sc in named.values()]
for (name, sc), ro in zip(named.items(), ros):
    met = metrics(ro)
    print(f"{name:9s}: final error {met['final_error_max']:.3f} m, closest pair {met['min_pair_distance']:.2f} m")
print(book.save(plots.formations(ros, [f"{n} (N = {sc.n_agents})" for n, sc in named.items()]), "12_formations.png"))

# %% [markdown]
# **The failure of the first cell, fixed.** The diamond that the `horizon` policy could not
# reach, from the same random starts (`evaluate_policy` draws them from the seed, so both
# policies start from the same places):

# %%
for name, sc in (("square", square), ("diamond", diamond)):
    for label, pol, cfg in (("horizon", horizon, hcfg), ("general", general, gcfg)):
        res = evaluate_policy(pol, "random", formation=sc, env=cfg.env, episodes=n_starts, seed=0)
        print(f"{name:8s} {label:8s}: success {res['success_rate']:4.0%}, collisions {res['collision_rate']:4.0%}, "
              f"final error {res['final_error_mean']:.3f} m ({n_starts} random starts, seed 0)")
first = random_starts(np.random.default_rng(0), 1, diamond, gcfg.env)     # the first of those starts
pair = [rollout(pol, diamond, cfg.env, 200, *first) for pol, cfg in ((horizon, hcfg), (general, gcfg))]
print(book.save(plots.formations(pair, ["horizon, diamond", "general, diamond"]), "12_diamond.png"))

# %% [markdown]
# And beside ORCA on the same random starts, for the same three formations and the paper's
# square with a moving reference (`evaluate_policy("orca", ...)` gives ORCA the desired points'
# velocity fed forward, as `evaluate --controller orca` does):

# %%
cases = {**named, "square, moving": square}
for name, sc in cases.items():
    moving = (0.1, 0.05, 0.02) if name == "square, moving" else None
    g = evaluate_policy(general, "random", formation=sc, env=gcfg.env, episodes=n_starts, reference_velocity=moving)
    o = evaluate_policy("orca", "random", formation=sc, env=gcfg.env, episodes=n_starts, reference_velocity=moving)
    print(f"{name:15s}: general {g['success_rate']:.0%}, ORCA {o['success_rate']:.0%}  ({n_starts} random starts)")

# %% [markdown]
# ## 5. Where it stops: the limits of its training
#
# One policy for *any* formation means any formation like those it was trained on. Its
# checkpoint keeps the task distribution it was trained on (`TaskConfig`, printed in section 3),
# and `python -m formation_np.evaluate` warns, in one line on stderr, when a formation's N or
# its closest spacing lies outside it (`formation_np.evaluation.rollouts.outside_training`). Regular
# polygons inside and outside:

# %%
from formation_np.evaluation.rollouts import outside_training


def polygon(n: int, side: float) -> Scenario:
    """A regular n-gon of the given side (m), its robots starting on their targets."""
    ang = 2 * np.pi * np.arange(n) / n
    f = side / (2 * np.sin(np.pi / n)) * np.stack([np.cos(ang), np.sin(ang)], 1)
    return Scenario(initial_positions=f, offsets=f)


for n, side in ((2, 1.5), (5, 1.2), (8, 1.2), (12, 1.2), (4, 0.7), (4, 4.0)):
    sc = polygon(n, side)
    res = evaluate_policy(general, "random", formation=sc, env=gcfg.env, episodes=n_starts)
    print(f"N = {n:2d}, side {side:3.1f} m: success {res['success_rate']:4.0%}, collisions "
          f"{res['collision_rate']:4.0%}  {outside_training(gcfg.tasks, sc) or 'inside the training distribution'}")

# %% [markdown]
# Read the lines above: two robots stop short of their targets without colliding (the policy
# never saw a world in which a robot has one neighbour and two empty slots), twelve collide in
# some starts, targets closer than the trained spacing are missed, and a wider spacing happens
# to work (at full budget; the README gives the numbers of 100 starts).
# The warning says *outside*; it does not promise failure.
#
# ### Crowds: a far target drowns the neighbours
#
# The shipped `swarm` policy is `general` trained further, in a second stage, on teams of 12-24
# (`--preset swarm`). As trained it fails half the random starts of 32 robots, most of 48 and
# all of 64. It sees its neighbours; the question is what it does with them, and a policy is a
# function of its observation, so ask it. Put a robot at rest with its target d metres ahead,
# three robots standing 2 m to its sides and behind (so that every neighbour slot holds a
# robot, as in a crowd) and, in a second scene, one more robot standing 0.8 m ahead on its way
# (`formation_np.evaluation.probes`: each scene turned to 16 directions of the robot's frame and
# averaged, since the network is not exactly invariant to turning), and read the forward part of
# its velocity set-point, towards the target, in m/s:

# %%
from formation_np.evaluation.probes import target_field

swarm, scfg, _ = load_policy(shipped_checkpoint("swarm"))
as_trained, look_ahead = scfg.env.replace(error_clip=0.0), scfg.env     # the file ships 0.75 m
for name, world in (("as trained", as_trained), (f"look-ahead {look_ahead.error_clip} m", look_ahead)):
    print(name)
    for r in target_field(swarm, world, distances=(0.75, 2.0, 8.0)):
        print(f"  target {r['distance']:4.2f} m ahead: way clear {r['way clear'][0]:.2f} m/s, "
              f"a robot 0.8 m ahead {r['standing 0.8 m ahead'][0]:.2f} m/s")

# %% [markdown]
# With its target 0.75 m ahead the robot slows to about half its speed for the one in its way;
# with its target 2 m or more ahead it slows less, and for a robot driving at it head-on it
# hardly slows at all (`python benchmarks/far_targets.py`). The far target *drowns* the neighbour:
# the large error input dominates the output, and the neighbour's inputs change it less. In a
# crowd every robot is far from its target while it crosses (the start box grows with N, and the
# teams of 3-8 it trained on rarely put a far robot in anyone's way).
#
# `EnvConfig.error_clip` = M shows each robot its target at most M m away, in its direction: a
# look-ahead point on the straight line to it, as in pure pursuit, the path-following law that
# steers at a point a fixed distance ahead. Wherever a robot is farther than M from its target it
# then acts exactly as it does at M, braking included (hence the identical look-ahead rows
# above), and closer than M nothing changes. The shipped `swarm` file is deployed with M = 0.75 m
# (the actor unchanged; `evaluate --error-clip 0` runs it as trained), and so is the `general`
# file this chapter has used all along (`gcfg.env.error_clip`; every result above was run with it,
# and near a target it changes nothing): with it, `general`, trained on 3-8 robots, solves random
# crowds of 12-64 as often as `swarm` does (`figures/general.md`). On random starts of 32 robots
# (ORCA ignores the setting: it runs in its own world):

# %%
crowd = load_scenario(shipped_checkpoint("swarm").parents[1] / "scenarios" / "swarm" / "permuted32.json")
few = book.budget(20, 2)
for name, world in (("as trained", as_trained), ("look-ahead", look_ahead), ("ORCA", scfg.env)):
    pol = "orca" if name == "ORCA" else swarm
    res = evaluate_policy(pol, "random", formation=crowd, env=world, episodes=few, seed=0)
    print(f"{name:10s}: success {res['success_rate']:.0%} of {few}, collisions {res['collision_rate']:.0%}, "
          f"worst final error {res['final_error_max']:.2f} m, closest pair of all {res['min_pair_distance']:.2f} m")

# %% [markdown]
# A crowd of 32 is chaotic: a start can end differently with another number of BLAS threads,
# so read one start in twenty as noise (`figures/general.md` has 100 starts a file). Training with
# the cap does not do the same (`figures/general.md`): capping the world's observation hides the
# distance to go from the critic too, and training collapses; capping only the actor's view
# (`TrainConfig.actor_error_clip`) lets the progress reward (chapter 09) teach the policy to hurry
# at a target that looks 0.75 m away, and the caution the look-ahead borrows is trained out.
#
# ## 6. Your own formation
#
# A formation is a scenario file (the format: `formation_np/world/scenario.py` and the README). For
# random or hard starts it needs only its offsets; the start is drawn. Draw one — an arrow of
# six robots, 1.2 m apart — write it, and run `general` and ORCA on it:

# %%
import json
import os

arrow = np.array([[0.0, 0.0], [-1.2, 1.2], [-1.2, -1.2], [-2.4, 2.4], [-2.4, -2.4], [-2.4, 0.0]])
out = Path(os.environ.get("FORMATION_NP_BOOK_OUT", "chapters/_out" if Path("chapters").is_dir() else "_out"))
out.mkdir(parents=True, exist_ok=True)
path = out / "arrow6.json"
path.write_text(json.dumps({"offsets": arrow.tolist()}))
fig, ax = plt.subplots(figsize=(3, 3))
ax.plot(*arrow.T, "s", mfc="none", mew=2)
ax.set(title="arrow6.json", aspect="equal")
print(book.save(fig, "12_arrow6.png"))
starts = book.budget(20, 4)
for who, pol, cfg in (("general", general, gcfg.env), ("ORCA", "orca", gcfg.env)):
    res = evaluate_policy(pol, "random", formation=path, env=cfg, episodes=starts, seed=0)
    print(f"{who:8s}: success {res['success_rate']:.0%} of {starts} random starts, final error "
          f"{res['final_error_mean']:.3f} m, closest pair {res['min_pair_distance']:.2f} m")
print(f"the same from the shell: python -m formation_np.evaluate --policy general --scenario random "
      f"--formation {path} --episodes {starts}")

# %% [markdown]
# Evaluating a policy of your own (a PPO actor trained through `formation_np.vector`, say) is
# the same call with your callable from observations (B, N, O) to actions (B, N, 2), float32
# or float64, NumPy or a CPU torch tensor: `evaluate_policy(my_policy, "random", env="horizon")`
# — the starts, conditions and metrics of `python -m formation_np.evaluate`.
#
# > **What the paper does not say.** The paper trains and deploys one formation of four robots,
# > and its reference "is dynamically changing" without saying how a robot learns to follow it.
# > Two choices here are ours and are what make one policy possible: the observation carries the
# > desired point's velocity (the feed-forward a moving target needs), and the neighbours enter
# > it, and the critic, nearest first rather than by number. Which neighbours a critic must see
# > (here the k = 3 nearest), and what to randomise in training, are design decisions with
# > measured consequences; `figures/general.md` gives the A/Bs, and where the general policy
# > still falls short of ORCA. How much of the diamond's fix is the local observation and how
# > much the task distribution was measured there ("Observation or distribution?"): the same
# > learner trained on the square alone, at the same budget, reaches the square 99 % of the time
# > and the diamond and every other held-back formation 0 % (the checkpoint its training
# > selected); trained on the distribution, 98-100 % on all of them. The observation makes one
# > policy *possible*; the distribution is what teaches it.
#
# ## Exercises
# Solutions in `chapters/solutions/12_one_controller.py`; check an answer with
# `formation_np.book.exercises.check("12.1", answer)`.
# 1. The local observation with $k = 1$: build a world of at least three robots with
#    `k_nearest=1`, move them so that robot 1's nearest neighbour changes, and show that its one
#    slot always holds the nearest robot. Answer: `(positions, observations)`, the robots'
#    positions (T, N, 2) and their observations (T, N, O) in T >= 2 scenes of your world (the
#    reference not turned).
#    *Hint:* `EnvConfig(observation="nearest", k_nearest=1)`; `env.p` and the observations that
#    `env.step` returns; which entries are the slot's relative position?
# 2. How well does the shared approximator stand in for the shared policy in (13)? Write
#    `gap(agent, batch)`: the RMS over a batch of $y_i$ with policy estimation on minus $y_i$
#    with it off (the same learner, its `config` replaced), divided by the standard deviation of
#    the latter — 0 for a perfect stand-in, in units of the spread the critic regresses on. Then
#    measure it on a learner before and after 300 updates. Why is the first number no evidence
#    that the approximator is good?
#    *Hint:* `SharedMADDPG.critic_target(batch)`; fill a `NeighbourhoodReplay` from a few
#    random steps of a `FormationEnv` with the local observation (`add_world`); what do the
#    networks' output layers start at (chapter 02)?
# 3. Time the shared update at N = 2, 4, 6, 8 (`formation_np.training.bench.time_learner`), the same
#    work per robot at every N, and decide from your numbers whether it grows linearly or
#    quadratically in N. Answer: `(Ns, ms, "linear" or "quadratic")`.
#    *Hint:* the shared learner's minibatch holds 256 N robot-rows here; fit
#    $\log t = p \log N + c$ and look at $p$.
