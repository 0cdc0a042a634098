"""Consensus on the formation reference s^r = [x_c, y_c, theta_c], and desired positions, Eq. (15).

Each robot i keeps an estimate s^r_i of the reference and mixes it with its neighbours' on the
undirected communication graph G (adjacency A, Laplacian L = D - A). Robots in the *leader* set
also see the reference itself, with pinning gain g_i (G = diag(g)). One step, of size eps::

    s_i <- s_i + eps [ sum_j a_ij (s_j - s_i) + g_i (s^r - s_i) ] + dt v^r        (pinned)
    s_i <- s_i + eps   sum_j a_ij (s_j - s_i)                                      (average)

In matrix form the error e = s - s^r obeys e <- (I - eps (L + G)) e, which converges iff every
connected component of G holds a leader (then L + G is positive definite) and
eps < 2 / lambda_max(L + G); the error shrinks by rho = max_k |1 - eps lambda_k| a step.
Average consensus (no leader) converges to the mean of the initial estimates at the rate set by
the non-zero eigenvalues of L. A moving reference (velocity v^r) is tracked exactly when its
velocity is fed forward to every robot (``feedforward=True``); without it the followers lag.

Headings are mixed as unit vectors u_i = (cos theta_i, sin theta_i) with the same linear step
and read back as angles (estimates near +pi and -pi agree at pi). An earlier version mixed
wrapped angle differences; from random initial headings on the 4-ring it settled in "twisted"
states (robots a quarter turn apart, the wrapped differences cancelling) and 40 of 100 starts
never agreed (measured by ``python -m formation_np.study``, section e). Exactly symmetric
twisted starts remain equilibria of the vector form too, but no longer attract.

Shapes: estimates (B, N, 3) for B environments of N robots; reference (B, 3) or (3,).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from formation_np.world.kinematics import wrap_angle

GRAPHS = ("ring", "complete", "path")


def graph_edges(graph, n: int) -> list[tuple[int, int]]:
    """Undirected edges of a named graph ("ring", "complete", "path") or an edge list [[i, j], ...]."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if isinstance(graph, str):
        if graph == "ring":
            return [(i, (i + 1) % n) for i in range(n)] if n > 2 else [(i, i + 1) for i in range(n - 1)]
        if graph == "complete":
            return [(i, j) for i in range(n) for j in range(i + 1, n)]
        if graph == "path":
            return [(i, i + 1) for i in range(n - 1)]
        raise ValueError(f"graph must be one of {GRAPHS} or an edge list, got {graph!r}")
    edges = []
    for e in graph:
        if len(e) != 2 or any(int(k) != k for k in e):
            raise ValueError(f"graph edges must be pairs of agent indices, got {e!r}")
        i, j = int(e[0]), int(e[1])
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ValueError(f"graph edge {e!r} must join two different agents in 0..{n - 1}")
        edges.append((i, j))
    return edges


def adjacency(n: int, edges) -> np.ndarray:
    """Symmetric 0/1 adjacency matrix (n, n) of an undirected edge list."""
    A = np.zeros((n, n))
    for i, j in edges:
        A[i, j] = A[j, i] = 1.0
    return A


def laplacian(A: np.ndarray) -> np.ndarray:
    """L = D - A of a symmetric adjacency matrix (N, N), or of a stack of them (B, N, N)."""
    return A.sum(-1)[..., None] * np.eye(A.shape[-1]) - A


def components(A: np.ndarray) -> list[set[int]]:
    """Connected components of the graph with adjacency A."""
    n, seen, out = len(A), set(), []
    for s in range(n):
        if s in seen:
            continue
        comp, stack = set(), [s]
        while stack:
            k = stack.pop()
            if k not in comp:
                comp.add(k)
                stack.extend(int(j) for j in np.flatnonzero(A[k]) if j not in comp)
        seen |= comp
        out.append(comp)
    return out


