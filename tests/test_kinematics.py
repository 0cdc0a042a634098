"""The robot models against their defining equations: Eq. (1), (14), the linearisation, (17), (18)."""
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from formation_np.world.kinematics import (clip_speed, commands_from_velocity,
                                           double_integrator_step, linearising_map,
                                           off_axle_jacobian, off_axle_point, unicycle_step,
                                           wrap_angle)

angles = st.floats(-10.0, 10.0)
vel = st.tuples(st.floats(-3, 3), st.floats(-3, 3))
D = 0.15


@given(angles, st.floats(0.01, 2.0))
def test_linearising_map_inverts_jacobian_and_det(theta, d):
    M, J = linearising_map(np.array(theta), d), off_axle_jacobian(np.array(theta), d)
    np.testing.assert_allclose(M @ J, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(J @ M, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(M), 1.0 / d, rtol=1e-12)


@given(angles, vel)
def test_off_axle_point_moves_with_commanded_velocity_exactly(theta, q):
    """Continuous map: d/dt p(r, theta) along (v, w) = M q, by the chain rule, equals q."""
    theta, q = np.array(theta), np.array(q)
    v, w = commands_from_velocity(theta, q, D)
    np.testing.assert_allclose(linearising_map(theta, D) @ q, [v, w], atol=1e-12)
    # numerical time derivative of p along the unicycle field (14)
    r, h = np.zeros(2), 1e-6
    p = lambda t: off_axle_point(r + t * v * np.array([np.cos(theta), np.sin(theta)]), theta + t * w, D)
    np.testing.assert_allclose((p(h) - p(-h)) / (2 * h), q, atol=1e-6)


@given(angles, vel, st.integers(0, 2**31))
def test_integrated_step_error_is_second_order(theta, q, seed):
    """Without limits, one integrated step follows q*dt up to O(dt^2): halving dt quarters the error
    (or it is already at round-off)."""
    q = clip_speed(np.array(q), 1.0)
    errs = []
    for dt in (0.2, 0.1):
        r = np.array([0.3, -0.2])
        p0 = off_axle_point(r, np.array(theta), D)
        r1, th1, _ = unicycle_step(r, np.array(theta), q, dt, D, np.inf, np.inf, substeps=1)
        errs.append(np.linalg.norm(off_axle_point(r1, th1, D) - p0 - q * dt))
    assert errs[0] <= 1e-9 or errs[1] <= errs[0] / 3.0
    # the point's velocity J(theta) [v, w] turns with theta at |w| <= |q| / d: error <= |q| |w| dt^2 / 2
    speed = np.linalg.norm(q)
    assert errs[0] <= 0.5 * speed * (speed / D) * 0.2 ** 2 * (1 + 1e-6) + 1e-12


@given(st.lists(st.tuples(angles, st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), min_size=1, max_size=6),
       st.integers(1, 8))
def test_limits_17_18_hold_for_every_command(rows, substeps):
    theta = np.array([r[0] for r in rows])
    q = np.array([[r[1], r[2]] for r in rows])
    dt, v_max, w_max = 0.2, 1.0, 1.0
    r0 = np.zeros((len(rows), 2))
    r1, th1, (v, w) = unicycle_step(r0, theta, q, dt, D, v_max, w_max, substeps)
    assert np.all(np.abs(v) <= v_max) and np.all(np.abs(w) <= w_max)
    assert np.all(np.abs(wrap_angle(th1 - theta)) <= dt * w_max + 1e-12)          # (18)
    assert np.all(np.linalg.norm(r1 - r0, axis=1) <= dt * v_max + 1e-12)           # (17)


@given(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), st.floats(0.1, 5.0))
def test_clip_speed_and_double_integrator(a, v_max):
    p, q = np.zeros(2), np.zeros(2)
    p1, q1 = double_integrator_step(p, q, np.array(a), 0.2, v_max)
    assert np.linalg.norm(q1) <= v_max * (1 + 1e-12)
    np.testing.assert_allclose(p1, q1 * 0.2)       # semi-implicit: position uses the new velocity


def test_double_integrator_exact_on_hand_worked_numbers():
    p, q = double_integrator_step(np.array([1.0, 2.0]), np.array([0.1, 0.0]), np.array([1.0, -0.5]), 0.2, 1.0)
    np.testing.assert_allclose(q, [0.3, -0.1])
    np.testing.assert_allclose(p, [1.06, 1.98])


def test_wrap_angle_range():
    x = np.array([-7.0, -np.pi, 0.0, np.pi, 7.0])
    w = wrap_angle(x)
    assert np.all((w >= -np.pi) & (w < np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(x), atol=1e-12)
