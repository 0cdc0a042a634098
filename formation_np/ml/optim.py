"""Adam, gradient clipping per network, and the soft (Polyak) target update.

All three work on the flat ``(K, P)`` parameter blocks of :class:`formation_np.ml.nn.MLP`, in place.
"""
from __future__ import annotations

import math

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
        # the moments are kept as M = m / (1 - b1) and V = v / (1 - b2): see step()
        self._M = np.zeros_like(params)
        self._V = np.zeros_like(params)
        self._buf = None                      # scratch, made on first need
        self.t = 0

    def step(self, grad: np.ndarray, *, consume: bool = False) -> None:
        """One Adam step along ``grad`` (same shape as ``params``), in place.

        Algorithm 1 rearranged so that each step is 10 passes over the parameters instead of 16:
        with M = m / (1 - b1) and V = v / (1 - b2) the averages lose their (1 - b) factors,
        M_t = b1 M + g and V_t = b2 V + g^2, and with c = sqrt((1 - b2^t) / (1 - b2))

            lr m^ / (sqrt(v^) + eps) = lr_t M / (sqrt(V) + eps c),  lr_t = lr (1 - b1) c / (1 - b1^t),

        exactly (Kingma & Ba, Sec. 2, last paragraph, do the same for the bias corrections).
        ``consume=True`` lets the step use ``grad``'s memory as its scratch (``grad`` is garbage
        afterwards): one array fewer passing through the cache, for a caller whose gradients are
        spent once the step is taken.
        """
        _check_same(grad, self.params, "grad", "params")
        self.t += 1
        M, V = self._M, self._V
        # scalars of the parameters' own dtype: a float64 scalar would push float32 arrays
        # through NumPy's slow casting loop (measured 5x slower per pass)
        f = self.params.dtype.type
        M *= f(self.b1)
        M += grad
        buf = grad if consume else self._scratch()
        np.multiply(grad, grad, out=buf)
        V *= f(self.b2)
        V += buf
        c = math.sqrt((1 - self.b2 ** self.t) / (1 - self.b2))
        np.sqrt(V, out=buf)
        buf += f(self.eps * c)
        np.divide(M, buf, out=buf)
        buf *= f(self.lr * (1 - self.b1) * c / (1 - self.b1 ** self.t))
        self.params -= buf

    def _scratch(self) -> np.ndarray:
        if self._buf is None:
            self._buf = np.empty_like(self.params)
        return self._buf

    @property
    def m(self) -> np.ndarray:
        """The first moment m_t of Algorithm 1 (a new array)."""
        return self._M * (1 - self.b1)

    @property
    def v(self) -> np.ndarray:
        """The second moment v_t of Algorithm 1 (a new array)."""
        return self._V * (1 - self.b2)

    def state(self) -> dict:
        """What resumes the optimiser exactly (for checkpoints): the moments as it keeps them,
        M = m / (1 - b1) and V = v / (1 - b2) (copies), and the step count t. Saving m and v
        instead and dividing again on loading would be off by a rounding."""
        return {"M": self._M.copy(), "V": self._V.copy(), "t": np.array(self.t)}

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` returned, bit for bit; or, from an older checkpoint,
        Algorithm 1's moments ``m``, ``v`` with ``t`` (converted: exact up to one rounding)."""
        if "M" in state:
            _check_same(state["M"], self._M, "checkpoint Adam M", "params")
            _check_same(state["V"], self._V, "checkpoint Adam V", "params")
            self._M[...] = state["M"]
            self._V[...] = state["V"]
        else:
            _check_same(state["m"], self._M, "checkpoint Adam m", "params")
            _check_same(state["v"], self._V, "checkpoint Adam v", "params")
            np.divide(state["m"], 1 - self.b1, out=self._M)
            np.divide(state["v"], 1 - self.b2, out=self._V)
        self.t = int(state["t"])

    def use_arrays(self, params: np.ndarray, M: np.ndarray, V: np.ndarray, copy: bool = True) -> None:
        """Keep the parameters and the moments in the arrays given from now on (e.g. views of
        memory shared with another process: :mod:`formation_np.learners.worker`); ``copy`` writes the
        current moments into ``M`` and ``V`` first. All three have the shape of ``params``."""
        for a, name in ((M, "M"), (V, "V")):
            _check_same(a, params, name, "params")
        if copy:
            M[...] = self._M
            V[...] = self._V
        self.params, self._M, self._V, self._buf = params, M, V, None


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
    # row-wise dot products as one batched matmul (BLAS): 2x faster than einsum here
    norms = np.sqrt((grads[:, None, :] @ grads[:, :, None]).reshape(-1))
    if math.isfinite(max_norm) and norms.max() > max_norm:       # skip the pass if none is too long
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
