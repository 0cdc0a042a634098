"""What every robot observes: the layout of its observation and how it is computed from the world.

Three observations (``EnvConfig.observation``): "paper" (the robot alone), "all" (every other
robot, in index order) and "nearest" (the k nearest others, for any N). Their names before
issue 29, "neighbours" for "all" and "local" for "nearest", are still accepted
(:data:`OLD_NAMES`: old checkpoints' configurations and ``--set`` use them).

Observation of robot i (``observation="all"``), every vector rotated into the frame of
robot i's reference estimate (angle theta_ci), so the policy is blind to where the formation
stands and how it is turned. Others j are taken in index order, j != i:

=========================  =========  ======================================================
slice                      units      meaning
=========================  =========  ======================================================
0:2                        m/s        q_i, own velocity state (the commanded planar velocity)
2:4                        m          p^d_i - p_i, error to the own desired position
4 : 4+2(N-1)               m          p_j - p_i, relative positions of the others
4+2(N-1) : 4+4(N-1)        m/s        v_j - v_i, relative actual velocities of the others
(robot model) the rest     see below  the robot model's own entries (unicycle: v_i, heading)
=========================  =========  ======================================================

``observation="paper"`` (o_i = s_i; ``chapters/paper.md``, open decision 5): p_i - c_i (m),
q_i (m/s), p^d_i - p_i (m), then the robot model's own entries; robot i sees no other robot.

``observation="nearest"``: the same width for any N and blind to the robots' numbering (one
policy for every formation, :mod:`formation_np.learners.parameter_sharing`). The others are the k = ``k_nearest``
nearest robots, sorted by distance (nearest first; equal distances in index order); with fewer
than k others the empty slots are zeros with mask 0 (and ``neighbours`` points them at robot 0,
which the mask then hides from the critic). In the frame of robot i's reference estimate:

=========================  =========  ======================================================
slice                      units      meaning (and why it is there)
=========================  =========  ======================================================
0:2                        m/s        q_i: the own velocity state (the set-point it moves at)
2:4                        m          p^d_i - p_i: where to go (its length capped
                                      at ``EnvConfig.error_clip`` if set)
4:6                        m/s        v^d_i: the desired point's velocity, from the task's
                                      reference velocity (vx, vy, omega) and f_i, turned
                                      into the frame of the robot's estimate: the
                                      feed-forward a moving reference needs, since a law
                                      that sees only the error must lag to move at all
6 : 6+2k                   m          p_j - p_i of the k nearest, nearest first: whom to avoid
6+2k : 6+4k                m/s        v_j - v_i of the same robots (actual velocities v, not
                                      the set-points q): who is closing in
6+4k : 6+5k                1          b_l = 1 if slot l holds a robot, 0 if padded (N - 1 < k): a
                                      zero relative position must not read as "on top of me"
(crowd map) S, S           1, m/s     ``EnvConfig.crowd_sectors`` S > 0: every robot within a
                                      radius, by bearing sector, and how fast they close
                                      in (:func:`crowd_map`)
(robot model) the rest     see below  the robot model's own entries (unicycle: v_i, heading)
=========================  =========  ======================================================

Nothing in it names a robot or counts them: renumbering the robots permutes the rows of the
observation and nothing else, and a policy of it drives 3 or 8 robots alike.
With ``EnvConfig.own_state = False`` the robot's own motion is left out (q_i and the robot
model's entries): the same order without those rows (a velocity set-point policy needs no own motion
to steer, and fed back it kept a trained policy from coming to rest; see ``EnvConfig.own_state``).

The desired point's velocity is computed from the task's reference velocity, which every robot
is given with its offset f_i (a reference that moves at a known, constant rate is part of the
task, like the formation), and not from differencing the robot's consensus estimate: the
estimate's rate is the reference's once consensus has converged, and before that it carries the
consensus transient, which is an error the robot already sees in p^d_i - p_i. Only the rotation
into the robot's own frame uses its estimate theta_ci.

The robot model's own entries come last, in the order its ``observation`` declares them
(:class:`formation_np.world.robots.Entry`: name, width, unit, meaning, how to read it, its bound);
the point robot adds none, the unicycle these (in the frame of robot i's estimate):

=========================  =========  ======================================================
entry                      units      meaning
=========================  =========  ======================================================
"vel", 2                   m/s        v_i, own actual off-axle velocity over the last step
"heading", 2               1          cos, sin of theta_i - theta_ci, own heading
=========================  =========  ======================================================

:func:`observation_slices` is the layout (name -> slice), :class:`Observation` computes it for
a :class:`formation_np.world.env.FormationEnv`. Shapes: B environments, N robots, O numbers a robot;
positions m, velocities m/s, angles rad.
"""
from __future__ import annotations

