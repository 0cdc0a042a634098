"""The learner contract and the registry of learners: what the training loop, the harness, the
checkpoints and the evaluation ask of a learner, and where they find it by name.

``TrainConfig.learner`` names an entry of :data:`REGISTRY`. Two ship with the package, both
MADDPG with policy estimation: ``"per_agent"`` (the paper's learner, networks of its own for
every robot, :mod:`formation_np.learners.maddpg`, its training parts in :mod:`formation_np.learners.per_agent`;
named ``"maddpg"`` before issue 29, a name still accepted: :data:`OLD_NAMES`) and ``"shared"``
(one set of networks for every robot, :mod:`formation_np.learners.parameter_sharing`, its parts in
:mod:`formation_np.learners.shared`). A new learner is
one :class:`LearnerSpec` and one call, from anywhere (no file of the package changes)::

    from formation_np import learners
    learners.register("mine", MY_SPEC)           # then TrainConfig(learner="mine")

Every part of a run talks to a learner through the three protocols below and the spec; nothing
else in the package compares ``learner`` with a name. Shapes: B environments, N robots of one
environment, R = the robots of all environments, S minibatch rows, O observation, A action.

**World** (:class:`World`; :class:`formation_np.world.env.FormationEnv` for the per-agent learner,
:class:`formation_np.world.tasks.TaskWorld` for the shared one):

===================  ======================================  =====================================
member               per-agent world (FormationEnv)          task world (TaskWorld)
===================  ======================================  =====================================
``action_shape``     (B, N, A)                               (R, A)
``rows_per_step``    B (joint transitions)                   R (robot-transitions)
``reset(rng, mask)`` obs (B, N, O); mask (B,)                obs (R, O); mask (B,)
``step(a, rng)``     obs' (B, N, O), r (B, N), d (B, N),     obs' (R, O), r (R,), d (R,),
                     ended (B,), info                        ended (B,), info
``info["collided"]`` (B, N) bool, every preset               (R,) bool, every preset
``robot_mean(x)``    (B, N) -> (B,)                          (R,) -> (B,)
``state()``          name -> array or generator state, for an exact resume (``load_state``)
===================  ======================================  =====================================

``rows_per_step`` is what the budgets (``total_transitions``, ``warmup``, ``eval_every``,
``noise_decay``) count. ``d`` is terminal for the robot's critic target (a collision that ends
the episode); ``info["collided"]`` says every collision, ended or not (the logs count it).

**Replay** (:class:`Replay`): ``store(o, a, r, o', d, info)`` one vector step as the world
returned it (the shared learner's :class:`formation_np.ml.replay.NeighbourhoodReplay` reads the
neighbourhoods from ``info``); ``sample(S, rng)`` a minibatch; ``len()``; ``state()`` /
``load_state(rows, ptr)``; ``rows`` (its storage, whose size decides whether a resume keeps it).

**Learner** (:class:`Learner`):

======================  ========================================  ===============================
member                  per-agent (MADDPG)                        shared (SharedMADDPG)
======================  ========================================  ===============================
``act(o, noise, rng)``  (B, N, O) -> (B, N, A), explores          (R, O) -> (R, A), explores
``policy(o)``           (B, N, O) -> (B, N, A), deployed          (..., O) -> (..., A), deployed
``update(batch)``       Batch (S, N, ...) -> dict of losses       NeighbourBatch (S, ...) -> dict
``set_progress(f)``     f = transitions / total_transitions in [0, 1]: its schedules (lr_end)
``updates``             updates taken (int)
``arrays()``            name -> array: every weight, target and optimiser moment (checkpoints)
``load_arrays(a, p)``   restores them (``p``: the deployed actors only)
======================  ========================================  ===============================

``update`` returns floats; the harness logs "approx_error" and "critic" when present. Optional:
``learns_after_store`` (True: the first update is in the vector step whose store completes the
warm-up; default False: in the first step that *begins* with it stored), ``close()`` (a worker
to stop) and ``stop_when(callback)`` (a stop request cuts a wait short).

**Spec** (:class:`LearnerSpec`): how the harness builds the three (``world``, ``learner``,
``replay``), bounds a run before it allocates (``check_bounds``), evaluates and ranks
(``evaluation``: its columns, score and progress text), describes a checkpoint (``meta``,
``size_keys``) and rebuilds a learner from one (``network_sizes``, ``from_meta``).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class World(Protocol):
    """The environments a learner trains in (module docstring, first table)."""
    B: int

    @property
    def action_shape(self) -> tuple: ...
    @property
    def rows_per_step(self) -> int: ...
    def reset(self, rng: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray: ...
    def step(self, actions: np.ndarray, rng: np.random.Generator) -> tuple: ...
    def robot_mean(self, x: np.ndarray) -> np.ndarray: ...
    def state(self) -> dict: ...
    def load_state(self, state: dict) -> None: ...
    def state_shapes(self) -> dict: ...


@runtime_checkable
class Replay(Protocol):
    """The replay buffer of a learner (module docstring)."""
    rows: np.ndarray

    def store(self, obs, act, rew, next_obs, done, info: dict) -> None: ...
    def sample(self, batch_size: int, rng: np.random.Generator) -> Any: ...
    def __len__(self) -> int: ...
    def state(self) -> dict: ...
    def load_state(self, rows: np.ndarray, ptr: int) -> None: ...


@runtime_checkable
class Learner(Protocol):
    """A learner (module docstring, second table)."""
    updates: int

    def act(self, obs: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray: ...
    def policy(self, obs: np.ndarray) -> np.ndarray: ...
    def update(self, batch) -> dict: ...
    def set_progress(self, fraction: float) -> None: ...
    def arrays(self) -> dict: ...
    def load_arrays(self, arrays: dict, policy_only: bool = False) -> None: ...


@dataclass(frozen=True)
class Evaluation:
    """A learner's periodic evaluation: ``run(agent)`` -> dict with the keys ``columns`` (the
    harness adds transitions, updates, seconds, approx_error, critic_loss); ``score(ev)`` a
    tuple, larger is better (the best checkpoint); ``success(ev)`` whether it meets the result
    criterion (the run's first success); ``describe(ev)`` the progress line's text."""
    columns: list
    run: Callable[[Any], dict]
    score: Callable[[dict], tuple]
    success: Callable[[dict], bool]
    describe: Callable[[dict], str]


@dataclass(frozen=True)
class LearnerSpec:
    """Everything the harness, the checkpoints and the evaluation need of one learner.

    name : the ``TrainConfig.learner`` value
    unit : what its budgets count ("transitions", "robot-transitions"), for messages
    world(cfg, scenario, seed) -> World : the training environments (``scenario`` may be ignored
        when ``takes_scenario`` is False)
    learner(world, cfg, rng) -> Learner : its networks, initialised from ``rng``
    replay(world, cfg) -> Replay : its empty buffer
    check_bounds(cfg, scenario) : ValueError naming the setting if the run's memory or its
        evaluation's work is beyond the bounds (called before anything is allocated)
    evaluation(cfg, scenario) -> Evaluation : built once a run (fixed starts of its own seed)
    meta(world, extra) -> dict : a checkpoint's metadata: the sizes of ``size_keys`` (and the
        task, if it has one), then ``extra``
    size_keys : the meta keys that size its networks ("n_agents", "obs_dim", ...)
    network_sizes(cfg, meta, act_dim) -> {name: (widths, K)} : its networks' layer widths
    from_meta(cfg, meta, rng) -> Learner : a learner of the checkpoint's sizes (to load it into)
    takes_scenario : whether ``--scenario`` applies (False: it draws its own tasks)
    any_formation : whether its policy drives any number of robots
    reference_config(n_agents) -> TrainConfig : the configuration ``formation_np.bench`` times
        its update at, for N robots
    reference_memory(n_agents) -> int : the estimated peak memory, bytes, of that timing (the
        learner, a replay of random data and its worlds), refused by the bench beyond the bound
    widen_init(arrays, old_cfg, cfg) -> arrays : a checkpoint's arrays fitted to this run's
        networks when the run sees more neighbours than the checkpoint (``train --init`` across
        ``env.k_nearest``); None: the shapes must match
    """
    name: str
    unit: str
    world: Callable
    learner: Callable
    replay: Callable
    check_bounds: Callable
    evaluation: Callable
    meta: Callable
    size_keys: tuple
    network_sizes: Callable
    from_meta: Callable
    takes_scenario: bool = True
    any_formation: bool = False
    reference_config: Callable | None = None
    reference_memory: Callable | None = None
    widen_init: Callable | None = None


@dataclass
class _Entry:
    target: Any                    # a LearnerSpec, or "module:attribute" naming one
    check_config: Callable | None  # TrainConfig -> None (ValueError), at construction
    spec: LearnerSpec | None = field(default=None)


#: name -> entry. The built-in learners are named by module path, resolved when a run asks for
#: them (as Gymnasium's registry names its environments): the configuration, which checks a
#: learner's settings at construction, sits below the modules that train it.
REGISTRY: dict[str, _Entry] = {}
#: a learner's name before issue 29 -> its name now (old checkpoints and --set still use it)
OLD_NAMES = {"maddpg": "per_agent"}


def learner_name(name: str) -> str:
    """The learner ``name`` under its name now (an old name of :data:`OLD_NAMES` replaced, any
    other returned as it is)."""
    return OLD_NAMES.get(name, name) if isinstance(name, str) else name


def register(name: str, spec, check_config: Callable | None = None) -> None:
    """Make ``TrainConfig(learner=name)`` mean ``spec`` (a :class:`LearnerSpec`, or a
    "module:attribute" string naming one). ``check_config(cfg)``, if given, raises ValueError
    for settings this learner cannot run (called whenever a TrainConfig is built). A name
    registered again is replaced."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a learner's name must be a non-empty string, got {name!r}")
    if not isinstance(spec, (LearnerSpec, str)):
        raise TypeError(f"spec must be a LearnerSpec or a 'module:attribute' string, got {type(spec).__name__}")
    REGISTRY[name] = _Entry(spec, check_config, spec if isinstance(spec, LearnerSpec) else None)


