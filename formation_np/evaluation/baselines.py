"""Classical controllers on the same world, for comparison with the learned policy.

Both read the same ``all`` observation the learned policy reads (in the frame of the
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

Velocity feed-forward. A law that only sees the error e_i lags a moving target: ORCA by
|v_d| / k_p, PD by k_d |v_d| / k_p, where v_d is the velocity of the robot's desired point. Both
take an optional ``feedforward`` v_d (in the frame of the robot's reference estimate, like the
observation): ORCA then prefers ``v_pref = k_p e_i + v_d`` and PD applies
``a_i = k_p e_i + k_d (v_d - q_i) + repulsion``, and both track without lag.
:class:`ReferenceFeedForward` computes v_d for a scenario whose reference moves at a constant
velocity (``Scenario.reference_velocity``).
"""
from __future__ import annotations

import numpy as np

from formation_np.config import EnvConfig
from formation_np.world.consensus import rotate
from formation_np.world.observation import observation_slices
from formation_np.world.scenario import Scenario


def baseline_world(env_cfg: EnvConfig) -> EnvConfig:
    """The world of a learned policy's ``env_cfg`` as the baselines drive it: their own
    interface, the acceleration action and the full "all" observation, without the "nearest"
    observation's options (the capped error, the crowd map); robot model, reward, limits,
    links and noise stay the policy's, so both meet the same world."""
    return env_cfg.replace(action="acceleration", observation="all", own_state=True,
                           neighbour_velocity="relative", velocity_map="linear", prior_gain=0.0,
                           error_clip=0.0, crowd_sectors=0)


def _split(obs: np.ndarray, robot: str):
    """q (B, N, 2), error (B, N, 2), rel_pos and rel_vel (B, N, N-1, 2), own actual velocity."""
    B, N, _ = obs.shape
    sl = observation_slices(N, "all", robot)
    q, err = obs[..., sl["q"]], obs[..., sl["error"]]
    rel_p = obs[..., sl["rel_pos"]].reshape(B, N, N - 1, 2)
    rel_v = obs[..., sl["rel_vel"]].reshape(B, N, N - 1, 2)
    vel = obs[..., sl["vel"]] if "vel" in sl else q
    return q, err, rel_p, rel_v, vel


def desired_point_velocity(offsets: np.ndarray, reference_velocity, theta_c: float,
                           dt: float) -> np.ndarray:
    """Velocity (N, 2) m/s of every robot's desired point of Eq. (15) over the next step, in the
    frame of a reference estimate at angle ``theta_c`` (rad) that moves like the reference.

    The reference [x_c, y_c, theta_c] moves at reference_velocity = (v_x, v_y, omega) (world
    frame; m/s, m/s, rad/s), so p^d_i = c + R(theta_c) f_i moves in one step by
    dt v_xy + R(theta_c) (R(omega dt) - I) f_i; in the estimate's frame (rotated by -theta_c)
    that is  v_d,i = R(-theta_c) v_xy + (R(omega dt) - I) f_i / dt  =  R(-theta_c) v_xy +
    omega J f_i + O(omega^2 dt), with J the 90-degree turn. Exact per step, as the environment
    advances the estimates by dt times the reference velocity."""
    offsets = np.asarray(offsets, float)
    vx, vy, omega = (float(v) for v in np.asarray(reference_velocity, float))
    v_xy = rotate(np.array([vx, vy]), -theta_c)                         # (2,)
    turn = (rotate(offsets, omega * dt) - offsets) / dt                  # (N, 2)
    return v_xy + turn


class ReferenceFeedForward:
    """The desired points' velocities v_d (B, N, 2) for the baselines' ``feedforward``, when the
    scenario's reference moves at its constant ``reference_velocity``.

    Valid while every robot's estimate equals the reference (``EnvConfig.initial_estimate =
    "reference"``, the default): then the frame angle of every robot at step t is
    theta_c(t) = theta_c0 + omega t dt, with theta_c0 the scenario's, or with ``references``
    (B, 3) each environment's own [x_c, y_c, theta_c] at t = 0 (the rollouts of
    ``formation_np.evaluation.rollouts.rollout(..., references)``, as the hard suite runs them). The
    observation does not carry theta_c, so this object counts its calls: one call per control
    step, starting at step 0. It is therefore *stateful*: use one instance per rollout, or call
    :meth:`reset` before the next one."""

    def __init__(self, scenario: Scenario, dt: float, references=None):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a time step > 0 s, got {dt!r}")
        self.offsets = np.asarray(scenario.offsets, float)
        if references is None:
            self.theta0 = float(scenario.reference[2])
        else:
            refs = np.asarray(references, float)
            if refs.ndim != 2 or refs.shape[1] != 3 or not np.all(np.isfinite(refs)):
                raise ValueError(f"references must be finite [x_c, y_c, theta_c] rows (B, 3), got shape {refs.shape}")
            self.theta0 = refs[:, 2]                                   # (B,)
        self.velocity = np.asarray(scenario.reference_velocity, float)
        self.dt = float(dt)
        self.t = 0

    def reset(self) -> None:
        """Back to step 0 (a new rollout)."""
        self.t = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        theta = self.theta0 + self.velocity[2] * self.t * self.dt
        self.t += 1
        if np.ndim(theta) == 0:
            v = desired_point_velocity(self.offsets, self.velocity, theta, self.dt)
        else:                                   # one frame angle per environment
            v = np.stack([desired_point_velocity(self.offsets, self.velocity, th, self.dt) for th in theta])
        return np.broadcast_to(v, obs.shape[:2] + (2,))


