"""Task randomisation: random formations of 3-8 robots, hard starts, moving references, lossy
links and noise, stepped together as one world of many (the shared learner's training world).

A *task* is a formation (offsets f_i, N of them), a reference s^r = [x_c, y_c, theta_c] with a
constant velocity, a start, and the episode's noise. :func:`random_offsets` draws a formation of
one of the kinds of ``TaskConfig.shapes``, centred, scaled so that its closest two targets are
``spacing`` apart (never closer than the safe distance) and turned by a random angle.

:class:`TaskWorld` holds one :class:`formation_np.world.env.FormationEnv` per robot count N, each of
B_N environments. Every episode of every environment draws its own task when it starts,
including whether its robots start from their own estimates over lossy switching links. The
shared learner sees the world as R = sum_g B_g N_g robots: observations ``(R, O)`` (the "nearest"
observation has the same width O for every N), actions ``(R, A)``.

Why each randomisation (measured A/Bs in ``figures/general.md``):
* formations of every kind and N: a policy trained on one square learns where the others stand
  *in that square*; the "nearest" observation can only generalise if the data does
  (``TaskConfig.formation="paper"`` trains on the paper's square alone, to measure that);
* hard starts (antipodal, abreast, cluster, permuted targets): uniform starts rarely put robots
  in each other's way;
* moving references: the desired point's velocity in the observation is useless unless it varies;
* own estimates over lossy switching links: desired points that move while consensus settles;
* sensing and actuation noise: a deployed robot has both.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_np.config import EnvConfig, TaskConfig
from formation_np.world.env import FormationEnv, close_pair, nearest_distances
from formation_np.world.hard_starts import family
from formation_np.world.scenario import (PAPER_OFFSETS, Scenario, random_positions,
                                         start_box as box_for_targets)

#: the hard families drawn in training (those that do not presuppose the paper's square)
HARD_FAMILIES = ("antipodal", "abreast", "cluster", "permuted_targets")


# ---- formations -----------------------------------------------------------------------------
def shape_points(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points (n, 2) of one kind of formation, unscaled (any size), not yet centred."""
    if kind == "polygon":
        a = 2 * np.pi * np.arange(n) / n
        return np.stack([np.cos(a), np.sin(a)], -1)
    if kind == "line":
        return np.stack([np.arange(n, dtype=float), np.zeros(n)], -1)
    if kind == "grid":
        cols = int(rng.integers(2, 4)) if n > 3 else n       # rows of 2 or 3
        k = np.arange(n)
        return np.stack([k % cols, k // cols], -1).astype(float)
    if kind == "wedge":
        k = np.arange(n)
        side = np.where(k % 2 == 0, 1.0, -1.0) * ((k + 1) // 2)
        return np.stack([np.abs(side) * -0.8, side * 0.6], -1)  # a V opening backwards
    if kind == "random":
        # dart throwing in a disc of about three times the area n points one unit apart need:
        # each point is drawn until it is a unit away from those placed before it
        radius = 0.75 * np.sqrt(n) + 0.5
        p = np.zeros((0, 2))
        while len(p) < n:
            r, a = radius * np.sqrt(rng.random()), rng.uniform(-np.pi, np.pi)
            x = np.array([r * np.cos(a), r * np.sin(a)])
            if len(p) == 0 or np.hypot(*(p - x).T).min() >= 1.0:
                p = np.vstack([p, x])
        return p
    raise ValueError(f"unknown formation kind {kind!r}")


def random_offsets(rng: np.random.Generator, n: int, tasks: TaskConfig, safe_distance: float = 0.6):
    """A random formation of n robots: offsets (n, 2) m, centred, closest pair ``spacing`` apart
    (uniform in ``tasks.spacing`` cm, at least 1.5 safe distances), turned by a random angle.
    Returns (offsets, kind). With ``tasks.formation="paper"`` it is the paper's square as given
    (Table II, neither scaled nor turned, no draw), kind "paper"."""
    if tasks.formation == "paper":
        if n != len(PAPER_OFFSETS):
            raise ValueError(f'tasks.formation="paper" is a formation of {len(PAPER_OFFSETS)} robots, asked for {n}')
        return np.array(PAPER_OFFSETS, float), "paper"
    kinds, spacing_cm = tasks.formation_kinds(n)
    kind = kinds[int(rng.integers(len(kinds)))]
    p = shape_points(kind, n, rng)
    p = p - p.mean(0)
    spacing = max(rng.uniform(*spacing_cm) / 100.0, 1.5 * safe_distance)
    p *= spacing / nearest_distances(p[None]).min()
    a = rng.uniform(-np.pi, np.pi)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return p @ R.T, kind


def random_task(rng: np.random.Generator, n: int, tasks: TaskConfig, moving: bool | None = None,
                v_max: float = 1.0, safe_distance: float = 0.6) -> Scenario:
    """A random task of n robots as a :class:`~formation_np.world.scenario.Scenario`: a formation of
    :func:`random_offsets`, a reference centred within 1 m of the origin and turned by any
    angle, moving at a random constant velocity with probability ``tasks.moving_prob`` (or if
    ``moving``); its ``initial_positions`` are the targets (a start is drawn separately)."""
    f, _ = random_offsets(rng, n, tasks, safe_distance)
    ref = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi)])
    moving = rng.random() < tasks.moving_prob if moving is None else moving
    vel = np.zeros(3)
    if moving:
        heading, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, tasks.speed_max)
        vel = np.array([speed * np.cos(heading), speed * np.sin(heading),
                        rng.uniform(-tasks.turn_max, tasks.turn_max)])
    c, s = np.cos(ref[2]), np.sin(ref[2])
    targets = ref[:2] + f @ np.array([[c, s], [-s, c]])
    return Scenario(initial_positions=targets, offsets=f, reference=ref, reference_velocity=vel,
                    safe_distance=safe_distance, v_max=v_max)


