"""Central finite differences: the reference every hand-written backward is checked against.

    df/dx_k  ~  (f(x + h e_k) - f(x - h e_k)) / (2 h)      error O(h^2)

In float64 with h = 1e-6 the truncation error (~h^2) and the round-off (~1e-16 / h) are both
near 1e-10, so an analytic gradient that agrees to a relative error of 1e-6 is right.
"""
from __future__ import annotations

import numpy as np


def numerical_grad(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """d f / d x by central differences; ``f()`` reads ``x`` (perturbed in place, then restored)
    and returns a float. x must be float64 for the result to mean anything."""
    g = np.zeros_like(x)
    it = np.nditer(x, flags=["multi_index"])
    for _ in it:
        i = it.multi_index
        old = x[i]
        x[i] = old + eps
        fp = f()
        x[i] = old - eps
        fm = f()
        x[i] = old
        g[i] = (fp - fm) / (2 * eps)
    return g


def rel_error(a: np.ndarray, b: np.ndarray) -> float:
    """||a - b|| / max(||a|| + ||b||, 1e-10): scale-free, 0 when equal."""
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(a) + np.linalg.norm(b), 1e-10))


def min_abs_preactivation(net, cache) -> float:
    """Smallest |z| over every layer's pre-activations: a ReLU kink closer than the FD step to
    some z spoils the check (the function is not differentiable there)."""
    out = np.inf
    for l in range(len(net.layers)):
        z = cache[l] @ net.layers[l]                  # [h, 1] @ [W; b], see formation_np.ml.nn
        out = min(out, float(np.abs(z).min()))
    return out
