"""Training the shared learner over the task distribution (``TrainConfig.learner = "shared"``):
its parts of the run.

``python -m formation_np.train --preset general [--seed S] [--out DIR] [--transitions T] [--resume]``
runs it through the one harness of :mod:`formation_np.train` and the one loop of
:mod:`formation_np.training.loop`, on robots instead of agents: each vector step every robot of every
environment of the :class:`formation_np.world.tasks.TaskWorld` acts with the one shared actor, the
world steps, every robot's transition is stored with its neighbourhood
(:class:`formation_np.ml.replay.NeighbourhoodReplay`), ended environments start new tasks, and the
learner takes ``updates_per_step`` updates with its learning rates decayed to ``lr_end``.
Budgets (``total_transitions``, ``warmup``, ``eval_every``, ``noise_decay``) count
robot-transitions, the rows of the replay. This module says what is this learner's own
(:data:`SPEC`, registered in :mod:`formation_np.learners`).

Every ``eval_every`` robot-transitions the noise-free policy is rolled out for 40 s on a fixed
validation set of random tasks (:func:`validation_tasks`: every N of the distribution, static and
moving references, random and hard starts, drawn with their own seed, never the named test
formations of the study) and from the paper's start; the best evaluation's weights are kept as
``DIR/best.npz`` (the strict paper start first, then validation success: :func:`_score`).
The files, the resume (exact: the task world's state is :meth:`TaskWorld.state`) and the stops
are the harness's, as for the per-agent learner.

Bounds (:func:`check_bounds`, before anything is allocated): the memory of the replay, the
networks with their Adam state and one minibatch (:func:`estimate_memory`), and the work of one
evaluation (the validation set's rollouts).
"""
from __future__ import annotations

import numpy as np

from formation_np import cli
from formation_np.config import TaskConfig, TrainConfig, preset
from formation_np.world.observation import config_width
from formation_np.evaluation.conditions import Condition
from formation_np.evaluation.rollouts import (EVAL_SECONDS, check_rollout_budget, random_starts,
                                              run_condition, strict)
from formation_np.learners import Evaluation, LearnerSpec
from formation_np.learners.worker import ParallelSharedMADDPG
from formation_np.ml.replay import NeighbourhoodReplay
from formation_np.world.scenario import paper_scenario
from formation_np.learners.parameter_sharing import SharedMADDPG, network_sizes, widen_neighbours
from formation_np.world.tasks import TaskWorld, draw_start, random_task, start_box
from formation_np.learners.per_agent import LOOP_COLUMNS

VALIDATION_SEED = 2024
#: the keys of :func:`evaluate_shared`
EVALUATION_COLUMNS = ["val_success", "val_success_static", "val_success_moving", "val_final_error_mean",
                      "val_min_pair", "val_steady_speed_rms", "val_steady_speed_rms_static",
                      "val_action_sign_flip_rate",
                      "val_path_length_ratio", "paper_final_error_max", "paper_min_pair", "paper_strict"]
#: the columns of this learner's ``evals.csv``
EVAL_COLUMNS = EVALUATION_COLUMNS + LOOP_COLUMNS
#: the validation set's formations: for every N of the distribution, two static and one moving
VALIDATION_TASKS_PER_N = 3


def validation_tasks(tasks: TaskConfig, env_cfg, starts_per_task: int = 4, seed: int = VALIDATION_SEED):
    """The fixed validation set: for every N of the distribution, two static tasks and one with a
    moving reference, ``starts_per_task`` random starts each and as many hard ones (the
    crossings of :data:`formation_np.world.tasks.HARD_FAMILIES`, where a policy collides if it
    collides at all). Returns a list of (scenario, starts (K, N, 2), headings (K, N), moving)."""
    rng = np.random.default_rng(seed)
    hard = tasks.replace(hard_start_prob=1.0)
    out = []
    for n in tasks.sizes:
        for moving in (False, False, True):             # VALIDATION_TASKS_PER_N
            sc = random_task(rng, n, tasks, moving=moving)
            p, th = random_starts(rng, starts_per_task, sc, env_cfg, start_box(sc, env_cfg))
            ph, thh = zip(*(draw_start(rng, sc, env_cfg.replace(close_pair_prob=0.0), hard)
                            for _ in range(starts_per_task)))
            out.append((sc, np.concatenate([p, ph]), np.concatenate([th, thh]), moving))
    return out