def start_box(scenario: Scenario, env_cfg: EnvConfig) -> float:
    """Half-width of the box of random starts of a task, m: :func:`formation_np.world.scenario.start_box`
    of its targets (a random task's ``initial_positions`` are its targets)."""
    return box_for_targets(scenario.initial_positions, env_cfg.random_half_width, env_cfg.random_density)


def draw_start(rng: np.random.Generator, scenario: Scenario, env_cfg: EnvConfig, tasks: TaskConfig):
    """One start (positions (N, 2) m, headings (N,) rad) for a task: a hard family's with
    probability ``tasks.hard_start_prob``, else uniform in the start box (with one close pair
    with probability ``env_cfg.close_pair_prob``)."""
    N = scenario.n_agents
    theta = rng.uniform(-np.pi, np.pi, N)
    if rng.random() < tasks.hard_start_prob:
        name = HARD_FAMILIES[int(rng.integers(len(HARD_FAMILIES)))]
        try:
            fam = family(name, scenario, 1, int(rng.integers(2**31)))
            return fam.starts[0], theta
        except ValueError:              # a family that cannot place this formation: uniform
            pass
    w = start_box(scenario, env_cfg)
    p = random_positions(rng, 1, N, w, env_cfg.random_min_separation)[0]
    if rng.random() < env_cfg.close_pair_prob:
        p = close_pair(rng, p, w)
    return p, theta


# ---- the world of many tasks ----------------------------------------------------------------
@dataclass
class Group:
    """B environments of N robots, and the noise of each one's running episode."""
    env: FormationEnv
    sense_std: np.ndarray        # (B,) std of this episode's sensing noise, m
    act_std: np.ndarray          # (B,) std of this episode's actuation noise (of the action's full scale)


