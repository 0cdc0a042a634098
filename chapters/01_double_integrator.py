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
# limit (17):

# %%
import numpy as np

from formation_np import book, plots
from formation_np.kinematics import double_integrator_step

book.show(double_integrator_step)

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
# The same four positions, moved rigidly, keep (5) but not (3):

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
moved = p @ R.T + [0.5, -0.2]
for F in (position_based, displacement_based, distance_based):
    print(f"{F.__name__:>20}: unchanged by the rigid motion? {np.allclose(F(p), F(moved))}")

# %% [markdown]
# ## A double integrator reaching its formation corner
# A hand-tuned PD law, $a = k_p (p^d - p) - k_d q$, is the classical answer for one robot
# alone — no learning, and no collision avoidance. Four of them from the paper's start:

# %%
from formation_np.config import EnvConfig
from formation_np.evaluate import metrics, rollout
from formation_np.scenario import paper_scenario

def pd_policy(obs, kp=1.0, kd=1.6):
    # obs slices (formation_np.env): q = 0:2, error to the target = 2:4, in units of a_max = 3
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
# > **What the paper does not say.** The time step. Sixty steps (Table I) must leave time to
# > cross the ~4.7 m diagonal at $v_{max} = 1$ m/s, so this project uses $dt = 0.2$ s
# > (`EnvConfig.dt`): 12 s an episode. At 0.1 s (6 s an episode) the crossing is impossible.
#
# ## Exercises
# 1. Show that explicit Euler's energy grows by a factor $(1 + dt^2)$ a step for the spring.
# 2. Tune $k_p, k_d$ for the fastest settling without overshoot; what does the speed limit do?
# 3. Which of (3)-(5) is the right constraint for a flock that may drift and turn as a whole?
