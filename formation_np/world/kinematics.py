"""Robot models: the double integrator, Eq. (1), and the unicycle, Eq. (14), driven through the
off-axle feedback linearisation with the kinematic limits (17), (18).

Double integrator (Eq. 1), discretised semi-implicitly (velocity first, then position)::

    q <- clip_speed(q + a dt, v_max),   p <- p + q dt

Unicycle (Eq. 14): axle centre r = (r_x, r_y), heading theta, commands (v, w)::

    r_x' = v cos(theta),  r_y' = v sin(theta),  theta' = w

The off-axle point ``p = r + d (cos theta, sin theta)`` moves with ``p' = J(theta) [v, w]`` with
``J = [[cos, -d sin], [sin, d cos]]``. Its inverse is the linearising map of Sec. IV,
``M(theta) = J^-1 = [[cos, sin], [-sin/d, cos/d]]``, det M = 1/d: commanding
``(v, w) = M(theta) q`` makes p move with exactly the planar velocity q (``chapters/paper.md``,
open decision 2). The limits then clip the commands: |v| <= v_max (17) and |w| <= w_max, i.e. |theta_{t+1} - theta_t|
<= dt w_max (18); the paper's (18) reads "dt v_max", so ``w_max = v_max`` numerically (rad/s).

Shapes: leading axes are free, e.g. (B, N) for B environments of N robots; vectors end in 2.
Units: m, s, rad.
"""
from __future__ import annotations

import numpy as np


def heading_vector(theta: np.ndarray) -> np.ndarray:
    """(cos theta, sin theta), shape ``theta.shape + (2,)``."""
    return np.stack([np.cos(theta), np.sin(theta)], -1)


def linearising_map(theta: np.ndarray, d: float) -> np.ndarray:
    """M(theta, d), shape ``theta.shape + (2, 2)``: planar velocity of the off-axle point -> (v, w)."""
    if not d > 0:
        raise ValueError(f"off-axle distance d must be > 0 m, got {d}")
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, s], -1), np.stack([-s / d, c / d], -1)], -2)


def off_axle_jacobian(theta: np.ndarray, d: float) -> np.ndarray:
    """J(theta, d) = M^-1, shape ``theta.shape + (2, 2)``: (v, w) -> velocity of the off-axle point."""
    if not d > 0:
        raise ValueError(f"off-axle distance d must be > 0 m, got {d}")
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -d * s], -1), np.stack([s, d * c], -1)], -2)


def commands_from_velocity(theta, q, d: float, cs=None):
    """(v, w) = M(theta) q: the commands that move the off-axle point with velocity q.

    theta : (...,) rad;  q : (..., 2) m/s;  cs : optional (cos theta, sin theta) instead of
    theta.  Returns v (...,) m/s and w (...,) rad/s.
    """
    c, s = (np.cos(theta), np.sin(theta)) if cs is None else cs
    v = c * q[..., 0] + s * q[..., 1]
    w = (-s * q[..., 0] + c * q[..., 1]) / d
    return v, w


def clip_speed(q: np.ndarray, v_max: float) -> np.ndarray:
    """Scale every planar vector q (..., 2) down to norm at most v_max (keeps its direction)."""
    x, y = q[..., 0], q[..., 1]
    scale = np.minimum(1.0, v_max / np.maximum(np.sqrt(x * x + y * y), 1e-12))
    return q * np.asarray(scale)[..., None]


def double_integrator_step(p, q, accel, dt: float, v_max: float):
    """One semi-implicit Euler step of Eq. (1) with the speed limit (17).

    p, q, accel : (..., 2) in m, m/s, m/s^2.  Returns the new (p, q).
    """
    q = clip_speed(q + accel * dt, v_max)
    return p + q * dt, q


def unicycle_step(r, theta, q, dt: float, d: float, v_max: float, w_max: float,
                  substeps: int = 4):
    """Drive the unicycle (14) for ``dt`` so its off-axle point follows the planar velocity q.

    Each of ``substeps`` sub-intervals recomputes (v, w) = M(theta) q from the current heading,
    clips them to |v| <= v_max (17) and |w| <= w_max (18), and integrates (14) with the
    midpoint rule (heading at the middle of the sub-interval), exact to second order.

    r : (..., 2) axle centre, m;  theta : (...,) rad;  q : (..., 2) commanded velocity, m/s.
    Returns the new (r, theta) and the last commands (v, w).
    """
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    h = dt / substeps
    rx, ry = np.array(r[..., 0], dtype=float), np.array(r[..., 1], dtype=float)
    q = np.asarray(q, dtype=float)
    theta = np.array(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    for _ in range(int(substeps)):
        v, w = commands_from_velocity(None, q, d, cs=(c, s))
        v = np.minimum(np.maximum(v, -v_max), v_max)        # clip (np.clip is 3x slower here)
        w = np.minimum(np.maximum(w, -w_max), w_max)
        # the middle and the end of the sub-interval are headings theta + e and theta + 2e,
        # e = h w / 2: by the angle-addition formulas one cos/sin pair (of e) gives both
        e = (0.5 * h) * w
        ce, se = np.cos(e), np.sin(e)
        cm, sm = c * ce - s * se, s * ce + c * se            # cos, sin of the midpoint heading
        hv = h * v
        rx += hv * cm
        ry += hv * sm
        c, s = cm * ce - sm * se, sm * ce + cm * se          # cos, sin at the end
        theta = theta + 2.0 * e
    return np.stack([rx, ry], -1), wrap_angle(theta), (v, w)


def off_axle_point(r: np.ndarray, theta: np.ndarray, d: float) -> np.ndarray:
    """p = r + d (cos theta, sin theta), the point the linearisation controls (..., 2), m."""
    return r + d * heading_vector(theta)


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    x = np.asarray(x)
    return x - 2.0 * np.pi * np.floor((x + np.pi) / (2.0 * np.pi))   # 5x faster than a float %