def _feedforward(feedforward, obs: np.ndarray) -> np.ndarray:
    """v_d (B, N, 2) from ``feedforward``: None (zero), an array broadcasting to (B, N, 2), or a
    callable ``obs -> (B, N, 2)`` called once per control step."""
    shape = obs.shape[:2] + (2,)
    if feedforward is None:
        return np.zeros(shape)
    v = feedforward(obs) if callable(feedforward) else feedforward
    try:
        return np.broadcast_to(np.asarray(v, float), shape)
    except ValueError:
        raise ValueError(f"feedforward must broadcast to (B, N, 2) = {shape}, "
                         f"got shape {np.shape(v)}") from None


def pd_potential(config: EnvConfig, kp: float = 1.0, kd: float = 1.6, k_rep: float = 0.6,
                 d0: float = 1.0, feedforward=None):
    """PD towards the consensus-estimated formation position plus potential-field repulsion.

    Gains: kp (1/s^2), kd (1/s), k_rep (m^3/s^2), influence distance d0 (m). ``feedforward``:
    the desired point's velocity v_d (m/s, estimate frame; see :func:`_feedforward` for the
    forms), giving a = kp e + kd (v_d - q) + repulsion; None: v_d = 0. Returns a policy
    ``obs (B, N, O) -> action (B, N, 2)``."""
    if config.observation != "all":
        raise ValueError("the baselines read the 'all' observation")

    def policy(obs):
        q, err, rel_p, _, _ = _split(obs, config.robot)
        d = np.linalg.norm(rel_p, axis=-1, keepdims=True)                 # (B, N, N-1, 1)
        # two robots at the same point (d = 0) give no direction to push along: they add no
        # push (the clip below bounds any push that has one), instead of 0/0 = NaN
        d_safe = np.maximum(d, 1e-9)
        push = np.where(d < d0, k_rep * (1.0 / d_safe - 1.0 / d0) / d_safe ** 2, 0.0) * (-rel_p / d_safe)
        a = kp * err + kd * (_feedforward(feedforward, obs) - q) + push.sum(2)
        return np.clip(a / config.a_max, -1.0, 1.0)

    return policy


#: bytes of the candidate-by-constraint table of one chunk of :func:`_closest_feasible`
_CHUNK_BYTES = 1 << 26


