# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 00 · The problem, and a map of the figures
#
# Liu & Hui (Sec. I) ask four mobile robots to take up a square formation around a common
# reference point *without being told how*: each robot learns its own controller by deep
# reinforcement learning, MADDPG, while it also learns a model of what the others will do.
#
# The experiment (Sec. IV): four Pioneer 3-DX robots start at
# (-1.83, -1.82), (1.78, 1.80), (-2.01, 2.135), (2.135, 2.135) m and must reach the corners
# (±1.5, ±1.5) m of a square centred at the origin (Table II). Robots 1, 3 and 4 must cross the
# arena *diagonally, through the centre*: the task is a crossing manoeuvre, and collision
# avoidance is what makes it hard.
#
# | paper | this book |
# |---|---|
# | Fig. 1 (photo of four robots in formation) | the desired formation, drawn from Eq. (15) — below |
# | Fig. 2 learning curve | chapter 09, `python -m formation_np.reproduce --fig 2` |
# | Figs. 3-6 x, y, v_x, v_y over time | chapter 09, `--fig 3` ... `--fig 6` |
# | Fig. 7 trajectories with the kinematic limits | chapter 09, `--fig 7` |
# | Figs. 8-10 photos of the real robots | simulated snapshots, `--fig 8` ... `--fig 10` |

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.world.scenario import paper_scenario

sc = paper_scenario()
print("starts (m):\n", sc.initial_positions)
print("offsets from the centre, Table II (m):\n", sc.offsets)
fig = plots.formation_diagram(sc.offsets, sc.reference, sc.initial_positions, sc.safe_distance)
# the starts have no legend entry of their own: add one, and move the legend out of the arena,
# where it would cover robot 3's start at (-2.01, 2.135)
ax = fig.axes[0]
handles, labels = ax.get_legend_handles_labels()
handles.append(ax.plot([], [], "o", color="k", mfc="none", ms=9)[0])
labels.append("start (open circle)")
ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
fig.set_size_inches(7.5, 5)
fig.tight_layout()
print(book.save(fig, "00_formation.png"))

# %% [markdown]
# The filled squares are the targets (Table II offsets around the reference, the "+" at the
# origin, Eq. 15); around each target the solid circle has radius $d_i/2 = 0.3$ m, so two
# robots whose circles overlap are closer than the safe distance $d_i = 0.6$ m of Eq. (16).
# The open circles, in the same colour, are the starts; the dashed square is the formation, and
# each line from the "+" is a robot's offset (Table II) turned by $\theta_c$, Eq. (15).
#
# How far does each robot have to go? And which pairs start inside the safe distance?

# %%
dist = np.linalg.norm(sc.offsets - sc.initial_positions, axis=1)
for i, d in enumerate(dist):
    print(f"robot{i + 1}: {d:.2f} m to its corner")
# worked by hand for robot 4: from (2.135, 2.135) to (-1.5, -1.5) is 3.635 m in x and in y,
# so sqrt(2) * 3.635 = 5.14 m
assert abs(dist[3] - np.sqrt(2) * 3.635) < 1e-12
pair = np.linalg.norm(sc.initial_positions[:, None] - sc.initial_positions[None], axis=-1)
i, j = np.unravel_index(np.argmin(pair + np.eye(4) * 9), pair.shape)
print(f"closest pair at the start: robot{i + 1} and robot{j + 1}, {pair[i, j]:.2f} m apart")
assert pair[i, j] < sc.safe_distance    # robots 2 and 4 start *inside* the safe distance

# %% [markdown]
# > **What the paper does not say.** Robots 2 and 4 start 0.49 m apart, inside the safe distance
# > of 0.6 m, so the reward (16) read literally ends every episode at its first step. Chapter 08
# > shows the rule this project uses instead (`EnvConfig.collision_rule`; `chapters/paper.md`,
# > open decision 4); every such choice is a named field of `formation_np.config` with its
# > reason in the docstring.
#
# ## Reading order
# 01 formations and the double integrator → 02 neural networks by hand → 03 Adam, replay,
# target networks → 04 policy gradients, DDPG and the multi-agent gradient (9) → 05 MADDPG with
# policy estimation → 06 the unicycle → 07 consensus → 08 the environment and its open choices →
# 09 training and results → 10 beyond the paper: classical controllers, noise, symmetry → 11
# making it fast (from the plain update to the fast one). `chapters/paper.md` restates the paper
# itself, with every open decision and the setting that settles it.
#
# ## Exercises
# Hints are below each exercise; solutions are in `chapters/solutions/00_problem.py` (read them
# after trying). Check an answer with `from formation_np.book.exercises import check`.
# 1. Which pairs of straight paths (start to target) cross or touch, and by how much do the
#    closest two paths that do *not* touch miss each other? Two paths *touch* when they come
#    within 5 cm of each other (less than a tenth of the robots' 0.6 m safe distance): count
#    those too. `check("00.1", ({(i, j), ...}, miss_m))`, robots numbered from 1; the check
#    names a pair you listed that does not cross, and says how many you missed.
#    *Hint:* two segments cross if each one's end points lie on opposite sides of the other's
#    line (the sign of a 2-D cross product); two segments that do not cross are closest at an
#    end point of one of them, so their distance is the smallest of four point-to-segment
#    distances. Look closely at robots 1 and 4, and at where robot 2 starts.
# 2. Turn the formation by 45° (`sc.with_reference([0, 0, np.pi / 4])`), redraw it, and give the
#    four targets: `check("00.2", targets)` with targets of shape (4, 2).
#    *Hint:* Eq. (15) with $\theta_c = 45°$, or `consensus.desired_positions`; robot 1's target
#    $(1.5, 1.5)$ turns to $(0, 2.12)$.
# 3. Design a 5-robot regular pentagon as a scenario JSON file (format in
#    `formation_np/world/scenario.py`), load it with `scenario.load_scenario` and draw it:
#    `check("00.3", path)`.
#    *Hint:* offsets $r(\cos(2\pi k/5), \sin(2\pi k/5))$, $k = 0..4$; keep the starts at least
#    $d_i = 0.6$ m apart.
