"""Central finite differences in float64, the reference every hand-written backward is checked against."""
import numpy as np


def numerical_grad(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """d f / d x by central differences; ``f()`` reads ``x`` (perturbed in place) and returns a float."""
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
    """Smallest |z| over the hidden pre-activations (a ReLU kink within eps spoils the check)."""
    out = np.inf
    for l in range(len(net.weights)):
        z = cache[l] @ net.weights[l] + net.biases[l]
        out = min(out, float(np.abs(z).min()))
    return out