class TaskWorld:
    """Environments of many tasks stepped together (module docstring).

    Parameters
    ----------
    env_cfg : the world's settings; must use ``observation="nearest"``
    tasks : the task distribution
    n_envs : environments in all, split evenly over the team sizes (``tasks.sizes``)
    link_seed : seed of the link failures (of the episodes with lossy links)

    ``reset(rng)`` / ``step(actions)`` / ``reset(rng, mask)`` work as FormationEnv's, on the
    flat robot axis: observations (R, O), actions (R, A), rewards and terminals (R,);
    ``ended`` is per environment (E,), ``env_of`` (R,) says which environment a robot is in.
    """

    def __init__(self, env_cfg: EnvConfig, tasks: TaskConfig, n_envs: int, link_seed: int = 0):
        if env_cfg.observation != "nearest":
            raise ValueError('TaskWorld needs env_cfg.observation = "nearest" (one width for every N)')
        ns = list(tasks.sizes)
        if n_envs < len(ns):
            raise ValueError(f"n_envs ({n_envs}) must give every team size {ns} at least one environment")
        self.env_cfg, self.tasks = env_cfg, tasks
        per_n = np.full(len(ns), n_envs // len(ns))
        per_n[:n_envs % len(ns)] += 1
        self.groups: list[Group] = []
        for n, b in zip(ns, per_n):
            sc = random_task(np.random.default_rng([link_seed, n]), n, tasks, moving=False)
            # each N its own link seed, kept in EnvConfig's range (--seed 2**63 - 1 is valid)
            env = FormationEnv(sc, env_cfg.replace(link_seed=(link_seed + n) % 2 ** 63), int(b))
            self.groups.append(Group(env, np.zeros(b), np.zeros(b)))
        self.n_envs = sum(g.env.B for g in self.groups)                  # environments E
        self.n_robots = sum(g.env.B * g.env.N for g in self.groups)      # robots R
        self.obs_dim, self.act_dim, self.k = self.groups[0].env.obs_dim, 2, env_cfg.k_nearest
        self.env_of = np.concatenate([np.repeat(np.arange(g.env.B) + off, g.env.N)
                                      for g, off in zip(self.groups, self._env_offsets())])
        self._robots = np.bincount(self.env_of, minlength=self.n_envs)        # (E,) robots of each
        self._obs = [None] * len(self.groups)

    # ---- what the training loop reads (formation_np.learners.World) ------------------------
    @property
    def B(self) -> int:
        """E, the environments (:attr:`n_envs`): the name every World has (FormationEnv's B)."""
        return self.n_envs

    @property
    def R(self) -> int:
        """:attr:`n_robots`, the robots of all environments, under its name before issue 29."""
        return self.n_robots

    @property
    def action_shape(self) -> tuple:
        """(R, A): the actions step() takes, one row per robot."""
        return (self.n_robots, self.act_dim)

    @property
    def rows_per_step(self) -> int:
        """R: the robot-transitions one step adds (what the shared learner's budgets count)."""
        return self.n_robots

    def robot_mean(self, x: np.ndarray) -> np.ndarray:
        """The mean over each environment's robots of a per-robot quantity: (R,) -> (E,)."""
        return np.bincount(self.env_of, weights=x, minlength=self.n_envs) / self._robots

    def _env_offsets(self):
        return np.cumsum([0] + [g.env.B for g in self.groups])[:-1]

    def _slices(self):
        """(robot slice, environment slice) of every group in the flat arrays."""
        r = e = 0
        for g in self.groups:
            yield slice(r, r + g.env.B * g.env.N), slice(e, e + g.env.B)
            r, e = r + g.env.B * g.env.N, e + g.env.B

    # ---- the state, for an exact resume ------------------------------------------------------
    def state(self) -> dict:
        """Everything that changes while the world runs: for group g (``"g{g}."``), its
        environments' :meth:`FormationEnv.state` (without their cached observation, which this
        world never reads back: it keeps its own), this episode's noise levels "sense" and
        "act" (B_g,), and "obs" (B_g, N_g, O), the observations the robots were handed (with
        their sensing noise), once the world has been reset."""
        out = {}
        for gi, g in enumerate(self.groups):
            st = g.env.state()
            st.pop("last_obs", None)
            st.update(sense=g.sense_std.copy(), act=g.act_std.copy())
            if self._obs[gi] is not None:
                st["obs"] = self._obs[gi].copy()
            out.update({f"g{gi}.{k}": v for k, v in st.items()})
        return out

    def state_shapes(self) -> dict:
        """The shape of every array :meth:`state` may hold."""
        out = {}
        for gi, g in enumerate(self.groups):
            shapes = g.env.state_shapes()
            shapes.pop("last_obs", None)
            shapes.update(sense=(g.env.B,), act=(g.env.B,), obs=(g.env.B, g.env.N, self.obs_dim))
            out.update({f"g{gi}.{k}": v for k, v in shapes.items()})
        return out

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` returned into a world of the same configuration and
        n_envs; ValueError naming the entry that is missing or of another shape."""
        for gi, g in enumerate(self.groups):
            pre = f"g{gi}."
            st = {k[len(pre):]: v for k, v in state.items() if k.startswith(pre)}
            for name in ("sense", "act", "obs"):
                if name not in st:
                    raise ValueError(f"task world state has no {pre + name!r}")
            for name, shape in (("sense", (g.env.B,)), ("act", (g.env.B,)),
                                ("obs", (g.env.B, g.env.N, self.obs_dim))):
                if np.shape(st[name]) != shape:
                    raise ValueError(f"task world state {pre + name!r} has shape "
                                     f"{np.shape(st[name])}, this world needs {shape}")
            try:
                g.env.load_state({k: v for k, v in st.items() if k not in ("sense", "act", "obs")})
            except ValueError as e:
                raise ValueError(f"task world group {gi} (N = {g.env.N}): {e}") from None
            g.sense_std, g.act_std = np.array(st["sense"], float), np.array(st["act"], float)
            self._obs[gi] = np.array(st["obs"], float)

    # ---- episodes ---------------------------------------------------------------------------
    def _new_episodes(self, g: Group, idx: np.ndarray, rng: np.random.Generator) -> None:
        """Draw a task, a start and the noise for environments ``idx`` of group g and place them."""
        tasks, env = self.tasks, g.env
        for b in idx:
            sc = random_task(rng, env.N, tasks, v_max=env.scenario.v_max,
                             safe_distance=env.scenario.safe_distance)
            p, theta = draw_start(rng, sc, self.env_cfg, tasks)
            lossy = rng.random() < tasks.lossy_fraction
            cfg = self.env_cfg
            env.set_task([b], sc.offsets[None], sc.reference[None], sc.reference_velocity[None],
                         own_estimates=[lossy or cfg.initial_estimate == "own"],
                         link_dropout=[tasks.link_dropout if lossy else cfg.link_dropout],
                         switch_every=[tasks.switch_every if lossy else cfg.switch_every])
            env.set_state([b], p[None], theta[None])
            noisy = rng.random() < tasks.noise_prob
            g.sense_std[b] = rng.uniform(0, tasks.sense_noise_max) if noisy else 0.0
            g.act_std[b] = rng.uniform(0, tasks.act_noise_max) if noisy else 0.0

    def _observe(self, gi: int, rng: np.random.Generator, obs: np.ndarray | None = None) -> np.ndarray:
        """Group gi's observations (B, N, O) with this episode's sensing noise on every observed
        position (the error and the neighbours' relative positions, present slots only)."""
        g = self.groups[gi]
        env = g.env
        obs = env.observe() if obs is None else obs
        if g.sense_std.any():
            obs = obs.copy()
            sl = env.obs_slices()
            sigma = g.sense_std[:, None, None]
            obs[..., sl["error"]] += sigma * rng.standard_normal(obs[..., sl["error"]].shape)
            mask = np.repeat(env.neighbour_mask, 2, axis=-1)
            obs[..., sl["rel_pos"]] += sigma * mask * rng.standard_normal(mask.shape)
        return obs

    def reset(self, rng: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """Start the environments of ``mask`` (E,) bool (default all) on new tasks; returns the
        observations of all R robots (R, O)."""
        mask = np.ones(self.n_envs, bool) if mask is None else np.asarray(mask, bool)
        if mask.shape != (self.n_envs,):
            raise ValueError(f"mask must have shape ({self.n_envs},), got {mask.shape}")
        for gi, (g, (_, es)) in enumerate(zip(self.groups, self._slices())):
            idx = np.flatnonzero(mask[es])
            if len(idx):
                self._new_episodes(g, idx, rng)
                fresh = self._observe(gi, rng)
                if self._obs[gi] is None:
                    self._obs[gi] = fresh
                else:
                    self._obs[gi] = self._obs[gi].copy()
                    self._obs[gi][idx] = fresh[idx]
        return self.observation()

    def observation(self) -> np.ndarray:
        """The current observations of all robots, (R, O)."""
        return np.concatenate([o.reshape(-1, self.obs_dim) for o in self._obs])

    def step(self, actions: np.ndarray, rng: np.random.Generator):
        """One step of every environment with actions (R, A) in [-1, 1] (the episode's
        actuation noise is added here, and the applied action returned).

        Returns (next_obs (R, O), reward (R,), terminal (R,), ended (E,), info) with info
        "collided" (R,) (every collision, whether or not it ends the episode), and per group
        "transitions": (obs, applied, reward, next_obs, terminal, nbr, mask, next_nbr,
        next_mask) arrays (B, N, ...) for :meth:`NeighbourhoodReplay.add_world` (what its
        ``store`` reads)."""
        actions = np.asarray(actions, float)
        if actions.shape != (self.n_robots, self.act_dim):
            raise ValueError(f"actions must have shape (R, A) = ({self.n_robots}, {self.act_dim}), got {actions.shape}")
        out = {k: [] for k in ("obs", "rew", "term", "ended", "collided")}
        transitions = []
        for gi, (g, (rs, _)) in enumerate(zip(self.groups, self._slices())):
            env = g.env
            a = actions[rs].reshape(env.B, env.N, self.act_dim)
            if g.act_std.any():
                a = np.clip(a + g.act_std[:, None, None] * rng.standard_normal(a.shape), -1.0, 1.0)
            nbr, mask = env.neighbours.copy(), env.neighbour_mask.copy()
            obs_t = self._obs[gi]
            o2, r, term, ended, info = env.step(a)
            o2 = self._observe(gi, rng, o2)
            transitions.append((obs_t, a, r, o2, term, nbr, mask, env.neighbours.copy(),
                                env.neighbour_mask.copy()))
            self._obs[gi] = o2
            for key, v in (("obs", o2.reshape(-1, self.obs_dim)), ("rew", r.reshape(-1)),
                           ("term", term.reshape(-1)), ("ended", ended),
                           ("collided", info["collided"].reshape(-1))):
                out[key].append(v)
        cat = {k: np.concatenate(v) for k, v in out.items()}
        info = {"collided": cat["collided"], "transitions": transitions}
        return cat["obs"], cat["rew"], cat["term"], cat["ended"], info
