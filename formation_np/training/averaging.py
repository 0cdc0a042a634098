"""Weight averaging of the deployed actor: a candidate for the best checkpoint that needs no lucky draw.

A policy's quality swings from one evaluation to the next (a `general` run validates anywhere
from 0.01 to 0.92 over its second half, ``figures/general.md``), so the checkpoint a run keeps
is partly a draw. Stochastic weight averaging (Izmailov et al. 2018, "Averaging weights leads to
wider optima and better generalization"; tried against deep RL's swings by Nikishin et al.
2018) averages the weights the run passes through instead of picking one of them:

    theta_bar_K = (1 / K) sum_{j <= K} theta_j,   theta_bar_K = theta_bar_{K-1} + (theta_K - theta_bar_{K-1}) / K

where theta_j is the deployed actor (the target actor under ``deploy_target_actor``) at the j-th
evaluation at or after ``TrainConfig.average_from`` of the budget. The average is passive: the
learner never trains on it, so the run's numbers are those of a run without it. At every such
evaluation the averaged actor is evaluated beside the live one, with the same evaluation, and is
saved as ``best.npz`` when it scores higher (the checkpoint's critic, approximators and Adam state
are then the live ones of that moment; its metadata says ``"averaged": K``).

Shapes: the actor's parameters as the learner keeps them, (K_nets, P) (one network for the
shared learner, N for the per-agent one).
"""
from __future__ import annotations

import numpy as np


def deployed_key(cfg) -> str:
    """The learner array that acts when a policy is deployed (``TrainConfig.deploy_target_actor``)."""
    return "actors.target" if cfg.deploy_target_actor else "actors.params"


class ActorAverage:
    """The running mean of the deployed actor over the evaluations from ``start`` transitions on.

    start : the first evaluation's transitions that enters the mean (``average_from`` times the
        budget, in the learner's unit)
    """

    def __init__(self, start: int):
        self.start = int(start)
        self.count = 0
        self.mean: np.ndarray | None = None

    @classmethod
    def from_config(cls, cfg) -> "ActorAverage | None":
        """The run's average, or None when ``cfg.average_from`` is 0 (off)."""
        if cfg.average_from <= 0:
            return None
        return cls(int(np.ceil(cfg.average_from * cfg.total_transitions)))

    def add(self, actor: np.ndarray) -> None:
        """One more actor (K_nets, P) into the mean (the incremental form above, in float64)."""
        actor = np.asarray(actor)
        if self.mean is None:
            self.mean = actor.astype(np.float64)
        elif actor.shape != self.mean.shape:
            raise ValueError(f"actor must have shape {self.mean.shape}, got {actor.shape}")
        else:
            self.mean += (actor - self.mean) / (self.count + 1)
        self.count += 1

    def arrays(self, learner_arrays: dict) -> dict:
        """A learner's arrays with the averaged actor in both its live and target places, in
        their dtype (what ``best.npz`` holds when the average is best, and what a policy loads)."""
        dtype = learner_arrays["actors.params"].dtype
        avg = self.mean.astype(dtype)
        return {**learner_arrays, "actors.params": avg, "actors.target": avg.copy()}

    def learner(self, spec, cfg, meta: dict):
        """A policy-only learner of the spec's kind whose deployed actor is the average (for the
        evaluation, which only calls its ``policy``)."""
        agent = spec.from_meta(cfg, meta, np.random.default_rng(0))
        agent.load_arrays({"actors.params": self.mean}, policy_only=True)   # (cast to the nets' dtype)
        return agent

    # ---- the resumable state (formation_np.training.resume) -----------------------------------
    def state(self) -> tuple[dict, dict]:
        """(arrays, meta) to store in a resumable checkpoint; empty while nothing is averaged."""
        if self.count == 0:
            return {}, {}
        return {"average.actor": self.mean}, {"average_count": self.count}

    def load_state(self, arrays: dict, meta: dict, path) -> None:
        """Restore :meth:`state` from a resumable checkpoint ``path``'s arrays and meta."""
        count = meta.get("average_count", 0)
        if "average.actor" not in arrays:
            if count:
                raise ValueError(f"{path}: meta 'average_count' is {count} but the file has no "
                                 "array 'average.actor'")
            return
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise ValueError(f"{path}: meta 'average_count' must be a positive integer with the "
                             f"array 'average.actor', got {count!r}")
        self.mean = np.array(arrays["average.actor"], np.float64)
        self.count = count
