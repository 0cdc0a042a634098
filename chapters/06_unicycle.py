# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 06 · The unicycle and its feedback linearisation, kinematic limits (Eqs. 14, 17, 18)
#
# A Pioneer 3-DX is a differential-drive robot: it drives forward at speed $v$ and turns at
# rate $w$, it cannot slide sideways:
#
# $$\dot r_x = v\cos\theta,\quad \dot r_y = v\sin\theta,\quad \dot\theta = w. \tag{14}$$
#
# The trick of the paper (Sec. IV): control not the axle centre but a point at distance
# $d = 0.15$ m ahead, $x = r + d(\cos\theta, \sin\theta)$. Its velocity is
# $\dot x = J(\theta)[v, w]^\top$ with $J = \begin{bmatrix}\cos\theta & -d\sin\theta\\ \sin\theta & d\cos\theta\end{bmatrix}$,
# invertible for $d > 0$ ($\det J = d$), so commanding
#
# $$\begin{bmatrix} v\\ w\end{bmatrix} = \begin{bmatrix}\cos\theta & \sin\theta\\ -\tfrac1d\sin\theta & \tfrac1d\cos\theta\end{bmatrix}\begin{bmatrix} a_x\\ a_y\end{bmatrix}$$
#
# makes the off-axle point move with exactly the planar velocity we ask for: a unicycle becomes
# a point we can push in any direction. The picture: the forward speed $v$ moves the point along
# the heading $e_\theta = (\cos\theta, \sin\theta)$, and because the point sits $d$ ahead of
# the axle, turning at $w$ swings it across the heading at $d\,w$, along
# $e_\perp = (-\sin\theta, \cos\theta)$; the two columns of $J$ are exactly $e_\theta$ and
# $d\,e_\perp$. The axle centre itself ($d = 0$) has no sideways column: that is why it cannot
# be pushed in any direction.

# %%
import matplotlib.pyplot as plt
import numpy as np

from formation_np.book import chapter as book
from formation_np.evaluation import plots
from formation_np.world.kinematics import (linearising_map, off_axle_jacobian, off_axle_point,
                                           unicycle_step)

print(book.save(plots.off_axle_geometry(), "06_off_axle_point.png"))

book.show(linearising_map)
th = 0.8
print("M J =\n", linearising_map(np.array(th), 0.15) @ off_axle_jacobian(np.array(th), 0.15))
print("det M at theta = 0.8, d = 0.15 m:", np.linalg.det(linearising_map(np.array(th), 0.15)))

# %% [markdown]
# A linearisation by hand, at $\theta = 90°$ (facing $+y$), $d = 0.15$ m, asking the point to move
# at $q = (0.3, 0.4)$ m/s: $v = \cos 90°\cdot 0.3 + \sin 90°\cdot 0.4 = 0.4$ m/s forward, and
# $w = (-\sin 90°\cdot 0.3 + \cos 90°\cdot 0.4)/0.15 = -2$ rad/s, a right turn: the sideways
# part of the request (0.3 m/s to the robot's right) can only be made by swinging the nose.

# %%
from formation_np.world.kinematics import commands_from_velocity
v, w = commands_from_velocity(np.array(np.pi / 2), np.array([0.3, 0.4]), 0.15)
print(f"v = {float(v):.3f} m/s, w = {float(w):.3f} rad/s")
assert np.isclose(v, 0.4) and np.isclose(w, -2.0)
# and the off-axle point then moves with exactly q: J(theta) [v, w] = q
assert np.allclose(off_axle_jacobian(np.array(np.pi / 2), 0.15) @ np.array([float(v), float(w)]), [0.3, 0.4])

