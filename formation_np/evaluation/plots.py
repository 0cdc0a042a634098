"""Figure functions: data in, matplotlib Figure out (the CLI and the chapters save them).

Each function draws one of the paper's figures (chapters/paper.md, "Figures") from a
:class:`~formation_np.evaluation.rollouts.Rollout` or a training log; none reads files or trains.
Robots are labelled robot1..robot4 as in the paper.
"""
from __future__ import annotations

# No backend is chosen here: that is the caller's choice (a notebook's inline backend, or the
# CLIs' Agg, which they select in their main() through cli.file_backend()).
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from formation_np.world.consensus import desired_positions

COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
          "tab:pink", "tab:gray"]
#: Pioneer 3-DX footprint, m (455 mm long, 381 mm wide)
PIONEER_LENGTH, PIONEER_WIDTH = 0.455, 0.381


def _color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def _arena(ax, lim: float = 2.5) -> None:
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)


def formation_diagram(offsets: np.ndarray, reference=(0.0, 0.0, 0.0), starts=None,
                      safe_distance: float = 0.6) -> Figure:
    """Fig. 1 counterpart: the desired formation (Table II offsets) around its reference, Eq. (15)."""
    offsets = np.asarray(offsets, float)
    ref = np.asarray(reference, float)
    goal = desired_positions(np.broadcast_to(ref, (len(offsets), 3)), offsets)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.add_patch(Polygon(goal[_hull_order(goal)], closed=True, fill=False, ls="--", color="k", alpha=0.6))
    ax.plot(*ref[:2], "k+", ms=14, mew=2, label="reference $s^r$ (centre)")
    c, s = np.cos(ref[2]), np.sin(ref[2])
    ax.arrow(ref[0], ref[1], 0.6 * c, 0.6 * s, width=0.02, color="k")
    for i, g in enumerate(goal):
        ax.plot(*g, "s", color=_color(i), ms=10, label=f"robot{i + 1} target")
        ax.add_patch(Circle(g, safe_distance / 2, fill=False, color=_color(i), alpha=0.4))
        ax.annotate("", g, ref[:2], arrowprops=dict(arrowstyle="->", color=_color(i), alpha=0.6))
        if starts is not None:
            ax.plot(*np.asarray(starts)[i], "o", color=_color(i), mfc="none", ms=9)
    _arena(ax)
    ax.set_title("Desired formation around the reference (Eq. 15)")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def _hull_order(pts: np.ndarray) -> np.ndarray:
    c = pts.mean(0)
    return np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (the first values average what exists; a
    window longer than ``x`` is the running mean). ``window``: an integer >= 1."""
    x = np.asarray(x, float)
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise ValueError(f"window must be an integer >= 1, got {window!r}")
    window = min(int(window), max(len(x), 1))  # (a Python int: 2**64 would overflow a C long)
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.minimum(np.arange(1, len(x) + 1), window)
    return (c[1:] - c[np.arange(1, len(x) + 1) - n]) / n


def learning_curve(curves: dict, window: int = 1000, ylabel: str = "mean episode reward") -> Figure:
    """Fig. 2: moving average of the episode reward against episodes, a band over seeds.

    curves : {label: [rewards of seed 1 (per episode), rewards of seed 2, ...]}
    """
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, (label, runs) in enumerate(curves.items()):
        runs = [moving_average(r, window) for r in runs if len(r)]
        if not runs:
            continue
        n = min(len(r) for r in runs)
        y = np.array([r[:n] for r in runs])
        ep = np.arange(1, n + 1)
        ax.plot(ep, y.mean(0), color=_color(k), label=f"{label} ({len(runs)} seed{'s' * (len(runs) > 1)})")
        if len(runs) > 1:
            ax.fill_between(ep, y.min(0), y.max(0), color=_color(k), alpha=0.2)
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(f"Learning curve (moving average of {window} episodes)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def success_curves(curves: dict, title: str = "Success on the same random starts during training") -> Figure:
    """Success rate against training robot-steps, one line per learner.

    curves : {label: (robot_steps (K,), success_rate (K,) in [0, 1])}
    """
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, (label, (steps, success)) in enumerate(curves.items()):
        ax.plot(np.asarray(steps, float) / 1e6, success, marker="o", ms=3, color=_color(k), label=label)
    ax.set_xlabel("robot-steps (millions)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


_SERIES = {"x": (0, "p", "x (m)"), "y": (1, "p", "y (m)"),
           "vx": (0, "vel", "velocity in x (m/s)"), "vy": (1, "vel", "velocity in y (m/s)")}


def time_series(ro, quantity: str, env_index: int = 0) -> Figure:
    """Figs. 3-6: x(t), y(t), v_x(t) or v_y(t) of every robot (``quantity`` in x, y, vx, vy),
    with the desired coordinate dashed for positions."""
    if quantity not in _SERIES:
        raise ValueError(f"quantity must be one of {sorted(_SERIES)}, got {quantity!r}")
    axis, field, label = _SERIES[quantity]
    data = getattr(ro, field)[:, env_index, :, axis]                   # (T+1, N)
    t = np.arange(data.shape[0]) * ro.dt
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for i in range(data.shape[1]):
        ax.plot(t, data[:, i], color=_color(i), label=f"robot{i + 1}")
        if field == "p":
            ax.plot(t, ro.desired[:, env_index, i, axis], color=_color(i), ls=":", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    return fig


def trajectories(ro, env_index: int = 0, arrows: int = 12, title: str | None = None) -> Figure:
    """Fig. 7: x-y paths with heading arrows, start points, target square and final formation."""
    p = ro.p[:, env_index]
    th = ro.theta[:, env_index]
    goal = ro.desired[-1, env_index]
    fig, ax = plt.subplots(figsize=(6.8, 5.5))
    ax.add_patch(Polygon(goal[_hull_order(goal)], closed=True, fill=False, ls="--", color="k", alpha=0.5))
    final = p[-1]
    ax.add_patch(Polygon(final[_hull_order(final)], closed=True, fill=False, color="k", alpha=0.8, lw=1.2))
    idx = np.linspace(0, len(p) - 1, arrows).astype(int)
    for i in range(p.shape[1]):
        c = _color(i)
        ax.plot(p[:, i, 0], p[:, i, 1], color=c, label=f"robot{i + 1}")
        ax.quiver(p[idx, i, 0], p[idx, i, 1], np.cos(th[idx, i]), np.sin(th[idx, i]), color=c,
                  angles="xy", scale_units="xy", scale=5, width=0.006)
        ax.plot(*p[0, i], "o", color=c, ms=8, mfc="white")
        ax.plot(*goal[i], "s", color=c, ms=9, mfc="none", mew=2)
        ax.plot(*final[i], "*", color=c, ms=11)
    _arena(ax)
    ax.set_title(title or "Trajectories (o start, □ target, * end, arrows: heading)", fontsize=10)
    # beside the arena: inside, a corner legend covers a start (the paper's robot 3 is at the
    # top-left corner, robot 4 at the top right)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    return fig


def _robot_patch(center, theta, color, d_offaxle: float = 0.15):
    """A Pioneer-sized rectangle around the axle centre behind the off-axle point."""
    c, s = np.cos(theta), np.sin(theta)
    axle = np.asarray(center) - d_offaxle * np.array([c, s])
    hl, hw = PIONEER_LENGTH / 2, PIONEER_WIDTH / 2
    corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    R = np.array([[c, -s], [s, c]])
    return Polygon(axle + corners @ R.T, closed=True, color=color, alpha=0.85)


def snapshot(ro, step: int, safe_distance: float = 0.6, env_index: int = 0, title: str | None = None,
             trail: bool = True) -> Figure:
    """Figs. 8-10 counterpart: the robots at one step, drawn to Pioneer 3-DX scale with their
    safe-distance circles (radius d_i / 2: two circles touch when the pair is d_i apart)."""
    fig, ax = plt.subplots(figsize=(5, 5))
    _draw_frame(ax, ro, step, safe_distance, env_index, trail)
    ax.set_title(title or f"t = {step * ro.dt:.1f} s")
    fig.tight_layout()
    return fig


def _draw_frame(ax, ro, step, safe_distance, env_index, trail):
    p, th = ro.p[:, env_index], ro.theta[:, env_index]
    goal = ro.desired[step, env_index]
    for i in range(p.shape[1]):
        c = _color(i)
        if trail:
            ax.plot(p[:step + 1, i, 0], p[:step + 1, i, 1], color=c, alpha=0.4, lw=1)
        ax.add_patch(_robot_patch(p[step, i], th[step, i], c))
        ax.add_patch(Circle(p[step, i], safe_distance / 2, fill=False, color=c, ls="--"))
        ax.plot(*goal[i], "s", color=c, mfc="none", ms=9)
        ax.text(p[step, i, 0], p[step, i, 1] + 0.38, f"robot{i + 1}", ha="center", fontsize=8, color=c)
    _arena(ax)


def save_animation(ro, path, safe_distance: float = 0.6, env_index: int = 0, fps: int = 10,
                   every: int = 2) -> None:
    """A GIF of the rollout through matplotlib's Pillow writer (Agg, no display)."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    fig, ax = plt.subplots(figsize=(4, 4), dpi=70)
    frames = range(0, ro.p.shape[0], every)

    def draw(k):
        ax.clear()
        _draw_frame(ax, ro, k, safe_distance, env_index, True)
        ax.set_title(f"t = {k * ro.dt:.1f} s")

    FuncAnimation(fig, draw, frames=frames).save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)


