"""Classical controllers on the same world, for comparison with the learned policy.

Both read the same ``neighbours`` observation the learned policy reads (in the frame of the
robot's reference estimate) and return the same action (acceleration in units of ``a_max``),
so they run unchanged on the point and the unicycle model, through the same evaluation.

* :func:`pd_potential` — consensus-based formation control: a PD law of the double integrator
  towards the desired position of Eq. (15) (computed from the robot's consensus estimate),
  plus an artificial-potential repulsion from every robot closer than ``d0`` (Khatib 1986):

      a_i = k_p e_i - k_d q_i + sum_j k_r (1/d_ij - 1/d0) / d_ij^2 * (p_i - p_j) / d_ij

* :func:`orca` — reciprocal velocity obstacles in the spirit of ORCA (van den Berg et al. 2011):
  each robot prefers the velocity ``v_pref = k_p e_i`` (capped at v_max), every neighbour j
  adds the half-plane of velocities that avoid j for ``horizon`` seconds if each robot takes
  half of the avoidance, and the robot takes the velocity closest to v_pref inside all
  half-planes and the speed disc; the acceleration steers its velocity state there in one step.
  Known limit: in an *exactly* symmetric head-on swap both robots can stop apart and stay there
  (ORCA's symmetric deadlock); the slightest asymmetry, even float rounding, resolves it.
"""
from __future__ import annotations

import numpy as np

from formation_np.config import EnvConfig
from formation_np.env import observation_slices


def _split(obs: np.ndarray, robot: str):
    """q (B, N, 2), error (B, N, 2), rel_pos and rel_vel (B, N, N-1, 2), own actual velocity."""
    B, N, _ = obs.shape
    sl = observation_slices(N, "neighbours", robot)
    q, err = obs[..., sl["q"]], obs[..., sl["error"]]
    rel_p = obs[..., sl["rel_pos"]].reshape(B, N, N - 1, 2)
    rel_v = obs[..., sl["rel_vel"]].reshape(B, N, N - 1, 2)
    vel = obs[..., sl["vel"]] if robot == "unicycle" else q
    return q, err, rel_p, rel_v, vel


def pd_potential(config: EnvConfig, kp: float = 1.0, kd: float = 1.6, k_rep: float = 0.6,
                 d0: float = 1.0):
    """PD towards the consensus-estimated formation position plus potential-field repulsion.

    Gains: kp (1/s^2), kd (1/s), k_rep (m^3/s^2), influence distance d0 (m). Returns a policy
    ``obs (B, N, O) -> action (B, N, 2)``."""
    if config.observation != "neighbours":
        raise ValueError("the baselines read the 'neighbours' observation")

    def policy(obs):
        q, err, rel_p, _, _ = _split(obs, config.robot)
        d = np.linalg.norm(rel_p, axis=-1, keepdims=True)                 # (B, N, N-1, 1)
        push = np.where(d < d0, k_rep * (1.0 / d - 1.0 / d0) / d ** 2, 0.0) * (-rel_p / d)
        a = kp * err - kd * q + push.sum(2)
        return np.clip(a / config.a_max, -1.0, 1.0)

    return policy


def _closest_feasible(v_pref: np.ndarray, point: np.ndarray, direction: np.ndarray, v_max: float):
    """argmin |v - v_pref| subject to det(direction_k, point_k - v) <= 0 for every k, |v| <= v_max.

    v_pref (M, 2); point, direction (M, K, 2), direction unit. The optimum of this small convex
    problem is v_pref, a projection onto one boundary, or a vertex of two boundaries, so all of
    those are enumerated and the feasible one closest to v_pref is kept. If no point satisfies
    every constraint, the candidate with the smallest largest violation is taken (as ORCA's
    third linear program does). Returns (M, 2)."""
    M, K, _ = point.shape
    cand = [v_pref[:, None], (v_pref * np.minimum(1.0, v_max / np.maximum(np.linalg.norm(v_pref, axis=-1, keepdims=True), 1e-12)))[:, None]]
    # projections of v_pref onto each line
    t = ((v_pref[:, None] - point) * direction).sum(-1, keepdims=True)
    cand.append(point + t * direction)
    # line / circle intersections
    pd = (point * direction).sum(-1, keepdims=True)
    disc = pd ** 2 + v_max ** 2 - (point * point).sum(-1, keepdims=True)
    root = np.sqrt(np.maximum(disc, 0.0))
    for sgn in (-1.0, 1.0):
        cand.append(point + (-pd + sgn * root) * direction)
    # line / line intersections
    if K > 1:
        i, j = np.triu_indices(K, 1)
        di, dj, pi, pj = direction[:, i], direction[:, j], point[:, i], point[:, j]
        den = di[..., 0] * dj[..., 1] - di[..., 1] * dj[..., 0]
        num = dj[..., 0] * (pi - pj)[..., 1] - dj[..., 1] * (pi - pj)[..., 0]
        s = np.where(np.abs(den) > 1e-9, num / np.where(np.abs(den) > 1e-9, den, 1.0), np.nan)
        cand.append(pi + s[..., None] * di)
    # sample the speed circle too, for the infeasible fallback
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    ring = v_max * np.stack([np.cos(ang), np.sin(ang)], -1)
    cand += [np.broadcast_to(ring, (M, 32, 2)), np.zeros((M, 1, 2))]
    c = np.concatenate(cand, 1)                                          # (M, C, 2)
    c = np.where(np.isfinite(c), c, 1e9)
    rel = point[:, None] - c[:, :, None]                                 # (M, C, K, 2)
    viol = direction[:, None, :, 0] * rel[..., 1] - direction[:, None, :, 1] * rel[..., 0]
    worst = np.maximum(viol.max(-1), np.linalg.norm(c, axis=-1) - v_max)   # (M, C)
    feasible = worst <= 1e-7
    dist = np.linalg.norm(c - v_pref[:, None], axis=-1)
    score = np.where(feasible, dist, np.inf)
    any_ok = feasible.any(1)
    best = np.where(any_ok, score.argmin(1), np.where(np.linalg.norm(c, axis=-1) <= v_max + 1e-7, worst, np.inf).argmin(1))
    return c[np.arange(M), best]


