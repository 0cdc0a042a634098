"""The diagonal Gaussian of Eq. (12): values against the textbook density, gradients against FD."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_np.ml.distributions import (LOG_STD_MAX, LOG_STD_MIN, clamp_log_std,
                                           gaussian_entropy, gaussian_log_prob,
                                           gaussian_log_prob_grads)
from formation_np.ml.gradcheck import numerical_grad, rel_error


@given(st.integers(1, 4), st.integers(1, 3), st.integers(0, 2**31), st.floats(-2.0, 1.0))
def test_log_prob_value_and_gradients(B, A, seed, ls_shift):
    rng = np.random.default_rng(seed)
    mean = rng.standard_normal((B, A))
    log_std = rng.uniform(-1, 1, (B, A)) + ls_shift
    a = mean + np.exp(log_std) * rng.uniform(-4, 4, (B, A))   # keeps the density above underflow
    lp = gaussian_log_prob(a, mean, log_std)
    std = np.exp(log_std)
    ref = np.log(np.exp(-0.5 * ((a - mean) / std) ** 2) / (std * np.sqrt(2 * np.pi))).sum(-1)
    np.testing.assert_allclose(lp, ref, rtol=1e-10, atol=1e-10)
    dm, dls = gaussian_log_prob_grads(a, mean, log_std)
    f = lambda: float(gaussian_log_prob(a, mean, log_std).sum())
    assert rel_error(dm, numerical_grad(f, mean)) < 1e-6
    assert rel_error(dls, numerical_grad(f, log_std)) < 1e-6


@given(st.integers(1, 4), st.integers(1, 3), st.integers(0, 2**31))
def test_entropy_value_and_gradient(B, A, seed):
    log_std = np.random.default_rng(seed).uniform(-3, 1, (B, A))
    h = gaussian_entropy(log_std)
    np.testing.assert_allclose(h, (0.5 * np.log(2 * np.pi * np.e * np.exp(2 * log_std))).sum(-1))
    g = numerical_grad(lambda: float(gaussian_entropy(log_std).sum()), log_std)
    assert rel_error(np.ones_like(log_std), g) < 1e-6


def test_entropy_matches_monte_carlo():
    rng = np.random.default_rng(0)
    mean, log_std = np.array([0.3, -0.2]), np.array([-0.5, 0.4])
    a = mean + np.exp(log_std) * rng.standard_normal((200_000, 2))
    mc = -gaussian_log_prob(a, np.broadcast_to(mean, a.shape), np.broadcast_to(log_std, a.shape)).mean()
    assert mc == pytest.approx(gaussian_entropy(log_std), abs=0.01)


def test_clamp_log_std_range_and_mask():
    raw = np.array([-9.0, -1.0, 0.0, 5.0])
    ls, mask = clamp_log_std(raw)
    np.testing.assert_array_equal(ls, [LOG_STD_MIN, -1.0, 0.0, LOG_STD_MAX])
    np.testing.assert_array_equal(mask, [False, True, True, False])
    with pytest.raises(ValueError, match="lo < hi"):
        clamp_log_std(raw, 1.0, 0.0)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="one shape"):
        gaussian_log_prob(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 3)))