@dataclass(frozen=True)
class Consensus:
    """Discrete-time consensus of the reference estimates on a graph.

    Attributes
    ----------
    A : (N, N) symmetric adjacency matrix
    gains : (N,) pinning gains g_i, > 0 for the leaders that see the reference; all zero for
        average consensus
    eps : step size, checked against the stability bound at construction
    feedforward : add the reference velocity dt v^r to every estimate each step
    """
    A: np.ndarray
    gains: np.ndarray
    eps: float
    feedforward: bool = True

    @classmethod
    def build(cls, n: int, graph="ring", leaders=(0,), eps: float = 0.25, gain: float = 1.0,
              feedforward: bool = True) -> "Consensus":
        """Consensus of ``n`` robots on ``graph`` with ``leaders`` pinned (empty: average consensus)."""
        A = adjacency(n, graph_edges(graph, n))
        gains = np.zeros(n)
        for k in leaders:
            if not 0 <= int(k) < n:
                raise ValueError(f"leader {k!r} is not an agent index in 0..{n - 1}")
            gains[int(k)] = gain
        return cls(A, gains, float(eps), feedforward)

    def __post_init__(self):
        n = len(self.A)
        if self.A.shape != (n, n) or not np.array_equal(self.A, self.A.T):
            raise ValueError("A must be a symmetric (N, N) adjacency matrix")
        if self.gains.shape != (n,) or np.any(self.gains < 0):
            raise ValueError(f"gains must be (N,) = ({n},) and >= 0")
        if not self.eps > 0:
            raise ValueError(f"eps must be > 0, got {self.eps}")
        if self.pinned:
            for comp in components(self.A):
                if not any(self.gains[k] > 0 for k in comp):
                    raise ValueError(f"agents {sorted(comp)} form a component of the graph that "
                                     "no leader reaches: their estimates cannot converge to the "
                                     "reference; add an edge or a leader among them")
        lam_max = np.linalg.eigvalsh(self.matrix).max()
        if lam_max > 0 and not self.eps < 2.0 / lam_max:
            raise ValueError(f"eps = {self.eps} diverges on this graph: consensus needs "
                             f"eps < 2 / lambda_max = {2.0 / lam_max:.4f}")

    @cached_property
    def _leaders(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(self.gains)]

    @cached_property
    def _W(self) -> np.ndarray:
        """W = I - eps (L + G): one step of the estimates' error, e <- W e."""
        return np.eye(len(self.A)) - self.eps * self.matrix

    @cached_property
    def pinned(self) -> bool:
        """True if some agent sees the reference (pinned consensus), False for average consensus."""
        return bool(np.any(self.gains > 0))

    @property
    def matrix(self) -> np.ndarray:
        """L + G, whose spectrum sets stability and rate."""
        return laplacian(self.A) + np.diag(self.gains)

    @property
    def rate(self) -> float:
        """Predicted contraction factor of the error per step (pinned: of s - s^r; average: of
        the disagreement s - mean(s))."""
        lam = np.linalg.eigvalsh(self.matrix)
        if not self.pinned:
            lam = lam[1:]   # the zero eigenvalue carries the preserved average
        return float(np.max(np.abs(1.0 - self.eps * lam))) if lam.size else 0.0

    def step(self, est: np.ndarray, reference=None, ref_velocity=None, dt: float = 0.0,
             links: np.ndarray | None = None, cs=None) -> np.ndarray:
        """One consensus step.

        est : (B, N, 3) estimates [x_c, y_c, theta_c];  reference : (B, 3) or (3,), needed when
        pinned;  ref_velocity : (B, 3) or (3,) or None, fed forward times dt if ``feedforward``;
        links : (B, N, N) symmetric 0/1 mask of the edges that work this step (intermittent links,
        switching topologies), default all. A subgraph of G has no larger lambda_max, so the step
        stays stable; convergence then needs the leader to reach everyone *over time*.
        cs : optional (cos, sin) of ``est[..., 2]``, (B, N) each, if the caller has them.
        Returns the new estimates (B, N, 3), headings wrapped to [-pi, pi).
        """
        n = len(self.A)
        if est.ndim != 3 or est.shape[1:] != (n, 3):
            raise ValueError(f"est must have shape (B, {n}, 3), got {est.shape}")
        B = est.shape[0]
        # every estimate as z_i = (x, y, cos theta, sin theta): headings mix as unit vectors and
        # are read back as angles. Wrapped angle differences instead can settle in "twisted"
        # states on a ring (neighbours a quarter turn apart cancel); see the module docstring.
        # Laid out (N, 4, B), robots first: the long last axis suits NumPy.
        c, s = (np.cos(est[..., 2]), np.sin(est[..., 2])) if cs is None else cs
        z = np.empty((n, 4, B))
        for k, a in enumerate((est[..., 0], est[..., 1], c, s)):
            z[:, k] = a.T
        # the step z <- z + eps [sum_j a_ij (z_j - z_i) + g_i (z^r - z_i)] is z <- W z + eps g z^r
        # with W = I - eps (L + G): one matrix product for all B environments
        if links is None:
            z = (self._W @ z.reshape(n, 4 * B)).reshape(n, 4, B)
        else:
            if links.shape != (B, n, n):
                raise ValueError(f"links must have shape (B, {n}, {n}), got {links.shape}")
            W = np.eye(n) - self.eps * (laplacian(self.A * links) + np.diag(self.gains))
            z = (W @ z.transpose(2, 0, 1)).transpose(1, 2, 0)                 # (B, N, N) W_b
        if self.pinned:
            if reference is None:
                raise ValueError("a pinned consensus needs the reference (B, 3) or (3,)")
            ref = np.broadcast_to(np.asarray(reference, float), (B, 3))
            z_ref = np.stack([ref[:, 0], ref[:, 1], np.cos(ref[:, 2]), np.sin(ref[:, 2])])  # (4, B)
            for i in self._leaders:
                z[i] += (self.eps * self.gains[i]) * z_ref
        out = np.empty_like(est)
        out[..., 0] = z[:, 0].T
        out[..., 1] = z[:, 1].T
        out[..., 2] = np.arctan2(z[:, 3], z[:, 2]).T
        if ref_velocity is not None and self.feedforward:
            v = np.broadcast_to(np.asarray(ref_velocity, float), (B, 3))
            if v.any():
                out += dt * v[:, None]
        out[..., 2] = wrap_angle(out[..., 2])
        return out


