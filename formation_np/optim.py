"""Adam, gradient clipping per network, and the soft (Polyak) target update.

All three work on the flat ``(K, P)`` parameter blocks of :class:`formation_np.nn.MLP`, in place.
"""
from __future__ import annotations

import numpy as np


def _check_same(a: np.ndarray, b: np.ndarray, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{na} has shape {a.shape} but {nb} has shape {b.shape}; they must match")


class Adam:
    """Adam (Kingma & Ba 2015, Algorithm 1) with bias correction, updating ``params`` in place.

    m_t = b1 m_{t-1} + (1 - b1) g,  v_t = b2 v_{t-1} + (1 - b2) g^2,
    m^_t = m_t / (1 - b1^t),  v^_t = v_t / (1 - b2^t),  theta <- theta - lr m^_t / (sqrt(v^_t) + eps)

    Parameters
    ----------
    params : float array, updated in place by :meth:`step`
    lr : step size alpha, > 0
    betas : (b1, b2), each in [0, 1)
    eps : the epsilon of the denominator, > 0
    """

    def __init__(self, params: np.ndarray, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        if not isinstance(params, np.ndarray) or params.dtype.kind != "f":
            raise TypeError("params must be a float numpy array")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        b1, b2 = betas
        if not (0 <= b1 < 1 and 0 <= b2 < 1):
            raise ValueError(f"betas must lie in [0, 1), got {betas}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.params, self.lr, self.b1, self.b2, self.eps = params, float(lr), b1, b2, eps
        self.m = np.zeros_like(params)
        self.v = np.zeros_like(params)
        self._buf = np.zeros_like(params)
        self.t = 0

    def step(self, grad: np.ndarray) -> None:
        """One Adam step along ``grad`` (same shape as ``params``).

        Computed in the form of Kingma & Ba's Sec. 2 (last paragraph), which equals Algorithm 1
        exactly: with lr_t = lr sqrt(1 - b2^t) / (1 - b1^t) and eps_t = eps sqrt(1 - b2^t),
        lr m^ / (sqrt(v^) + eps) = lr_t m / (sqrt(v) + eps_t); in place, with no temporaries
        beyond one buffer. The moments are updated as m += (1 - b1)(g - m), the same average
        in one pass fewer.
        """
        _check_same(grad, self.params, "grad", "params")
        self.t += 1
        buf, m, v = self._buf, self.m, self.v
        # scalars of the parameters' own dtype: a float64 scalar would push float32 arrays
        # through NumPy's slow casting loop (measured 5x slower per pass)
        f = self.params.dtype.type
        np.subtract(grad, m, out=buf)
        buf *= f(1 - self.b1)
        m += buf
        np.multiply(grad, grad, out=buf)
        buf -= v
        buf *= f(1 - self.b2)
        v += buf
        c2 = float(np.sqrt(1 - self.b2 ** self.t))
        np.sqrt(v, out=buf)
        buf += f(self.eps * c2)
        np.divide(m, buf, out=buf)
        buf *= f(self.lr * c2 / (1 - self.b1 ** self.t))
        self.params -= buf

    def state(self) -> dict:
        """Arrays that resume the optimiser exactly (for checkpoints)."""
        return {"m": self.m, "v": self.v, "t": np.array(self.t)}

    def load_state(self, state: dict) -> None:
        """Restore the arrays written by :meth:`state`."""
        _check_same(state["m"], self.m, "checkpoint Adam m", "params")
        _check_same(state["v"], self.v, "checkpoint Adam v", "params")
        self.m[...] = state["m"]
        self.v[...] = state["v"]
        self.t = int(state["t"])


def clip_grad_norm(grads: np.ndarray, max_norm: float) -> np.ndarray:
    """Scale each network's gradient so that its Euclidean norm is at most ``max_norm``.

    Parameters
    ----------
    grads : (K, P) flat gradients of K networks, scaled in place (row k alone for network k)
    max_norm : > 0, or ``inf`` to leave the gradients unchanged

    Returns
    -------
    norms : (K,) the norms before clipping (useful to log)
    """
    if not max_norm > 0:
        raise ValueError(f"max_norm must be > 0, got {max_norm}")
    if grads.ndim != 2:
        raise ValueError(f"grads must have shape (K, P), got {grads.shape}")
    norms = np.sqrt(np.einsum("kp,kp->k", grads, grads))
    if np.isfinite(max_norm):
        scale = np.minimum(1.0, max_norm / np.maximum(norms, 1e-12))
        grads *= scale[:, None].astype(grads.dtype)
    return norms


def soft_update(target: np.ndarray, source: np.ndarray, tau: float,
                buf: np.ndarray | None = None) -> None:
    """Polyak averaging ``target <- tau * source + (1 - tau) * target``, in place.

    tau = 0 leaves the target unchanged, tau = 1 copies the source. ``buf``, an optional scratch
    array of the same shape, saves the temporary (the learner calls this every update).
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must lie in [0, 1], got {tau}")
    _check_same(target, source, "target", "source")
    if buf is not None:
        _check_same(buf, target, "buf", "target")
    buf = np.subtract(source, target, out=buf)
    buf *= target.dtype.type(tau)
    target += buf