def approx_error_curve(transitions, approx_error, success=None, label: str = "") -> Figure:
    """How well the approximators know the others' policies over training.

    transitions : (E,) transitions at each periodic evaluation; approx_error : (E,) the mean
    |mu^_i^j(o_j) - mu_j(o_j)| of the last update before it (action units, of [-1, 1]; the
    ``approx_error`` column of a run's ``evals.csv``); success : optional (E,) success rate on
    random starts, drawn on a second axis."""
    t = np.asarray(transitions, float)
    err = np.asarray(approx_error, float)
    if t.ndim != 1 or t.shape != err.shape or not len(t):
        raise ValueError(f"transitions and approx_error must be two non-empty (E,) arrays, got "
                         f"{t.shape} and {err.shape}")
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.semilogy(t, err, "o-", ms=3, color=_color(0), label="approx_error (left)")
    ax.set_xlabel("transitions")
    ax.set_ylabel(r"mean $|\hat\mu_i^j(o_j) - \mu_j(o_j)|$")
    ax.grid(alpha=0.3, which="both")
    handles = ax.get_lines()
    if success is not None:
        s = np.asarray(success, float)
        if s.shape != t.shape:
            raise ValueError(f"success must have the shape of transitions {t.shape}, got {s.shape}")
        ax2 = ax.twinx()
        handles = handles + ax2.plot(t, s, color=_color(1), alpha=0.8, label="random-start success (right)")
        ax2.set_ylim(-0.05, 1.05)
        ax2.set_ylabel("success rate")
    ax.legend(handles, [h.get_label() for h in handles], loc="center right", fontsize=8)
    ax.set_title(f"How well each agent knows the others' policies{': ' + label if label else ''}", fontsize=10)
    fig.tight_layout()
    return fig