import numpy as np

from formation_np.world.consensus import rotate
from formation_np.world.robots import ROBOTS

#: the observations, ``EnvConfig.observation``: the robot alone, all other robots, the k nearest
OBSERVATIONS = ("paper", "all", "nearest")
#: an observation's name before issue 29 -> its name now (still accepted everywhere)
OLD_NAMES = {"neighbours": "all", "local": "nearest"}


def observation_name(name: str) -> str:
    """The observation ``name`` under its name now (an old name of :data:`OLD_NAMES` is
    replaced, any other returned as it is)."""
    return OLD_NAMES.get(name, name) if isinstance(name, str) else name


def observation_slices(n_agents: int, observation: str = "all", robot: str = "unicycle",
                       k_nearest: int = 3, own_state: bool = True, crowd_sectors: int = 0) -> dict:
    """Name -> slice of one robot's observation (the tables in the module docstring).

    Names: "q", "error", and for "all" "rel_pos", "rel_vel"; for "paper" "pos";
    for "nearest" "ref_vel", "rel_pos", "rel_vel" (of the ``k_nearest`` nearest) and "mask";
    then the robot model's own entries (``ROBOTS[robot].observation``; the unicycle's "vel",
    own actual velocity, and "heading", cos and sin).
    ``own_state=False`` ("nearest" only, ``EnvConfig.own_state``) leaves out the robot's own
    motion: "q" and the robot model's entries. ``crowd_sectors`` S > 0 ("nearest" only,
    ``EnvConfig.crowd_sectors``) adds "crowd" and "crowd_closing" (S each, :func:`crowd_map`)
    after the mask."""
    k = 2 * (n_agents - 1)
    observation = observation_name(observation)
    if observation == "all":
        names = [("q", 2), ("error", 2), ("rel_pos", k), ("rel_vel", k)]
    elif observation == "nearest":
        names = [("q", 2), ("error", 2), ("ref_vel", 2), ("rel_pos", 2 * k_nearest),
                 ("rel_vel", 2 * k_nearest), ("mask", k_nearest)]
        if crowd_sectors:
            names += [("crowd", crowd_sectors), ("crowd_closing", crowd_sectors)]
    else:
        names = [("pos", 2), ("q", 2), ("error", 2)]
    own = [(e.name, e.width) for e in ROBOTS[robot].observation]  # formation_np.world.robots
    if crowd_sectors and observation != "nearest":
        raise ValueError(f"crowd_sectors is an option of the 'nearest' observation, got {observation!r}")
    if not own_state:
        if observation != "nearest":
            raise ValueError(f"own_state=False is an option of the 'nearest' observation, got {observation!r}")
        names, own = [(n, w) for n, w in names if n != "q"], []
    out, off = {}, 0
    for name, width in names + own:
        if name in out:
            raise ValueError(f"robot model {robot!r}: its observation entry {name!r} is already an "
                             f"entry of the {observation!r} observation: give it another name")
        out[name] = slice(off, off + width)
        off += width
    return out


def observation_width(n_agents: int, observation: str = "all", robot: str = "unicycle",
                      k_nearest: int = 3, own_state: bool = True, crowd_sectors: int = 0) -> int:
    """O, the length of one robot's observation (:func:`observation_slices`), without building
    a world (whose "all" observation map alone is O(N^2) numbers)."""
    return max(s.stop for s in observation_slices(n_agents, observation, robot, k_nearest,
                                                  own_state, crowd_sectors).values())


def config_width(n_agents: int, config) -> int:
    """:func:`observation_width` of the world an :class:`formation_np.config.EnvConfig` describes."""
    return observation_width(n_agents, config.observation, config.robot, config.k_nearest,
                             config.own_state, config.crowd_sectors)


def pair_distances(p: np.ndarray) -> np.ndarray:
    """Distances between every two robots, (B, N, N), m; +inf on the diagonal."""
    n = p.shape[-2]
    # written out as dx^2 + dy^2: a NumPy sum over an axis of length 2 is slow
    dx = p[..., :, None, 0] - p[..., None, :, 0]
    dy = p[..., :, None, 1] - p[..., None, :, 1]
    return np.sqrt(dx * dx + dy * dy) + np.where(np.eye(n, dtype=bool), np.inf, 0.0)


