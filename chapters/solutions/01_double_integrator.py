"""Solutions of chapter 01's exercises (run: python chapters/solutions/01_double_integrator.py)."""
import numpy as np

from formation_np.book.exercises import check, pd_alone


def exercise_1(dt=0.2):
    """Explicit Euler on the spring a = -p: [p, q] <- A [p, q] with A = [[1, dt], [-dt, 1]].
    A^T A = (1 + dt^2) I, so |[p, q]|^2, twice the energy, grows by 1 + dt^2 every step, from
    any state. At dt = 0.2 s: 1.04 a step, 1.04^300 = 1.3e5 after 60 s."""
    A = np.array([[1.0, dt], [-dt, 1.0]])
    factor = float(np.linalg.eigvalsh(A.T @ A)[0])            # both eigenvalues are 1 + dt^2
    assert np.allclose(A.T @ A, (1 + dt * dt) * np.eye(2))
    return factor


def exercise_2():
    """Fastest settling (within 0.1 m, staying) without overshoot for robot 4 alone.

    Search a grid of gains. The speed limit (17) makes most of the way a cruise at 1 m/s
    whatever the gains, so the gains only shape the start and the braking: a large kp brakes
    late and hard (up to a_max), and kd must grow with it to stop overshoot (the linear part's
    critical damping is kd = 2 sqrt(kp); with the speed and acceleration limits the best
    ratio is lower). The chapter's kp = 1, kd = 1.6 takes 6.4 s; about 5.2 s is possible."""
    kp, kd = np.meshgrid(np.linspace(0.25, 6.0, 47), np.linspace(0.25, 6.0, 47))
    settle, over = pd_alone(kp, kd)
    score = np.where(over < 0.02, settle, np.inf)
    k = np.unravel_index(np.argmin(score), score.shape)
    return float(kp[k]), float(kd[k])


def exercise_3():
    """Each situation needs the map that ignores exactly the motions it allows:
    a flock that drifts and turns as a whole, translation and rotation: distance-based (5);
    robots that must stand on marked spots of the map, nothing: position-based (3);
    a convoy that may move anywhere but keeps its compass orientation, translation only:
    displacement-based (4) (its s_j - s_i are measured along the global axes, so they turn
    with the group, which is what the convoy must not do)."""
    return 5, 3, 4


if __name__ == "__main__":
    check("01.1", exercise_1())
    check("01.2", exercise_2())
    check("01.3", exercise_3())