def off_axle_geometry(theta: float = 0.6, d: float = 0.15, v: float = 0.4, w: float = 1.5) -> Figure:
    """The off-axle point of a unicycle (chapter 06): axle centre r, heading theta (rad), the point
    x = r + d (cos theta, sin theta) at d (m) ahead, and how its velocity is made of the forward
    speed v (m/s, along the heading) and the turn w (rad/s, which moves x across the heading at
    d w): x' = v e_theta + d w e_perp = J(theta) [v, w]. Lengths in m, velocities drawn at 1 s."""
    c, s = np.cos(theta), np.sin(theta)
    e, n = np.array([c, s]), np.array([-s, c])
    r = np.zeros(2)
    x = r + d * e
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    # the Pioneer's footprint around its axle centre, and its two wheels
    hl, hw = PIONEER_LENGTH / 2, PIONEER_WIDTH / 2
    R = np.array([[c, -s], [s, c]])
    body = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]) @ R.T + r
    ax.add_patch(Polygon(body, closed=True, fc="0.9", ec="0.6"))
    for side in (-1, 1):
        wheel = np.array([[0.1, 0], [-0.1, 0]]) @ R.T + r + side * (hw - 0.02) * n
        ax.plot(*wheel.T, color="0.3", lw=5, solid_capstyle="butt")
    ax.plot(*np.array([r - hw * n, r + hw * n]).T, color="0.5", lw=1, ls="--")   # the axle
    ax.plot(*np.array([r, x]).T, color="k", lw=1.5)
    ax.plot(*r, "ko", ms=6)
    ax.plot(*x, "o", color="tab:red", ms=7)
    ax.text(*(r - 0.05 * e - 0.05 * n), "$r$ (axle centre)", fontsize=9, ha="right", va="top")
    ax.text(*(x / 2 + 0.025 * n), "$d$", fontsize=11, ha="center", va="bottom")
    ax.text(*(x + 0.02 * e - 0.03 * n), r"$x = r + d\,(\cos\theta, \sin\theta)$", fontsize=9,
            color="tab:red", va="top")
    ax.plot([r[0], r[0] + 0.4], [r[1], r[1]], "k:", lw=1)                        # the x axis
    arc = np.linspace(0, theta, 30)
    ax.plot(0.09 * np.cos(arc), 0.09 * np.sin(arc), "k", lw=1)
    ax.text(0.11 * np.cos(theta / 2), 0.11 * np.sin(theta / 2), r"$\theta$", fontsize=11, va="center")
    # the velocity of x over one second: v along the heading, then d w across it
    tip_v = x + v * e
    tip = tip_v + d * w * n
    arrow = dict(arrowstyle="->", lw=1.8, shrinkA=0, shrinkB=0)
    ax.annotate("", tip_v, x, arrowprops={**arrow, "color": "tab:blue"})
    ax.annotate("", tip, tip_v, arrowprops={**arrow, "color": "tab:green"})
    ax.annotate("", tip, x, arrowprops={**arrow, "color": "tab:red"})
    ax.text(*(x + 0.6 * v * e - 0.03 * n), r"$v\,e_\theta$", color="tab:blue", fontsize=11, va="top")
    ax.text(*((tip_v + tip) / 2 + 0.02 * e), r"$d\,w\,e_\perp$", color="tab:green", fontsize=11)
    ax.text(*((x + tip) / 2 + 0.03 * n - 0.02 * e), r"$\dot x = J(\theta)\,[v, w]^\top$", color="tab:red",
            fontsize=11, ha="right")
    ax.set_aspect("equal")
    ax.set_xlim(-0.45, 0.75)
    ax.set_ylim(-0.35, 0.55)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.2)
    ax.set_title(f"The off-axle point, d = {d} m ahead of the axle (v = {v} m/s, w = {w} rad/s)", fontsize=10)
    fig.tight_layout()
    return fig