def orca(config: EnvConfig, v_max: float = 1.0, kp: float = 1.0, radius: float = 0.65,
         horizon: float = 2.0):
    """Reciprocal velocity obstacles towards the consensus-estimated formation positions.

    radius: combined radius that pairs keep (m), a little above the safe distance of (16);
    horizon: time over which a velocity must be collision-free (s). Returns a policy."""
    if config.observation != "neighbours":
        raise ValueError("the baselines read the 'neighbours' observation")
    dt, R = config.dt, radius

    def policy(obs):
        q, err, rel_p, rel_v, vel = _split(obs, config.robot)
        B, N = obs.shape[:2]
        v_pref = kp * err
        v_pref = v_pref * np.minimum(1.0, v_max / np.maximum(np.linalg.norm(v_pref, axis=-1, keepdims=True), 1e-12))
        p = rel_p                                            # other minus me
        v = -rel_v                                           # me minus other
        dist2 = (p * p).sum(-1, keepdims=True)
        # outside the combined radius: project onto the truncated cone of horizon ``horizon``
        w = v - p / horizon
        w2 = (w * w).sum(-1, keepdims=True)
        dot1 = (w * p).sum(-1, keepdims=True)
        on_circle = (dot1 < 0) & (dot1 ** 2 > R ** 2 * w2)
        wl = np.sqrt(np.maximum(w2, 1e-12))
        unit_w = w / wl
        dir_c = np.stack([unit_w[..., 1], -unit_w[..., 0]], -1)
        u_c = (R / horizon - wl) * unit_w
        leg = np.sqrt(np.maximum(dist2 - R ** 2, 0.0))
        px, py = p[..., :1], p[..., 1:]
        left = np.concatenate([px * leg - py * R, px * R + py * leg], -1) / np.maximum(dist2, 1e-12)
        right = -np.concatenate([px * leg + py * R, -px * R + py * leg], -1) / np.maximum(dist2, 1e-12)
        det_pw = px * w[..., 1:] - py * w[..., :1]
        dir_l = np.where(det_pw > 0, left, right)
        u_l = (v * dir_l).sum(-1, keepdims=True) * dir_l - v
        direction = np.where(on_circle, dir_c, dir_l)
        u = np.where(on_circle, u_c, u_l)
        # already inside: push out within one step
        w_in = v - p / dt
        wl_in = np.sqrt(np.maximum((w_in * w_in).sum(-1, keepdims=True), 1e-12))
        unit_in = w_in / wl_in
        inside = dist2 <= R ** 2
        direction = np.where(inside, np.stack([unit_in[..., 1], -unit_in[..., 0]], -1), direction)
        u = np.where(inside, (R / dt - wl_in) * unit_in, u)
        point = vel[:, :, None] + 0.5 * u                    # each robot takes half the avoidance
        new_v = _closest_feasible(v_pref.reshape(-1, 2), point.reshape(B * N, N - 1, 2),
                                  direction.reshape(B * N, N - 1, 2), v_max).reshape(B, N, 2)
        return np.clip((new_v - q) / (dt * config.a_max), -1.0, 1.0)

    return policy


CONTROLLERS = {"pd_potential": pd_potential, "orca": orca}
