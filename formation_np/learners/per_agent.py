"""Training the per-agent learner (``TrainConfig.learner = "per_agent"``): its parts of the run.

``python -m formation_np.train`` runs every learner through the one harness of
:mod:`formation_np.train` and the one loop of :mod:`formation_np.training.loop`; this module says what
is the paper's learner's own (:data:`SPEC`, registered in :mod:`formation_np.learners`): one
:class:`formation_np.world.env.FormationEnv` of ``n_envs`` copies of the scenario, a
:class:`formation_np.learners.maddpg.MADDPG` (:class:`formation_np.learners.worker.ParallelMADDPG` with
``processes = 2``), a replay of joint transitions, and its periodic evaluation: deterministic
40 s rollouts from the paper's start and from ``eval_random_starts`` fixed random starts
(:func:`evaluate_agent`), ranked strict paper start first (:func:`_score`).

Bounds: before allocating, the run's memory (replay buffer, networks and Adam state, one
minibatch) is estimated (:func:`estimate_memory`) and refused beyond
:func:`formation_np.cli.memory_bound`, and the evaluation's rollouts are bounded by
:func:`formation_np.evaluation.rollouts.check_rollout_budget` (:func:`check_bounds`).
"""
from __future__ import annotations

import math

import numpy as np

from formation_np.training import checkpoint, resume_checks
from formation_np import cli
from formation_np.config import TrainConfig, preset
from formation_np.world.env import FormationEnv
from formation_np.world.observation import config_width, observation_slices
from formation_np.evaluation.conditions import Condition
# the strict criterion of the paper's start lives beside the success tolerances; importable from here as before
from formation_np.evaluation.rollouts import (EVAL_SECONDS, STRICT_PAIR, STRICT_TOL,  # noqa: F401
                                              check_rollout_budget, run_condition, strict)
from formation_np.learners import Evaluation, LearnerSpec
from formation_np.learners.maddpg import MADDPG, network_sizes
from formation_np.learners.worker import ParallelMADDPG
from formation_np.ml.replay import ReplayBuffer
from formation_np.world.scenario import Scenario

EVAL_SEED = 12345
#: quality metrics of :func:`formation_np.evaluation.rollouts.metrics` recorded for the random starts
RANDOM_QUALITY = ("steady_speed_rms", "action_sign_flip_rate", "path_length_ratio")
#: what the harness adds to every evaluation (formation_np.train)
LOOP_COLUMNS = ["transitions", "updates", "seconds", "approx_error", "critic_loss"]


def evaluation_columns(cfg: TrainConfig) -> list:
    """The keys of :func:`evaluate_agent`."""
    cols = ["paper_final_error_max", "paper_min_pair", "paper_success", "paper_strict"]
    if cfg.eval_random_starts:
        cols += ["random_success", "random_final_error_mean"] + [f"random_{k}" for k in RANDOM_QUALITY]
    return cols


def eval_columns(cfg: TrainConfig) -> list:
    """The columns of ``evals.csv``: the keys of :func:`evaluate_agent`, then the loop's."""
    return evaluation_columns(cfg) + LOOP_COLUMNS


# ---- evaluation -----------------------------------------------------------------------------------
def evaluate_agent(agent: MADDPG, scenario: Scenario, cfg: TrainConfig, n_random: int) -> dict:
    """Deterministic 40 s rollouts from the paper start and ``n_random`` fixed random starts
    (seed ``EVAL_SEED``): two :class:`formation_np.evaluation.conditions.Condition`."""
    env_cfg = cfg.env
    paper = run_condition(agent.policy, scenario, env_cfg, Condition(starts="scenario"))
    out = {"paper_final_error_max": paper["final_error_max"],
           "paper_min_pair": paper["min_pair_distance"],
           "paper_success": paper["success_rate"],
           "paper_strict": strict(paper["final_error_max"], paper["min_pair_distance"])}
    if n_random:
        rnd = run_condition(agent.policy, scenario, env_cfg,
                            Condition(starts="random", episodes=n_random, seed=EVAL_SEED))
        out["random_success"] = rnd["success_rate"]
        out["random_final_error_mean"] = rnd["final_error_mean"]
        for k in RANDOM_QUALITY:                # does it come to rest, chatter, detour?
            out[f"random_{k}"] = rnd[k]
    return out


def _score(ev: dict) -> tuple:
    """Which evaluation is best: paper start strict, then random success, then margins."""
    return (ev["paper_strict"], ev["paper_success"], ev.get("random_success") or 0.0,
            ev["paper_min_pair"] - 10 * ev["paper_final_error_max"])


def _describe(ev: dict) -> str:
    return (f"paper err {ev['paper_final_error_max']:.3f} m, min pair {ev['paper_min_pair']:.2f} m, "
            f"random success {ev.get('random_success', float('nan')):.2f}")


def evaluation(cfg: TrainConfig, scenario: Scenario) -> Evaluation:
    """The per-agent learner's periodic evaluation (:class:`formation_np.learners.Evaluation`)."""
    return Evaluation(columns=evaluation_columns(cfg),
                      run=lambda agent: evaluate_agent(agent, scenario, cfg, cfg.eval_random_starts),
                      score=_score, success=lambda ev: bool(ev["paper_strict"]), describe=_describe)


