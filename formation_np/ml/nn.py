"""Multi-layer perceptrons by hand: forward, backward, and stacks of K networks at once.

A layer computes ``z = h @ W + b`` and ``h' = act(z)``. Back-propagation runs the chain rule
backwards through the same layers::

    dz = dh' * act'(z)          (elementwise; act' is read off the stored output h')
    dW = h^T @ dz,  db = sum_B dz,  dh = dz @ W^T

MADDPG here has 4 actors, 4 critics and 12 policy approximators of identical shapes, so one
:class:`MLP` object holds a *stack* of ``K`` independent networks with weights ``(K, in, out)``
and evaluates all of them in one batched matmul on inputs ``(K, B, in)``. Nothing couples the
networks: network ``k`` only ever sees row ``k`` of the input. With ``K = 1`` an input ``(B, in)``
is accepted and an output ``(B, out)`` returned, so a single network reads as one.

All parameters of a stack live in one array ``params`` of shape ``(K, P)``: row ``k`` is network
``k``'s weights and biases, flattened. ``weights[l]`` and ``biases[l]`` are *views* into it, and
``grads`` mirrors it. One flat block makes Adam, gradient clipping per network, soft target
updates and checkpoints each a single array operation.

The bias trick: each layer's weights are stored with its bias as one more row, so
``layers[l] = [W_l; b_l]`` of shape ``(K, in + 1, out)`` is a view too, and every activation that
feeds a layer carries a trailing column of ones. Then ``z = [h, 1] @ [W; b] = h @ W + b`` is one
matrix product, and so is ``[dW; db] = [h, 1]^T @ dz`` (the ones row sums dz over the batch):
no separate pass over the activations adds the bias or sums its gradient.

Shapes use B (batch), K (stacked networks), and ``sizes = (in, h_1, ..., out)``.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

ACTIVATIONS = ("relu", "tanh", "identity")


_ZEROS_MAX = 1 << 17


@lru_cache(maxsize=32)
def _zeros(shape: tuple, dtype) -> np.ndarray:
    """A read-only block of zeros, made once per shape."""
    z = np.zeros(shape, dtype)
    z.flags.writeable = False
    return z


def ones_column_buffer(lead: tuple, width: int, dtype) -> np.ndarray:
    """An array ``(*lead, width + 1)`` whose last column is ones, the first ``width`` left for
    the caller to fill: the input or activation of a layer under the bias trick."""
    h = np.empty((*lead, width + 1), dtype)
    h[..., width] = 1.0
    return h


def activate(name: str, z: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Apply activation ``name`` to pre-activations ``z`` (any shape); ``out=z`` works in place."""
    if name == "relu":
        # max(z, 0) against a zeros block of one network's (B, width), broadcast over the stack:
        # NumPy's maximum with a scalar takes a 2x slower loop than with an array (float32).
        # Blocks stay small (at most _ZEROS_MAX numbers each, 32 kept), larger arrays take the scalar
        block = z.shape[-2:]
        small = z.ndim >= 2 and block[0] * block[1] <= _ZEROS_MAX
        return np.maximum(z, _zeros(block, z.dtype) if small else 0.0, out=out)
    if name == "tanh":
        return np.tanh(z, out=out)
    return z


def activation_grad(name: str, h: np.ndarray, dh: np.ndarray, inplace: bool = False) -> np.ndarray:
    """Back-propagate ``dh`` through activation ``name`` whose *output* was ``h``.

    relu'(z) = 1[h > 0], tanh'(z) = 1 - h^2, identity' = 1. Returns dz, same shape as dh;
    ``inplace=True`` overwrites ``dh`` (only for a temporary the caller owns). ``h`` may have
    more columns than ``dh`` (a cache entry of :meth:`MLP.forward` with its ones column): only
    its first ``dh.shape[-1]`` count.
    """
    n = dh.shape[-1]
    if name == "relu":
        # compare all of h, then take n columns: 1.7x faster than comparing a strided slice
        return np.multiply(dh, (h > 0)[..., :n], out=dh if inplace else None)
    if name == "tanh":
        h = h[..., :n]
        return dh * (1.0 - h * h)
    return dh


