"""The plain reference (formation_np.learners.plain) computes what the fast learner (formation_np.learners.maddpg)
computes: 20 updates from the same parameters on the same batches, float64, agree to 1e-10 on
every network, target and Adam moment."""
import numpy as np
import pytest

from formation_np.learners import plain
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG
from formation_np.ml.replay import Batch

N, O, A, S = 3, 5, 2, 16


def make(seed, **changes):
    cfg = preset("smoke").replace(**{"dtype": "float64", "hidden": (8, 7), "grad_clip": 0.05,
                                     **changes})
    fast = MADDPG(N, O, A, cfg, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    for net in (fast.actors, fast.critics, fast.approx):            # O(1) outputs, not ~3e-3
        net.params[:] = rng.uniform(-0.5, 0.5, net.params.shape)
    for name in ("actors", "critics", "approx"):
        fast.targets[name].params[:] = getattr(fast, name).params
    return fast, plain.Agents.from_fast(fast), rng


def batch(rng):
    return Batch(rng.standard_normal((S, N, O)), rng.uniform(-0.95, 0.95, (S, N, A)),
                 rng.standard_normal((S, N)), rng.standard_normal((S, N, O)),
                 (rng.random((S, N)) < 0.25).astype(float))


def flat(net: plain.Net) -> np.ndarray:
    """A plain net in the fast layout: per layer [W; b] (in + 1, out), flattened, concatenated."""
    return np.concatenate([np.vstack([W, b[None]]).ravel() for W, b in zip(net.W, net.b)])


def flat_list(arrays: list) -> np.ndarray:
    """Adam moments listed as W_1, b_1, W_2, ... in the fast layout."""
    return np.concatenate([np.vstack([W, b[None]]).ravel() for W, b in zip(arrays[::2], arrays[1::2])])


def compare(fast, ref, trained_approx=True):
    worst = 0.0
    N = fast.N
    groups = {"actors": (ref.actor, ref.actor_t, ref.actor_opt),
              "critics": (ref.critic, ref.critic_t, ref.critic_opt),
              "approx": ([ref.approx[i][int(j)] for i in range(N) for j in fast.others[i]],
                         [ref.approx_t[i][int(j)] for i in range(N) for j in fast.others[i]],
                         [ref.approx_opt[i][int(j)] for i in range(N) for j in fast.others[i]])}
    for name, (nets, targets, opts) in groups.items():
        live, tgt, st = getattr(fast, name).params, fast.targets[name].params, fast.opts[name].state()
        for k, (n, t, o) in enumerate(zip(nets, targets, opts)):
            for a, b in ((live[k], flat(n)), (tgt[k], flat(t)), (fast.opts[name].m[k], flat_list(o.m)),
                         (fast.opts[name].v[k], flat_list(o.v))):
                worst = max(worst, float(np.abs(a - b).max()))
            assert o.t == int(st["t"])
    return worst


@pytest.mark.parametrize("changes", [{}, {"policy_estimation": False}, {"critic_input": "own"},
                                     {"absorbing_collision": False},
                                     {"critic_input": "own", "policy_estimation": False}],
                         ids=["estimation", "true-targets", "own-critic", "terminal-y", "own-no-pe"])
def test_plain_and_fast_agree_for_20_updates(changes):
    fast, ref, rng = make(7, **changes)
    assert compare(fast, ref) == 0.0
    moved = 0.0
    start = fast.actors.params.copy()
    for _ in range(20):
        b = batch(rng)
        fast.update(b)
        plain.update(ref, *b)
        assert compare(fast, ref) < 1e-10
    moved = np.abs(fast.actors.params - start).max()
    assert moved > 1e-3                                   # the updates did something
    if changes.get("policy_estimation", True):
        assert fast.opts["approx"].t == 20
    else:
        assert fast.opts["approx"].t == 0


def test_plain_reference_sees_a_broken_fast_learner():
    """The comparison can fail: a fast learner with tau changed behind the plain one's back."""
    fast, ref, rng = make(3)
    ref.cfg = ref.cfg.replace(tau=0.02)
    b = batch(rng)
    fast.update(b)
    plain.update(ref, *b)
    assert compare(fast, ref) > 1e-6


def test_plain_backward_is_the_gradient():
    """The four equations against a finite difference, one network."""
    rng = np.random.default_rng(0)
    net = plain.Net([rng.standard_normal((4, 6)), rng.standard_normal((6, 3))],
                    [rng.standard_normal(6), rng.standard_normal(3)])
    x, w = rng.standard_normal((5, 4)), rng.standard_normal((5, 3))
    loss = lambda: float((plain.forward(net, x)[0] * w).sum())
    y, cache = plain.forward(net, x)
    dW, db, dx = plain.backward(net, cache, w)
    for p, g in zip(net.params(), [g for pair in zip(dW, db) for g in pair]):
        num = np.zeros_like(p)
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + 1e-6
            up = loss()
            p[idx] = old - 1e-6
            num[idx] = (up - loss()) / 2e-6
            p[idx] = old
        np.testing.assert_allclose(g, num, atol=1e-6)


@pytest.mark.breaks
def test_plain_and_fast_agree_when_the_log_std_is_clamped():
    """The approximators' raw log-std outside [LOG_STD_MIN, LOG_STD_MAX] (the output biases of
    half the approximators 6 beyond the ends, of the others at the ends, so that about half
    their rows are clamped): the loss is flat there, its gradient through the clamp zero, and
    the plain reference's update still equals the fast one; the fast gradient w.r.t. those
    biases agrees with central differences of Eq. (12)'s loss. Catches: a clamp that passes
    the gradient outside its range (in the plain reference or in the fast code)."""
    fast, _, rng = make(11)
    K, lo, hi = fast.approx.K, plain.LOG_STD_MIN, plain.LOG_STD_MAX
    bias = fast.approx.biases[-1]                                   # (K, 1, 2A): [mean, log-std]
    for k in range(K):
        far = 6.0 if k % 2 == 0 else 0.0
        bias[k, 0, A:] = [hi + far, lo - far]
    fast.targets["approx"].params[:] = fast.approx.params
    ref = plain.Agents.from_fast(fast)
    b = batch(rng)
    # the raw log-std of every approximator on this batch: clamped everywhere or on some rows
    xj = b.obs[:, fast.modelled].transpose(1, 0, 2)                 # (K, S, O)
    raw = fast.approx(xj)[..., A:]
    outside = (raw > hi) | (raw < lo)
    assert outside[0::2].all()
    assert 0.2 < outside[1::2].mean() < 0.8
    # d loss / d (log-std output biases) against central differences
    fast.approx_loss(b.obs, b.act)
    grad = fast.approx.dbiases[-1][:, 0, A:].copy()
    assert np.all(grad[0::2] == 0.0)                                # wholly clamped: no gradient
    num = np.zeros_like(grad)
    for k in range(K):
        for c in range(A):
            old = bias[k, 0, A + c]
            bias[k, 0, A + c] = old + 1e-6
            up = fast.approx_loss(b.obs, b.act)
            bias[k, 0, A + c] = old - 1e-6
            num[k, c] = (up - fast.approx_loss(b.obs, b.act)) / 2e-6
            bias[k, 0, A + c] = old
    np.testing.assert_allclose(grad, num, rtol=1e-5, atol=1e-8)
    assert np.abs(grad[1::2]).min() > 1e-4                          # partly clamped: a gradient
    for _ in range(3):
        fast.update(b)
        plain.update(ref, *b)
        assert compare(fast, ref) < 1e-10
        b = batch(rng)
