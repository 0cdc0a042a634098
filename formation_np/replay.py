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
        idx = rng.integers(0, self.size, int(batch_size))
        return Batch(*self._split(np.take(self.rows, idx, axis=0)))     # = rows[idx], 2x faster
