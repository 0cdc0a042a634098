"""Adam against Kingma & Ba's Algorithm 1 written out; clipping; soft updates."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_np.ml.optim import Adam, clip_grad_norm, soft_update

pytestmark = pytest.mark.learner


def test_adam_matches_algorithm_1_on_hand_chosen_numbers():
    theta = np.array([1.0, -2.0, 0.5])
    grads = [np.array([0.1, -0.2, 3.0]), np.array([-0.3, 0.0, 1.0]), np.array([0.5, 0.5, -2.0])]
    lr, b1, b2, eps = 0.01, 0.9, 0.999, 1e-8
    opt = Adam(theta, lr, (b1, b2), eps)
    ref, m, v = theta.copy(), np.zeros(3), np.zeros(3)
    seen = []
    for t, g in enumerate(grads, start=1):
        opt.step(g)
        seen.append(theta.copy())
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        ref = ref - lr * (m / (1 - b1 ** t)) / (np.sqrt(v / (1 - b2 ** t)) + eps)
        np.testing.assert_allclose(theta, ref, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(opt.m, m, rtol=1e-14)       # the moments of Algorithm 1
        np.testing.assert_allclose(opt.v, v, rtol=1e-14)
    assert opt.t == 3
    # numbers worked by hand. Step 1: m^ = g and v^ = g^2, so each coordinate moves by
    # -lr g / (|g| + eps) = -lr sign(g) (1 - eps / |g|): 1 - 0.01 (1 - 1e-7) = 0.990000001,
    # -2 + 0.01 (1 - 5e-8) = -1.9900000005, 0.5 - 0.01 (1 - 1e-8 / 3) = 0.49000000003333
    np.testing.assert_allclose(seen[0], [0.990000001, -1.9900000005, 0.4900000000333333],
                               rtol=0, atol=1e-15)
    # Step 2 of the second coordinate has g = 0, yet it moves on by its momentum: with
    # g_1 = -0.2, m^ = b1 (1 - b1) g_1 / (1 - b1^2) = b1 g_1 / (1 + b1) = -0.18 / 1.9 and
    # v^ = b2 g_1^2 / (1 + b2) = 0.04 * 0.999 / 1.999, so it moves by
    # -lr m^ / (sqrt(v^) + eps) = +0.0067005821 (= 0.01 (0.9 / 1.9) / sqrt(0.999 / 1.999), eps aside)
    assert seen[1][1] - seen[0][1] == pytest.approx(0.0067005821, abs=1e-10)
    assert seen[1][1] == pytest.approx(-1.9832994184, abs=1e-10)


@given(st.lists(st.floats(-1e3, 1e3).filter(lambda g: abs(g) > 1e-3), min_size=1, max_size=8),
       st.floats(1e-5, 1e-1))
def test_adam_first_step_is_lr_times_sign(g, lr):
    g = np.array(g)
    theta = np.zeros_like(g)
    Adam(theta, lr).step(g)
    np.testing.assert_allclose(theta, -lr * np.sign(g), rtol=1e-4)


def test_adam_state_round_trip():
    p = np.ones(4)
    a = Adam(p, 0.1)
    a.step(np.arange(4.0))
    q = p.copy()
    b = Adam(q, 0.1)
    b.load_state(a.state())
    a.step(np.ones(4))
    b.step(np.ones(4))
    np.testing.assert_array_equal(p, q)


def test_clip_grad_norm_per_network():
    g = np.array([[3.0, 4.0], [0.3, 0.4]])
    norms = clip_grad_norm(g, 1.0)
    np.testing.assert_allclose(norms, [5.0, 0.5])
    np.testing.assert_allclose(g, [[0.6, 0.8], [0.3, 0.4]])   # only the first row is scaled
    h = np.array([[30.0, 40.0]])
    clip_grad_norm(h, np.inf)
    np.testing.assert_array_equal(h, [[30.0, 40.0]])


@pytest.mark.parametrize("tau", [0.0, 0.25, 1.0])
def test_soft_update(tau):
    src, tgt = np.array([2.0, 4.0]), np.array([1.0, 0.0])
    expect = tau * src + (1 - tau) * tgt
    soft_update(tgt, src, tau)
    np.testing.assert_allclose(tgt, expect)
    if tau == 1.0:
        np.testing.assert_array_equal(tgt, src)


def test_bad_arguments():
    with pytest.raises(ValueError, match="tau"):
        soft_update(np.zeros(2), np.zeros(2), 1.5)
    with pytest.raises(ValueError, match="tau"):
        soft_update(np.zeros(2), np.zeros(2), -0.1)
    with pytest.raises(ValueError, match="target has shape"):
        soft_update(np.zeros(2), np.zeros(3), 0.5)
    with pytest.raises(ValueError, match="lr"):
        Adam(np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="grad has shape"):
        Adam(np.zeros(2), 0.1).step(np.zeros(3))
    with pytest.raises(ValueError, match="max_norm"):
        clip_grad_norm(np.zeros((1, 2)), 0.0)
    with pytest.raises(TypeError, match="params"):
        Adam([0.0, 1.0], 0.1)


def test_adam_consume_takes_the_same_step():
    rng = np.random.default_rng(0)
    p = rng.standard_normal(6)
    q = p.copy()
    a, b = Adam(p, 0.01), Adam(q, 0.01)
    for _ in range(3):
        g = rng.standard_normal(6)
        a.step(g.copy())
        b.step(g.copy(), consume=True)
    np.testing.assert_array_equal(p, q)


def test_adam_state_is_exact_in_float32_and_loads_the_old_moments():
    """state() -> load_state() gives the moments back bit for bit (float32, many steps), so
    two optimisers go on identically; Algorithm 1's m, v (format-1 checkpoints) load too, up
    to a rounding."""
    rng = np.random.default_rng(0)
    p = rng.standard_normal((3, 50)).astype(np.float32)
    a = Adam(p, 1e-3)
    for _ in range(7):
        a.step(rng.standard_normal(p.shape).astype(np.float32))
    q = p.copy()
    b = Adam(q, 1e-3)
    b.load_state(a.state())
    st_a, st_b = a.state(), b.state()
    for k in ("M", "V", "t"):
        np.testing.assert_array_equal(st_a[k], st_b[k])
    g = rng.standard_normal(p.shape).astype(np.float32)
    a.step(g.copy())
    b.step(g.copy())
    np.testing.assert_array_equal(p, q)
    c = Adam(p.copy(), 1e-3)
    c.load_state({"m": a.m, "v": a.v, "t": np.array(a.t)})
    np.testing.assert_allclose(c.state()["M"], a.state()["M"], rtol=1e-6)
    assert c.t == a.t
    with pytest.raises(ValueError, match="Adam M"):
        c.load_state({"M": np.zeros(3), "V": np.zeros(3), "t": np.array(1)})


def test_adam_use_arrays_moves_its_state_into_the_given_memory():
    p = np.ones((2, 3))
    a = Adam(p, 0.1)
    a.step(np.ones((2, 3)))
    want = a.state()
    params, M, V = p.copy(), np.empty((2, 3)), np.empty((2, 3))
    a.use_arrays(params, M, V)
    np.testing.assert_array_equal(M, want["M"])
    a.step(np.ones((2, 3)))
    assert not np.array_equal(params, p) and np.array_equal(a.state()["M"], M)
    with pytest.raises(ValueError, match="M"):
        a.use_arrays(params, np.empty(3), V)
