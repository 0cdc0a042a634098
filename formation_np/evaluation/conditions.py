"""Evaluation conditions as data: what an evaluation changes in the world, the task and the
policy, and where its rollouts start.

A :class:`Condition` is one evaluation condition, and every evaluation of the package reads
it: :func:`formation_np.evaluation.rollouts.evaluate_policy` and the evaluate CLI (its flags are the
fields), the study's sections (:mod:`formation_np.study`), ``benchmarks/general_targets.py`` and
the learners' periodic validation (:mod:`formation_np.learners.per_agent`,
:mod:`formation_np.learners.shared`); :func:`formation_np.evaluation.rollouts.run_condition` runs a policy
under one. Its fields, by what they change:

=====================  ===============  =========================================================
field                  changes          meaning (units)
=====================  ===============  =========================================================
own_estimates          the world        every robot starts from its own estimate of the reference
                                        (its position and heading; ``EnvConfig.initial_estimate``)
link_dropout           the world        probability that a link fails in a step (None: the world's)
switch_every           the world        the graph switches between two halves of its edges every K
                                        steps (0: fixed; None: the world's)
link_seed              the world        the link failures' generator (None: the world's)
reference_velocity     the task         the reference moves at (vx m/s, vy m/s, w rad/s)
shift                  the task         the whole task, starts included, moved to (x m, y m) and
                                        turned by theta rad about the origin
sense_noise            the policy       Gaussian noise, std in m, on every position it observes
act_noise              the policy       Gaussian noise on every action, std in units of its scale
noise_seed             the policy       the noise generator's seed (None: [seed, 1])
feedforward            a baseline       with a moving reference, a classical controller gets the
                                        desired points' velocity fed forward (on by default)
starts                 the starts       "scenario" (its own start), "random" (drawn as training
                                        draws them, :func:`random_starts`), "hard" (the families
                                        of :mod:`formation_np.world.hard_starts`) or given arrays
                                        (positions (K, N, 2) m, headings (K, N) rad or None)
episodes               the starts       rollouts (None: 1 own start, 100 random, 20 a family)
seed                   the starts       seeds the random starts and the hard families
start_box              the starts       "random": the half-width (m) of the box (None: the box of
                                        :func:`formation_np.world.scenario.start_box`)
=====================  ===============  =========================================================

A new condition is one more field, read where it applies (:meth:`Condition.world` for the
world, :meth:`Condition.apply` for the task and the starts, :meth:`Condition.policy` for the
policy); every evaluation then has it.

The parts a condition is made of are here too, for callers that use one alone:
:func:`with_noise` (the noise wrapper), :func:`shift_scenario` and :func:`shift_starts` (the
rigid motion of ``shift``), :func:`random_starts` and :func:`check_conditions` (the ranges, the
message naming a parameter as the caller calls it: the CLI passes its flags).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from formation_np.evaluation.baselines import controller_for
from formation_np.config import EnvConfig
from formation_np.world.observation import observation_slices
from formation_np.world.scenario import Scenario, random_positions, start_box

#: the start kinds of a Condition (besides given arrays)
STARTS = ("scenario", "random", "hard")


@dataclass(frozen=True)
class Condition:
    """One evaluation condition: the changes to the world, the task and the policy, and the
    starts (the fields: the module docstring's table). ``Condition()`` changes nothing and
    starts from the scenario's own start; every field is checked on construction (ValueError
    naming the field)."""
    # the world (EnvConfig fields; None keeps the world's own): Condition.world
    own_estimates: bool = False
    link_dropout: float | None = None
    switch_every: int | None = None
    link_seed: int | None = None
    # the task: Condition.apply
    reference_velocity: tuple | None = None
    shift: tuple | None = None
    # the policy: Condition.policy
    sense_noise: float = 0.0
    act_noise: float = 0.0
    noise_seed: object = None
    feedforward: bool = True
    # the starts: Condition.draw_starts
    starts: object = "scenario"
    episodes: int | None = None
    seed: int = 0
    start_box: float | None = None

    def __post_init__(self):
        check_conditions(self.sense_noise, self.act_noise,
                         0.0 if self.link_dropout is None else self.link_dropout,
                         0 if self.switch_every is None else self.switch_every,
                         self.reference_velocity, self.shift)
        if isinstance(self.starts, str) and self.starts not in STARTS:
            raise ValueError(f"starts must be one of {STARTS} or (positions, headings), got {self.starts!r}")
        if not isinstance(self.starts, str) and (not isinstance(self.starts, tuple) or len(self.starts) != 2):
            raise ValueError(f"starts must be one of {STARTS} or a pair (positions (K, N, 2) m, headings "
                             f"(K, N) rad or None), got {type(self.starts).__name__}")
        for name in ("seed", "episodes", "link_seed"):
            v = getattr(self, name)
            if v is None and name != "seed":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if name == "episodes" else 0):
                raise ValueError(f"{name} must be a{' positive' if name == 'episodes' else ' non-negative'} "
                                 f"integer, got {v!r}")

    def world(self, env_cfg: EnvConfig) -> EnvConfig:
        """The world ``env_cfg`` under this condition: its estimates and links changed."""
        changes = {name: value for name, value in (("link_dropout", self.link_dropout),
                                                   ("switch_every", self.switch_every),
                                                   ("link_seed", self.link_seed)) if value is not None}
        if self.own_estimates:
            changes["initial_estimate"] = "own"
        return env_cfg.replace(**changes)

    def _moving(self, scenario: Scenario) -> Scenario:
        """``scenario`` with its reference moving at ``reference_velocity`` (if given)."""
        if self.reference_velocity is None:
            return scenario
        return replace(scenario, reference_velocity=np.array(self.reference_velocity, float))

    def draw_starts(self, scenario: Scenario, env_cfg: EnvConfig, names=lambda p: p):
        """(starts (K, N, 2) m, headings (K, N) rad) of the rollouts in ``scenario`` (before
        ``shift``, which moves them with the task): the given ones, the scenario's own start
        (``episodes`` or 1 copies) or ``episodes`` (default 100) random starts drawn by
        :func:`random_starts` from ``default_rng(seed)`` in the world ``env_cfg``; (None, None)
        for "hard" (the families are drawn from the task). ``names`` names the parameter in an
        error (the CLI passes its flags)."""
        N = scenario.n_agents
        if not isinstance(self.starts, str):
            p, th = self.starts
            return np.asarray(p, float), None if th is None else np.asarray(th, float)
        if self.starts == "hard":
            return None, None
        if self.starts == "scenario":
            k = self.episodes or 1
            return (np.broadcast_to(scenario.initial_positions, (k, N, 2)),
                    np.broadcast_to(scenario.initial_headings, (k, N)))
        try:
            return random_starts(np.random.default_rng(self.seed), self.episodes or 100, scenario,
                                 env_cfg, self.start_box)
        except ValueError as e:
            if self.start_box is None:
                raise
            raise ValueError(f"{names('start_box')} {self.start_box:g}: {e}") from None

    def apply(self, scenario: Scenario, env_cfg: EnvConfig, names=lambda p: p):
        """(scenario, env_cfg, starts, headings) of the rollouts under this condition: the task
        and the world changed, the starts of :meth:`draw_starts`, drawn for the task before
        ``shift`` and moved with it."""
        env_cfg = self.world(env_cfg)
        scenario = self._moving(scenario)
        starts, headings = self.draw_starts(scenario, env_cfg, names)
        if self.shift is not None:
            if starts is not None:
                if headings is None:
                    headings = np.broadcast_to(scenario.initial_headings, starts.shape[:2])
                starts, headings = shift_starts(starts, headings, self.shift)
            scenario = shift_scenario(scenario, self.shift)
        return scenario, env_cfg, starts, headings

    def noise_rng(self) -> np.random.Generator:
        """The generator the noise of one evaluation draws from: ``noise_seed``, or [seed, 1]."""
        return np.random.default_rng([self.seed, 1] if self.noise_seed is None else self.noise_seed)

    def policy(self, policy, scenario: Scenario, env_cfg: EnvConfig, rng=None, references=None):
        """``policy`` as it acts under this condition in ``scenario`` and the world ``env_cfg``
        (both already changed by it): a classical controller's name built for the task
        (:func:`formation_np.evaluation.baselines.controller_for`: with a moving reference and
        ``feedforward``, the desired points' velocity fed forward, for the rollouts around
        ``references`` (B, 3) if given), then wrapped in the sensing and actuation noise
        (:func:`with_noise`, drawing from ``rng``, default :meth:`noise_rng`)."""
        if isinstance(policy, str):
            policy = controller_for(policy, env_cfg, scenario, references, self.feedforward)
        if self.sense_noise or self.act_noise:
            policy = with_noise(policy, scenario.n_agents, env_cfg.robot,
                                self.noise_rng() if rng is None else rng, self.sense_noise,
                                self.act_noise, observation=env_cfg.observation,
                                k_nearest=env_cfg.k_nearest, own_state=env_cfg.own_state,
                                crowd_sectors=env_cfg.crowd_sectors)
        return policy


def check_conditions(sense_noise=0.0, act_noise=0.0, link_dropout=0.0, switch_every=0,
                     reference_velocity=None, shift=None, name=lambda p: p) -> None:
    """ValueError unless every evaluation condition lies in its range; the message names the
    parameter as ``name(parameter)`` (the CLI passes its flag's name)."""
    def bad(param, what, value):
        raise ValueError(f"{name(param)} must be {what}, got {value}")
    for param, v in (("sense_noise", sense_noise), ("act_noise", act_noise), ("link_dropout", link_dropout)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
            bad(param, "a finite number", v)
    if not 0.0 <= sense_noise <= 10.0:
        bad("sense_noise", "a standard deviation in [0, 10] m", sense_noise)
    if not 0.0 <= act_noise <= 10.0:
        bad("act_noise", "a standard deviation in [0, 10] (units of the action's full scale)", act_noise)
    if not 0.0 <= link_dropout < 1.0:
        bad("link_dropout", "a probability in [0, 1)", link_dropout)
    if (isinstance(switch_every, bool) or not isinstance(switch_every, (int, np.integer))
            or not 0 <= switch_every <= 10 ** 6):
        bad("switch_every", "an integer number of steps in [0, 1e6]", switch_every)
    if reference_velocity is not None:
        vel = np.asarray(reference_velocity, float)
        if vel.shape != (3,) or not np.all(np.isfinite(vel)):
            bad("reference_velocity", "three finite numbers (vx, vy, w)", reference_velocity)
        if np.hypot(vel[0], vel[1]) > 1.0 or abs(vel[2]) > 1.0:
            bad("reference_velocity", "a speed of at most 1 m/s (the robots' v_max) and a turn rate "
                "of at most 1 rad/s", list(reference_velocity))
    if shift is not None:
        sh = np.asarray(shift, float)
        if sh.shape != (3,) or not np.all(np.isfinite(sh)) or np.abs(sh).max() > 1e4:
            bad("shift", "three numbers (x m, y m, theta rad) within +-1e4", list(shift))



def shift_scenario(scenario: Scenario, shift) -> Scenario:
    """The same task moved by (x, y) m and turned by theta rad about the origin: its start, its
    headings and its reference [x_c, y_c, theta_c] (``evaluate --shift X Y THETA``)."""
    x, y, th = (float(v) for v in shift)
    starts, headings = shift_starts(scenario.initial_positions[None], scenario.initial_headings[None], shift)
    ref = scenario.reference + [0.0, 0.0, th]
    ref[:2] = shift_starts(scenario.reference[None, None, :2], np.zeros((1, 1)), shift)[0][0, 0]
    return replace(scenario, initial_positions=starts[0], initial_headings=headings[0], reference=ref)


def shift_starts(starts: np.ndarray, headings: np.ndarray, shift):
    """Starts (K, N, 2) m and headings (K, N) rad turned by theta about the origin, then moved
    by (x, y): the rigid motion of :func:`shift_scenario`."""
    x, y, th = (float(v) for v in shift)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return np.asarray(starts, float) @ R.T + [x, y], np.asarray(headings, float) + th


def with_noise(policy, n_agents: int, robot: str, rng: np.random.Generator, sense: float = 0.0,
               act: float = 0.0, observation: str = "all", k_nearest: int = 3,
               own_state: bool = True, crowd_sectors: int = 0):
    """Wrap a policy with Gaussian sensing noise of std ``sense`` (m) on every observed position
    (the error to the target and the relative positions; of the "nearest" observation only the
    slots that hold a robot: a padded slot stays zero, as :class:`formation_np.world.tasks.TaskWorld`
    trains it) and actuation noise of std ``act`` (in units of the action's full scale) on its
    output, clipped to [-1, 1]. (The crowd map of ``crowd_sectors`` is left as observed: it is
    computed from the true positions, and no noise reaches it.)"""
    sl = observation_slices(n_agents, observation, robot, k_nearest, own_state, crowd_sectors)
    names = [n for n in ("error", "rel_pos", "pos") if n in sl]

    def noisy(obs):
        obs = obs.copy()
        if sense:
            for name in names:
                draw = sense * rng.standard_normal(obs[..., sl[name]].shape)
                if name == "rel_pos" and "mask" in sl:          # (x, y) of present slots only
                    draw *= np.repeat(obs[..., sl["mask"]], 2, axis=-1)
                obs[..., sl[name]] += draw
        a = policy(obs)
        if act:
            a = np.clip(a + act * rng.standard_normal(a.shape), -1.0, 1.0)
        return a

    return noisy


def random_starts(rng: np.random.Generator, k: int, scenario: Scenario, config: EnvConfig,
                  half_width: float | None = None):
    """k random starts (positions (k, N, 2), headings (k, N)) drawn like the training resets:
    uniform in the box [-w, w]^2 of :func:`formation_np.world.scenario.start_box` (it holds the
    targets and grows with N at ``config.random_density``), or of ``half_width`` w (m) if given."""
    w = (start_box(scenario.targets(), config.random_half_width, config.random_density)
         if half_width is None else half_width)
    p = random_positions(rng, k, scenario.n_agents, w, config.random_min_separation)
    th = rng.uniform(-np.pi, np.pi, (k, scenario.n_agents)) if config.random_headings \
        else np.broadcast_to(scenario.initial_headings, (k, scenario.n_agents)).copy()
    return p, th
