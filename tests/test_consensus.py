"""Consensus on the reference and Eq. (15), against their defining equations and invariants."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_np.world.consensus import (Consensus, desired_positions, graph_edges, laplacian,
                                          adjacency, rotation)

graphs = st.sampled_from(["ring", "complete", "path"])


@given(graphs, st.integers(2, 7), st.integers(0, 2**31), st.floats(0.05, 0.9))
def test_pinned_consensus_reaches_reference_at_predicted_rate(graph, n, seed, frac):
    rng = np.random.default_rng(seed)
    probe = Consensus.build(n, graph, leaders=[int(rng.integers(n))], eps=1e-3)
    lam_max = np.linalg.eigvalsh(probe.matrix).max()
    cons = Consensus.build(n, graph, leaders=probe.gains.nonzero()[0], eps=frac * 2 / lam_max)
    ref = np.array([0.5, -1.0, 0.3])
    est = ref + rng.uniform(-1, 1, (1, n, 3))
    errs = []
    for _ in range(60):
        est = cons.step(est, ref)
        errs.append(np.linalg.norm(est[..., :2] - ref[:2]))
    assert cons.rate < 1
    # positions follow the linear law exactly: never slower than the spectral bound
    for k in range(len(errs) - 1):
        assert errs[k + 1] <= cons.rate * errs[k] * (1 + 1e-9) + 1e-12
    assert errs[-1] <= errs[0] * cons.rate ** 59 * (1 + 1e-6) + 1e-12
    # headings (mixed as unit vectors, read back as angles) reach the leader's too
    for _ in range(600):
        est = cons.step(est, ref)
    assert np.abs(est[0, :, 2] - ref[2]).max() < 1e-3 + 2 * cons.rate ** 600


def test_rate_is_tight_for_the_slowest_mode():
    cons = Consensus.build(4, "path", leaders=[0], eps=0.3)
    lam, V = np.linalg.eigh(cons.matrix)
    k = np.argmax(np.abs(1 - 0.3 * lam))
    est = np.zeros((1, 4, 3))
    est[0, :, 0] = V[:, k]
    e1 = cons.step(est, np.zeros(3))
    assert np.linalg.norm(e1) == pytest.approx(cons.rate * np.linalg.norm(est), rel=1e-12)


@given(graphs, st.integers(2, 6), st.integers(0, 2**31))
def test_average_consensus_preserves_mean_and_converges(graph, n, seed):
    rng = np.random.default_rng(seed)
    cons = Consensus.build(n, graph, leaders=(), eps=0.2)
    est = np.zeros((1, n, 3))
    est[0, :, :2] = rng.uniform(-2, 2, (n, 2))
    est[0, :, 2] = rng.uniform(-1, 1, n)        # headings within (-pi, pi) without wrap
    mean = est[0, :, :2].mean(0)
    lo, hi = est[0, :, 2].min(), est[0, :, 2].max()
    for _ in range(400):
        est = cons.step(est)
        np.testing.assert_allclose(est[0, :, :2].mean(0), mean, atol=1e-9)   # positions: exact mean
    np.testing.assert_allclose(est[0, :, :2], np.broadcast_to(mean, (n, 2)), atol=1e-4)
    assert np.ptp(est[0, :, 2]) < 1e-4                     # headings agree ...
    assert lo - 1e-9 <= est[0, 0, 2] <= hi + 1e-9           # ... on a heading between the initial ones


def test_headings_average_across_pi():
    cons = Consensus.build(2, "path", leaders=(), eps=0.25)
    est = np.zeros((1, 2, 3))
    est[0, :, 2] = [np.pi - 0.1, -np.pi + 0.1]
    for _ in range(100):
        est = cons.step(est)
    assert np.allclose(np.abs(est[0, :, 2]), np.pi, atol=1e-6)   # pi, not 0


def test_moving_reference_tracked_with_feedforward():
    cons = Consensus.build(4, "ring", leaders=[0], eps=0.25)
    ref, vel, dt = np.array([0.0, 0.0, 0.0]), np.array([0.3, -0.1, 0.05]), 0.2
    est = np.zeros((1, 4, 3)) + np.array([1.0, 1.0, 0.5])
    for _ in range(200):
        est = cons.step(est, ref, vel, dt)
        ref = ref + dt * vel
    e0 = np.linalg.norm(np.zeros((4, 3)) + [1.0, 1.0, 0.5])
    assert np.linalg.norm(est[0] - ref) <= e0 * cons.rate ** 200 * (1 + 1e-6)   # as if static
    lag = Consensus.build(4, "ring", leaders=[0], eps=0.25, feedforward=False)
    est2, ref2 = np.zeros((1, 4, 3)), np.zeros(3)
    for _ in range(200):
        est2 = lag.step(est2, ref2, vel, dt)
        ref2 = ref2 + dt * vel
    assert np.abs(est2[0, 1:, :2] - ref2[:2]).max() > 1e-3     # followers lag without it


def test_unreached_component_and_unstable_step_are_rejected():
    with pytest.raises(ValueError, match=r"agents \[2, 3\] form a component"):
        Consensus.build(4, [[0, 1], [2, 3]], leaders=[0])
    with pytest.raises(ValueError, match="eps = 0.9 diverges"):
        Consensus.build(4, "complete", leaders=[0], eps=0.9)
    with pytest.raises(ValueError, match="graph edge"):
        graph_edges([[0, 5]], 4)
    with pytest.raises(ValueError, match="graph must be one of"):
        graph_edges("star", 4)
    with pytest.raises(ValueError, match="est must have shape"):
        Consensus.build(3).step(np.zeros((1, 4, 3)), np.zeros(3))


def test_laplacian_properties():
    L = laplacian(adjacency(5, graph_edges("ring", 5)))
    np.testing.assert_allclose(L.sum(1), 0)
    assert np.linalg.eigvalsh(L).min() > -1e-12


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi),
       st.integers(0, 2**31))
def test_eq15_moves_with_the_reference(x, y, th, dth, seed):
    """Translating and rotating the reference moves the desired positions by that same transform."""
    offsets = np.random.default_rng(seed).uniform(-2, 2, (4, 2))
    est = np.broadcast_to([0.0, 0.0, th], (4, 3)).copy()
    base = desired_positions(est, offsets)
    moved = desired_positions(est + [x, y, dth], offsets)
    expect = (rotation(np.array(dth)) @ base.T).T + [x, y]
    np.testing.assert_allclose(moved, expect, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(moved - [x, y], axis=1), np.linalg.norm(offsets, axis=1), atol=1e-9)


def test_eq15_hand_worked():
    est = np.array([[1.0, 2.0, np.pi / 2]])
    np.testing.assert_allclose(desired_positions(est, np.array([[1.5, 0.0]])), [[1.0, 3.5]], atol=1e-12)


def test_intermittent_links_still_converge_and_full_mask_changes_nothing():
    cons = Consensus.build(4, "ring", leaders=[0], eps=0.25)
    rng = np.random.default_rng(0)
    est0 = rng.uniform(-1, 1, (2, 4, 3))
    full = np.ones((2, 4, 4))
    np.testing.assert_allclose(cons.step(est0, np.zeros(3), links=full), cons.step(est0, np.zeros(3)))
    est = est0
    for _ in range(400):
        up = np.triu(rng.random((2, 4, 4)) > 0.5, 1)
        est = cons.step(est, np.zeros(3), links=(up | up.transpose(0, 2, 1)).astype(float))
    np.testing.assert_allclose(est, 0.0, atol=1e-3)
    with pytest.raises(ValueError, match="links must have shape"):
        cons.step(est0, np.zeros(3), links=np.ones((4, 4)))


def test_random_headings_on_a_ring_agree_with_the_leader():
    """Wrapped-angle consensus got stuck in twisted states from such starts; the vector form does not."""
    cons = Consensus.build(4, "ring", leaders=[0], eps=0.25)
    rng = np.random.default_rng(0)
    est = np.zeros((200, 4, 3))
    est[..., 2] = rng.uniform(-np.pi, np.pi, (200, 4))
    for _ in range(300):
        est = cons.step(est, np.zeros(3))
    assert np.abs(est[..., 2]).max() < 1e-3


@given(st.floats(-10, 10), st.integers(0, 2**31))
def test_rotate_equals_rotation_matrix(theta, seed):
    from formation_np.world.consensus import rotate
    v = np.random.default_rng(seed).standard_normal((3, 4, 2))
    th = np.full((3, 4), theta)
    np.testing.assert_allclose(rotate(v, th), np.einsum("bnij,bnj->bni", rotation(th), v), atol=1e-12)


def test_laplacian_of_a_stack_is_the_stack_of_laplacians():
    rng = np.random.default_rng(0)
    A = np.triu(rng.random((3, 5, 5)) < 0.5, 1).astype(float)
    A = A + A.transpose(0, 2, 1)
    L = laplacian(A)
    for b in range(3):
        np.testing.assert_array_equal(L[b], np.diag(A[b].sum(1)) - A[b])


@pytest.mark.breaks
@given(graphs, st.integers(3, 6), st.integers(0, 2**31))
def test_step_over_working_links_mixes_over_those_links_only(graph, n, seed):
    """With a links mask l (B, N, N), one step is the pinned equation on the working edges only:
    z_i <- z_i + eps [sum_j a_ij l_ij (z_j - z_i) + g_i (z^r - z_i)], z = (x, y, cos, sin), the
    heading read back as the angle of (cos, sin). Edge (0, 1), in every graph here, is down, so
    robot 1's estimate must not see robot 0's; a robot with every link down and no pinning keeps
    its estimate."""
    rng = np.random.default_rng(seed)
    eps, B = 0.2, 3
    cons = Consensus.build(n, graph, leaders=[0], eps=eps)
    est, ref = rng.uniform(-2, 2, (B, n, 3)), rng.uniform(-1, 1, (B, 3))
    up = np.triu(rng.random((B, n, n)) < 0.5, 1)
    links = (up | up.transpose(0, 2, 1)).astype(float)
    links[:, 0, 1] = links[:, 1, 0] = 0.0
    links[0, n - 1] = links[0, :, n - 1] = 0.0                    # robot n-1 cut off in env 0
    out = cons.step(est, ref, links=links)
    unit = lambda s: np.concatenate([s[..., :2], np.cos(s[..., 2:]), np.sin(s[..., 2:])], -1)
    z, zr = unit(est), unit(ref)[:, None]                          # (B, N, 4), (B, 1, 4)
    a = (cons.A * links)[..., None]                                # a_ij l_ij, (B, N, N, 1)
    want = z + eps * ((a * (z[:, None] - z[:, :, None])).sum(2) + cons.gains[:, None] * (zr - z))
    np.testing.assert_allclose(out[..., :2], want[..., :2], rtol=0, atol=1e-12)
    turn = out[..., 2] - np.arctan2(want[..., 3], want[..., 2])
    np.testing.assert_allclose(np.angle(np.exp(1j * turn)), 0.0, rtol=0, atol=1e-9)   # mod 2 pi
    np.testing.assert_allclose(out[0, n - 1, :2], est[0, n - 1, :2], rtol=0, atol=1e-12)
