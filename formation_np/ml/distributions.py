"""The diagonal Gaussian of the policy approximators, Eq. (12).

Agent i models agent j's (noisy, squashed) action ``a`` given ``o_j`` as ``N(mean, diag(std^2))``
with ``std = exp(log_std)``. For an action of A components::

    log p(a) = -1/2 sum_k z_k^2 - sum_k log_std_k - A/2 log(2 pi),   z = (a - mean) / std
    H        = sum_k log_std_k + A/2 (1 + log(2 pi))

and their gradients::

    d log p / d mean    = z / std          d log p / d log_std = z^2 - 1
    d H / d log_std     = 1

The raw log-std output of a network is clamped to ``[LOG_STD_MIN, LOG_STD_MAX]`` so that a
perfectly predictable action cannot drive the density to infinity; the clamp passes no gradient
outside the range. Shapes: the action axis (A) is the last one unless ``axis`` says otherwise; the others are free.
"""
from __future__ import annotations

import numpy as np

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * np.log(2.0 * np.pi)


def clamp_log_std(raw: np.ndarray, lo: float = LOG_STD_MIN, hi: float = LOG_STD_MAX):
    """Clamp a raw log-std; returns ``(log_std, mask)``, mask = 1 where the gradient passes."""
    if not lo < hi:
        raise ValueError(f"need lo < hi, got lo={lo}, hi={hi}")
    log_std = np.minimum(np.maximum(raw, lo), hi)                  # np.clip, without its overhead
    return log_std, (raw == log_std)


def _check(a, mean, log_std):
    if a.shape != mean.shape or mean.shape != log_std.shape:
        raise ValueError(f"a, mean and log_std must have one shape, got {a.shape}, {mean.shape}, "
                         f"{log_std.shape}")


def gaussian_log_prob(a: np.ndarray, mean: np.ndarray, log_std: np.ndarray,
                      axis: int = -1) -> np.ndarray:
    """log N(a; mean, exp(log_std)^2), summed over the action axis ``axis`` (default the last)."""
    _check(a, mean, log_std)
    z = (a - mean) * np.exp(-log_std)
    return -0.5 * (z * z).sum(axis) - log_std.sum(axis) - a.shape[axis] * _HALF_LOG_2PI


def gaussian_log_prob_grads(a: np.ndarray, mean: np.ndarray, log_std: np.ndarray):
    """Gradients of :func:`gaussian_log_prob` w.r.t. ``mean`` and ``log_std`` (each ``a.shape``)."""
    return gaussian_log_prob_and_grads(a, mean, log_std)[1:]


def gaussian_log_prob_and_grads(a: np.ndarray, mean: np.ndarray, log_std: np.ndarray,
                                axis: int = -1):
    """:func:`gaussian_log_prob` and its two gradients at once, sharing z (what a learner needs
    every update). Returns ``(log_p, d/d mean, d/d log_std)``, the gradients shaped like ``a``."""
    _check(a, mean, log_std)
    inv_std = np.exp(-log_std)
    z = a - mean
    z *= inv_std
    z2 = z * z
    log_p = -0.5 * z2.sum(axis) - log_std.sum(axis) - a.shape[axis] * _HALF_LOG_2PI
    z *= inv_std
    z2 -= 1.0
    return log_p, z, z2


def gaussian_entropy(log_std: np.ndarray, axis: int = -1) -> np.ndarray:
    """Differential entropy, summed over the action axis; its gradient w.r.t. log_std is 1."""
    return log_std.sum(axis) + log_std.shape[axis] * (0.5 + _HALF_LOG_2PI)