#: the boxes of :func:`maddpg_data_flow`: name -> (x, y, label), in axes units
_FLOW_BOXES = {
    "replay": (0.50, 0.90, "replay buffer $D$\n$(o, a, r, o', d)$ of all $N$ agents"),
    "approx": (0.14, 0.55, "approximators $\\hat\\mu_i^j$, $j \\ne i$\nGaussian $N(\\tanh m, e^{2s})$"),
    "critic": (0.50, 0.55, "critic $Q_i(s, a_1..a_N)$"),
    "actor": (0.86, 0.55, "actor $\\mu_i(o_i)$\nacts: $a_i = \\tanh u_i$ + noise"),
    "approx_t": (0.14, 0.12, "target approximators $\\hat\\mu'^j_i$"),
    "critic_t": (0.50, 0.12, "target critic $Q'_i$"),
    "actor_t": (0.86, 0.12, "target actor $\\mu'_i$"),
}
#: (from, to, label, style, sideways shift of the arrow): solid = data or a gradient, dashed =
#: a soft update (tau)
_FLOW_ARROWS = [
    ("replay", "approx", "$(o_j, a_j)$: fit by Eq. (12)", "-", 0.0),
    ("replay", "critic", "$(s, a)$ replayed", "-", 0.0),
    ("replay", "actor", "$o_i$", "-", 0.0),
    ("approx", "approx_t", r"$\tau$", "--", 0.0),
    ("critic", "critic_t", r"$\tau$", "--", -0.05),
    ("actor", "actor_t", r"$\tau$", "--", 0.0),
    ("critic_t", "critic", "target $y_i$, Eq. (13):\nregress $Q_i$ on it, Eq. (11)", "-", 0.05),
    ("approx_t", "critic_t", "$a'_j = \\tanh m'_j$\nat $o'_j$", "-", 0.0),
    ("actor_t", "critic_t", "$a'_i$ at $o'_i$", "-", 0.0),
    ("critic", "actor", "$\\nabla_{a_i} Q_i$,\nEq. (10)", "-", 0.0),
]