def _closest_feasible(v_pref: np.ndarray, point: np.ndarray, direction: np.ndarray, v_max: float):
    """argmin |v - v_pref| subject to det(direction_k, point_k - v) <= 0 for every k, |v| <= v_max.

    v_pref (M, 2); point, direction (M, K, 2), direction unit. The optimum of this small convex
    problem is v_pref, a projection onto one boundary, or a vertex of two boundaries, so all of
    those are enumerated and the feasible one closest to v_pref is kept. If no point satisfies
    every constraint, the candidate with the smallest largest violation is taken (as ORCA's
    third linear program does). Returns (M, 2).

    Work and memory per robot grow as K^3 (K^2 / 2 vertices, each checked against K lines), so
    K must be small (:func:`orca` bounds it by ``max_neighbors``), and the M robots are solved
    in chunks of at most ``_CHUNK_BYTES`` of table: each robot's problem is its own, so the
    chunks give exactly the numbers of one pass."""
    M, K, _ = point.shape
    C = 2 + 3 * K + K * (K - 1) // 2 + 33                  # candidates per robot, as built below
    rows = max(1, _CHUNK_BYTES // (16 * C * max(K, 1)))
    if M > rows:
        return np.concatenate([_closest_feasible(v_pref[i:i + rows], point[i:i + rows],
                                                 direction[i:i + rows], v_max)
                               for i in range(0, M, rows)])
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


def nearest_neighbours(rel_p: np.ndarray, rel_v: np.ndarray, max_neighbors: int,
                       neighbor_dist: float):
    """Each robot's neighbour set, as RVO2 builds it: its ``max_neighbors`` nearest others,
    of which those farther than ``neighbor_dist`` (m) do not count.

    rel_p, rel_v (B, N, N-1, 2): the other robots' relative positions and velocities. Returns
    rel_p, rel_v (B, N, K, 2) with K = min(N-1, max_neighbors), the kept neighbours in their
    original order (so that with K = N-1 the arrays are the input's, and ORCA's numbers those
    of the full set), and ``far`` (B, N, K, 1), True for a kept neighbour beyond
    ``neighbor_dist``. The selection is ``np.argpartition``: O(N) per robot."""
    if rel_p.shape[2] > max_neighbors:
        d2 = (rel_p * rel_p).sum(-1)
        idx = np.sort(np.argpartition(d2, max_neighbors - 1, axis=-1)[..., :max_neighbors], -1)
        rel_p = np.take_along_axis(rel_p, idx[..., None], 2)
        rel_v = np.take_along_axis(rel_v, idx[..., None], 2)
    far = (rel_p * rel_p).sum(-1, keepdims=True) > neighbor_dist ** 2
    return rel_p, rel_v, far


def orca(config: EnvConfig, v_max: float = 1.0, kp: float = 1.0, radius: float = 0.65,
         horizon: float = 2.0, feedforward=None, max_neighbors: int = 10,
         neighbor_dist: float = 15.0):
    """Reciprocal velocity obstacles towards the consensus-estimated formation positions.

    radius: combined radius that pairs keep (m), a little above the safe distance of (16);
    horizon: time over which a velocity must be collision-free (s); ``feedforward``: the desired
    point's velocity v_d (m/s, estimate frame), giving v_pref = kp e + v_d (None: v_d = 0).
    ``max_neighbors``, ``neighbor_dist`` (m): each robot avoids only its ``max_neighbors``
    nearest others within ``neighbor_dist`` (RVO2's parameters, and its example values), so
    that a step costs O(N) per robot, not O(N^3) (:func:`nearest_neighbours`). Beyond
    radius + 6 v_max horizon (12.65 m here) a neighbour's half-plane cannot cut the speed disc
    (their relative velocity is at most 2 v_max), so 15 m loses nothing; with at most 10 others
    (N <= 11) every robot is a neighbour and the numbers are those of the full set.
    Returns a policy."""
    if config.observation != "all":
        raise ValueError("the baselines read the 'all' observation")
    if isinstance(max_neighbors, bool) or not isinstance(max_neighbors, (int, np.integer)) \
            or max_neighbors < 1:
        raise ValueError(f"max_neighbors must be an integer >= 1, got {max_neighbors!r}")
    if not (isinstance(neighbor_dist, (int, float, np.floating)) and neighbor_dist > 0
            and np.isfinite(neighbor_dist)):
        raise ValueError(f"neighbor_dist must be a distance > 0 m, got {neighbor_dist!r}")
    dt, R = config.dt, radius

    def policy(obs):
        q, err, rel_p, rel_v, vel = _split(obs, config.robot)
        B, N = obs.shape[:2]
        rel_p, rel_v, far = nearest_neighbours(rel_p, rel_v, int(max_neighbors), neighbor_dist)
        K = rel_p.shape[2]
        v_pref = kp * err + _feedforward(feedforward, obs)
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
        if far.any():        # a neighbour beyond neighbor_dist: the line v_y >= -10^6 v_max,
            direction = np.where(far, np.array([1.0, 0.0]), direction)      # which never binds
            point = np.where(far, np.array([0.0, -1e6 * max(v_max, 1.0)]), point)
        new_v = _closest_feasible(v_pref.reshape(-1, 2), point.reshape(B * N, K, 2),
                                  direction.reshape(B * N, K, 2), v_max).reshape(B, N, 2)
        return np.clip((new_v - q) / (dt * config.a_max), -1.0, 1.0)

    return policy


#: name -> controller: ``make(config: EnvConfig) -> policy``, a policy being any function
#: obs (B, N, O) -> actions (B, N, 2) in [-1, 1] (units of a_max) that reads the "all"
#: observation. The evaluation CLI and the study read this registry: adding a controller is
#: adding an entry, ``CONTROLLERS["mine"] = make`` (README, chapter 10)
CONTROLLERS = {"pd_potential": pd_potential, "orca": orca}


def controller_for(name: str, config: EnvConfig, scenario: Scenario | None = None,
                   references=None, feedforward: bool = True):
    """The classical controller ``name`` of :data:`CONTROLLERS` in the world ``config`` for the
    task ``scenario``: when its reference moves (and ``feedforward`` is on) with the desired
    points' velocity fed forward, a fresh :class:`ReferenceFeedForward` for the rollouts around
    ``references`` (B, 3) if given (stateful: the controller serves one batch of rollouts)."""
    if name not in CONTROLLERS:
        raise ValueError(f"policy must be a callable or one of the controllers {sorted(CONTROLLERS)}, "
                         f"got {name!r}")
    moving = scenario is not None and feedforward and bool(np.any(scenario.reference_velocity))
    return CONTROLLERS[name](config, feedforward=ReferenceFeedForward(scenario, config.dt, references)
                             if moving else None)
