"""Every setting of the world and of the learner: frozen dataclasses with named presets.

Each choice the paper leaves open (``chapters/paper.md``, open decisions 1-8) is a named field
here, documented where it is declared. ``EnvConfig`` holds the world (robot model, time step,
reward and observation); ``TrainConfig`` (below) holds MADDPG and the training loop, with the
paper's Table I as the ``paper`` preset.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, replace

# registries (name -> implementation) that grow when a user adds a reward, a robot model or a
# learner (formation_np.learners: each learner checks the settings it reads)
from formation_np import learners
from formation_np.world.observation import OBSERVATIONS, observation_name
from formation_np.world.rewards import REWARDS
from formation_np.world.robots import ROBOTS

COLLISION_RULES = ("deepening", "literal", "radius")
#: the learners registered when this module was imported (formation_np.learners.names())
LEARNERS = learners.names()
ACTIONS = ("acceleration", "velocity")


@dataclass(frozen=True)
class EnvConfig:
    """The formation world."""

    robot: str = "unicycle"
    """"point": the double integrator of Eq. (1); "unicycle": Eq. (14) driven through the off-axle
    linearisation with the limits (17), (18), the velocity state q of Eq. (1) being the commanded
    planar velocity of the off-axle point (open decision 2 of ``chapters/paper.md``)."""
    dt: float = 0.2
    """Control time step, s (open decision 1; the paper gives none). 60 steps of 0.2 s = 12 s,
    enough for robot 4's 5.1 m crossing at 1 m/s; at 0.1 s, 60 steps (6 s) are too short (at
    1 m/s^2 the crossing alone takes at least 6.1 s)."""
    episode_steps: int = 60
    """Steps in one training episode (Table I)."""
    a_max: float = 3.0
    """Largest acceleration |a_k| per axis, m/s^2: the policy's tanh output times a_max. The paper
    gives v_max but no a_max; measured here, at 1 m/s^2 the limited unicycle did not learn to
    brake onto its target (no success in ~450k transitions), at 3 m/s^2 it did (~100k)."""
    w_max: float = 1.0
    """Turn-rate limit, rad/s: |theta_{t+1} - theta_t| <= dt * w_max, Eq. (18), whose right side
    the paper writes dt * v_max (so w_max = v_max numerically)."""
    off_axle: float = 0.15
    """d, distance of the controlled point ahead of the wheel axle, m (Sec. IV)."""
    substeps: int = 4
    """Integration sub-steps of the unicycle in one control step; (v, w) are recomputed from the
    current heading in each."""
    collision_rule: str = "deepening"
    """When a step counts as a collision (open decision 4). "deepening": a robot's nearest-neighbour distance
    L is below the safe distance *and* smaller than at the previous step, so robots 2 and 4 of
    the paper, which start 0.49 m apart, may separate but not close in (default: the only rule
    under which the paper's start is playable and every approach into the safe zone is still
    punished); "literal": L < safe distance, as Eq. (16) reads (every paper episode ends at its
    first step); "radius": L < ``collision_radius``, a physical contact radius."""
    collision_radius: float = 0.4
    """Contact distance of the "radius" rule, m (twice the ~0.2 m radius of a Pioneer 3-DX)."""
    collision_reward: float = -10.0
    """Reward of a colliding robot, Eq. (16) (it replaces the step's other reward terms)."""
    collision_ends_episode: bool = True
    """Eq. (16): a collision ends the episode and is terminal for the colliding robot (its critic
    target does not bootstrap). False: the robot gets ``collision_reward`` and the episode runs
    on. With a negative reward every step, ending early is *cheaper* than going on at a long
    horizon (the termination incentive: at gamma = 0.95, 80-92 % of training episodes ended in a
    collision), so the ``horizon`` preset keeps collisions non-terminal."""
    action: str = "acceleration"
    """What the policy's output a in [-1, 1]^2 means. "acceleration": a_max a is the acceleration
    of Eq. (1), as in the paper. "velocity": v_max a (its norm capped at v_max) is a velocity
    set-point; the acceleration that steers q to it in one step, clipped to +-a_max per axis, is
    applied through the same Eq. (1), so the robot's limits are unchanged and only the policy's
    interface moves (like the ORCA baseline's). A zero output then means "stop", which lets a
    policy come to rest instead of dithering at full acceleration."""
    prior_gain: float = 0.0
    """K (1/m) of a proportional prior under a "velocity" action (residual policy learning:
    Silver et al. 2018, Johannink et al. 2019): the set-point is v_max (a + K e_i), the policy's
    output a a residual on the proportional law K e_i toward the own desired point (e_i in the
    frame of a, the speed capped at v_max). The target is then a stable rest point by
    construction (a residual bias b only moves it by b / K, and K dt v_max < 2 keeps the law
    stable), where a learned policy alone left its zero a few centimetres off and circled it;
    far out the law saturates and the residual steers around the others. 0: no prior.
    Measured with K = 4 on the general preset (teams to 24, no own motion): it collides (82 % of
    the episodes at 3.6M, validation 0.05 at 3M): the prior drives every robot straight at its
    target and the residual has not learned to hold it back (figures/general.md)."""
    velocity_map: str = "linear"
    """How a "velocity" action a becomes the set-point's speed. "linear": v_max a. "quadratic":
    v_max ||a|| a (the direction of a, the speed v_max ||a||^2): the same top speed, but a small
    output moves the robot much less (||a|| = 0.05 -> 2.5 mm/s instead of 5 cm/s), so a
    policy whose output is a few hundredths off zero at its target stands nearly still there
    instead of creeping (measured on the shipped `general` policy: its output at rest is 0.036
    on average, figures/general.md); the expo curve of a radio-control stick. Measured: it does
    not learn (validation 0.01 at 1.8M robot-transitions of the general preset): the actor's
    gradient through v_max ||a|| a vanishes at a = 0, where every approach starts."""
    reward: str = "paper"
    """"paper": Eq. (16), r_i = -||e_i||_1 with e_i = p^d_i - p_i after the step. "progress":
    r_i = k_p (||e_i,t||_1 - ||e_i,t+1||_1) - k_e ||e_i,t+1||_1 - k_a ||a_i,t||^2 - k_q ||dq_i||^2
    (the distance closed this step, a small error term that keeps the last centimetres worth
    reaching at a long horizon, an effort term, an acceleration term); collisions get
    ``collision_reward`` as in (16)."""
    error_norm: str = "l1"
    """The norm of the error e_i in the "progress" reward: "l1" as in Eq. (16), or "l2"
    (Euclidean). Under l1 a step closes the most error along a diagonal (|dx| + |dy| is largest
    at 45 degrees), which bends the paths; l2 makes the straight line the fastest way in. The
    "paper" reward is always l1."""
    progress_weight: float = 5.0
    """k_p of the "progress" reward (1/m)."""
    error_weight: float = 0.1
    """k_e of the "progress" reward (1/m)."""
    effort_weight: float = 0.05
    """k_a of the "progress" reward, on the squared policy output (unitless)."""
    accel_weight: float = 0.0
    """k_q of the "progress" reward: - k_q ||(q_t+1 - q_t) / (a_max dt)||^2, the squared applied
    acceleration in units of a_max. It is Markov (q_t is observed, q_t+1 follows from q_t and
    a_t), unlike a penalty on a_t - a_t-1; with the velocity action it prices every change of
    set-point, so a policy that dithers from step to step pays for it."""
    precision_weight: float = 0.0
    """k_b of the "progress" reward: + k_b exp(-(||e_i,t+1|| / ``precision_radius``)^2), a bump
    at the target (the shape of dm_control's tolerance rewards, Tassa et al. 2018): the last
    centimetres are worth far more than the error term's slope pays for them, so the critic
    can tell resting on the target from circling it 2 cm away. 0: no bump. Measured with
    k_b = 0.5 (teams to 24, no own motion): slower than without (validation 0.36 against 0.42 at
    3M; stopped at 4M, figures/general.md)."""
    precision_radius: float = 0.05
    """sigma of the precision bump, m."""
    observation: str = "all"
    """What robot i observes (open decision 5), always in the frame of its reference estimate, so a policy
    works for a shifted or rotated formation. "paper": own state and the error to the own desired
    position; "all": plus relative positions and velocities of the other robots (see the
    table in ``formation_np.world.observation``); "nearest": the same for any number of robots and any numbering
    (issue: one controller for any formation): own state, own error, the desired point's velocity
    and the ``k_nearest`` other robots in order of distance, padded and masked (the second table
    in ``formation_np.world.observation``). The old names "neighbours" (for "all") and "local" (for
    "nearest") are accepted and stored under the new ones."""
    own_state: bool = True
    """"nearest" observation only: whether robot i observes its own motion, its velocity state
    q_i and the robot model's entries (the unicycle's actual velocity and heading). With the
    velocity set-point action the off-axle point goes where it is told within a step, so the
    own motion is not needed to steer, and fed back it kept the shipped `general` policy from
    coming to rest: with those inputs zeroed its speed at the target fell from 3.1 cm/s to 0
    (benchmarks/at_rest.py, figures/general.md). False leaves them out: measured, it learns the
    general preset faster in three seeds of three, and one seed's checkpoint comes to rest, the
    other two do not (the neighbours' relative velocities v_j - v_i still carry the own motion)."""
    neighbour_velocity: str = "relative"
    """"nearest" observation only: the neighbours' velocities as v_j - v_i ("relative") or as v_j
    ("absolute", in the frame of the robot's estimate). The relative ones carry the robot's own
    motion too; with ``own_state=False``, "absolute" leaves it out of the observation entirely."""
    k_nearest: int = 3
    """k of the "nearest" observation: how many of the nearest other robots a robot sees (and the
    shared learner's critic reads, formation_np.learners.parameter_sharing). Three sees every neighbour that can
    close in within one step in a formation of eight (measured: more costs update time, see
    ``figures/general.md``); with fewer than k others the empty slots are zeros, masked 0."""
    error_clip: float = 0.0
    """"nearest" observation only: if > 0, the error to the own desired position p^d_i - p_i is
    observed with its length capped at this many m (its direction kept): a target 10 m away
    reads as one ``error_clip`` away in the same direction: a look-ahead point on the straight
    line to it. A policy trained on teams of 3-8 brakes for a neighbour on its way when its
    target is near, much less when it is far (``benchmarks/far_targets.py``), and in a crowd
    every robot is far from its target while it crosses; with the target seen at most 0.75 m
    away it drives everywhere as it does near its target. Measured on 100 random starts a
    file, the shipped `general` policy so deployed solves 97-100 % of the crowds of 12, 16, 24,
    32 and 64 robots and 82 % of 48 (ORCA 69 %), where the `swarm` policy as trained solved
    0-98 % (figures/general.md); the shipped `general` and `swarm` files carry 0.75. Deployment only: trained with the cap, the critic loses the
    distance to go (``TrainConfig.actor_error_clip`` caps the actor's view alone). 0: off (the
    exact error); else at least ``MIN_CLIP``."""
    crowd_sectors: int = 0
    """"nearest" observation only: S > 0 adds the crowd map, two entries of S numbers each that
    sum over *every* other robot within ``crowd_radius`` (not only the k nearest): "crowd",
    how many robots stand in each of S bearing sectors around robot i (weighted by nearness),
    and "crowd_closing", how fast they head at it (m/s). A fixed-feature mean embedding
    (Huettenrauch, Sosic & Neumann 2019, "Deep RL for swarm systems"), summed instead of
    averaged so that it counts: invariant to renumbering the robots, of a width that does not
    depend on N (:func:`formation_np.world.observation.crowd_map`, the equations). 0: off (every
    shipped policy)."""
    crowd_radius: float = 3.0
    """R of the crowd map, m: a robot at distance d < R counts with weight (1 - d / R)^2 (one
    that cannot reach robot i within about 1.5 s at 1 m/s each weighs little)."""
    random_start_prob: float = 0.75
    """Fraction of resets that draw a random start instead of the scenario's (training)."""
    random_half_width: float = 2.5
    """Random starts are uniform in [-w, w]^2, m, with w at least this; the box grows to hold
    the targets and ``random_density`` (:func:`formation_np.world.scenario.start_box`)."""
    random_density: float = 0.32
    """Most robots per m^2 of a random start: the box of random starts grows with N so that N
    robots stand no denser (0.32: eight robots in the 5 m box, the densest random start of
    training; it leaves every formation of up to eight robots in the 5 m box). Units 1/m^2."""
    random_min_separation: float = 0.8
    """Smallest distance between two robots at a random start, m."""
    close_pair_prob: float = 0.0
    """Fraction of the random training starts in which one robot is moved next to another, 0.45-0.6
    m away in a random direction (``env.close_pair``): the paper's start has such a pair (robots 2
    and 4, 0.49 m apart), random starts (pairs >= ``random_min_separation``) never do, and the
    policy otherwise meets it only in the paper's orientation. Evaluation starts are unchanged."""
    random_headings: bool = True
    """Draw every initial heading uniformly in [-pi, pi) at reset (the unicycle then learns to
    turn); False keeps the scenario's headings."""
    leaders: tuple = (0,)
    """Robots that see the reference s^r directly (pinned consensus, open decision 6); () for average
    consensus on the initial estimates."""
    consensus_eps: float = 0.25
    """Consensus step size; checked against 2 / lambda_max(L + G)."""
    link_dropout: float = 0.0
    """Probability that a communication link fails in one step, independently per edge and step
    (intermittent links, the paper's future work); 0 keeps G fixed."""
    switch_every: int = 0
    """If > 0, the graph switches every ``switch_every`` steps between its even-numbered and its
    odd-numbered edges (two sparser graphs whose union is G: a switching topology)."""
    link_seed: int = 0
    """Seed of the link failures, so rollouts stay reproducible."""
    initial_estimate: str = "reference"
    """Initial reference estimates: "reference" (every robot starts with the true s^r, as the
    paper's Figs. 3-4 imply: the targets are fixed at +-1.5 m from t = 0) or "own" (robot i starts
    from its own position and heading and must agree with the others by consensus)."""

    def __post_init__(self):
        _check_types(self)
        # the observations' names before issue 29 ("neighbours", "local"), as an old
        # checkpoint's configuration or --set gives them, under their names now
        object.__setattr__(self, "observation", observation_name(self.observation))
        _choice("robot", self.robot, tuple(ROBOTS))
        _choice("collision_rule", self.collision_rule, COLLISION_RULES)
        _choice("observation", self.observation, OBSERVATIONS)
        _choice("neighbour_velocity", self.neighbour_velocity, ("relative", "absolute"))
        if self.neighbour_velocity != "relative" and self.observation != "nearest":
            raise ValueError("neighbour_velocity is an option of the 'nearest' observation, got "
                             f"observation={self.observation!r}")
        if not self.own_state and self.observation != "nearest":
            raise ValueError(f"own_state=False is an option of the 'nearest' observation, got "
                             f"observation={self.observation!r}")
        if self.crowd_sectors and (self.crowd_sectors < 4 or self.crowd_sectors % 2):
            raise ValueError(f"crowd_sectors must be 0 (off) or an even number >= 4 (the sector "
                             f"bumps then sum to one), got {self.crowd_sectors!r}")
        if 0 < self.error_clip < MIN_CLIP:
            raise ValueError(f"error_clip must be 0 (the exact error) or at least {MIN_CLIP} m, got {self.error_clip!r}")
        if self.error_clip and self.observation != "nearest":
            raise ValueError(f"error_clip is an option of the 'nearest' observation, got "
                             f"observation={self.observation!r}")
        if self.crowd_sectors and self.observation != "nearest":
            raise ValueError(f"crowd_sectors is an option of the 'nearest' observation, got "
                             f"observation={self.observation!r}")
        if int(self.k_nearest) != self.k_nearest or not 1 <= self.k_nearest <= 16:
            raise ValueError(f"k_nearest must be an integer in [1, 16], got {self.k_nearest!r}")
        _choice("initial_estimate", self.initial_estimate, ("reference", "own"))
        _choice("action", self.action, ACTIONS)
        _choice("velocity_map", self.velocity_map, ("linear", "quadratic"))
        if self.prior_gain and self.action != "velocity":
            raise ValueError(f"prior_gain is a prior of the 'velocity' action, got action={self.action!r}")
        _choice("reward", self.reward, tuple(REWARDS))
        _choice("error_norm", self.error_norm, ("l1", "l2"))
        for name in ("progress_weight", "error_weight", "effort_weight", "accel_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("dt", "a_max", "w_max", "off_axle", "collision_radius", "consensus_eps",
                     "random_half_width"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("episode_steps", "substeps"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not 0.0 <= self.close_pair_prob <= 1.0:
            raise ValueError(f"close_pair_prob must lie in [0, 1], got {self.close_pair_prob}")
        if not 0.0 <= self.random_start_prob <= 1.0:
            raise ValueError(f"random_start_prob must lie in [0, 1], got {self.random_start_prob}")
        if not 0.0 <= self.link_dropout < 1.0:
            raise ValueError(f"link_dropout must lie in [0, 1), got {self.link_dropout}")
        if int(self.switch_every) != self.switch_every or self.switch_every < 0:
            raise ValueError(f"switch_every must be an integer >= 0, got {self.switch_every!r}")
        if self.random_min_separation < 0:
            raise ValueError("random_min_separation must be >= 0 m")
        # upper bounds: beyond them the numbers mean nothing (a 40 s evaluation of < 4 steps,
        # starts beyond any formation) or the work explodes (substeps per control step)
        for name, high in (("dt", 10.0), ("random_half_width", 1e4), ("substeps", 1000)):
            if getattr(self, name) > high:
                raise ValueError(f"{name} must be at most {high:g}, got {getattr(self, name)!r}")
        for name in ("leaders",):
            if any(k < 0 for k in getattr(self, name)):
                raise ValueError(f"{name} must be robot indices >= 0, got {getattr(self, name)!r}")
        _check_ranges(self, ENV_RANGES)

    def replace(self, **changes) -> "EnvConfig":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


#: the smallest error cap, m (``EnvConfig.error_clip``, ``TrainConfig.actor_error_clip``): below
#: a centimetre a capped error hides the target rather than bringing it nearer
MIN_CLIP = 0.01

#: Ranges of the numeric fields, checked at construction (``_check_ranges``): what a physical
#: robot or a learner could have. Beyond them a value is a typo or an attack, not a setting
#: (dt = 1e-310 overflows the step count, a_max = 1e308 never moves a robot, a reward of
#: -1e308 turns into -inf in the logs, a learning rate of 1e10 only makes NaN). Inclusive.
ENV_RANGES = {
    "dt": (1e-3, 10.0),                         # s: 1 ms .. 10 s a control step
    "episode_steps": (1, 100_000),
    "a_max": (1e-3, 100.0),                     # m/s^2 (10 g)
    "w_max": (1e-3, 100.0),                     # rad/s
    "off_axle": (1e-3, 10.0),                   # m
    "substeps": (1, 1000),
    "collision_radius": (1e-3, 100.0),          # m
    "collision_reward": (-1e6, 0.0),            # a collision is never rewarded
    "progress_weight": (0.0, 1e6),
    "error_weight": (0.0, 1e6),
    "effort_weight": (0.0, 1e6),
    "accel_weight": (0.0, 1e6),
    "prior_gain": (0.0, 100.0),                 # 1/m
    "precision_weight": (0.0, 1e6),
    "precision_radius": (1e-3, 10.0),           # m
    "random_half_width": (1e-3, 1e4),           # m (scenario.MAX_COORD)
    "random_min_separation": (0.0, 1e3),        # m
    "random_density": (1e-3, 1.0),              # robots per m^2 (0.8 m apart: at most ~1.1)
    "consensus_eps": (1e-6, 10.0),
    "switch_every": (0, 1_000_000),
    "link_seed": (0, 2 ** 63 - 1),
    "random_start_prob": (0.0, 1.0), "close_pair_prob": (0.0, 1.0),
    "link_dropout": (0.0, 1.0),                 # (and < 1: checked above)
    "k_nearest": (1, 16),                       # neighbour slots of the "nearest" observation
    "error_clip": (0.0, 1e4),                   # m (0: off)
    "crowd_sectors": (0, 64),                   # bearing sectors of the crowd map (0: off)
    "crowd_radius": (1e-2, 100.0),              # m
}
TRAIN_RANGES = {
    "actor_lr": (1e-9, 1.0), "critic_lr": (1e-9, 1.0), "approx_lr": (1e-9, 1.0),
    "batch_size": (1, 1 << 20), "tau": (0.0, 1.0), "buffer_size": (1, 1 << 34),
    "n_envs": (1, 1 << 16), "updates_per_step": (1, 1000), "warmup": (0, 1 << 40),
    "noise_start": (0.0, 10.0), "noise_end": (0.0, 10.0), "noise_decay": (0, 1 << 40),
    "reward_scale": (1e-6, 1e3), "grad_clip": (1e-9, float("inf")),
    "action_reg": (0.0, 1e3), "entropy_weight": (0.0, 1e3),
    "total_transitions": (1, 1 << 40), "eval_every": (1, 1 << 40),
    "eval_random_starts": (0, 100_000), "gamma": (0.0, 1.0),    # (gamma < 1: checked above)
    "processes": (1, 2), "lr_end": (1e-6, 1.0),  # (and > 0: checked above)
    "average_from": (0.0, 1.0),                  # (< 1: checked above)
    "actor_error_clip": (0.0, 1e4),              # m (0: off)
}

#: TaskConfig's numeric fields (its spacing, a pair, is checked in TaskConfig): team sizes,
#: probabilities, the moving reference's speed (m/s) and turn rate (rad/s), the noise stds (m;
#: units of the action's full scale) and the switching period (steps), as EnvConfig's: a
#: period of 1e20 steps is not a setting (it overflowed the step arithmetic, and 1e19 wrapped
#: negative, switching silently off)
TASK_RANGES = {
    "n_min": (2, 64), "n_max": (2, 64),
    "hard_start_prob": (0.0, 1.0), "moving_prob": (0.0, 1.0), "lossy_fraction": (0.0, 1.0),
    "noise_prob": (0.0, 1.0), "link_dropout": (0.0, 1.0),      # (and < 1: checked in TaskConfig)
    "speed_max": (0.0, 1.0), "turn_max": (0.0, 1.0),
    "sense_noise_max": (0.0, 1.0), "act_noise_max": (0.0, 1.0),
    "switch_every": ENV_RANGES["switch_every"],
}


def _check_ranges(obj, ranges: dict) -> None:
    """ValueError naming the field and its range if a numeric field lies outside ``ranges``."""
    for name, (low, high) in ranges.items():
        if not hasattr(obj, name):
            continue
        v = getattr(obj, name)
        if not low <= v <= high:
            raise ValueError(f"{name} must lie in [{low:g}, {high:g}], got {v!r}"[:200])


def _choice(name: str, value, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


#: float fields for which +inf has a meaning (grad_clip = inf: no clipping)
_MAY_BE_INFINITE = ("grad_clip",)


def _check_types(obj) -> None:
    """Every field of a config dataclass holds its declared type: bool a bool, int an integer
    (not a bool, not 2.0), float a finite number, str a string, tuple a tuple of integers (a list
    is turned into a tuple). TypeError / ValueError name the field; a config read from a
    checkpoint or a --set goes through here too."""
    import math
    from numbers import Integral, Real

    def is_int(v):
        return isinstance(v, Integral) and not isinstance(v, (bool, _np_bool()))

    for f in fields(obj):
        v, kind = getattr(obj, f.name), f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if kind == "bool" and not isinstance(v, (bool, _np_bool())):
            raise TypeError(f"{f.name} must be true or false (a bool), got {v!r}")
        if kind == "int" and not is_int(v):
            raise TypeError(f"{f.name} must be an integer, got {v!r}")
        if kind == "float":
            if not isinstance(v, Real) or isinstance(v, (bool, _np_bool())):
                raise TypeError(f"{f.name} must be a number, got {v!r}")
            try:                                   # (an integer of 400 digits overflows a float)
                finite = math.isfinite(v)
            except OverflowError:
                finite = False
            if not finite and not (f.name in _MAY_BE_INFINITE and v == math.inf):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}"[:200])
        if kind == "str" and not isinstance(v, str):
            raise TypeError(f"{f.name} must be a string, got {v!r}")
        if kind == "tuple":
            if not isinstance(v, (tuple, list)) or not all(is_int(k) for k in v):
                raise TypeError(f"{f.name} must be a tuple of integers, got {v!r}")
            object.__setattr__(obj, f.name, tuple(int(k) for k in v))


def _np_bool():
    import numpy as np
    return np.bool_


def field_docs(cls) -> dict:
    """Field name -> its docstring, read from this module's source (for --help and chapters)."""
    import ast
    import inspect
    tree = ast.parse(inspect.getsource(cls))
    body, out = tree.body[0].body, {}
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
            out[a.target.id] = " ".join(str(b.value.value).split())
    return {f.name: out.get(f.name, "") for f in fields(cls)}


SHAPES = ("random", "polygon", "line", "grid", "wedge")
#: the fixed formations of TaskConfig.formation ("" draws one of SHAPES every episode)
TASK_FORMATIONS = ("", "paper")


@dataclass(frozen=True)
class TaskConfig:
    """The distribution of tasks the shared learner trains on (``TrainConfig.learner="shared"``,
    :mod:`formation_np.world.tasks`): every episode of every environment draws a formation, a start,
    a reference and its motion, and the noise, from here. Each field is one randomisation; its
    A/B is in ``figures/general.md``."""

    n_min: int = 3
    """Fewest robots of a training formation."""
    n_max: int = 8
    """Most robots of a training formation; the environments are split evenly over n_min..n_max
    and ``large_sizes``."""
    large_sizes: tuple = ()
    """Larger teams trained on in the same world, beside n_min..n_max (each above n_max, at
    most 64): the crowds in which crossings are hard (Long et al. 2018 train their second
    stage on 58 robots after 20). () : none. Their formations are drawn from ``large_shapes``
    at ``large_spacing``, so a large team forms in a few metres rather than along a 60 m line."""
    large_shapes: str = "random,polygon,grid"
    """The kinds of formation of the ``large_sizes`` teams (as ``shapes``)."""
    large_spacing: tuple = (90, 150)
    """The spacing of the ``large_sizes`` teams' formations, cm (as ``spacing``)."""
    shapes: str = "random,polygon,line,grid,wedge"
    """The kinds of formation drawn (comma-separated, uniformly): "random" (points at least the
    spacing apart in a disc), "polygon" (a regular polygon), "line", "grid" (a lattice, rows of
    up to three), "wedge" (a V). Every shape is centred, scaled to a random spacing and turned by
    a random angle."""
    spacing: tuple = (90, 300)
    """Smallest distance between two targets, drawn uniformly in this range, cm (integers, so
    the field stays a tuple of ints: 90..300 cm; the paper's square has 300, the shipped files 100-150)."""
    hard_start_prob: float = 0.3
    """Fraction of starts drawn from the hard families of :mod:`formation_np.world.hard_starts`
    (antipodal, abreast, cluster, permuted targets) instead of uniformly in the box; the close-pair
    starts of ``EnvConfig.close_pair_prob`` apply to the uniform ones."""
    moving_prob: float = 0.5
    """Fraction of episodes whose reference moves (at a constant velocity)."""
    speed_max: float = 0.2
    """Largest speed of a moving reference, m/s (drawn uniformly in [0, speed_max] in a random
    direction)."""
    turn_max: float = 0.05
    """Largest turn rate of a moving reference, rad/s (uniform in [-turn_max, turn_max])."""
    lossy_fraction: float = 0.25
    """Fraction of the episodes whose robots start from their own estimates of the reference
    (``EnvConfig.initial_estimate="own"``) and reach consensus over lossy switching links
    (``link_dropout``, ``switch_every`` below)."""
    link_dropout: float = 0.3
    """Link failure probability in the lossy environments (``EnvConfig.link_dropout``)."""
    switch_every: int = 5
    """Graph switching period in the lossy environments, steps (``EnvConfig.switch_every``)."""
    noise_prob: float = 0.5
    """Fraction of episodes with sensing and actuation noise (std drawn uniformly up to the
    two maxima below)."""
    sense_noise_max: float = 0.05
    """Largest std of the Gaussian noise on every observed position, m."""
    act_noise_max: float = 0.1
    """Largest std of the Gaussian noise on the action, in units of its full scale."""
    formation: str = ""
    """"" : every episode draws its formation as above (the distribution). "paper": every
    episode's formation is the paper's square (Table II offsets, 4 robots) as given, not scaled
    or turned (``shapes`` and ``spacing`` unused; the reference still draws its centre, angle
    and motion, and the starts and noise are drawn as above); needs n_min = n_max = 4 and no
    ``large_sizes``. The square-alone arm of the ablation "Observation or distribution?" in
    ``figures/general.md``."""

    def __post_init__(self):
        _check_types(self)
        if self.formation not in TASK_FORMATIONS:
            raise ValueError(f"formation must be one of {TASK_FORMATIONS}, got {self.formation!r}")
        if self.formation == "paper" and (self.n_min, self.n_max, tuple(self.large_sizes)) != (4, 4, ()):
            raise ValueError(f'formation="paper" (the square of 4 robots) needs n_min = n_max = 4 and no '
                             f"large_sizes, got n_min={self.n_min}, n_max={self.n_max}, "
                             f"large_sizes={self.large_sizes!r}")
        if not 2 <= self.n_min <= self.n_max <= 64:
            raise ValueError(f"need 2 <= n_min <= n_max <= 64, got n_min={self.n_min}, n_max={self.n_max}")
        for name in ("shapes", "large_shapes"):
            kinds = [x.strip() for x in getattr(self, name).split(",") if x.strip()]
            if not kinds or any(x not in SHAPES for x in kinds):
                raise ValueError(f"{name} must be a comma-separated list of {SHAPES}, got {getattr(self, name)!r}")
        for name in ("spacing", "large_spacing"):
            sp = getattr(self, name)
            if len(sp) != 2 or not 60 <= sp[0] <= sp[1] <= 1000:
                raise ValueError(f"{name} must be (low, high) cm with 60 <= low <= high <= 1000, got {sp!r}")
        big = self.large_sizes
        if list(big) != sorted(set(big)) or any(not self.n_max < n <= 64 for n in big):
            raise ValueError(f"large_sizes must be increasing team sizes in ({self.n_max}, 64] "
                             f"(above n_max), got {big!r}")
        for name in ("hard_start_prob", "moving_prob", "lossy_fraction", "noise_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.link_dropout < 1.0:
            raise ValueError(f"link_dropout must lie in [0, 1), got {self.link_dropout}")
        _check_ranges(self, TASK_RANGES)          # every numeric field, as EnvConfig's

    @property
    def shape_kinds(self) -> tuple:
        return tuple(x.strip() for x in self.shapes.split(",") if x.strip())

    @property
    def sizes(self) -> tuple:
        """Every team size of the distribution: n_min..n_max, then ``large_sizes``."""
        return (*range(self.n_min, self.n_max + 1), *self.large_sizes)

    def formation_kinds(self, n: int) -> tuple:
        """(kinds, spacing cm) of the formations of an n-robot team."""
        if n > self.n_max:
            return tuple(x.strip() for x in self.large_shapes.split(",") if x.strip()), self.large_spacing
        return self.shape_kinds, self.spacing

    def replace(self, **changes) -> "TaskConfig":
        return replace(self, **changes)


@dataclass(frozen=True)
class TrainConfig:
    """MADDPG with policy estimation (Sec. III, Algorithm 1) and its training loop.

    Values the paper does not give (``chapters/paper.md``, open decision 8) follow the MADDPG defaults unless measured
    otherwise; every difference of a tuned preset from ``paper`` is said in ``PRESETS`` below.

    **What the budgets count.** ``total_transitions``, ``warmup``, ``noise_decay``,
    ``eval_every``, ``buffer_size`` and ``batch_size`` count the *rows* of the learner's replay,
    and the two built-in learners' rows differ: a row of the per-agent learner
    (``learner="per_agent"``) is a *joint transition*, one environment's step with all its N
    robots (a vector step adds ``n_envs`` of them); a row of the shared learner
    (``learner="shared"``) is a *robot-transition*, one robot's step (a vector step adds the
    robots of all ``n_envs`` environments). The same number is thus N times more experience for
    the per-agent learner; the world's ``rows_per_step`` says how many rows a vector step adds and
    the learner's ``LearnerSpec.unit`` names them (``formation_np.learners``). The field names
    say "transitions" for both, as the presets, ``--set`` and every checkpoint's configuration do.
    """

    env: EnvConfig = EnvConfig()
    """The world the agents learn in."""
    gamma: float = 0.001
    """Discount factor (Table I, open decision 3): almost myopic; with the dense reward (16) computed on the
    next state, the critic is a one-step look-ahead that sees the distance it closes and the -10
    it would cause."""
    actor_lr: float = 1e-3
    """Adam step size of the actors (Table I: 1e-4)."""
    critic_lr: float = 1e-3
    """Adam step size of the critics (Table I: 1e-5)."""
    approx_lr: float = 1e-3
    """Adam step size of the policy approximators of Eq. (12) (not in the paper)."""
    batch_size: int = 256
    """Minibatch S of one update, shared by all agents (Table I: 130), in rows (joint
    transitions; robot-transitions for the shared learner)."""
    hidden: tuple = (64, 64)
    """Hidden widths of every actor, critic and approximator (MADDPG default: two of 64 ReLU)."""
    tau: float = 0.01
    """Soft target update rate, theta' <- tau theta + (1 - tau) theta' (MADDPG default)."""
    buffer_size: int = 1_000_000
    """Replay capacity in rows: joint transitions, or robot-transitions for the shared learner
    (see "What the budgets count" above; MADDPG default 10^6)."""
    n_envs: int = 32
    """Environments stepped at once; each vector step adds n_envs joint transitions (the shared
    learner: the robots of the n_envs environments, in robot-transitions)."""
    updates_per_step: int = 2
    """Gradient updates of all agents after each vector step."""
    warmup: int = 5000
    """Rows (transitions; robot-transitions for the shared learner) of uniformly random actions
    before learning starts."""
    noise_start: float = 0.5
    """Std of the Gaussian exploration noise N_t on the tanh action at the first transition."""
    noise_end: float = 0.05
    """... and after ``noise_decay`` transitions (linear in between)."""
    noise_decay: int = 300_000
    """Rows (transitions; robot-transitions for the shared learner) over which the exploration
    noise decays."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this before they enter the critic targets (keeps Q near 1)."""
    grad_clip: float = 0.5
    """Largest gradient norm of each network in one update (per agent, per approximator)."""
    action_reg: float = 1e-3
    """Weight of the penalty on the actors' squared pre-tanh outputs (keeps tanh unsaturated)."""
    entropy_weight: float = 1e-3
    """lambda of Eq. (12): entropy bonus of the policy approximators."""
    policy_estimation: bool = True
    """True: critic targets use agent i's approximations of the others' policies, Eq. (13);
    False: the others' true target policies (plain MADDPG, for the ablation)."""
    critic_input: str = "joint"
    """What critic i sees. "joint": the joint observation and every agent's action,
    Q_i(o_1..o_N, a_1..a_N) (MADDPG, Eq. (9)); "own": only its own, Q_i(o_i, a_i) (independent
    DDPG, for the ablation). With "own" the critic target needs no other agent's action, so it
    uses agent i's target actor alone; approximators are still trained when
    ``policy_estimation`` is on, but they do not enter the target."""
    absorbing_collision: bool = True
    """A colliding robot's target is r / (1 - gamma), as if it stayed in collision for ever
    (equals r at gamma = 0.001); False: the plain terminal target y = r."""
    total_transitions: int = 400_000
    """Training budget in rows: joint environment transitions (all agents at once) for the
    per-agent learner, robot-transitions for the shared one (see "What the budgets count")."""
    eval_every: int = 10_000
    """Rows (as ``total_transitions``) between deterministic evaluations (paper start + fixed random starts); the
    best evaluation's weights are kept, since checkpoints swing between evaluations."""
    eval_random_starts: int = 50
    """Random starts in each periodic evaluation (besides the paper's); 20 proved too few to
    tell good checkpoints apart (many scored 0.95-1.0 on 20 and 0.91-0.95 on 200)."""
    deploy_target_actor: bool = True
    """Evaluate and ship the *target* actors mu'_i, the Polyak average of the live actors over
    about 1/tau updates, instead of the live ones. Measured on 200 random starts: 0.95 -> 0.97
    and 0.46 -> 0.79 success for the final weights of two runs (weight averaging damps the
    swings between checkpoints)."""
    actor_error_clip: float = 0.0
    """The shared learner's actor (and the approximator that models it) sees the error to the own
    target capped in length at this many m, its direction kept; the critic sees it whole (an
    asymmetric actor-critic: the critic may know more than the policy it judges). What
    ``EnvConfig.error_clip`` does to a deployed policy's observation, trained: the actor learns
    the policy it is deployed as, while the critic still tells 1 m from 10 m to go (with the
    world's observation capped instead, both saw the cap, and the runs collapsed:
    figures/general.md). Deployed policies apply it (``policy`` reads it). 0: off."""
    average_from: float = 0.0
    """From which fraction of ``total_transitions`` the deployed actor is also averaged over the
    run's evaluations (stochastic weight averaging, :mod:`formation_np.training.averaging`): the
    average is evaluated beside the live policy at each evaluation and kept as ``best.npz`` when
    it scores higher. It never trains, so the run's numbers are unchanged. 0: off. Measured on
    four seeds of the `general` preset with 0.5 (``figures/general.md``): three keep their single
    checkpoints; for one the average wins and rests on the square where its checkpoint circled
    at 9.1 cm/s, but no longer follows a reference moving at 0.15-0.2 m/s (0 % where the
    checkpoint had 61-100 %): the average is a gentler policy, not a better one, so the presets
    leave it off. In the `swarm` stage it never won (two seeds)."""
    dtype: str = "float32"
    """Floating-point type of the networks during training ("float32" or "float64")."""
    lr_end: float = 1.0
    """The learning rates decay linearly from their values above to this fraction of them over
    ``total_transitions`` (1.0: constant, as every per-agent preset; the schedule is
    ``ActorCritic.set_progress``, driven by formation_np.training.loop). Only the shared learner reads
    it, whose checkpoints swing with constant rates (figures/general.md); with
    ``learner="per_agent"`` any other value is refused, not ignored."""
    learner: str = "per_agent"
    """A name of the learner registry (formation_np.learners); both built-in ones are MADDPG with
    policy estimation. "per_agent" (called "maddpg" before issue 29; the old name is accepted
    and stored as "per_agent"): the paper's learner, one actor, critic and N - 1 approximators per robot
    (formation_np.learners.maddpg), for one formation of fixed N; "shared": one actor, one neighbourhood
    critic and one approximator for all robots (formation_np.learners.parameter_sharing), trained over the task
    distribution ``tasks`` with the "nearest" observation, for any formation and any N."""
    tasks: TaskConfig = TaskConfig()
    """The task distribution of the shared learner (unused by "per_agent")."""
    processes: int = 2
    """1: the whole update in this process; 2: the approximators' update, Eq. (12), and their
    targets' means of Eq. (13) in a worker process on a second core, beside the critics' and
    actors' (formation_np.learners.worker; either learner). The results are the same bit for bit;
    only the speed differs (and the machine needs two cores to gain)."""

    def __post_init__(self):
        _check_types(self)
        # the learner's name before issue 29 ("maddpg"), as an old checkpoint or --set gives it
        object.__setattr__(self, "learner", learners.learner_name(self.learner))
        for name in ("actor_lr", "critic_lr", "approx_lr", "reward_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {self.gamma}")
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"tau must lie in [0, 1], got {self.tau}")
        for name in ("batch_size", "buffer_size", "n_envs", "updates_per_step", "total_transitions",
                     "eval_every"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        _choice("critic_input", self.critic_input, ("joint", "own"))
        if self.processes not in (1, 2):
            raise ValueError(f"processes must be 1 or 2, got {self.processes!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if not self.noise_start >= 0 or not self.noise_end >= 0:
            raise ValueError("exploration noise must be >= 0")
        if self.buffer_size < self.n_envs:
            raise ValueError("buffer_size must hold at least one vector step (n_envs transitions)")
        for name in ("warmup", "noise_decay"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be an integer >= 0 (transitions), got {getattr(self, name)!r}")
        if 0 < self.actor_error_clip < MIN_CLIP:
            raise ValueError(f"actor_error_clip must be 0 (off) or at least {MIN_CLIP} m, got {self.actor_error_clip!r}")
        if self.actor_error_clip and (self.learner != "shared" or self.env.observation != "nearest"):
            raise ValueError("actor_error_clip is an option of the shared learner with the 'nearest' "
                             f"observation, got learner={self.learner!r}, observation={self.env.observation!r}")
        if not 0.0 <= self.average_from < 1.0:
            raise ValueError(f"average_from must lie in [0, 1) (a fraction of the budget; 0: off), "
                             f"got {self.average_from}")
        if not 0.0 < self.lr_end <= 1.0:
            raise ValueError(f"lr_end must lie in (0, 1] (a fraction of the learning rates), got {self.lr_end}")
        for name in ("action_reg", "entropy_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.grad_clip > 0:
            raise ValueError(f"grad_clip must be a gradient norm > 0, got {self.grad_clip}")
        if self.batch_size > self.buffer_size:
            raise ValueError(f"batch_size ({self.batch_size}) must not exceed buffer_size "
                             f"({self.buffer_size}): no update could ever be drawn")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be one or more layer widths >= 1, got {self.hidden!r}")
        _check_ranges(self, TRAIN_RANGES)
        learners.check_config(self)          # the learner's own requirements (its registry entry)

    def replace(self, **changes) -> "TrainConfig":
        """A copy with some fields changed; ``env=`` may be a dict of EnvConfig changes."""
        if isinstance(changes.get("env"), dict):
            changes["env"] = self.env.replace(**changes["env"])
        if isinstance(changes.get("tasks"), dict):
            changes["tasks"] = self.tasks.replace(**changes["tasks"])
        return replace(self, **changes)

    def noise(self, transitions: int) -> float:
        """Exploration std after ``transitions`` transitions (linear decay)."""
        frac = min(1.0, transitions / max(self.noise_decay, 1))
        return self.noise_start + frac * (self.noise_end - self.noise_start)


#: Named presets. ``paper`` is Table I as written; the others say how they differ from it.
PRESETS = {
    "paper": TrainConfig(actor_lr=1e-4, critic_lr=1e-5, approx_lr=1e-4, batch_size=130, gamma=0.001,
                         env=EnvConfig(robot="unicycle", episode_steps=60)),
    # tuned: lr 1e-3 everywhere (Table I's 1e-4 / 1e-5 learn too slowly for a minutes budget),
    # batch 256 over 32 parallel environments, 2 updates a vector step
    "point": TrainConfig(env=EnvConfig(robot="point", random_headings=False)),
    "unicycle": TrainConfig(total_transitions=600_000, env=EnvConfig(robot="unicycle", a_max=3.0)),
    # a real horizon: gamma = 0.9 (a look-ahead of about 10 steps, 2 s) instead of the one-step
    # look-ahead of 0.001. Every difference from ``unicycle`` is a named setting, and each was
    # kept by a measured A/B (figures/horizon.md): a velocity set-point action, the progress
    # reward with its error (0.5) and acceleration (0.5) terms, collisions that do not end the
    # episode, close-pair starts, 1.2M transitions
    "horizon": TrainConfig(gamma=0.9, total_transitions=1_200_000,
                           env=EnvConfig(robot="unicycle", a_max=3.0, action="velocity",
                                         reward="progress", error_weight=0.5, accel_weight=0.5,
                                         collision_ends_episode=False, close_pair_prob=0.25)),
    # one controller for any formation (formation_np.learners.parameter_sharing, formation_np.world.tasks): the horizon
    # preset's world with the "nearest" observation and the literal collision rule, one shared
    # learner, trained over random formations of 3-8 robots, hard starts, moving references and
    # noise in a quarter of the episodes; the observation carries none of the robot's own motion
    # (own_state=False, the neighbours' velocities absolute: issue 28, what made it stop at its
    # target); the approximator on the second core (processes=2: the same numbers as one);
    # every choice an A/B of figures/general.md (average_from stays 0: measured, the averaged
    # candidate traded one seed's circling for its fast moving references)
    "general": TrainConfig(gamma=0.9, total_transitions=6_000_000, learner="shared", processes=2,
                           batch_size=1024, buffer_size=1_000_000, n_envs=36, warmup=20_000,
                           noise_decay=2_000_000, eval_every=200_000, eval_random_starts=4, lr_end=0.1,
                           tasks=TaskConfig(hard_start_prob=0.3, lossy_fraction=0.0, noise_prob=0.25),
                           env=EnvConfig(robot="unicycle", a_max=3.0, action="velocity",
                                         reward="progress", error_weight=0.5, accel_weight=0.5,
                                         collision_ends_episode=False, close_pair_prob=0.25,
                                         collision_rule="literal", observation="nearest",
                                         own_state=False, neighbour_velocity="absolute",
                                         random_start_prob=1.0)),
    # seconds, for tests and the chapters' smoke mode
    "smoke": TrainConfig(total_transitions=2_000, warmup=500, n_envs=8, batch_size=32,
                         hidden=(16, 16), eval_every=1_000, eval_random_starts=2, buffer_size=10_000,
                         env=EnvConfig(robot="point", random_headings=False)),
}
# the second stage of a curriculum over team size (Long et al. 2018): the general preset's
# world with teams of 12, 16 and 24 robots beside the 3-8, three updates a vector step (each
# step holds 340 robot-transitions), less exploration; trained from a general checkpoint
# (``--init``: from scratch these crowds drown the small teams' learning, figures/general.md)
PRESETS["swarm"] = PRESETS["general"].replace(
    total_transitions=2_000_000, updates_per_step=3, noise_start=0.2, noise_decay=1_000_000,
    tasks={"large_sizes": (12, 16, 24)})
DEFAULT_PRESET = "unicycle"


def preset(name: str) -> TrainConfig:
    """The preset called ``name`` (see ``PRESETS``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


def config_to_json(cfg: TrainConfig) -> str:
    """``cfg`` as JSON, keys sorted (a checkpoint's ``config_json``, the worker's start message)."""
    return json.dumps(asdict(cfg), sort_keys=True)


def config_from_json(text: str) -> TrainConfig:
    """The TrainConfig written by :func:`config_to_json` (every field type-checked again)."""
    d = json.loads(text)
    if not isinstance(d, dict) or not isinstance(d.get("env"), dict):
        raise ValueError("the configuration must be a JSON object with an 'env' object")
    env = dict(d.pop("env"))
    tasks = dict(d.pop("tasks", None) or {})
    for key, holder in (("leaders", env), ("hidden", d), ("spacing", tasks), ("large_spacing", tasks),
                        ("large_sizes", tasks)):
        if isinstance(holder.get(key), list):
            holder[key] = tuple(holder[key])
    return TrainConfig(env=EnvConfig(**env), tasks=TaskConfig(**tasks), **d)
