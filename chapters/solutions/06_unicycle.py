"""Solutions of chapter 06's exercises (run: python chapters/solutions/06_unicycle.py)."""
import numpy as np

from formation_np.book.exercises import check, one_step_tracking_error, turn_time


def exercise_1():
    """det M = cos(t) cos(t)/d - sin(t) (-sin(t)/d) = (cos^2 + sin^2)/d = 1/d, whatever the
    heading. The singular values: M's rows, (cos t, sin t) and (-sin t, cos t)/d, are orthogonal
    with lengths 1 and 1/d, so M = diag(1, 1/d) R(t)^T with R a rotation: singular values 1 and
    1/d (product 1/d, the determinant). A request along the heading passes at gain 1 into v; a
    sideways one is amplified by 1/d into w. As d -> 0 that gain blows up: a sideways request
    needs an unbounded turn rate, and at d = 0 the axle centre cannot move sideways at all (M is
    not defined; J = M^-1 becomes singular, det J = d = 0)."""
    def sv(theta, d):
        return np.array([1.0, 1.0 / d])
    return sv


def exercise_2():
    """With one sub-step the heading is held for the whole step (at its midpoint value), so the
    off-axle point leaves the commanded straight line by a term of order dt^2 in one step:
    halving dt quarters the error. The fitted line log error = k log dt + log C has k = 1.97 and
    C = 2.2 m (error 9.2 cm at dt = 0.2 s, 1.5 mm at 0.025 s).
    tests/test_kinematics.py::test_integrated_step_error_is_second_order checks the same."""
    dts = np.array([0.2, 0.1, 0.05, 0.025])
    errs = np.array([one_step_tracking_error(h) for h in dts])
    k, log_c = np.polyfit(np.log(dts), np.log(errs), 1)
    return float(k), float(np.exp(log_c))


def exercise_3():
    """A robot facing +x, commanded q = (cos 170deg, sin 170deg): its heading error x = phi - theta
    obeys dx/dt = -w = -sin(x)/d, clipped at w_max = 1 rad/s. Two phases: at the limit while
    sin(x)/d > w_max, i.e. down to x_1 = asin(d w_max) = 0.151 rad, which takes
    (phi - x_1)/w_max = 2.82 s; then sin x ~ x, so x decays as exp(-t/d), and from 0.151 to
    0.01 rad takes d ln(0.151/0.01) = 0.41 s: about 3.22 s in all, 3.2 s in the simulation
    (the first step of 0.2 s that ends within 0.01 rad). phi / w_max = 2.97 s misses the slow
    tail; without the limits 1.2 s (at up to 6.7 rad/s). About a quarter of the 12 s episode is
    spent turning around.
    At exactly 180 deg, sin(phi - theta) = 0: the request is straight back, w = 0 and v = -1,
    an (unstable) equilibrium. Only float rounding (sin(pi) = 1.2e-16) starts the turn; it grows
    by e^(t/d) and takes about 9 s, so a robot commanded exactly backwards reverses for seconds."""
    return turn_time(np.deg2rad(170.0)), turn_time(np.deg2rad(170.0), limits=False), turn_time(np.pi)


if __name__ == "__main__":
    check("06.1", exercise_1())
    check("06.2", exercise_2())
    t170, t_free, t180 = exercise_3()
    check("06.3", t170)
    check("06.3", (np.deg2rad(170.0) - np.arcsin(0.15)) + 0.15 * np.log(np.arcsin(0.15) / 0.01))  # by hand
    print(f"without limits {t_free:.1f} s; at exactly 180 degrees {t180:.1f} s")
