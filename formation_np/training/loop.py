"""Algorithm 1 of the paper: the training loop, and nothing else.

One *vector step* advances every environment of the world at once::

    a    = uniform in [-1, 1]                  during the warm-up (the first ``warmup`` rows)
         = clip(tanh(mu(o)) + N(0, sigma^2), -1, 1)    afterwards (``agent.act``)
    o', r, d, ended, info = world.step(a)      (o' before any restart)
    store (o, a, r, o', d) in the replay buffer (``buf.store(..., info)``)
    restart the ended environments (a collision that ends the episode, or the time limit;
        only such a collision is terminal, d)
    updates_per_step times: agent.update(a minibatch of batch_size rows)

:func:`run` repeats it until ``total_transitions``; :func:`formation_np.training.harness.train` runs the
same :func:`vector_step` and adds what a long run needs (evaluations, logs, checkpoints,
signals). The world, the buffer and the learner are those of the contract in
:mod:`formation_np.learners`: the per-agent learner (:class:`formation_np.learners.maddpg.MADDPG` on a
:class:`formation_np.world.env.FormationEnv` with a :class:`formation_np.ml.replay.ReplayBuffer`) and
the shared one (:class:`formation_np.learners.parameter_sharing.SharedMADDPG` on a
:class:`formation_np.world.tasks.TaskWorld` with a :class:`formation_np.ml.replay.NeighbourhoodReplay`)
run through the same lines. The world says the shape of its actions and how many rows
(transitions) a step adds, which is what every budget counts; every random draw comes from the
one ``rng``.

Shapes: the world's (``world.action_shape``, e.g. (B, N, A) or (R, A)); B environments.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: how many finished episodes ``LoopState.recent`` keeps (for the progress line)
RECENT = 100


@dataclass
class LoopState:
    """The loop's own counters and buffers (besides the learner, the environments, the replay
    and the random generator): what a resumable checkpoint must hold to continue exactly."""
    obs: np.ndarray                     # current observations, as the world gives them
    ep_ret: np.ndarray                  # (B,) return of each environment's running episode
    transitions: int = 0
    episodes: int = 0
    next_eval: int = 0
    recent: list = field(default_factory=list)    # (reward, collided) of the last RECENT episodes
    last_losses: dict = field(default_factory=dict)   # the last update's losses (name -> float)
    ep_col: np.ndarray | None = None    # (B,) bool: a robot of the running episode has collided

    def __post_init__(self):
        if self.ep_col is None:
            self.ep_col = np.zeros(len(self.ep_ret), bool)

    @property
    def last(self) -> dict:
        """:attr:`last_losses` under its name before issue 29 (a resumable checkpoint's meta
        key "last" keeps it)."""
        return self.last_losses

    @last.setter
    def last(self, value: dict) -> None:
        self.last_losses = value

    @classmethod
    def start(cls, env, rng: np.random.Generator) -> "LoopState":
        """Every environment reset (a draw from ``rng``), nothing counted yet."""
        return cls(obs=env.reset(rng), ep_ret=np.zeros(env.B))


def vector_step(agent, env, buf, rng: np.random.Generator, cfg, loop: LoopState) -> list[dict]:
    """One step of all environments: act, store, restart the ended ones, update the agent.

    ``cfg`` is a :class:`formation_np.config.TrainConfig` (``warmup``, ``noise``, ``batch_size``,
    ``updates_per_step``, ``total_transitions``); ``loop`` is advanced in place. Returns the
    episodes that ended in this step, as dicts: episode (its number), transitions (the count
    after this step), reward (the episode's return, averaged over the robots), collided (bool:
    a robot collided at some step of the episode, from the world's ``info["collided"]``,
    whether or not the preset ends an episode at a collision)."""
    # no update before the buffer holds the warm-up (also after a resume without the replay):
    # the rows stored when the step begins, or after its store for a learner that says so
    held = len(buf)
    if loop.transitions < cfg.warmup:
        a = rng.uniform(-1.0, 1.0, env.action_shape)
    else:
        a = agent.act(loop.obs, cfg.noise(loop.transitions), rng)
    next_obs, r, term, ended, info = env.step(a, rng)
    # d = term: a collision that ends the episode ends the robot's return; a time limit does
    # not (its o' bootstraps)
    buf.store(loop.obs, a, r, next_obs, term, info)
    loop.ep_ret += env.robot_mean(r)
    loop.ep_col |= env.robot_mean(info["collided"]) > 0        # every collision, ended or not
    loop.transitions += env.rows_per_step
    finished = []
    if ended.any():
        finished = _end_episodes(loop, ended)
        loop.obs = env.reset(rng, mask=ended)
    else:
        loop.obs = next_obs
    if getattr(agent, "learns_after_store", False):
        held = len(buf)                                  # (the shared learner's rule)
    if held >= max(cfg.warmup, cfg.batch_size):
        agent.set_progress(loop.transitions / cfg.total_transitions)     # its schedules
        for _ in range(cfg.updates_per_step):
            loop.last_losses = agent.update(buf.sample(cfg.batch_size, rng))
    return finished


def _end_episodes(loop: LoopState, ended: np.ndarray) -> list[dict]:
    """Count the episodes of the environments ``ended`` (B,) and zero their returns and
    collision flags."""
    rows = []
    for b in np.flatnonzero(ended):
        loop.episodes += 1
        rows.append({"episode": loop.episodes, "transitions": loop.transitions,
                     "reward": float(loop.ep_ret[b]), "collided": bool(loop.ep_col[b])})
    loop.recent = (loop.recent + [(row["reward"], row["collided"]) for row in rows])[-RECENT:]
    loop.ep_ret[ended] = 0.0
    loop.ep_col[ended] = False
    return rows


def run(agent, env, buf, rng: np.random.Generator, cfg, loop: LoopState | None = None) -> LoopState:
    """Algorithm 1 without evaluations or logs: vector steps until ``cfg.total_transitions``.

    Starts from ``loop`` (default: every environment reset with ``rng``); returns the loop state.
    ``formation_np.training.harness.train`` with the same seed, learner and buffer ends with the same
    weights, bit for bit (its evaluations draw from generators of their own)."""
    loop = LoopState.start(env, rng) if loop is None else loop
    while loop.transitions < cfg.total_transitions:
        vector_step(agent, env, buf, rng, cfg, loop)
    return loop