def evaluate_shared(policy, cfg: TrainConfig, val: list) -> dict:
    """40 s rollouts of ``policy`` on the validation set ``val`` and from the paper's start.
    Success as :func:`formation_np.evaluation.rollouts.metrics` defines it; strict paper start as the
    per-agent learner's (:func:`formation_np.evaluation.rollouts.strict`: every robot within 0.05 m, no
    pair below 0.45 m). Each batch is one :class:`formation_np.evaluation.conditions.Condition` (its
    starts given; a moving task carries its own reference velocity)."""
    rows = [(run_condition(policy, sc, cfg.env, Condition(starts=(p, th))), moving)
            for sc, p, th, moving in val]
    w = np.array([m["episodes"] for m, _ in rows], float)

    def mean(key, sel=None):
        sel = np.ones(len(rows), bool) if sel is None else sel
        v = np.array([m[key] for m, _ in rows], float)
        return float((v * w)[sel].sum() / w[sel].sum())

    moving = np.array([mv for _, mv in rows])
    paper = run_condition(policy, paper_scenario(), cfg.env, Condition(starts="scenario"))
    return {"val_success": mean("success_rate"), "val_success_static": mean("success_rate", ~moving),
            "val_success_moving": mean("success_rate", moving),
            "val_final_error_mean": mean("final_error_mean"),
            "val_min_pair": float(min(m["min_pair_distance"] for m, _ in rows)),
            "val_steady_speed_rms": mean("steady_speed_rms"),
            "val_steady_speed_rms_static": mean("steady_speed_rms", ~moving),
            "val_action_sign_flip_rate": mean("action_sign_flip_rate"),
            "val_path_length_ratio": mean("path_length_ratio"),
            "paper_final_error_max": paper["final_error_max"], "paper_min_pair": paper["min_pair_distance"],
            "paper_strict": strict(paper["final_error_max"], paper["min_pair_distance"])}


#: steady speed above rest (m/s) that costs one point (0.01) of validation success when the best
#: checkpoint is chosen: a policy that orbits its targets at 10 cm/s loses 19 points
REST_SPEED = 0.005


def _score(ev: dict) -> tuple:
    """Which evaluation is best: the strict paper start, then validation success less a point
    for every ``REST_SPEED`` of steady speed above ``REST_SPEED`` on the static tasks (quality counts, not success
    alone: a seed that validated at 0.96 orbited its targets at 9-13 cm/s, figures/general.md),
    then calm. (Validation success alone ties at 0.97-1.0 across most of a run and picked
    checkpoints that fail the paper start.)"""
    # static tasks only: with a moving reference the formation itself moves at up to 0.2 m/s
    restless = max(0.0, ev["val_steady_speed_rms_static"] - REST_SPEED) / REST_SPEED
    return (ev["paper_strict"], ev["val_success"] - 0.01 * restless, -ev["val_action_sign_flip_rate"])


def meta(world: TaskWorld, extra: dict) -> dict:
    """A shared learner's checkpoint metadata: its observation width (no N: it drives any),
    then ``extra``. ``formation_np.evaluation.rollouts.load_policy`` reads it back."""
    return {"obs_dim": int(world.obs_dim), "learner": "shared", **extra}


def _describe(ev: dict) -> str:
    return (f"validation success {ev['val_success']:.2f} (static {ev['val_success_static']:.2f}, "
            f"moving {ev['val_success_moving']:.2f}), paper err {ev['paper_final_error_max']:.3f} m, "
            f"min pair {ev['paper_min_pair']:.2f} m")


def evaluation(cfg: TrainConfig, scenario=None) -> Evaluation:
    """The shared learner's periodic evaluation on its validation set (drawn here, once a run)."""
    val = validation_tasks(cfg.tasks, cfg.env, cfg.eval_random_starts)
    return Evaluation(columns=list(EVALUATION_COLUMNS),
                      run=lambda agent: evaluate_shared(agent.policy, cfg, val), score=_score,
                      success=lambda ev: bool(ev["paper_strict"]), describe=_describe)


# ---- bounds ---------------------------------------------------------------------------------------
def _widths(cfg: TrainConfig) -> tuple[int, int, int]:
    """(O, A, k) of the shared learner's world, without building it."""
    return config_width(cfg.tasks.n_max, cfg.env), 2, cfg.env.k_nearest


