# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 01 · Formations and the double integrator (Sec. II-A, Eqs. 1-5)
#
# Each agent $i$ has a position $p_i \in \mathbb{R}^2$ and velocity $q_i$, driven by an
# acceleration $a_i$:
#
# $$\dot p_i = q_i, \qquad \dot q_i = a_i \tag{1}$$
#
# A formation is a constraint $F(s) = F(s^*)$ (2) on the joint state. Three kinds:
#
# * position-based, $F(s) = s$ (3): every agent knows where it must be in a global frame;
# * displacement-based, $F(s) = [\dots, s_j - s_i, \dots]$ (4): invariant to translation;
# * distance-based, $F(s) = [\dots, \lVert s_j - s_i\rVert, \dots]$ (5): invariant to
#   translation *and* rotation.
#
# The paper solves the **position-based** problem: robot $i$ must reach $p^d_i$.
#
# The package discretises (1) semi-implicitly — velocity first, then position — with the speed
# limit (17), which scales a too-fast velocity back to length $v_{max}$ without turning it:
#
# $$q_{k+1} = \operatorname{clip}_{v_{max}}\big(q_k + a_k\,\Delta t\big),\qquad p_{k+1} = p_k + q_{k+1}\,\Delta t,
# \qquad \operatorname{clip}_{v}(q) = q \min\big(1, v / \lVert q\rVert\big).$$
#
# By hand, one step from rest at $p = (0, 0)$ with $a = (3, 4)$ m/s² and $\Delta t = 0.2$ s:
# $q + a\Delta t = (0.6, 0.8)$ has length exactly 1 m/s, so the limit leaves it, and
# $p = (0.12, 0.16)$ m. With $a = (6, 8)$ the velocity $(1.2, 1.6)$ (length 2) is halved back
# to $(0.6, 0.8)$: the same step.

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.world.kinematics import double_integrator_step

book.show(double_integrator_step)
for a in ([3.0, 4.0], [6.0, 8.0]):
    p1, q1 = double_integrator_step(np.zeros(2), np.zeros(2), np.array(a), 0.2, v_max=1.0)
    print(f"a = {a}: q = {q1}, p = {p1}")
    assert np.allclose(q1, [0.6, 0.8]) and np.allclose(p1, [0.12, 0.16])

# %% [markdown]
# Why semi-implicit? Explicit Euler ($p \leftarrow p + q\,dt$ with the *old* q) adds energy to an
# oscillator; the semi-implicit step is symplectic and keeps a PD-controlled robot from
# spiralling out at a coarse $dt = 0.2$ s. Check it: a spring $a = -p$ from $p = 1$.

# %%
def energy_after(semi_implicit: bool, steps=300, dt=0.2):
    p, q = np.array([1.0, 0.0]), np.zeros(2)
    for _ in range(steps):
        if semi_implicit:
            p, q = double_integrator_step(p, q, -p, dt, v_max=np.inf)
        else:
            p, q = p + q * dt, q - p * dt
    return 0.5 * (p @ p + q @ q)

print(f"energy after 60 s: semi-implicit {energy_after(True):.3f}, explicit {energy_after(False):.3f} (start 0.500)")
assert abs(energy_after(True) - 0.5) < 0.06 < abs(energy_after(False) - 0.5)

# %% [markdown]
# ## The three formation maps
# Apply two transforms to the same four positions: a pure translation, and a translation that
# also rotates (a rigid motion). Which maps stay unchanged?

# %%
def position_based(p):
    return p.ravel()

def displacement_based(p):
    return (p[None] - p[:, None]).ravel()

def distance_based(p):
    return np.linalg.norm(p[None] - p[:, None], axis=-1).ravel()

p = np.array([[1.5, 1.5], [-1.5, 1.5], [1.5, -1.5], [-1.5, -1.5]])
th = 0.7
R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
shift = np.array([0.5, -0.2])
transforms = {"translated": p + shift, "rotated and translated": p @ R.T + shift}
unchanged = {}
for F in (position_based, displacement_based, distance_based):
    unchanged[F.__name__] = {name: bool(np.allclose(F(p), F(moved))) for name, moved in transforms.items()}
    print(f"{F.__name__:>20}: unchanged? {unchanged[F.__name__]}")
# (3) changes under both; (4) survives the translation but not the rotation; (5) survives both
assert unchanged == {"position_based": {"translated": False, "rotated and translated": False},
                     "displacement_based": {"translated": True, "rotated and translated": False},
                     "distance_based": {"translated": True, "rotated and translated": True}}