def _times_transpose(dz: np.ndarray, W: np.ndarray) -> np.ndarray:
    """dz @ W^T for stacks: dz (K, B, out), W (K, in, out) -> (K, B, in).

    Two measured shortcuts, same numbers: a one-column layer (a critic's output) is an outer
    product, 10x faster by broadcasting than as a GEMM with inner size 1; otherwise OpenBLAS runs
    1.2-2x faster on a contiguous copy of W^T than on the transposed view, copy included.
    """
    if W.shape[2] == 1:
        return dz * W.swapaxes(1, 2)
    return dz @ np.ascontiguousarray(W.swapaxes(1, 2))


def _check_activation(name: str, param: str) -> None:
    if name not in ACTIVATIONS:
        raise ValueError(f"{param} must be one of {ACTIVATIONS}, got {name!r}")


class MLP:
    """A stack of ``K`` independent multi-layer perceptrons of one shape.

    Parameters
    ----------
    sizes : sequence of int
        Layer widths ``(in, h_1, ..., out)``, at least two entries, all positive.
    K : int
        Number of stacked networks.
    hidden : {"relu", "tanh", "identity"}
        Activation of every hidden layer.
    output : {"relu", "tanh", "identity"}
        Activation of the output layer.
    rng : numpy.random.Generator
        Source of the initial weights.
    dtype : numpy float dtype
        float64 for gradient checks, float32 for speed.
    final_init : float
        Half-width of the uniform initialisation of the output layer (DDPG, Lillicrap et al.
        2016: 3e-3, so that initial outputs and Q-values are near zero). Hidden layers use the
        fan-in uniform ``U(-1/sqrt(in), 1/sqrt(in))`` for weights and biases.
    """

    def __init__(self, sizes, K: int = 1, *, hidden: str = "relu", output: str = "identity",
                 rng: np.random.Generator, dtype=np.float64, final_init: float = 3e-3):
        sizes = tuple(int(s) for s in sizes)
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"sizes must have >= 2 positive widths, got {sizes}")
        if int(K) != K or K < 1:
            raise ValueError(f"K must be a positive integer, got {K!r}")
        _check_activation(hidden, "hidden")
        _check_activation(output, "output")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        dtype = np.dtype(dtype)
        if dtype.kind != "f":
            raise TypeError(f"dtype must be a float dtype, got {dtype}")
        self.sizes, self.K, self.hidden, self.output = sizes, int(K), hidden, output
        self.dtype = dtype
        self.acts = [hidden] * (len(sizes) - 2) + [output]
        self.params = np.zeros((self.K, self.n_params_per_net), dtype)
        self.grads = np.zeros_like(self.params)
        self.layers, self.weights, self.biases = self._views(self.params)
        self.dlayers, self.dweights, self.dbiases = self._views(self.grads)
        for l, (W, b) in enumerate(zip(self.weights, self.biases)):
            last = l == len(self.weights) - 1
            lim = final_init if last else 1.0 / np.sqrt(sizes[l])
            W[...] = rng.uniform(-lim, lim, W.shape)
            b[...] = rng.uniform(-lim, lim, b.shape)

    # ---- layout -------------------------------------------------------------------------
    @property
    def n_params_per_net(self) -> int:
        """Number of weights and biases of one network of the stack."""
        return sum(i * o + o for i, o in zip(self.sizes[:-1], self.sizes[1:]))

    def _views(self, flat: np.ndarray):
        """Views ``[W_l; b_l] (K, in + 1, out)`` into a flat ``(K, P)`` block, and within them
        ``W_l (K, in, out)`` and ``b_l (K, 1, out)``. Returns (layers, weights, biases)."""
        Ls, off = [], 0
        for i, o in zip(self.sizes[:-1], self.sizes[1:]):
            Ls.append(flat[:, off:off + (i + 1) * o].reshape(self.K, i + 1, o))
            off += (i + 1) * o
        # reshape must not copy, or the views would silently stop aliasing `flat`
        assert all(np.shares_memory(L, flat) for L in Ls)
        return Ls, [L[:, :-1] for L in Ls], [L[:, -1:] for L in Ls]

    # copy.deepcopy and pickle give params and grads back as new arrays, and NumPy keeps no
    # views across a copy: the layer views are rebuilt on them (else they would point at the
    # old arrays, and a copied network would learn on stale weights)
    _VIEWS = ("layers", "weights", "biases", "dlayers", "dweights", "dbiases")

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.layers, self.weights, self.biases = self._views(self.params)
        self.dlayers, self.dweights, self.dbiases = self._views(self.grads)

    def use_params(self, block: np.ndarray, copy: bool = True) -> None:
        """Keep the parameters in ``block`` (K, P) from now on (e.g. memory shared with another
        process: :mod:`formation_np.learners.worker`), the layer views rebuilt on it; ``copy`` writes
        the current parameters into it first."""
        if block.shape != self.params.shape or block.dtype != self.dtype:
            raise ValueError(f"block must be {self.dtype} {self.params.shape}, got {block.dtype} {block.shape}")
        if copy:
            block[...] = self.params
        self.params = block
        self.layers, self.weights, self.biases = self._views(block)

    def copy(self) -> "MLP":
        """An independent network with the same shape and parameters (e.g. a target network)."""
        new = object.__new__(MLP)
        new.__dict__.update(self.__dict__)
        new.params = self.params.copy()
        new.grads = np.zeros_like(self.params)
        new.layers, new.weights, new.biases = new._views(new.params)
        new.dlayers, new.dweights, new.dbiases = new._views(new.grads)
        return new

    # ---- forward / backward -------------------------------------------------------------
    def _check_input(self, x: np.ndarray, name: str = "x", width: int | None = None):
        width = self.sizes[0] if width is None else width
        if not isinstance(x, np.ndarray) or x.dtype.kind != "f":
            raise TypeError(f"{name} must be a float numpy array, got {type(x).__name__}"
                            + (f" of dtype {x.dtype}" if isinstance(x, np.ndarray) else ""))
        if x.ndim == 2 and self.K == 1:
            x = x[None]
        if x.ndim != 3 or x.shape[0] != self.K or x.shape[2] != width:
            expect = f"(K={self.K}, B, {width})" + (f" or (B, {width})" if self.K == 1 else "")
            raise ValueError(f"{name} must have shape {expect}, got {x.shape}")
        return x

    def forward(self, x: np.ndarray):
        """Evaluate every network of the stack.

        Parameters
        ----------
        x : (K, B, in) array, or (B, in) when K == 1

        Returns
        -------
        y : (K, B, out) array, or (B, out) for a 2-D input
        cache : list of the layer outputs ``[h_0 = x, h_1, ..., h_L = y]`` (3-D), for backward;
            every entry but the last carries a trailing column of ones (the bias trick), so
            ``cache[l][..., :-1]`` is the activation h_l itself
        """
        squeeze = x.ndim == 2
        x = self._check_input(x)
        h = self.input_buffer(x.shape[1])
        h[..., :-1] = x
        y, cache = self.forward_ones(h)
        return (y[0] if squeeze else y), cache

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Forward pass, returning only the output."""
        return self.forward(x)[0]

    # The fast path (formation_np.learners.maddpg, formation_np.learners.parameter_sharing): an input that carries its ones
    # column already, assembled by the caller in a buffer of :meth:`input_buffer`, so that the
    # copy into cache[0] is saved. Always 3-D, (K, B, in + 1).
    def input_buffer(self, B: int) -> np.ndarray:
        """An input (K, B, in + 1) for :meth:`forward_ones`: the ones column set, the first
        ``in`` columns for the caller to fill."""
        return ones_column_buffer((self.K, B), self.sizes[0], self.dtype)

    def forward_ones(self, h: np.ndarray):
        """:meth:`forward` of an input (K, B, in + 1) whose last column is ones; (y, cache)."""
        if not isinstance(h, np.ndarray) or h.dtype != self.dtype:
            raise TypeError(f"an input with its ones column must be an array of the networks' "
                            f"dtype {self.dtype}, got {getattr(h, 'dtype', type(h).__name__)}")
        if h.ndim != 3 or h.shape[0] != self.K or h.shape[2] != self.sizes[0] + 1:
            raise ValueError(f"an input with its ones column must have shape "
                             f"(K={self.K}, B, {self.sizes[0] + 1}), got {h.shape}")
        K, B = h.shape[:2]
        cache = [h]
        last = len(self.layers) - 1
        for l, (Wb, act) in enumerate(zip(self.layers, self.acts)):
            if l == last:
                h = activate(act, h @ Wb, out=None)
            else:
                # the product lands in the first `out` columns of a buffer whose last is ones
                o = Wb.shape[2]
                h = ones_column_buffer((K, B), o, self.dtype)
                z = np.matmul(cache[-1], Wb, out=h[..., :o])
                # relu and identity keep the ones (relu(1) = 1), so they take one contiguous
                # pass over the whole buffer; tanh(1) != 1 takes the product's columns only
                part = z if act == "tanh" else h
                activate(act, part, out=part)
            cache.append(h)
        return h, cache

    def backward(self, cache, dy: np.ndarray, *, param_grads: bool = True,
                 input_grad: bool = True, accumulate: bool = False, release: bool = False):
        """Back-propagate ``dy = dLoss/dy`` through the networks of ``cache``.

        Parameters
        ----------
        cache : the list returned by :meth:`forward`
        dy : (K, B, out) array, or (B, out) when K == 1
        param_grads : if False, skip the weight and bias gradients (used when only the input
            gradient is wanted, e.g. dQ/da of the actor update, Eq. (10))
        input_grad : if False, skip the last matmul and return None (an actor's input is data);
            an integer array (K, m) asks only for the input columns ``input_grad[k]`` of network
            k, returned as (K, B, m) (a critic's dQ/da_i needs 2 of its 56 columns)
        accumulate : add to ``self.grads`` instead of overwriting it
        release : drop each hidden activation from ``cache`` (set it to None) once it has served,
            so that its memory goes back to the allocator while still in the CPU's cache and
            serves the next temporary (measured 1.7 % of a MADDPG update); the cache is spent
            afterwards

        Returns
        -------
        dx : dLoss/dx, the shape of the forward input (None if ``input_grad`` is False)
        """
        squeeze = dy.ndim == 2
        dh = self._check_input(dy, "dy", self.sizes[-1])
        if dh.shape[1] != cache[0].shape[1]:
            raise ValueError(f"dy has batch size {dh.shape[1]}, the cache {cache[0].shape[1]}")
        cols = None
        if isinstance(input_grad, np.ndarray):
            cols = input_grad
            if cols.dtype.kind not in "iu" or cols.ndim != 2 or cols.shape[0] != self.K:
                raise ValueError(f"input_grad as columns must be an integer array (K={self.K}, m), "
                                 f"got {cols.dtype} {cols.shape}")
            if cols.size and not (0 <= cols.min() and cols.max() < self.sizes[0]):
                raise ValueError(f"input_grad columns must lie in [0, {self.sizes[0]})")
        last = len(self.weights) - 1
        for l in range(last, -1, -1):
            # below the top layer dh is our own temporary, so the activation's mask applies in place
            dz = activation_grad(self.acts[l], cache[l + 1], dh, inplace=l < last)
            if release:
                cache[l + 1] = None
            if param_grads:
                # [dW; db] = [h, 1]^T @ dz in one product (the module docstring's bias trick)
                if accumulate:
                    self.dlayers[l] += cache[l].swapaxes(1, 2) @ dz
                else:
                    np.matmul(cache[l].swapaxes(1, 2), dz, out=self.dlayers[l])
            if l == 0 and cols is not None:
                # only the wanted rows of W_0 (K, m, out) enter the last product
                rows = self.weights[0][np.arange(self.K)[:, None], cols]         # (K, m, out)
                dh = _times_transpose(dz, rows)
                break
            if l == 0 and not input_grad:
                return None
            dh = _times_transpose(dz, self.weights[l])
        return dh[0] if squeeze else dh

    def zero_grad(self) -> None:
        """Set every gradient to zero."""
        self.grads.fill(0.0)


def mse(pred: np.ndarray, target: np.ndarray):
    """Mean squared error over every axis, and its gradient w.r.t. ``pred`` (Eq. (11)).

    For stacked networks the mean is taken per network and the K losses are *summed*, so each
    network's gradient is that of its own loss alone: pass ``pred, target`` of shape (K, B, 1)
    and get ``loss = sum_k mean_b (pred - target)^2``.

    Returns
    -------
    loss : float
    dpred : array shaped like ``pred``
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred {pred.shape} and target {target.shape} must have one shape")
    per_net = pred[0].size if pred.ndim == 3 else pred.size
    err = pred - target
    return float((err * err).sum() / per_net), err * (2.0 / per_net)


def widen_input(flat: np.ndarray, sizes, rows, n_in: int) -> np.ndarray:
    """The parameters of a stack of MLPs of layer widths ``sizes``, moved into one whose input
    has ``n_in`` entries: old input j becomes new input ``rows[j]``, and the new inputs get zero
    weights, so the wider network computes the same function of the old inputs, whatever the
    new ones hold (a function-preserving widening: Net2Net, Chen et al. 2016). Every layer
    past the first is copied unchanged.

    flat : (K, P) parameters in :class:`MLP`'s layout (or Adam's moments of them, for which a
        zero row is the moment of a weight that has not moved yet)
    sizes : (in, h1, ..., out) of the network ``flat`` belongs to
    rows : (in,) distinct integers in [0, n_in)
    Returns (K, P') for widths (n_in, h1, ..., out).
    """
    sizes = tuple(int(s) for s in sizes)
    flat = np.asarray(flat)
    n_old, n_out = sizes[0], sizes[1]
    P = sum(i * o + o for i, o in zip(sizes[:-1], sizes[1:]))
    if flat.ndim != 2 or flat.shape[1] != P:
        raise ValueError(f"flat must have shape (K, {P}) for sizes {sizes}, got {flat.shape}")
    rows = np.asarray(rows)
    if rows.shape != (n_old,) or rows.dtype.kind not in "iu":
        raise ValueError(f"rows must be {n_old} integers (one per old input), got shape {rows.shape} "
                         f"dtype {rows.dtype}")
    if int(n_in) != n_in or n_in < n_old:
        raise ValueError(f"n_in must be an integer >= {n_old} (the old input width), got {n_in!r}")
    if len(np.unique(rows)) != n_old or rows.min(initial=0) < 0 or rows.max(initial=0) >= n_in:
        raise ValueError(f"rows must be distinct and in [0, {n_in}), got {rows.tolist()}")
    K, first = flat.shape[0], (n_old + 1) * n_out
    old = flat[:, :first].reshape(K, n_old + 1, n_out)      # [W_1; b_1], MLP._views' layout
    new = np.zeros((K, int(n_in) + 1, n_out), flat.dtype)
    new[:, rows] = old[:, :-1]
    new[:, -1] = old[:, -1]
    return np.concatenate([new.reshape(K, -1), flat[:, first:]], axis=1)