def estimate_memory(cfg: TrainConfig) -> int:
    """Estimated peak memory of a shared-learner run, bytes: the replay (``buffer_size`` rows of
    2 O + A + 2 + k (2 O + A + 2) numbers), the three networks' parameters six times over (live,
    target, gradient, two Adam moments, Adam's scratch), one minibatch's activations (S (k + 1)
    rows through every hidden layer, forward and backward, of each network) and the worlds."""
    O, A, k = _widths(cfg)
    S, item = cfg.batch_size, np.dtype(cfg.dtype).itemsize
    replay = cfg.buffer_size * (2 * O + A + 2 + k * (2 * O + A + 2)) * item
    params = sum(sum(i * o + o for i, o in zip(w[:-1], w[1:]))
                 for w, _ in network_sizes(O, A, k, cfg).values())
    D = (k + 1) * (O + A) + k
    batch = 6 * S * (k + 1) * (sum(cfg.hidden) + D)
    worlds = 40 * cfg.n_envs * cfg.tasks.n_max * (cfg.tasks.n_max + O)
    return int(replay + 6 * params * item + batch * item + worlds * 8)


def check_bounds(cfg: TrainConfig, scenario=None) -> None:
    """Refuse a configuration whose memory or evaluation work exceeds the documented bounds
    (``formation_np.cli``), naming the settings, before anything is allocated or drawn."""
    cli.check_memory(estimate_memory(cfg),
                     f"the shared learner's training (buffer_size {cfg.buffer_size}, hidden "
                     f"{cfg.hidden}, batch_size {cfg.batch_size})")
    steps = int(round(EVAL_SECONDS / cfg.env.dt))
    n_tasks = VALIDATION_TASKS_PER_N * len(cfg.tasks.sizes)
    check_rollout_budget(1 + n_tasks * 2 * cfg.eval_random_starts, steps, max(cfg.tasks.sizes),
                             what=f"the periodic evaluation (40 s at env.dt = {cfg.env.dt} s; "
                                  f"eval_random_starts = {cfg.eval_random_starts} random and as many "
                                  f"hard starts for each of {n_tasks} validation tasks)")


def reference_memory(n_agents: int) -> int:
    """Estimated peak memory, bytes, of timing the update at N = ``n_agents``
    (``formation_np.bench``): the replay of 64 worlds x 60 steps of robot-transitions with their
    neighbourhoods (float32, as stored), its minibatch of 256 N robots with their k neighbours,
    and the 64 worlds' steps."""
    cfg = preset("general")
    O = config_width(n_agents, cfg.env)
    k, A = cfg.env.k_nearest, 2
    row = (2 * O + A + 2 + k * (2 * O + A + 2)) * 4                       # float32, as stored
    batch = 6 * 256 * n_agents * (k + 1) * (O + A + sum(cfg.hidden)) * 4
    worlds = 64 * n_agents * (6 * n_agents + 6 * O) * 8
    return 64 * n_agents * 60 * row + batch + worlds


SPEC = LearnerSpec(
    name="shared", unit="robot-transitions",
    world=lambda cfg, scenario, seed: TaskWorld(cfg.env, cfg.tasks, cfg.n_envs, link_seed=seed),
    # processes=2: the approximator's part of every update on the second core, the same numbers
    learner=lambda world, cfg, rng: (ParallelSharedMADDPG if cfg.processes == 2 else SharedMADDPG)(
        world.obs_dim, world.act_dim, world.k, cfg, rng),
    replay=lambda world, cfg: NeighbourhoodReplay(cfg.buffer_size, world.obs_dim, world.act_dim,
                                                  world.k, np.dtype(cfg.dtype)),
    check_bounds=check_bounds, evaluation=evaluation, meta=meta, size_keys=("obs_dim",),
    network_sizes=lambda cfg, m, act_dim: network_sizes(m["obs_dim"], act_dim, cfg.env.k_nearest, cfg),
    from_meta=lambda cfg, m, rng: SharedMADDPG(m["obs_dim"], 2, cfg.env.k_nearest, cfg, rng),
    takes_scenario=False, any_formation=True,
    reference_config=lambda n_agents: preset("general").replace(
        batch_size=256 * n_agents, tasks={"n_min": n_agents, "n_max": n_agents}),
    reference_memory=reference_memory, widen_init=widen_neighbours)