# %% [markdown]
# The separate translation shows what a single rigid motion cannot: the displacement-based
# map (4) is invariant to moving the group, and only the rotation breaks it, because
# $s_j - s_i$ is measured along the global axes and turns with the group.
#
# %% [markdown]
# ## A double integrator reaching its formation corner
# A hand-tuned PD law, $a = k_p (p^d - p) - k_d q$, is the classical answer for one robot
# alone — no learning, and no collision avoidance. Four of them from the paper's start:

# %%
from formation_np.config import EnvConfig
from formation_np.evaluation.rollouts import metrics, rollout
from formation_np.world.scenario import paper_scenario

def pd_policy(obs, kp=1.0, kd=1.6):
    # obs slices (formation_np.world.env): q = 0:2, error to the target = 2:4, in units of a_max = 3
    return np.clip((kp * obs[..., 2:4] - kd * obs[..., 0:2]) / 3.0, -1, 1)

ro = rollout(pd_policy, paper_scenario(), EnvConfig(robot="point", random_headings=False), 200)
m = metrics(ro)
print({k: m[k] for k in ("final_error_max", "min_pair_distance", "settling_time_mean")})
print(book.save(plots.trajectories(ro, title="PD control, no avoidance"), "01_pd_paths.png"))

# %% [markdown]
# The PD robots reach their corners, but look at `min_pair_distance`: straight-line paths
# through the centre bring robots within centimetres of each other. Avoidance is what the
# learned policy must add.
#
# > **What the paper does not say.** The time step. Sixty steps (Table I) must leave time for
# > the longest crossing. Robot 4 goes from $(2.135, 2.135)$ to $(-1.5, -1.5)$:
# > $\sqrt 2 \cdot 3.635 = 5.14$ m. A robot that accelerates at $a$ up to $v_{max}$, cruises and
# > brakes at $a$ needs at least $T = D / v_{max} + v_{max} / a$ (the two ramps cost
# > $v_{max}/a$ of cruising time together). This project uses $dt = 0.2$ s (`EnvConfig.dt`):
# > 12 s an episode (`chapters/paper.md`, open decision 1).

# %%
from formation_np.world.scenario import paper_scenario
sc = paper_scenario()
D = float(np.linalg.norm(sc.offsets[3] - sc.initial_positions[3]))
print(f"robot 4's straight path: {D:.2f} m")
for a in (1.0, 3.0):
    T = D / sc.v_max + sc.v_max / a
    print(f"a = {a} m/s^2: at least {T:.2f} s; episode of 60 steps lasts 12 s at dt = 0.2, 6 s at dt = 0.1")
assert abs(D - 5.14) < 0.01 and D / 1.0 + 1.0 / 1.0 > 6.0     # at a = 1 m/s^2 and dt = 0.1, impossible

# %% [markdown]
# At $a = 1$ m/s² the crossing takes at least 6.14 s, more than 60 steps of 0.1 s; at the
# default $a_{max} = 3$ m/s² (chapter 06) it would just fit into 6 s, with nothing to spare for
# avoiding the others. At 0.2 s every robot has twice the time it needs.
#
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/01_double_integrator.py`; check
# with `from formation_np.book.exercises import check`.
# 1. Show that explicit Euler multiplies the spring's energy by $(1 + dt^2)$ every step. What
#    is the factor at $dt = 0.2$ s? `check("01.1", factor)`.
#    *Hint:* one explicit step is $[p, q] \leftarrow A[p, q]$ with
#    $A = \begin{bmatrix}1 & dt\\ -dt & 1\end{bmatrix}$; compute $A^\top A$.
# 2. For robot 4 alone (from its paper start to its target, $a$ clipped at $\pm a_{max} = 3$
#    m/s² per axis, speed limit 1 m/s, $dt = 0.2$ s), find gains $k_p, k_d$ that settle fastest
#    (within 0.1 m, for good) without overshooting by 2 cm or more. What does the speed limit do
#    to the choice? `check("01.2", (kp, kd))` (it accepts gains within 10 % of the best settling
#    time; `formation_np.book.exercises.pd_alone` simulates a grid of gains at once).
#    *Hint:* start from critical damping $k_d = 2\sqrt{k_p}$ of the linear law; then notice that
#    most of the way is a cruise at $v_{max}$ whatever the gains.
# 3. Which of (3)-(5) is the right constraint in each of three situations: (a) a flock that may
#    drift and turn as a whole; (b) robots that must stand on marked spots of the floor; (c) a
#    convoy that may move anywhere but must keep its compass orientation (say, every vehicle's
#    camera facing north)? `check("01.3", (eq_a, eq_b, eq_c))`.
#    *Hint:* for each situation, list the motions of the whole group that must leave the
#    formation "reached"; the cell above shows which map ignores which motion.
