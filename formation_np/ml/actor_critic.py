"""What the package's two learners share: deterministic tanh actors, three networks (actors,
critics, approximators) with Polyak targets and one Adam each, and their exact state.

:class:`formation_np.learners.maddpg.MADDPG` (a network per robot, stacked) and
:class:`formation_np.learners.parameter_sharing.SharedMADDPG` (one network for all robots) both derive from
:class:`ActorCritic`; each supplies ``_actions(net, obs)`` (how its actors read an observation)
and ``update(batch)`` (its Eqs. (10)-(13)). Everything here is the contract of
:class:`formation_np.learners.Learner` that does not depend on how the networks are laid out.
"""
from __future__ import annotations

import math

import numpy as np

from formation_np.ml.nn import MLP
from formation_np.ml.optim import Adam, clip_grad_norm, soft_update

NETWORKS = ("actors", "critics", "approx")


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or inf; training must stop."""


class ActorCritic:
    """The shared part of the learners (module docstring). Subclasses call
    :meth:`_build_networks` from their ``__init__`` and define ``_actions`` and ``update``."""

    def _build_networks(self, sizes: dict, config, rng: np.random.Generator) -> None:
        """The networks of ``sizes`` (name -> (widths, K), in the order actors, critics, approx:
        their initial weights are drawn from ``rng`` in that order), their targets (copies) and
        an Adam optimiser each at the configured rate."""
        self.config = config
        dt = np.dtype(config.dtype)
        for name in NETWORKS:
            setattr(self, name, MLP(*sizes[name], rng=rng, dtype=dt))
        self.targets = {name: getattr(self, name).copy() for name in NETWORKS}
        self.opts = {name: Adam(getattr(self, name).params, self._base_lr(name)) for name in NETWORKS}
        self.updates = 0

    def _base_lr(self, name: str) -> float:
        cfg = self.config
        return {"actors": cfg.actor_lr, "critics": cfg.critic_lr, "approx": cfg.approx_lr}[name]

    # ---- acting ---------------------------------------------------------------------------
    def act(self, obs: np.ndarray, noise: float = 0.0, rng: np.random.Generator | None = None):
        """Actions a = tanh(mu(o)) + N(0, noise^2), clipped to [-1, 1] (the live actors, for
        exploring), in the shape ``_actions`` gives for ``obs``."""
        a = self._actions(self.actors, obs)
        if noise > 0:
            if rng is None:
                raise ValueError("exploration noise needs an rng")
            a = np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0)
        return a.astype(np.float64)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """The deployed, noise-free policy: the target actors if ``config.deploy_target_actor``
        (their Polyak average), else the live actors."""
        net = self.targets["actors"] if self.config.deploy_target_actor else self.actors
        return self._actions(net, obs).astype(np.float64)

    # ---- schedules --------------------------------------------------------------------------
    def set_progress(self, fraction: float) -> None:
        """The learning rates at ``fraction`` = transitions / total_transitions of the run: the
        configured rates times 1 - (1 - lr_end) min(1, fraction) (``TrainConfig.lr_end``; at
        lr_end = 1, the per-agent learner's only value, the configured rates exactly)."""
        frac = 1.0 - (1.0 - self.config.lr_end) * min(1.0, fraction)
        for name in NETWORKS:
            self.opts[name].lr = self._base_lr(name) * frac

    # ---- one step of a network --------------------------------------------------------------
    def take_step(self, name: str, loss: float) -> None:
        """Network ``name``'s step, its gradient spent: check the loss (NonFiniteLossError if
        NaN or inf), clip each network's gradient, take one Adam step."""
        if not math.isfinite(loss):
            raise NonFiniteLossError(f"the {name} loss became {loss} at update {self.updates}; "
                                     "training stopped (lower the learning rates or check the rewards)")
        net = getattr(self, name)
        clip_grad_norm(net.grads, self.config.grad_clip)
        self.opts[name].step(net.grads, consume=True)     # the gradients are spent after this

    def soft_updates(self, names=NETWORKS) -> None:
        """theta' <- tau theta + (1 - tau) theta' for the networks ``names``."""
        for name in names:
            net = getattr(self, name)                                     # spent gradients = scratch
            soft_update(self.targets[name].params, net.params, self.config.tau, buf=net.grads)

    # ---- weights --------------------------------------------------------------------------
    def arrays(self) -> dict:
        """Every array that defines the learner's state, by name: "NET.params", "NET.target",
        "NET.adam.M", "NET.adam.V", "NET.adam.t" (Adam's exact state) for NET in actors, critics,
        approx; and "updates"."""
        out = {}
        for name in NETWORKS:
            out[f"{name}.params"] = getattr(self, name).params
            out[f"{name}.target"] = self.targets[name].params
            for k, v in self.opts[name].state().items():
                out[f"{name}.adam.{k}"] = v
        out["updates"] = np.array(self.updates)
        return out

    def load_arrays(self, arrays: dict, policy_only: bool = False) -> None:
        """Restore what :meth:`arrays` wrote; ``policy_only`` loads just the actors."""
        names = ("actors",) if policy_only else NETWORKS
        for name in names:
            for key, dst in ((f"{name}.params", getattr(self, name).params),
                             (f"{name}.target", self.targets[name].params)):
                if key not in arrays:
                    if policy_only and key.endswith("target"):
                        dst[...] = arrays[f"{name}.params"]
                        continue
                    raise ValueError(f"checkpoint has no array {key!r}")
                if arrays[key].shape != dst.shape:
                    raise ValueError(f"checkpoint array {key!r} has shape {arrays[key].shape}, "
                                     f"this configuration needs {dst.shape}")
                dst[...] = arrays[key]
            if not policy_only:
                # M, V: as Adam keeps them (exact); m, v: Algorithm 1's, in files of format 1
                keys = ("M", "V", "t") if f"{name}.adam.M" in arrays else ("m", "v", "t")
                missing = [f"{name}.adam.{k}" for k in keys if f"{name}.adam.{k}" not in arrays]
                if missing:
                    raise ValueError(f"checkpoint has no array {missing[0]!r}")
                self.opts[name].load_state({k: arrays[f"{name}.adam.{k}"] for k in keys})
        if not policy_only:
            self.updates = int(arrays["updates"])