def observation_terms(n_agents: int, observation: str = "all"):
    """The linear part of the "all" and "paper" observations (the module docstring's
    tables without the rotation and without the robot model's own entries), as the two states
    each entry subtracts.

    Every planar entry k of robot i's observation is one state minus another, or one state:
    e_ik = S[plus[i P + k]] - S[minus[i P + k]], with S the robots' planar states stacked as
    rows f N + j (f = p, vel, q, p^d, c_xy; robot j) and one zero row 5 N appended (the
    "minus" of an entry that subtracts nothing). Returns (plus, minus), (N P,) int each; P
    planar entries a robot. O(N^2) numbers, where the dense map (:func:`observation_map`) has
    O(N^3).
    """
    N, observation = n_agents, observation_name(observation)
    P_, V, Q, D, C = (f * N for f in range(5))        # the first row of each state in S
    Z = 5 * N                                          # the zero row
    i = np.arange(N)[:, None]                          # (N, 1): robot i's rows
    if observation == "all":
        k = np.arange(N - 1)[None]
        others = k + (k >= i)                          # (N, N - 1): the others j != i, in index order
        terms = [(Q + i, Z), (D + i, P_ + i), (P_ + others, P_ + i), (V + others, V + i)]
    else:
        terms = [(P_ + i, C + i), (Q + i, Z), (D + i, P_ + i)]
    pairs = [np.broadcast_arrays(plus, minus, i)[:2] for plus, minus in terms]   # (N, width) each
    return tuple(np.concatenate([pm[s] for pm in pairs], axis=1).reshape(-1) for s in (0, 1))


def observation_map(n_agents: int, observation: str = "all") -> np.ndarray:
    """:func:`observation_terms` as a dense matrix L, (N P, 5 N): e_ik = sum_{f, j} L[i P + k,
    f N + j] s_fj, +1 on the state an entry adds and -1 on the one it subtracts. For reading
    (chapter 08 prints it) and small N only: it holds 10 N^3 numbers (2.7 GB at N = 256);
    :class:`Observation` gathers the two states of each entry instead."""
    plus, minus = observation_terms(n_agents, observation)
    rows = np.arange(len(plus))
    L = np.zeros((len(plus), 5 * n_agents + 1))
    L[rows, plus] = 1.0
    L[rows, minus] -= 1.0
    return L[:, :-1].copy()


