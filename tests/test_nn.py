"""Hand-written MLP backward against central finite differences (float64), stacks included."""
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from formation_np.ml.nn import ACTIVATIONS, MLP, mse
from formation_np.ml.gradcheck import min_abs_preactivation, numerical_grad, rel_error

TOL = 1e-6

shapes = st.tuples(
    st.integers(1, 3),                       # K
    st.integers(1, 5),                       # batch
    st.lists(st.integers(1, 6), min_size=2, max_size=4),  # sizes
)


def make(sizes, K, hidden, output, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    net = MLP(sizes, K, hidden=hidden, output=output, rng=rng, final_init=0.5)
    net.params *= scale
    return net, rng


@given(shapes, st.sampled_from(ACTIVATIONS), st.sampled_from(ACTIVATIONS),
       st.integers(0, 2**31), st.floats(0.3, 2.0))
def test_mlp_gradients_match_finite_differences(shape, hidden, output, seed, scale):
    K, B, sizes = shape
    net, rng = make(sizes, K, hidden, output, seed, scale)
    check_against_fd(net, rng.standard_normal((K, B, sizes[0])), rng.standard_normal((K, B, sizes[-1])))


def check_against_fd(net, x, w):
    """Weights, biases and inputs of ``net`` against FD, on the generic linear probe sum(w * y)."""
    y, cache = net.forward(x)
    assume(min_abs_preactivation(net, cache) > 1e-4)
    dx = net.backward(cache, w)
    loss = lambda: float((w * net(x)).sum())
    assert rel_error(net.grads, numerical_grad(loss, net.params)) < TOL
    assert rel_error(dx, numerical_grad(loss, x)) < TOL


@given(st.integers(1, 4), st.integers(1, 6), st.integers(0, 2**31))
def test_each_activation_layer(B, width, seed):
    for act in ACTIVATIONS:
        net, rng = make((width, width), 1, "relu", act, seed)
        check_against_fd(net, rng.standard_normal((B, width)), rng.standard_normal((B, width)))


@given(st.integers(2, 4), st.integers(1, 5), st.integers(0, 2**31))
def test_stacked_networks_are_independent(K, B, seed):
    """Network k's gradient is unaffected by network j's loss, and equals a K=1 copy's gradient."""
    net, rng = make((3, 5, 2), K, "relu", "tanh", seed)
    x = rng.standard_normal((K, B, 3))
    w = rng.standard_normal((K, B, 2))
    y, cache = net.forward(x)
    net.backward(cache, w)
    full = net.grads.copy()
    w2 = w.copy()
    w2[1:] = rng.standard_normal(w2[1:].shape)     # change every loss but network 0's
    net.backward(net.forward(x)[1], w2)
    np.testing.assert_array_equal(net.grads[0], full[0])
    single, _ = make((3, 5, 2), 1, "relu", "tanh", seed)
    single.params[0] = net.params[0]
    single.backward(single.forward(x[0])[1], w[0])
    np.testing.assert_allclose(single.grads[0], full[0], rtol=1e-12, atol=1e-14)
    # and the outputs of network 0 do not depend on the inputs of the others
    x2 = x.copy()
    x2[1:] += 1.0
    np.testing.assert_array_equal(net(x2)[0], y[0])


@given(st.integers(1, 3), st.integers(1, 6), st.integers(0, 2**31))
def test_mse_gradient(K, B, seed):
    rng = np.random.default_rng(seed)
    pred, target = rng.standard_normal((2, K, B, 1))
    loss, d = mse(pred, target)
    assert loss == pytest.approx(sum(np.mean((pred[k] - target[k]) ** 2) for k in range(K)))
    assert rel_error(d, numerical_grad(lambda: mse(pred, target)[0], pred)) < TOL


@given(st.integers(1, 5), st.integers(0, 2**31))
def test_actor_gradient_through_critic(B, seed):
    """The path of Eq. (10): d(-Q(o, mu(o)))/d theta_mu, back-propagated through the critic."""
    rng = np.random.default_rng(seed)
    O, A = 4, 2
    actor = MLP((O, 6, A), rng=rng, output="tanh", final_init=0.5)
    critic = MLP((O + A, 7, 1), rng=rng, final_init=0.5)
    o = rng.standard_normal((B, O))

    def forward():
        a, ca = actor.forward(o)
        q, cq = critic.forward(np.concatenate([o, a], 1))
        return a, ca, q, cq

    a, ca, q, cq = forward()
    assume(min_abs_preactivation(actor, ca) > 1e-4 and min_abs_preactivation(critic, cq) > 1e-4)
    dxq = critic.backward(cq, np.full_like(q, -1.0 / B), param_grads=False)
    actor.backward(ca, dxq[:, O:], input_grad=False)
    loss = lambda: float(-forward()[2].mean())
    assert rel_error(actor.grads, numerical_grad(loss, actor.params)) < TOL
    assert not critic.grads.any()   # param_grads=False left the critic's gradients alone


def test_init_is_seeded_and_documented_scale():
    a = MLP((5, 64, 3), rng=np.random.default_rng(1))
    b = MLP((5, 64, 3), rng=np.random.default_rng(1))
    np.testing.assert_array_equal(a.params, b.params)
    assert np.abs(a.weights[0]).max() <= 1 / np.sqrt(5)
    assert np.abs(a.weights[1]).max() <= 3e-3
    assert a.params.shape == (1, a.n_params_per_net) == (1, 5 * 64 + 64 + 64 * 3 + 3)


def test_views_alias_flat_params_and_copy_is_independent():
    net = MLP((2, 3, 1), K=2, rng=np.random.default_rng(0))
    net.params[:] = 0.0
    assert not net.weights[0].any() and not net.biases[1].any()
    tgt = net.copy()
    net.params += 1.0
    assert not tgt.params.any() and not tgt.weights[0].any()


@pytest.mark.parametrize("hidden", ACTIVATIONS)
def test_bias_trick_layers_and_cache(hidden):
    """layers[l] = [W_l; b_l] aliases params; every cache entry but the last carries a ones
    column (tanh must not be applied to it), and the forward equals h @ W + b layer by layer."""
    rng = np.random.default_rng(3)
    net = MLP((3, 5, 4, 2), K=2, hidden=hidden, output="tanh", rng=rng, final_init=0.5)
    for L, W, b in zip(net.layers, net.weights, net.biases):
        assert np.shares_memory(L, net.params) and L.shape == (2, W.shape[1] + 1, W.shape[2])
        np.testing.assert_array_equal(L[:, :-1], W)
        np.testing.assert_array_equal(L[:, -1:], b)
    x = rng.standard_normal((2, 6, 3))
    y, cache = net.forward(x)
    h = x
    for l, act in enumerate(net.acts):
        np.testing.assert_array_equal(cache[l][..., :-1], h)
        np.testing.assert_array_equal(cache[l][..., -1], 1.0)
        z = h @ net.weights[l] + net.biases[l]
        h = {"relu": np.maximum(z, 0), "tanh": np.tanh(z), "identity": z}[act]
    np.testing.assert_allclose(y, h, rtol=1e-12, atol=1e-12)
    assert cache[-1] is y


def test_input_buffer_with_ones_gives_the_same_forward():
    net = MLP((3, 5, 2), K=2, rng=np.random.default_rng(4), final_init=0.5)
    x = np.random.default_rng(5).standard_normal((2, 6, 3))
    buf = net.input_buffer(6)
    assert buf.shape == (2, 6, 4) and (buf[..., -1] == 1.0).all()
    buf[..., :-1] = x
    np.testing.assert_array_equal(net.forward_ones(buf)[0], net.forward(x)[0])
    assert net.forward_ones(buf)[1][0] is buf
    with pytest.raises(ValueError, match=r"\(K=2, B, 4\)"):
        net.forward_ones(x)
    with pytest.raises(TypeError, match="dtype"):
        net.forward_ones(buf.astype(np.float32))


def test_release_spends_the_cache_and_changes_nothing_else():
    net = MLP((3, 5, 4, 2), K=2, rng=np.random.default_rng(6), final_init=0.5)
    x = np.random.default_rng(7).standard_normal((2, 6, 3))
    dy = np.random.default_rng(8).standard_normal((2, 6, 2))
    y, cache = net.forward(x)
    dx = net.backward(cache, dy)
    g = net.grads.copy()
    assert all(c is not None for c in cache)                       # the default keeps the cache
    y, cache = net.forward(x)
    np.testing.assert_array_equal(net.backward(cache, dy, release=True), dx)
    np.testing.assert_array_equal(net.grads, g)
    assert cache[1] is None and cache[2] is None and cache[0] is not None


@pytest.mark.parametrize("shape", [(7,), (4, 9), (3, 5, 6), (400, 400)])
def test_relu_matches_max_zero_for_every_shape(shape):
    """activate's relu against a cached zeros block (small stacks) or the scalar 0 (1-D arrays,
    blocks above the cache's size limit) is exactly max(z, 0), in place or not."""
    from formation_np.ml.nn import activate
    z = np.random.default_rng(9).standard_normal(shape).astype(np.float32)
    expect = np.maximum(z, 0.0)
    np.testing.assert_array_equal(activate("relu", z), expect)
    activate("relu", z, out=z)
    np.testing.assert_array_equal(z, expect)


def test_float32_follows():
    net = MLP((3, 4, 2), rng=np.random.default_rng(0), dtype=np.float32)
    y = net(np.ones((5, 3), np.float32))
    assert y.dtype == np.float32


@pytest.mark.parametrize("bad, match", [
    (np.ones((4, 3)), r"x must have shape \(K=2, B, 3\)"),
    (np.ones((2, 4, 5)), r"x must have shape"),
    (np.ones((3, 4, 3)), r"x must have shape"),
])
def test_bad_input_shapes(bad, match):
    net = MLP((3, 4, 2), K=2, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=match):
        net(bad)


def test_bad_constructor_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="sizes"):
        MLP((3,), rng=rng)
    with pytest.raises(ValueError, match="hidden"):
        MLP((3, 2), hidden="sigmoid", rng=rng)
    with pytest.raises(ValueError, match="K must"):
        MLP((3, 2), K=0, rng=rng)
    with pytest.raises(TypeError, match="rng"):
        MLP((3, 2), rng=0)
    with pytest.raises(TypeError, match="x must be a float"):
        MLP((3, 2), rng=rng)(np.ones((2, 3), int))
    with pytest.raises(ValueError, match="pred"):
        mse(np.ones((2, 1)), np.ones((3, 1)))


def test_backward_selected_input_columns_equal_the_full_gradient():
    rng = np.random.default_rng(3)
    net = MLP((7, 5, 2), K=3, hidden="tanh", rng=rng)
    x = rng.standard_normal((3, 4, 7))
    y, cache = net.forward(x)
    dy = rng.standard_normal(y.shape)
    full = net.backward(cache, dy, param_grads=False)
    cols = np.array([[0, 6], [2, 3], [5, 1]])
    part = net.backward(cache, dy, param_grads=False, input_grad=cols)
    np.testing.assert_allclose(part, np.take_along_axis(full, cols[:, None, :], 2), rtol=1e-12)
    with pytest.raises(ValueError, match="input_grad"):
        net.backward(cache, dy, input_grad=np.array([[0, 7], [0, 1], [0, 1]]))
    with pytest.raises(ValueError, match="input_grad"):
        net.backward(cache, dy, input_grad=np.zeros((2, 2), int))