def rotation(theta: np.ndarray) -> np.ndarray:
    """Rotation matrices R(theta), shape ``theta.shape + (2, 2)``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def rotate(v: np.ndarray, theta, cs=None) -> np.ndarray:
    """R(theta) v for planar vectors v (..., 2) and angles broadcasting against v[..., 0]:
    (c x - s y, s x + c y), written out (an einsum of tiny matrices is several times slower).
    ``cs = (cos theta, sin theta)`` may be passed instead of recomputing them (theta unused)."""
    c, s = (np.cos(theta), np.sin(theta)) if cs is None else cs
    x, y = v[..., 0], v[..., 1]
    xr = c * x - s * y
    out = np.empty(np.shape(xr) + (2,), np.result_type(xr))
    out[..., 0] = xr
    out[..., 1] = s * x + c * y
    return out


def desired_positions(est: np.ndarray, offsets: np.ndarray, cs=None) -> np.ndarray:
    """Eq. (15): p^d_i = (x_ci, y_ci) + R(theta_ci) f_i.

    est : (..., N, 3) each robot's reference estimate;  offsets : (N, 2) the desired offsets f_i
    from the formation centre, m (or (..., N, 2), one formation per environment);  cs : optional
    (cos, sin) of ``est[..., 2]``. Returns (..., N, 2), m.
    """
    if offsets.ndim < 2 or offsets.shape[-1] != 2 or est.shape[-2:] != (offsets.shape[-2], 3):
        raise ValueError(f"need est (..., N, 3) and offsets (N, 2), got {est.shape} and {offsets.shape}")
    return est[..., :2] + rotate(offsets, est[..., 2], cs)