class Observation:
    """The observation of the N robots of one world configuration (``EnvConfig.observation``,
    ``robot``, ``k_nearest``, ``own_state``): its layout and, called, its values.

    ``slices`` (name -> slice, :func:`observation_slices`), ``width`` O, ``entries`` the robot
    model's own entries it holds (:class:`formation_np.world.robots.Entry`, in layout order);
    ``observation(world, idx)`` -> (B', N, O) for the environments ``idx`` (a slice or an index
    array) of the :class:`formation_np.world.env.FormationEnv` ``world``."""

    def __init__(self, n_agents: int, config):
        self.config = config
        self.slices = observation_slices(n_agents, config.observation, config.robot,
                                         config.k_nearest, config.own_state, config.crowd_sectors)
        self.width = max(s.stop for s in self.slices.values())
        self.entries = [e for e in ROBOTS[config.robot].observation if e.name in self.slices]
        self.terms = (observation_terms(n_agents, config.observation)
                      if config.observation != "nearest" else None)

    def __call__(self, world, idx) -> np.ndarray:
        obs = self.local(world, idx) if self.terms is None else self.linear(world, idx)
        frame = world.frame(idx)
        for e in self.entries:                       # the robot model's own entries
            obs[..., self.slices[e.name]] = e.value(world, idx, frame)
        return obs

    def linear(self, world, idx) -> np.ndarray:
        """The "all" or "paper" observation (B', N, O) of environments ``idx`` without
        the robot model's entries (left unset). The planar entries are differences of the
        stacked states, picked by :func:`observation_terms` (the product with
        :func:`observation_map`, without its zeros: the same numbers, in O(N^2) memory), for x
        and y together, rotated by -theta_ci: (x, y) -> (c x + s y, c y - s x). The work runs on
        (N, P, B) blocks, whose long last axis suits NumPy."""
        N = world.N
        p = world.p[idx]
        B = len(p)
        S = np.empty((2, 5 * N + 1, B))                                   # (x | y, f N + j, B)
        for f, a in enumerate((p, world.vel[idx], world.q[idx], world.p_des[idx], world.est[idx, :, :2])):
            S[:, f * N:(f + 1) * N] = a.transpose(2, 1, 0)
        S[:, 5 * N] = 0.0                                                 # observation_terms' zero row
        X, Y = self.planar(S).reshape(2, N, -1, B)                        # world frame (N, P, B) each
        cf, sf = world.frame(idx)
        c, s = (np.ascontiguousarray(a.T)[:, None] for a in (cf, sf))     # (N, 1, B)
        obs = np.empty((B, N, self.width))
        P2 = 2 * X.shape[1]
        obs[..., 0:P2:2] = (c * X + s * Y).transpose(2, 0, 1)
        obs[..., 1:P2:2] = (c * Y - s * X).transpose(2, 0, 1)
        return obs

    def planar(self, S: np.ndarray) -> np.ndarray:
        """The planar entries (2, N P, B) in the world frame from the stacked states S
        (2, 5 N + 1, B): one subtraction of two gathered rows per entry."""
        plus, minus = self.terms
        return S.take(plus, axis=1) - S.take(minus, axis=1)

    def local(self, world, idx) -> np.ndarray:
        """The "nearest" observation (second table of the module docstring) of environments
        ``idx`` without the robot model's entries (left zero); also sets ``world.neighbours``
        and ``world.neighbour_mask`` of those rows (the order the shared critic reads,
        formation_np.learners.parameter_sharing)."""
        cfg, N = self.config, world.N
        k = cfg.k_nearest
        m = min(k, N - 1)                                                  # slots that hold a robot
        p, vel = world.p[idx], world.vel[idx]
        B = len(p)
        dist = pair_distances(p)
        # the m nearest others, nearest first (a stable sort: ties keep index order)
        nbr = np.argsort(dist, axis=-1, kind="stable")[..., :m]          # (B, N, m)
        rows = np.arange(B)[:, None, None]
        rel_p = p[rows, nbr] - p[:, :, None]                              # (B, N, m, 2) world frame
        rel_v = vel[rows, nbr] - vel[:, :, None] if cfg.neighbour_velocity == "relative" else vel[rows, nbr]
        cs = world.frame(idx)                                             # (B, N) each
        back = (cs[0][..., None], -cs[1][..., None])                      # rotation by -theta_ci
        sl = self.slices
        obs = np.zeros((B, N, self.width))
        if "q" in sl:
            obs[..., sl["q"]] = rotate(world.q[idx], None, (cs[0], -cs[1]))
        obs[..., sl["error"]] = capped(rotate(world.p_des[idx] - p, None, (cs[0], -cs[1])), cfg.error_clip)
        obs[..., sl["ref_vel"]] = desired_velocity(world, idx)
        obs[..., sl["rel_pos"].start:sl["rel_pos"].start + 2 * m] = rotate(rel_p, None, back).reshape(B, N, 2 * m)
        obs[..., sl["rel_vel"].start:sl["rel_vel"].start + 2 * m] = rotate(rel_v, None, back).reshape(B, N, 2 * m)
        obs[..., sl["mask"].start:sl["mask"].start + m] = 1.0
        if "crowd" in sl:
            obs[..., sl["crowd"]], obs[..., sl["crowd_closing"]] = crowd_map(
                p, vel, dist, cs, cfg.crowd_sectors, cfg.crowd_radius,
                relative=cfg.neighbour_velocity == "relative")
        world.neighbours[idx] = 0
        world.neighbours[idx, :, :m] = nbr
        world.neighbour_mask[idx] = obs[..., sl["mask"]]
        return obs


def capped(e: np.ndarray, most: float) -> np.ndarray:
    """The vectors e (..., 2) with their lengths capped at ``most`` (m; 0: e unchanged), their
    directions kept (``EnvConfig.error_clip``)."""
    if not most:
        return e
    n = np.sqrt(e[..., 0] ** 2 + e[..., 1] ** 2)[..., None]
    return e * (most / np.maximum(n, most))