# ---- bounds ---------------------------------------------------------------------------------------
def estimate_memory(cfg: TrainConfig, n_agents: int, obs_dim: int, act_dim: int = 2) -> int:
    """Estimated peak memory of a training run, bytes: the replay buffer (``buffer_size`` rows of
    2 N O + N A + 2 N numbers), every network's parameters five times over (live, target,
    gradient, two Adam moments) plus Adam's scratch, and one minibatch's activations (critic
    inputs of S x N x D numbers, each layer's outputs and gradients)."""
    N, O, A, S = n_agents, obs_dim, act_dim, cfg.batch_size
    item = np.dtype(cfg.dtype).itemsize
    replay = cfg.buffer_size * (2 * N * O + N * A + 2 * N) * item
    shapes = checkpoint.learner_shapes(cfg, N, O, A)
    params = sum(math.prod(shapes[f"{n}.params"]) for n in checkpoint.NETWORKS)
    D = network_sizes(N, O, A, cfg)["critics"][0][0]                 # a critic's input width
    K = N + N + N * (N - 1)                                           # networks evaluated at once
    batch = 4 * S * N * (D + 1) + 6 * S * K * sum(cfg.hidden) + 4 * S * N * N * (O + A)
    env = 40 * cfg.n_envs * N * (N + O) + 5 * N * N * O                # states, distances, observations
    return int(replay + 6 * params * item + batch * item + env * 8)


def _sizes(scenario: Scenario, cfg: TrainConfig) -> tuple[int, int]:
    """(N, O) of the world, without building it (its observation map alone is N^2 O numbers)."""
    sl = observation_slices(scenario.n_agents, cfg.env.observation, cfg.env.robot)
    return scenario.n_agents, max(s.stop for s in sl.values())


def check_bounds(cfg: TrainConfig, n_agents: int, obs_dim: int) -> None:
    """Refuse a configuration whose memory or evaluation work exceeds the documented bounds."""
    cli.check_memory(estimate_memory(cfg, n_agents, obs_dim),
                     f"training {n_agents} robots (buffer_size {cfg.buffer_size}, hidden {cfg.hidden}, "
                     f"batch_size {cfg.batch_size})")
    steps = int(round(EVAL_SECONDS / cfg.env.dt))
    check_rollout_budget(1 + cfg.eval_random_starts, steps, n_agents,
                             what=f"the periodic evaluation (40 s at env.dt = {cfg.env.dt} s, "
                                  f"1 + eval_random_starts = {1 + cfg.eval_random_starts} rollouts)")


def reference_memory(n_agents: int) -> int:
    """Estimated peak memory, bytes, of timing the update at N = ``n_agents``
    (``formation_np.bench``): the training estimate (:func:`estimate_memory`: networks, Adam,
    minibatch, a 20,000-row replay) and the random data it is filled with (obs and next_obs,
    float64, at once)."""
    cfg = preset("horizon").replace(processes=1, batch_size=256, buffer_size=20_000)
    O = config_width(n_agents, cfg.env)
    return estimate_memory(cfg, n_agents, O) + 2 * 20_000 * n_agents * O * 8


# ---- checkpoints ----------------------------------------------------------------------------------
def checkpoint_meta(env: FormationEnv, extra: dict) -> dict:
    """The metadata of a checkpoint of a learner for ``env``: its sizes, the fingerprint of its
    task (:func:`formation_np.training.resume_checks.task_fingerprint`: a resume on another task is
    refused), then ``extra``."""
    return {"n_agents": env.N, "obs_dim": env.obs_dim,
            "task": resume_checks.task_fingerprint(env.scenario), **extra}


def _learner(env: FormationEnv, cfg: TrainConfig, rng: np.random.Generator) -> MADDPG:
    return (ParallelMADDPG if cfg.processes == 2 else MADDPG)(env.N, env.obs_dim, env.act_dim, cfg, rng)


SPEC = LearnerSpec(
    name="per_agent", unit="transitions",
    world=lambda cfg, scenario, seed: FormationEnv(scenario, cfg.env, cfg.n_envs),
    learner=_learner,
    replay=lambda env, cfg: ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim,
                                         np.dtype(cfg.dtype)),
    check_bounds=lambda cfg, scenario: check_bounds(cfg, *_sizes(scenario, cfg)),
    evaluation=evaluation, meta=checkpoint_meta, size_keys=("n_agents", "obs_dim"),
    network_sizes=lambda cfg, meta, act_dim: network_sizes(meta["n_agents"], meta["obs_dim"], act_dim, cfg),
    from_meta=lambda cfg, meta, rng: MADDPG(meta["n_agents"], meta["obs_dim"], 2, cfg, rng),
    takes_scenario=True, any_formation=False,
    reference_config=lambda n_agents: preset("horizon").replace(processes=1, batch_size=256),
    reference_memory=reference_memory)
