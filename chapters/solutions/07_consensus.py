"""Solutions of chapter 07's exercises (run: python chapters/solutions/07_consensus.py)."""
import numpy as np

from formation_np.world.consensus import Consensus
from formation_np.book.exercises import check, steady_lag, switching_halves_error


def exercise_1(eps=0.25):
    """L + G of the 4-ring (1-2, 2-3, 3-4, 4-1) with robot 1 pinned:

        [[ 3, -1,  0, -1],
         [-1,  2, -1,  0],
         [ 0, -1,  2, -1],
         [-1,  0, -1,  2]]

    The vector (0, 1, 0, -1) is an eigenvector with eigenvalue 2 (robots 2 and 4 opposite,
    robot 1 and 3 still). The symmetric subspace (a, b, c, b) gives the 3x3 problem
    [[3, -2, 0], [-1, 2, -1], [0, -2, 2]], whose characteristic polynomial is
    l^3 - 7 l^2 + 12 l - 2 = 0: l = 0.186, 2.471, 4.343. The slowest mode is the smallest,
    0.186: every estimate shifted the same way, robot 3 (farthest from the leader) most, and it
    shrinks by |1 - eps 0.186| = 0.953 a step at eps = 0.25 (the chapter's `rate`)."""
    M = np.array([[3, -1, 0, -1], [-1, 2, -1, 0], [0, -1, 2, -1], [-1, 0, -1, 2]], float)
    lam = np.sort(np.append(np.roots([1, -7, 12, -2]).real, 2.0))
    assert np.allclose(lam, np.linalg.eigvalsh(M))
    return lam, float(np.max(np.abs(1 - eps * lam)))


def exercise_2():
    """Without feedforward the estimates lag a moving reference by a constant amount. At steady
    state the estimates' error s~ = s^r_i - s^r satisfies s~ = (I - eps(L + G)) s~ - v dt 1, i.e.
    e = -(eps (L + G))^-1 v dt 1. At 0.2 m/s, dt = 0.2 s, eps = 0.25: lags of 0.64 m (the leader
    too: it is only pulled towards the reference by one gain), 0.88, 0.96 and 0.88 m, more than
    the 0.6 m safe distance. With feedforward (the default) they are zero."""
    lam_inv = np.linalg.inv(0.25 * np.array([[3, -1, 0, -1], [-1, 2, -1, 0], [0, -1, 2, -1], [-1, 0, -1, 2]], float))
    predicted = -lam_inv @ np.full(4, 0.2 * 0.2)
    lags = steady_lag()
    assert np.allclose(lags, predicted, atol=1e-6)
    return lags


def exercise_3(eps=0.25):
    """Each half alone leaves robots 3 and 4 (or 2 and 3) unreached by the leader, but the two
    halves together form the ring: the error map of one period, W_b W_a with
    W = I - eps (L_half + G), contracts. Its spectral radius is 0.925 per two steps (0.962 a
    step), against 0.953^2 = 0.909 for the fixed ring: it converges, a little slower.
    Returns ((converges, factor per period), distance to the reference after 400 steps)."""
    def W(pairs):
        A = np.zeros((4, 4))
        for i, j in pairs:
            A[i, j] = A[j, i] = 1.0
        return np.eye(4) - eps * (np.diag(A.sum(1)) - A + np.diag([1.0, 0, 0, 0]))
    factor = float(np.max(np.abs(np.linalg.eigvals(W([(1, 2), (3, 0)]) @ W([(0, 1), (2, 3)])))))
    err = switching_halves_error()
    assert (err < 1e-6) == (factor < 1)
    return (factor < 1, factor), err


if __name__ == "__main__":
    lam, rho = exercise_1()
    check("07.1", lam)
    print("slowest rate", rho)
    check("07.2", exercise_2())
    check("07.3", exercise_3()[0])
    print("fixed ring, two steps:", Consensus.build(4, "ring", leaders=[0], eps=0.25).rate ** 2)