# %% [markdown]
# > **What the paper does not say.** How the linearisation meets Eq. (1). The policy outputs an
# > *acceleration* $a_i$, but the map above takes a *velocity*. This project's reading
# > (`EnvConfig.robot`; `chapters/paper.md`, open decision 2): the action times
# > $a_{max}$ (`EnvConfig.a_max` = 3 m/s², a free choice: at 1 m/s² the limited unicycle never
# > learned to brake onto its target) integrates into the velocity state
# > $q_{k+1} = \operatorname{clip}_{v_{max}}(q_k + a_k\Delta t)$ of Eq. (1), and the robot is
# > commanded $(v, w) = M(\theta) q_i$, recomputed from the current heading in each of
# > `EnvConfig.substeps` = 4 sub-steps of $\Delta t/4$ and integrated with the heading at the
# > middle of each sub-step. The kinematic limits then clip the commands:
# >
# > $$|v| \le v_{max}\ (17), \qquad |w| \le w_{max}, \text{ i.e. } |\theta_{t+1} - \theta_t| \le \Delta t\, w_{max}\ (18).$$
# >
# > **The paper writes (18) as $|\theta_{t+1} - \theta_t| < \Delta t \cdot v_{max}$**, with a
# > speed where a turn rate belongs (the units do not match). This project reads it as a
# > turn-rate limit `EnvConfig.w_max` with the paper's number: $w_{max} = v_{max} = 1$ rad/s.
#
# ## What the turn-rate limit does
# A sideways command at heading 0 asks for $w = q_y / d$: 1 m/s sideways needs 6.7 rad/s. With
# $|w| \le 1$ rad/s the off-axle point can only move sideways at $d\,|w| = 0.15$ m/s, so the
# robot must *turn first*. Follow a constant velocity command (1 m/s straight up, robot facing
# right) with and without the limits:

# %%
book.show(unicycle_step)

def follow(limits, seconds=4.0, dt=0.2):
    r, theta = np.zeros(2), np.array(0.0)
    q = np.array([0.0, 1.0])
    path = [off_axle_point(r, theta, 0.15)]
    for _ in range(int(seconds / dt)):
        vmax, wmax = (1.0, 1.0) if limits else (np.inf, np.inf)
        r, theta, _ = unicycle_step(r, theta, q, dt, 0.15, vmax, wmax, substeps=4)
        path.append(off_axle_point(r, theta, 0.15))
    return np.array(path)

fig, ax = plt.subplots(figsize=(5.2, 4.8))
for lim in (False, True):
    p = follow(lim)
    ax.plot(p[:, 0], p[:, 1], "o-", ms=3, label="with (17), (18)" if lim else "no limits")
ax.plot([0.15, 0.15], [0, 4], "k:", label="commanded")
ax.set_aspect("equal"); ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)")
ax.set_xlim(-0.4, 1.2); ax.set_ylim(-0.2, 4.2)
ax.legend(loc="upper left", bbox_to_anchor=(1.03, 1.0), fontsize=9)   # beside the axes, over nothing
ax.grid(alpha=0.3)
fig.tight_layout()
print(book.save(fig, "06_turn_limit.png"))
p_free, p_lim = follow(False), follow(True)
assert np.allclose(p_free[:, 0], 0.15, atol=0.05) and p_lim[-1, 1] < p_free[-1, 1] - 0.5

# %% [markdown]
# Without limits the point follows the command at once (the axle swings behind it); with them
# it lags and curves. Does a policy trained on the point model then fail on the limited
# unicycle? Measure it rather than say it: take the shipped policy trained on
# the *point* model and drive the limited unicycle with it (it reads the unicycle's observation
# without the two entries it never saw, the measured velocity and the heading), next to the
# shipped policy trained on the limited unicycle, from the paper's start and random starts:

# %%
from formation_np.evaluation.rollouts import (EVAL_SECONDS, load_policy, metrics, random_starts,
                                              rollout, shipped_checkpoint)
from formation_np.world.observation import observation_slices
from formation_np.world.scenario import paper_scenario

uni_policy, uni_cfg, _ = load_policy(shipped_checkpoint("unicycle"))
point_policy, point_cfg, _ = load_policy(shipped_checkpoint("point"))
width = observation_slices(4, "all", "point")["rel_vel"].stop    # the point model's 16 entries
on_unicycle = {"trained on the point model": lambda obs: point_policy(obs[..., :width]),
               "trained on the limited unicycle": uni_policy}
