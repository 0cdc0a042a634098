"""The formation world: B environments of N robots stepped at once, the reward of Eq. (16).

One step of every environment::

    a_i (policy output in [-1, 1]^2)  ->  acceleration a_max R(theta_ci) a_i  ->  q_i (Eq. 1, |q| <= v_max)
      point:    p_i <- p_i + q_i dt
      unicycle: (v, w) = M(theta) q_i, clipped by (17), (18), integrated through Eq. (14)
    reference estimates <- consensus step;  p^d_i by Eq. (15)
    r_i = -(|x_i - x^d_i| + |y_i - y^d_i|), or -10 if robot i collides (Eq. 16; rule: EnvConfig)

Two settings change this for the ``horizon`` preset (``EnvConfig`` documents each):
``action="velocity"`` reads a_i as a velocity set-point, v_max R(theta_ci) a_i, and applies the
acceleration clip((q_set - q_i) / dt, -a_max, a_max) through the same Eq. (1); ``reward="progress"``
pays k_p (||e_i,t|| - ||e_i,t+1||) - k_e ||e_i,t+1|| - k_a ||a_i||^2 - k_q ||dq_i / (a_max dt)||^2
instead of -||e_i,t+1||_1 (a collision still gets -10); ``collision_ends_episode=False`` lets the
episode run on after a collision (nothing is terminal then).

An environment's episode ends when a robot collides or after ``episode_steps`` steps; ``step``
returns the observations *before* any reset, and :meth:`FormationEnv.reset` with a mask starts
the ended environments anew, so a training loop can store (s, a, r, s') first.

What robot i observes, every vector in the frame of its reference estimate (angle theta_ci):
the tables of :mod:`formation_np.world.observation`, which computes it (:meth:`FormationEnv.observe`).
Shapes: B environments, N robots; positions (B, N, 2) m, headings (B, N) rad.
"""
from __future__ import annotations

import numpy as np

from formation_np.config import EnvConfig
from formation_np.world.consensus import (Consensus, adjacency, desired_positions, graph_edges,
                                          rotate)
from formation_np.world.kinematics import clip_speed, heading_vector, wrap_angle
# the observation's layout and its maps, importable from here as before they had their module
from formation_np.world.observation import (Observation, observation_map,  # noqa: F401
                                            observation_slices, observation_terms,
                                            observation_width, pair_distances)
from formation_np.world.rewards import REWARDS
from formation_np.world.robots import ROBOTS
from formation_np.world.scenario import Scenario, paper_scenario, random_positions, start_box


def nearest_distances(p: np.ndarray) -> np.ndarray:
    """Distance from every robot to its nearest other robot, (B, N), m: ``pair_distances(p).min(-1)``
    for p (B, N, 2), computed on (N, N, B) blocks (NumPy is slow on the short N-axis rows)."""
    n = p.shape[-2]
    x, y = np.ascontiguousarray(p.transpose(2, 1, 0))                   # (N, B) each
    dx = x[:, None] - x[None]
    dy = y[:, None] - y[None]
    d2 = dx * dx
    d2 += dy * dy
    d2[np.arange(n), np.arange(n)] = np.inf                              # no robot is its own neighbour
    return np.ascontiguousarray(np.sqrt(d2.min(1)).T)


#: the distances (m) at which ``close_pair`` puts one robot next to another: like robots 2 and 4
#: of the paper's start (0.49 m), inside the safe distance of Eq. (16)
CLOSE_PAIR = (0.45, 0.6)


def close_pair(rng: np.random.Generator, p: np.ndarray, half_width: float, max_tries: int = 100) -> np.ndarray:
    """A copy of one start p (N, 2) with a random robot moved next to another, at a distance in
    ``CLOSE_PAIR`` in a random direction, every other pair staying at least that far apart:
    the situation of the paper's start (a pair inside the safe distance) in any orientation."""
    N = len(p)
    for _ in range(max_tries):
        i, j = rng.choice(N, 2, replace=False)
        ang = rng.uniform(-np.pi, np.pi)
        q = p.copy()
        q[j] = p[i] + rng.uniform(*CLOSE_PAIR) * np.array([np.cos(ang), np.sin(ang)])
        if np.all(np.abs(q[j]) <= half_width) and nearest_distances(q[None]).min() >= CLOSE_PAIR[0]:
            return q
    return p