def error_capped(obs: np.ndarray, error: slice, most: float) -> np.ndarray:
    """Observations ``obs`` (..., O) with their error entries ``error`` (the slice of "error")
    capped in length at ``most`` m (:func:`capped`): a copy, or ``obs`` itself when ``most`` is 0
    (``TrainConfig.actor_error_clip``: what the actor sees of an observation the critic sees whole)."""
    if not most:
        return obs
    out = np.array(obs, copy=True)
    out[..., error] = capped(out[..., error], most)
    return out


def crowd_map(p: np.ndarray, vel: np.ndarray, dist: np.ndarray, frame, sectors: int,
              radius: float, relative: bool = False):
    """The crowd map of every robot (``EnvConfig.crowd_sectors``): where the others within
    ``radius`` R stand and how fast they close in, in S = ``sectors`` bearing sectors.

    For robot i and every other robot j at distance d_ij < R, with u_ij the unit vector from i
    to j turned into the frame of robot i's estimate (angle theta_ci) and the sector
    directions e_s = (cos 2 pi s / S, sin 2 pi s / S):

        w_ij = (1 - d_ij / R)^2                      nearness, 1 at contact, 0 at R
        g_s(u) = (4 / S) max(0, u . e_s)^2           sector bump; sum_s g_s(u) = 1 for even S >= 4
        crowd_is = sum_j w_ij g_s(u_ij)              (1: robots, weighted)
        closing_is = sum_j w_ij g_s(u_ij) (-u_ij . v_j)   (m/s; v_j - v_i if ``relative``)

    A sum over every robot in the disc, so the map does not depend on how the robots are
    numbered, only on where they are: the fixed-feature mean embedding of Huettenrauch, Sosic &
    Neumann (2019, "Deep RL for swarm systems", their RBF and histogram embeddings), summed
    rather than averaged so that five robots in a sector read denser than one.

    p, vel : (B, N, 2) m, m/s (world frame); dist : (B, N, N) m, +inf on the diagonal
    (:func:`pair_distances`); frame : (cos, sin) of theta_ci, (B, N) each.
    Returns crowd (B, N, S) and closing (B, N, S)."""
    S = int(sectors)
    near = dist < radius                                                  # (B, N, N); the diagonal is inf
    w = np.where(near, (1.0 - np.minimum(dist, radius) / radius) ** 2, 0.0)
    rel = p[:, None, :, :] - p[:, :, None, :]                             # (B, N, N, 2): p_j - p_i
    # unit vectors where counted; two robots on one point have no bearing (u = 0: not in the map)
    u = rel / np.where(near & (dist > 0), dist, np.inf)[..., None]
    c, s = frame[0][..., None], frame[1][..., None]                       # (B, N, 1): rotate by -theta_ci
    ux, uy = c * u[..., 0] + s * u[..., 1], c * u[..., 1] - s * u[..., 0]
    angles = 2.0 * np.pi * np.arange(S) / S
    dot = ux[..., None] * np.cos(angles) + uy[..., None] * np.sin(angles)  # (B, N, N, S): u . e_s
    g = (4.0 / S) * np.maximum(dot, 0.0) ** 2 * w[..., None]
    v = vel[:, None, :, :] - (vel[:, :, None, :] if relative else 0.0)    # (B, N, N, 2): v_j (- v_i)
    closing = -(u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1])           # the frame-free dot product
    return g.sum(2), np.einsum("bijs,bij->bis", g, closing)


def desired_velocity(world, idx) -> np.ndarray:
    """v^d_i (B', N, 2) m/s: how robot i's desired point moves over the next step when the
    reference moves at the task's (vx, vy, omega) (Eq. (15) differenced), in the frame of
    robot i's estimate theta_ci: v^d = R(-theta_ci) v_xy + (R(omega dt) - I) f_i / dt,
    exact per step. The rate is the task's, not the estimate's (module docstring)."""
    v = world.ref_velocity[idx]                                       # (B', 3)
    c, s = world.frame(idx)                                           # (B', N)
    vx, vy = v[:, None, 0], v[:, None, 1]
    dt, w = world.config.dt, v[:, None, 2]
    f = world.offsets[idx]                                            # (B', N, 2)
    cw, sw = np.cos(w * dt) - 1.0, np.sin(w * dt)
    out = np.empty(f.shape)
    out[..., 0] = c * vx + s * vy + (cw * f[..., 0] - sw * f[..., 1]) / dt
    out[..., 1] = -s * vx + c * vy + (sw * f[..., 0] + cw * f[..., 1]) / dt
    return out