sc = paper_scenario()
steps = int(round(EVAL_SECONDS / uni_cfg.env.dt))
k = book.budget(100, 10)
starts, headings = random_starts(np.random.default_rng(0), k, sc, uni_cfg.env)
moved = {}
for name, pol in on_unicycle.items():
    paper = metrics(rollout(pol, sc, uni_cfg.env, steps))
    rnd = metrics(rollout(pol, sc, uni_cfg.env, steps, starts, headings))
    moved[name] = rnd["success_rate"]
    print(f"{name:>32}: paper start final error {paper['final_error_max']:.2f} m, closest pair "
          f"{paper['min_pair_distance']:.2f} m; {k} random starts: success {rnd['success_rate']:.0%}, "
          f"collisions {rnd['collision_rate']:.0%}")
point_on_point = metrics(rollout(point_policy, sc, point_cfg.env, steps, starts, headings))["success_rate"]
print(f"the point policy on its own point model, same starts: success {point_on_point:.0%}")
assert all(0.0 <= x <= 1.0 for x in moved.values())

# %% [markdown]
# It does not fail: measured with 100 random starts (full mode; smoke mode uses 10), the
# point-trained policy succeeds on 90 % of them on the limited unicycle, against 95 % on its own
# model, and the unicycle-trained policy on 96 %. What the limits cost it is safety: 7 % of its
# unicycle episodes have a collision, against 1 % for the policy trained with the limits. The
# off-axle point is commanded through the velocity state, so a sideways request that the turn
# limit delays only becomes a lag, and the point policy's observations (errors, neighbours)
# tell it about the lag one step later. So the shipped unicycle policy is trained on the limited
# model and observes its heading (chapter 08) for the last few points and the near misses, not
# because the point policy would be useless.
#
# ## Exercises
# Hints below each exercise; solutions in `chapters/solutions/06_unicycle.py`; check with
# `from formation_np.book.exercises import check`. The test suite answers parts of these too:
# `tests/test_kinematics.py::test_linearising_map_inverts_jacobian_and_det` (exercise 1) and
# `::test_integrated_step_error_is_second_order` (exercise 2).
# 1. Show $\det M = 1/d$ by hand. Then find $M$'s two singular values as functions of
#    $\theta$ and $d$: `check("06.1", sv)` with `sv(theta, d)` returning both. What do they say
#    about a request along the heading against a sideways one, and what happens to the
#    linearisation as $d \to 0$?
#    *Hint:* expand the 2×2 determinant and use $\cos^2 + \sin^2 = 1$; for the singular values,
#    compare the lengths of $M$'s two rows and their dot product.
# 2. With `substeps=1` and no limits, how does the off-axle point's error after one step (against
#    $p + q\,\Delta t$) scale with $\Delta t$? Fit error $= C\,\Delta t^k$ over
#    $\Delta t = 0.2, 0.1, 0.05, 0.025$ s and give both: `check("06.2", (k, C))` (error in m,
#    $\Delta t$ in s). Why that $k$?
#    *Hint:* `formation_np.book.exercises.one_step_tracking_error(dt)`; fit a line to log error
#    against log $\Delta t$ (`np.polyfit`), its slope is $k$ and its intercept $\log C$.
# 3. A robot at rest faces $+x$ ($\theta = 0$) and is commanded the constant planar velocity
#    $q = (\cos\varphi, \sin\varphi)$ m/s with $\varphi = 170°$, almost straight back. With the
#    limits (17), (18) ($v_{max} = 1$ m/s, $w_{max} = 1$ rad/s, $\Delta t = 0.2$ s, 4 substeps, as
#    in `follow` above), after how many seconds is its heading first within 0.01 rad of
#    $\varphi$? `check("06.3", seconds)` (within 0.12 s: a simulation or an estimate by hand).
#    The naive answer $\varphi / w_{max}$ (a turn at the limit all the way) is wrong: why, and
#    by how much? Compare with the same robot without limits and with the 12 s episode; then
#    try $\varphi = 180°$ exactly and explain what you see.
#    *Hint:* the heading obeys $\dot\theta = w = |q|\sin(\varphi - \theta)/d$ before clipping;
#    when is the clip no longer active, and how does $\varphi - \theta$ shrink after that?