class FormationEnv:
    """B formation environments stepped together.

    Parameters
    ----------
    scenario : the task (starts, offsets, reference, graph, limits); default: the paper's
    config : the world's settings, :class:`formation_np.config.EnvConfig`
    n_envs : B, the number of environments stepped at once

    The state (``p``, ``q``, ``vel``, ``r``, ``theta``, ``est``, ``ref``) is for reading: change it
    through :meth:`set_state`, :meth:`reset` and :meth:`step`, which keep the quantities derived
    from it (each frame's cos/sin, the desired positions, the last observation) in step.
    """

    def __init__(self, scenario: Scenario | None = None, config: EnvConfig | None = None,
                 n_envs: int = 1):
        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        self.scenario = paper_scenario() if scenario is None else scenario
        self.config = EnvConfig() if config is None else config
        self.B, self.N = int(n_envs), self.scenario.n_agents
        #: half-width of the box of random starts, m (scenario.start_box: holds the targets,
        #: at most config.random_density robots per m^2)
        self.start_half_width = start_box(self.scenario.targets(), self.config.random_half_width,
                                          self.config.random_density)
        try:
            self.consensus = Consensus.build(self.N, self.scenario.graph, self.config.leaders,
                                             self.config.consensus_eps)
        except ValueError as e:      # a graph no leader reaches: name the file that gave it
            if self.scenario.source is None:
                raise
            raise ValueError(f"scenario file {self.scenario.source}: 'graph' with leaders "
                             f"{list(self.config.leaders)}: {e}") from None
        others = [[j for j in range(self.N) if j != i] for i in range(self.N)]
        self.others = np.array(others, dtype=int).reshape(self.N, self.N - 1)
        B, N = self.B, self.N
        self.p = np.zeros((B, N, 2))       # off-axle points (point model: the robots), m
        self.q = np.zeros((B, N, 2))       # velocity state of Eq. (1), m/s
        self.vel = np.zeros((B, N, 2))     # actual velocity of p over the last step, m/s
        self.axle = np.zeros((B, N, 2))    # unicycle axle centres, m (``r`` before issue 29)
        self.theta = np.zeros((B, N))      # headings, rad
        self.est = np.zeros((B, N, 3))     # reference estimates s^r_i
        self.ref = np.zeros((B, 3))        # the reference s^r itself
        self.p_des = np.zeros((B, N, 2))   # desired positions, Eq. (15), kept in step with est
        # the task of each environment: the scenario's, unless set_task gives it another
        self.offsets = np.broadcast_to(self.scenario.offsets, (B, N, 2)).copy()       # f_i, m
        self.reference0 = np.broadcast_to(self.scenario.reference, (B, 3)).copy()     # s^r at t = 0
        self.ref_velocity = np.broadcast_to(self.scenario.reference_velocity, (B, 3)).copy()
        # how each environment's robots reach consensus: the config's, unless set_task changes it
        self.own_estimates = np.full(B, self.config.initial_estimate == "own")
        self.link_dropout = np.full(B, float(self.config.link_dropout))
        self.switch_every = np.full(B, int(self.config.switch_every))
        k = self.config.k_nearest
        self.neighbours = np.zeros((B, N, k), dtype=int)  # the k nearest of "nearest", nearest first
        self.neighbour_mask = np.zeros((B, N, k))         # 1 where a slot holds a robot
        self.t = np.zeros(B, dtype=int)    # steps taken in the current episode
        self.link_rng = np.random.default_rng(self.config.link_seed)
        edges = np.array(graph_edges(self.scenario.graph, N), int).reshape(-1, 2)
        self._edge_parity = [adjacency(N, edges[k::2]) for k in (0, 1)]
        self.prev_nearest = np.zeros((B, N))
        self.prev_err = np.zeros((B, N))   # ||p^d_i - p_i|| before the step (progress reward)
        # what the robots observe: its layout and its computation (formation_np.world.observation)
        self._observation = Observation(N, self.config)
        self._slices = self._observation.slices                           # name -> slice
        self._obs_dim = self.obs_dim
        self._heading = (np.ones((B, N)), np.zeros((B, N)))                # cos, sin of theta
        self._set_frame()
        self._last_obs = None          # the observation step() returned, while still current

    # ---- sizes ----------------------------------------------------------------------------
    @property
    def obs_dim(self) -> int:
        """O, the length of one robot's observation."""
        return max(s.stop for s in self._slices.values())

    act_dim = 2

    # ---- what the training loop reads (formation_np.learners.World) ------------------------
    @property
    def action_shape(self) -> tuple:
        """(B, N, A): the actions step() takes."""
        return (self.B, self.N, self.act_dim)

    @property
    def rows_per_step(self) -> int:
        """B: the joint transitions one step adds (what the per-agent learner's budgets count)."""
        return self.B

    def robot_mean(self, x: np.ndarray) -> np.ndarray:
        """The mean over each environment's robots of a per-robot quantity: (B, N) -> (B,)."""
        return x.mean(1)

    def obs_slices(self) -> dict:
        """Name -> slice of one robot's observation in this world (:func:`observation_slices`)."""
        return dict(self._slices)

    # ---- reset ----------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, mask: np.ndarray | None = None,
              random_prob: float | None = None) -> np.ndarray:
        """Start the environments selected by ``mask`` (B,) bool (default: all) anew.

        A fraction ``random_prob`` (default ``config.random_start_prob``) starts from random
        positions, the rest from the scenario's. Returns the observations of *all* B
        environments, (B, N, O).
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        cfg, sc = self.config, self.scenario
        mask = np.ones(self.B, bool) if mask is None else np.asarray(mask, bool)
        if mask.shape != (self.B,):
            raise ValueError(f"mask must have shape (B,) = ({self.B},), got {mask.shape}")
        idx = np.flatnonzero(mask)
        k = len(idx)
        if k == 0:
            return self.observe()
        prob = cfg.random_start_prob if random_prob is None else random_prob
        p = np.broadcast_to(sc.initial_positions, (k, self.N, 2)).copy()
        rand = rng.random(k) < prob
        if rand.any():
            w = self.start_half_width
            p[rand] = random_positions(rng, int(rand.sum()), self.N, w, cfg.random_min_separation)
            if cfg.close_pair_prob:
                close = np.flatnonzero(rand)[rng.random(int(rand.sum())) < cfg.close_pair_prob]
                for b in close:
                    p[b] = close_pair(rng, p[b], w)
        if cfg.random_headings:
            theta = rng.uniform(-np.pi, np.pi, (k, self.N))
        else:
            theta = np.broadcast_to(sc.initial_headings, (k, self.N)).copy()
        self._place(idx, p, theta)
        if self._last_obs is None:
            return self.observe()
        # the other environments did not move since the last step: only rows idx are new
        obs = self._last_obs.copy()
        obs[idx] = self._observe(idx)
        self._last_obs = obs
        return obs

    def set_task(self, idx, offsets=None, reference=None, reference_velocity=None,
                 own_estimates=None, link_dropout=None, switch_every=None) -> None:
        """Give environments ``idx`` another formation: offsets f_i (k, N, 2) m, the reference
        [x_c, y_c, theta_c] at their next start (k, 3), its constant velocity (k, 3) (m/s,
        m/s, rad/s); and other consensus conditions (k,) each: own initial estimates (bool, as
        ``EnvConfig.initial_estimate="own"``), a link failure probability, a switching period
        (steps). None keeps a part as it is. Takes effect at the next reset / set_state of
        those environments (task randomisation, :mod:`formation_np.world.tasks`)."""
        idx = np.atleast_1d(idx)
        for name, value, ok in (("own_estimates", own_estimates, lambda v: True),
                                ("link_dropout", link_dropout, lambda v: np.all((v >= 0) & (v < 1))),
                                ("switch_every", switch_every, lambda v: np.all(v >= 0))):
            if value is None:
                continue
            value = np.asarray(value)
            if value.shape != (len(idx),) or not ok(value):
                raise ValueError(f"set_task: {name} must have shape ({len(idx)},) and a valid value "
                                 f"(link_dropout in [0, 1), switch_every >= 0), got {value!r}")
            getattr(self, name)[idx] = value
        for name, value, width in (("offsets", offsets, (self.N, 2)), ("reference0", reference, (3,)),
                                   ("ref_velocity", reference_velocity, (3,))):
            if value is None:
                continue
            value = np.asarray(value, float)
            if value.shape != (len(idx), *width) or not np.all(np.isfinite(value)):
                raise ValueError(f"set_task: {name} must be finite numbers of shape "
                                 f"{(len(idx), *width)}, got {value.shape}")
            getattr(self, name)[idx] = value

    def set_state(self, idx, p: np.ndarray, theta: np.ndarray) -> None:
        """Place environments ``idx`` at rest with off-axle points p (k, N, 2) and headings theta (k, N)."""
        self._place(idx, p, theta)
        self._last_obs = None

    def _place(self, idx, p: np.ndarray, theta: np.ndarray) -> None:
        idx = np.atleast_1d(idx)
        p, theta = np.asarray(p, float), np.asarray(theta, float)
        if p.shape != (len(idx), self.N, 2) or theta.shape != (len(idx), self.N):
            raise ValueError(f"need p ({len(idx)}, {self.N}, 2) and theta ({len(idx)}, {self.N}), "
                             f"got {p.shape} and {theta.shape}")
        sc, d = self.scenario, self.config.off_axle
        self.p[idx] = p
        self.theta[idx] = theta
        heading = heading_vector(theta)
        self.axle[idx] = p - d * heading
        self.q[idx] = 0.0
        self.vel[idx] = 0.0
        self.t[idx] = 0
        ref = self.reference0[idx]                                        # (k, 3)
        self.ref[idx] = ref
        self.est[idx] = ref[:, None]
        own = self.own_estimates[idx]
        if own.any():
            # each robot starts from its own position and heading; the leaders see s^r itself
            rows = idx[own]
            self.est[rows] = np.concatenate([p[own], theta[own][..., None]], -1)
            if self.consensus.pinned:
                leaders = np.flatnonzero(self.consensus.gains)
                self.est[rows[:, None], leaders] = ref[own][:, None]
        self._heading[0][idx], self._heading[1][idx] = heading[..., 0], heading[..., 1]
        self._set_frame(idx)
        self.prev_nearest[idx] = nearest_distances(self.p[idx])
        self.prev_err[idx] = self._error_norm(self.p_des[idx] - self.p[idx])

    def _set_frame(self, idx=None) -> None:
        """After the estimates change (of environments ``idx``, default all): cos and sin of
        every frame angle theta_ci (B, N), used by the observation, the next action's rotation
        and Eq. (15), and the desired positions."""
        if idx is None:
            self._frame = (np.cos(self.est[..., 2]), np.sin(self.est[..., 2]))
            self.p_des = desired_positions(self.est, self.offsets, self._frame)
            return
        c, s = self._frame
        c[idx], s[idx] = np.cos(self.est[idx, :, 2]), np.sin(self.est[idx, :, 2])
        # a new array: desired positions handed out earlier stay valid
        self.p_des = self.p_des.copy()
        self.p_des[idx] = desired_positions(self.est[idx], self.offsets[idx], (c[idx], s[idx]))

    # ---- step -----------------------------------------------------------------------------
    def step(self, action: np.ndarray, rng: np.random.Generator | None = None):
        """Advance every environment by one control step of ``dt`` seconds.

        Parameters
        ----------
        action : (B, N, 2) policy outputs in [-1, 1] (values outside are clipped), the
            acceleration in units of ``a_max``, in the frame of robot i's reference estimate
            (rotated by theta_ci into the world; the identity for the paper's theta_c = 0)
        rng : the training loop's generator, as every world's step takes it; this world draws
            nothing from it (its link failures come from its own ``link_rng``)

        Returns
        -------
        obs : (B, N, O) observations after the step (before any reset)
        reward : (B, N) Eq. (16)
        terminal : (B, N) bool, robot i collided and its episode ends with it (its critic target
            must not bootstrap); all False if ``collision_ends_episode`` is off
        ended : (B,) bool, the episode of that environment is over (collision or time limit)
        info : dict with "collided" (B, N), "nearest" (B, N) nearest-neighbour distances (m)
        """
        action = np.asarray(action)
        if action.shape != (self.B, self.N, 2):
            raise ValueError(f"action must have shape (B, N, 2) = ({self.B}, {self.N}, 2), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError("action contains NaN or inf")
        cfg, sc = self.config, self.scenario
        action = np.clip(action, -1.0, 1.0)
        # the action is given in the frame of the robot's reference estimate, like its observation
        if cfg.action == "velocity":
            # the acceleration that reaches the set-point in one step, within the limit a_max
            v = action if cfg.velocity_map == "linear" else \
                action * np.sqrt(action[..., :1] ** 2 + action[..., 1:] ** 2)
            q_set = rotate(sc.v_max * v, None, self._frame)
            if cfg.prior_gain:          # the residual's proportional prior, EnvConfig.prior_gain
                q_set = q_set + (sc.v_max * cfg.prior_gain) * (self.p_des - self.p)
            q_set = clip_speed(q_set, sc.v_max)
            accel = np.clip((q_set - self.q) / cfg.dt, -cfg.a_max, cfg.a_max)
        else:
            accel = rotate(cfg.a_max * action, None, self._frame)
        q_old = self.q
        # the robot model (formation_np.world.robots): point, unicycle, or one registered there
        self.p, self.q, self.vel, self.axle, self.theta, heading = ROBOTS[cfg.robot].step(
            self.p, self.q, self.axle, self.theta, accel, cfg, sc.v_max)
        if heading is not None:
            self._heading = heading
        # estimates mix with the reference of this step, then both advance by dt v^r together
        self.est = self.consensus.step(self.est, self.ref, self.ref_velocity, cfg.dt,
                                       self._links(), self._frame)
        self.ref = self.ref + cfg.dt * self.ref_velocity
        self.ref[:, 2] = wrap_angle(self.ref[:, 2])
        self._set_frame()
        nearest = nearest_distances(self.p)
        collided = self._collided(nearest)
        err = self.p_des - self.p
        e = self._error_norm(err)                                         # ||e_i|| after the step
        reward = REWARDS[cfg.reward](self, action, q_old, e)              # formation_np.world.rewards
        reward = np.where(collided, cfg.collision_reward, reward)
        self.prev_nearest, self.prev_err = nearest, e
        self.t += 1
        terminal = collided if cfg.collision_ends_episode else np.zeros_like(collided)
        ended = terminal.any(1) | (self.t >= cfg.episode_steps)
        obs = self._last_obs = self.observe()
        return obs, reward, terminal, ended, {"collided": collided, "nearest": nearest}

    def _error_norm(self, err: np.ndarray) -> np.ndarray:
        """||e||_1 = |e_x| + |e_y| of Eq. (16), or the Euclidean ||e||_2 if a reward other than
        "paper" asks for it (``EnvConfig.error_norm``); err (..., 2) m -> (...) m."""
        ex, ey = err[..., 0], err[..., 1]
        if self.config.reward != "paper" and self.config.error_norm == "l2":
            return np.sqrt(ex * ex + ey * ey)
        return np.abs(ex) + np.abs(ey)

    def _links(self) -> np.ndarray | None:
        """(B, N, N) working links this step (EnvConfig.link_dropout, switch_every), or None."""
        drop, switch = self.link_dropout, self.switch_every
        if not drop.any() and not switch.any():
            return None
        links = np.ones((self.B, self.N, self.N))
        sw = switch > 0
        if sw.any():
            phase = (self.t // np.maximum(switch, 1)) % 2                  # (B,)
            links[sw] = np.stack(self._edge_parity)[phase[sw]]
        if drop.any():
            up = np.triu(self.link_rng.random((self.B, self.N, self.N)) >= drop[:, None, None], 1)
            links = links * (up | up.transpose(0, 2, 1))
        return links

    def _collided(self, nearest: np.ndarray) -> np.ndarray:
        """(B, N) bool: which robots collide this step under ``config.collision_rule``."""
        rule, d = self.config.collision_rule, self.scenario.safe_distance
        if rule == "literal":
            return nearest < d
        if rule == "radius":
            return nearest < self.config.collision_radius
        return (nearest < d) & (nearest < self.prev_nearest)

    # ---- observations ---------------------------------------------------------------------
    def desired(self) -> np.ndarray:
        """Desired positions p^d (B, N, 2) from each robot's reference estimate, Eq. (15),
        computed once whenever the estimates change (read-only: it is replaced, never mutated)."""
        return self.p_des

    def observe(self) -> np.ndarray:
        """Observations (B, N, O) of the current state: the tables of
        :mod:`formation_np.world.observation`, which computes them."""
        return self._observe(slice(None))

    def _observe(self, idx) -> np.ndarray:
        """observe() for the environments ``idx`` (a slice or an index array) only."""
        return self._observation(self, idx)

    def frame(self, idx=slice(None)) -> tuple:
        """(cos theta_ci, sin theta_ci), (B', N) each, of every robot's reference estimate in
        the environments ``idx``: the frame its observation and action are given in."""
        return self._frame[0][idx], self._frame[1][idx]

    def heading(self, idx=slice(None)) -> tuple:
        """(cos theta_i, sin theta_i), (B', N) each, of every robot's heading in the
        environments ``idx`` (the robot model's; at rest since the start for a model without)."""
        return self._heading[0][idx], self._heading[1][idx]

    # ---- the resumable state --------------------------------------------------------------
    #: every array that changes while the environments run, one row per environment (the
    #: cos/sin caches, the last observation and the link generator are kept by state() too);
    #: "r" is the axle centres' entry (:attr:`axle`), under the name older checkpoints use
    STATE_FIELDS = ("p", "q", "vel", "r", "theta", "est", "ref", "p_des", "t", "prev_nearest",
                    "prev_err")
    #: each environment's task (set_task) and the neighbours of the "nearest" observation: kept
    #: by state() too, but optional in load_state(): files from before per-environment tasks lack
    #: them, and those environments keep the tasks they were built with (the scenario's)
    TASK_FIELDS = ("offsets", "reference0", "ref_velocity", "own_estimates", "link_dropout",
                   "switch_every", "neighbours", "neighbour_mask")

    @property
    def r(self) -> np.ndarray:
        """The axle centres (B, N, 2), m: :attr:`axle` under its name before issue 29 (and the
        name of its entry in :meth:`state`)."""
        return self.axle

    @r.setter
    def r(self, value) -> None:
        self.axle = value

    def state(self) -> dict:
        """Everything that changes while the environments run, for an exact resume: copies of
        the arrays of ``STATE_FIELDS`` and ``TASK_FIELDS``, "heading_cos", "heading_sin" (of theta), "frame_cos",
        "frame_sin" (of theta_ci), "last_obs" (B, N, O) if the last observation is current, and
        "link_rng": the link generator's state (a dict of plain values)."""
        out = {name: getattr(self, name).copy() for name in self.STATE_FIELDS + self.TASK_FIELDS}
        out["heading_cos"], out["heading_sin"] = (a.copy() for a in self._heading)
        out["frame_cos"], out["frame_sin"] = (a.copy() for a in self._frame)
        if self._last_obs is not None:
            out["last_obs"] = self._last_obs.copy()
        out["link_rng"] = self.link_rng.bit_generator.state
        return out

    def state_shapes(self) -> dict:
        """The shape of every array :meth:`state` may hold ("last_obs" included: absent until
        the first observation), for reading a saved state back defensively."""
        out = {k: v.shape for k, v in self.state().items() if isinstance(v, np.ndarray)}
        out["last_obs"] = (self.B, self.N, self._obs_dim)
        return out

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` returned, into environments of the same scenario,
        configuration and B. ValueError naming the entry that is missing or of another shape."""
        arrays = {name: getattr(self, name) for name in self.STATE_FIELDS + self.TASK_FIELDS}
        arrays.update(heading_cos=self._heading[0], heading_sin=self._heading[1],
                      frame_cos=self._frame[0], frame_sin=self._frame[1])
        new = {}
        for name, now in arrays.items():
            if name not in state and name in self.TASK_FIELDS:
                new[name] = now                          # an older file: the task as built
                continue
            if name not in state:
                raise ValueError(f"environment state has no {name!r}")
            v = np.asarray(state[name])
            if v.shape != now.shape:
                raise ValueError(f"environment state {name!r} has shape {v.shape}, these "
                                 f"environments need {now.shape}")
            new[name] = np.array(v, dtype=now.dtype)
        obs = state.get("last_obs")
        if obs is not None and np.shape(obs) != (self.B, self.N, self._obs_dim):
            raise ValueError(f"environment state 'last_obs' has shape {np.shape(obs)}, these "
                             f"environments need {(self.B, self.N, self._obs_dim)}")
        if "link_rng" not in state:
            raise ValueError("environment state has no 'link_rng'")
        try:
            self.link_rng.bit_generator.state = state["link_rng"]
        except (TypeError, ValueError, KeyError) as e:
            raise ValueError(f"environment state 'link_rng' is unusable ({e})") from None
        for name in self.STATE_FIELDS + self.TASK_FIELDS:
            setattr(self, name, new[name])
        self._heading = (new["heading_cos"], new["heading_sin"])
        self._frame = (new["frame_cos"], new["frame_sin"])
        self._last_obs = None if obs is None else np.array(obs, dtype=float)
