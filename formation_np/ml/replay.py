"""Replay buffer D of joint transitions (s, a, r, s', done) for all N agents (Algorithm 1).

Preallocated ring storage: the buffer writes at ``ptr`` and wraps around, overwriting the oldest
transitions once ``capacity`` is reached. ``add`` takes B transitions at once (one per parallel
environment); ``sample`` draws a minibatch uniformly from what is stored.

Shapes (stored): obs, next_obs ``(C, N, O)``; act ``(C, N, A)``; rew, done ``(C, N)``. All five
are views of one row per transition, ``rows (C, 2 N O + N A + 2 N)``, so that a minibatch is one
gather of S contiguous rows: five separate gathers of randomly placed rows cost five times the
cache misses (measured: 200 us instead of 60 us a minibatch in training).
``done[n, i] = 1`` marks a terminal transition *for agent i* (its critic target does not
bootstrap); an episode cut off by the step limit is not terminal.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Batch(NamedTuple):
    """A minibatch of joint transitions: obs (S, N, O), act (S, N, A), rew (S, N),
    next_obs (S, N, O), done (S, N)."""
    obs: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray


class ReplayBuffer:
    """Ring buffer of ``capacity`` joint transitions of N agents.

    Parameters
    ----------
    capacity : int, > 0
    n_agents, obs_dim, act_dim : int, > 0 (N, O, A)
    dtype : float dtype of the stored arrays
    """
    batch_type = Batch              # what sample() returns: the fields of one row, in order

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, act_dim: int, dtype=np.float32):
        for name, v in (("capacity", capacity), ("n_agents", n_agents), ("obs_dim", obs_dim),
                        ("act_dim", act_dim)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        C, N, O, A = int(capacity), int(n_agents), int(obs_dim), int(act_dim)
        self.capacity = C
        self._fields = (("obs", (N, O)), ("act", (N, A)), ("rew", (N,)), ("next_obs", (N, O)),
                        ("done", (N,)))
        self._widths = [int(np.prod(tail)) for _, tail in self._fields]
        self.rows = np.zeros((C, sum(self._widths)), dtype)
        for name, view in zip(("obs", "act", "rew", "next_obs", "done"), self._split(self.rows)):
            setattr(self, name, view)
        self.ptr = 0
        self.size = 0

    def _split(self, rows: np.ndarray):
        """Views (obs, act, rew, next_obs, done) of a (M, F) block of rows."""
        out, off = [], 0
        for (_, tail), width in zip(self._fields, self._widths):
            out.append(rows[:, off:off + width].reshape(len(rows), *tail))
            off += width
        return out

    def __len__(self) -> int:
        return self.size

    def add(self, obs, act, rew, next_obs, done) -> None:
        """Store B transitions: obs (B, N, O), act (B, N, A), rew (B, N), next_obs (B, N, O),
        done (B, N). Non-finite values are refused (they would poison every later update)."""
        N, O = self.obs.shape[1:]
        A = self.act.shape[2]
        arrays = {"obs": (obs, (N, O)), "act": (act, (N, A)), "rew": (rew, (N,)),
                  "next_obs": (next_obs, (N, O)), "done": (done, (N,))}
        B = None
        for name, (x, tail) in arrays.items():
            x = np.asarray(x)
            if x.ndim != 1 + len(tail) or x.shape[1:] != tail:
                raise ValueError(f"{name} must have shape (B, {', '.join(map(str, tail))}), "
                                 f"got {x.shape}")
            if B is None:
                B = x.shape[0]
            elif x.shape[0] != B:
                raise ValueError(f"{name} has {x.shape[0]} transitions, obs has {B}")
            if not np.all(np.isfinite(x)):
                raise ValueError(f"{name} contains NaN or inf")
        if B > self.capacity:
            raise ValueError(f"cannot add {B} transitions to a buffer of capacity {self.capacity}")
        idx = (self.ptr + np.arange(B)) % self.capacity
        for name, (x, _) in arrays.items():
            getattr(self, name)[idx] = x
        self.ptr = int((self.ptr + B) % self.capacity)
        self.size = min(self.size + B, self.capacity)

    def store(self, obs, act, rew, next_obs, done, info: dict | None = None) -> None:
        """One vector step as the world returned it (:mod:`formation_np.training.loop`): :meth:`add` of
        its B joint transitions (``info`` is not read: a joint transition is all it stores)."""
        self.add(obs, act, rew, next_obs, done)

    def state(self) -> dict:
        """What restores the buffer exactly (for a resumable checkpoint): ``rows`` (size, F), the
        filled part only (rows fill from 0 up until the ring wraps), and ``ptr``."""
        return {"rows": self.rows[:self.size], "ptr": self.ptr}

    def load_state(self, rows: np.ndarray, ptr: int) -> None:
        """Restore what :meth:`state` returned: rows (size, F) with size <= capacity, ptr in
        [0, capacity) (ptr == size unless the ring has wrapped, i.e. size == capacity)."""
        rows = np.asarray(rows)
        if rows.ndim != 2 or rows.shape[1] != self.rows.shape[1] or len(rows) > self.capacity:
            raise ValueError(f"replay rows must have shape (size <= {self.capacity}, "
                             f"{self.rows.shape[1]}), got {rows.shape}")
        if int(ptr) != ptr or not 0 <= ptr < self.capacity or (len(rows) < self.capacity and ptr != len(rows) % self.capacity):
            raise ValueError(f"replay ptr {ptr!r} does not fit {len(rows)} stored rows of "
                             f"capacity {self.capacity}")
        if not np.all(np.isfinite(rows)):
            raise ValueError("replay rows contain NaN or inf")
        self.rows[:len(rows)] = rows          # rows beyond size are never sampled: left as they are
        self.size, self.ptr = len(rows), int(ptr)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Draw ``batch_size`` transitions uniformly (with replacement) from the stored ones."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer; add transitions first")
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return self.batch(rng.integers(0, self.size, int(batch_size)))

    def batch(self, idx: np.ndarray) -> Batch:
        """The stored transitions at rows ``idx`` (in insertion order while the ring has not
        wrapped), as :meth:`sample` returns them."""
        return self.batch_type(*self._split(np.take(self.rows, idx, axis=0)))   # = rows[idx], 2x faster


# ---- robot-transitions with their neighbourhoods (the shared learner, formation_np.learners.parameter_sharing) ----
class NeighbourBatch(NamedTuple):
    """A minibatch of S robot-transitions with k neighbour slots each: obs, next_obs (S, O),
    act (S, A), rew, done (S,), the neighbours at t nbr_obs (S, k, O), nbr_act (S, k, A),
    nbr_mask (S, k), and at t + 1 next_nbr_obs (S, k, O), next_nbr_mask (S, k)."""
    obs: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    nbr_obs: np.ndarray
    nbr_act: np.ndarray
    nbr_mask: np.ndarray
    next_nbr_obs: np.ndarray
    next_nbr_mask: np.ndarray


class NeighbourhoodReplay(ReplayBuffer):
    """Ring buffer of robot-transitions, each with what the shared critic reads: the robot's own
    (o, a, r, o', d) and its k nearest neighbours' (o_j, a_j) at t and o'_j at t + 1, in the
    distance order of its observation, padded slots zero with mask 0. One row per robot, so
    worlds of any N share one buffer. Sampling and the ring are :class:`ReplayBuffer`'s."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, k: int, dtype=np.float32):
        for name, v in (("capacity", capacity), ("obs_dim", obs_dim), ("act_dim", act_dim), ("k", k)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        C, O, A, k = int(capacity), int(obs_dim), int(act_dim), int(k)
        self.capacity = C
        self._fields = (("obs", (O,)), ("act", (A,)), ("rew", ()), ("next_obs", (O,)), ("done", ()),
                        ("nbr_obs", (k, O)), ("nbr_act", (k, A)), ("nbr_mask", (k,)),
                        ("next_nbr_obs", (k, O)), ("next_nbr_mask", (k,)))
        self._widths = [int(np.prod(tail)) for _, tail in self._fields]
        self.rows = np.zeros((C, sum(self._widths)), dtype)
        self.ptr = 0
        self.size = 0

    def add_world(self, obs, act, rew, next_obs, done, nbr, mask, next_nbr, next_mask) -> None:
        """Store the B N robot-transitions of one step of B worlds of N robots: obs, next_obs
        (B, N, O), act (B, N, A), rew, done (B, N), the neighbour indices at t and t + 1
        nbr, next_nbr (B, N, k) int with their masks (B, N, k) (``FormationEnv.neighbours`` and
        ``neighbour_mask`` before and after the step). Non-finite values are refused."""
        obs, act, next_obs = (np.asarray(x, float) for x in (obs, act, next_obs))
        B, N, O = obs.shape
        k = self._fields[5][1][0]
        if (act.shape[:2] != (B, N) or next_obs.shape != obs.shape or np.shape(rew) != (B, N)
                or np.shape(done) != (B, N) or np.shape(nbr) != (B, N, k)
                or np.shape(next_nbr) != (B, N, k) or np.shape(mask) != (B, N, k)
                or np.shape(next_mask) != (B, N, k)):
            raise ValueError(f"add_world needs obs/next_obs (B, N, O), act (B, N, A), rew/done "
                             f"(B, N), neighbours and masks (B, N, {k}); got obs {obs.shape}, "
                             f"act {act.shape}, nbr {np.shape(nbr)}")
        rows = np.arange(B)[:, None, None]
        m, m2 = np.asarray(mask, float), np.asarray(next_mask, float)
        parts = [obs, act, np.asarray(rew, float)[..., None], next_obs, np.asarray(done, float)[..., None],
                 obs[rows, nbr] * m[..., None], act[rows, nbr] * m[..., None], m,
                 next_obs[rows, next_nbr] * m2[..., None], m2]
        flat = np.concatenate([x.reshape(B * N, -1) for x in parts], axis=1)
        if not np.all(np.isfinite(flat)):
            raise ValueError("add_world: the transitions contain NaN or inf")
        n = len(flat)
        if n > self.capacity:
            raise ValueError(f"cannot add {n} robot-transitions to a buffer of capacity {self.capacity}")
        idx = (self.ptr + np.arange(n)) % self.capacity
        self.rows[idx] = flat
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    batch_type = NeighbourBatch

    def store(self, obs, act, rew, next_obs, done, info: dict) -> None:
        """One vector step of a :class:`formation_np.world.tasks.TaskWorld`: the flat (R, ...) arrays
        are not read; each group's ``info["transitions"]`` (its worlds' arrays with the
        neighbour indices before and after the step) goes to :meth:`add_world`, which builds
        every robot's neighbourhood from them."""
        if not isinstance(info, dict) or "transitions" not in info:
            raise ValueError('NeighbourhoodReplay.store needs the task world\'s info["transitions"] '
                             "(formation_np.world.tasks.TaskWorld.step)")
        for tr in info["transitions"]:
            self.add_world(*tr)

    def add(self, *args, **kwargs):
        raise TypeError("NeighbourhoodReplay stores whole worlds: use store(..., info) or add_world(...)")