def maddpg_data_flow() -> Figure:
    """Chapter 05's diagram: which network of agent i reads what, and whose output is whose
    target, in one update (Algorithm 1 with policy estimation, Eqs. 10-13). Every agent has
    the same picture; only the replay buffer is shared."""
    from matplotlib.patches import FancyBboxPatch
    fig, ax = plt.subplots(figsize=(9.5, 6.0))
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.04, 1.0)
    ax.axis("off")
    w, h = 0.25, 0.1
    for name, (x, y, label) in _FLOW_BOXES.items():
        color = "0.92" if name == "replay" else ("#dbe9f6" if name.endswith("_t") else "#fbe3c8")
        ax.add_patch(FancyBboxPatch((x - w / 2, y - h / 2), w, h, boxstyle="round,pad=0.01",
                                    fc=color, ec="0.3"))
        ax.text(x, y, label, ha="center", va="center", fontsize=8.5)
    for a, b, label, style, shift in _FLOW_ARROWS:
        (xa, ya, _), (xb, yb, _) = _FLOW_BOXES[a], _FLOW_BOXES[b]
        if ya == yb:                                      # side to side
            start, end = (xa + np.sign(xb - xa) * w / 2, ya), (xb - np.sign(xb - xa) * w / 2, yb)
        else:                                             # bottom or top edge, shifted sideways
            start = (xa + shift + (xb - xa) * 0.35, ya + np.sign(yb - ya) * h / 2)
            end = (xb + shift, yb - np.sign(yb - ya) * h / 2)
        dashed = style == "--"
        ax.annotate("", end, start, arrowprops=dict(arrowstyle="->", lw=1.3, ls=style,
                                                    color="0.5" if dashed else "k"))
        mid = (np.array(start) + np.array(end)) / 2
        if ya == yb:                                      # centred, above (below in the bottom row)
            above = ya > 0.3
            ax.text(mid[0], mid[1] + (0.06 if above else -0.06), label, fontsize=8, ha="center",
                    va="bottom" if above else "top")
        else:
            right = shift >= 0 and xb >= xa
            ax.text(mid[0] + (0.012 if right else -0.012), mid[1], label, fontsize=8,
                    ha="left" if right else "right", va="center", color="0.4" if dashed else "k")
    ax.text(0.0, -0.03, "orange: trained by a gradient step; blue: targets, moved only by the soft "
            r"update $\theta' \leftarrow \tau\theta + (1-\tau)\theta'$ (dashed)", fontsize=8, color="0.3")
    ax.set_title("One update of agent $i$: who reads whom, and whose output is whose target", fontsize=10)
    return fig


def formations(rollouts: list, titles: list, env_index: int = 0) -> Figure:
    """Side by side, the x-y paths of several rollouts (e.g. one policy driving 3, 5 and 8
    robots): start points o, targets □, final positions *, each panel's axes fitted to its task.
    ``rollouts``: :class:`formation_np.evaluation.rollouts.Rollout` objects; ``titles``: one per panel."""
    fig, axes = plt.subplots(1, len(rollouts), figsize=(4.2 * len(rollouts), 4.4), squeeze=False)
    for ax, ro, title in zip(axes[0], rollouts, titles):
        p, goal = ro.p[:, env_index], ro.desired[-1, env_index]
        for i in range(p.shape[1]):
            c = _color(i)
            ax.plot(p[:, i, 0], p[:, i, 1], color=c, lw=1.2)
            ax.plot(*p[0, i], "o", color=c, ms=7, mfc="white")
            ax.plot(*goal[i], "s", color=c, ms=9, mfc="none", mew=2)
            ax.plot(*p[-1, i], "*", color=c, ms=10)
        lim = np.abs(np.concatenate([p.reshape(-1, 2), goal])).max() + 0.5
        ax.set(xlim=(-lim, lim), ylim=(-lim, lim), aspect="equal", title=title, xlabel="x (m)", ylabel="y (m)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