def names() -> tuple:
    """The registered learners' names."""
    return tuple(REGISTRY)


def _entry(name: str) -> _Entry:
    name = learner_name(name)
    if name not in REGISTRY:
        raise ValueError(f"learner must be one of {names()}, got {name!r}")
    return REGISTRY[name]


def check_config(cfg) -> None:
    """The learner ``cfg.learner`` is registered and accepts ``cfg`` (ValueError otherwise)."""
    entry = _entry(cfg.learner)
    if entry.check_config is not None:
        entry.check_config(cfg)


def get(name: str) -> LearnerSpec:
    """The :class:`LearnerSpec` registered as ``name``."""
    entry = _entry(name)
    if entry.spec is None:
        module, _, attr = entry.target.partition(":")
        entry.spec = getattr(importlib.import_module(module), attr)
    return entry.spec


# ---- the built-in learners' settings ------------------------------------------------------------
def _check_per_agent(cfg) -> None:
    if cfg.lr_end != 1.0:
        raise ValueError(f"lr_end={cfg.lr_end} is read only by the shared learner (learner="
                         f"'shared'); the per-agent learner {cfg.learner!r} keeps its rates "
                         "constant: leave lr_end at 1.0")


def _check_shared(cfg) -> None:
    if cfg.env.observation != "nearest":
        raise ValueError('learner "shared" needs env.observation = "nearest" (the same '
                         'width for every N), got ' + repr(cfg.env.observation))
    if cfg.critic_input != "joint":
        raise ValueError('learner "shared" has one neighbourhood critic: needs '
                         f'critic_input = "joint", got {cfg.critic_input!r}')
    if cfg.eval_random_starts < 1:
        raise ValueError("learner \"shared\" selects its checkpoints on a validation set of "
                         "eval_random_starts random and as many hard starts a task: needs "
                         f"eval_random_starts >= 1, got {cfg.eval_random_starts}")


register("per_agent", "formation_np.learners.per_agent:SPEC", _check_per_agent)
register("shared", "formation_np.learners.shared:SPEC", _check_shared)
