"""Solutions of chapter 03's exercises (run: python chapters/solutions/03_dqn_tools.py)."""
import numpy as np

from formation_np.learners import plain
from formation_np.ml.optim import Adam, soft_update
from formation_np.ml.replay import ReplayBuffer

rng = np.random.default_rng(0)

# 1. With M = m / (1 - b1), V = v / (1 - b2): M_t = b1 M + g, V_t = b2 V + g^2, and
#    m^ = (1 - b1) M / (1 - b1^t), sqrt(v^) = sqrt(V) sqrt((1 - b2) / (1 - b2^t)) = sqrt(V) / c,
#    so  lr m^ / (sqrt(v^) + eps) = lr (1 - b1) c / (1 - b1^t) * M / (sqrt(V) + eps c).
theta_fast = rng.standard_normal(7)
net = plain.Net([theta_fast[None, :].copy()], [np.zeros(1)])    # one parameter array of 7
fast, ref = Adam(theta_fast, lr=0.01), plain.Adam(net, lr=0.01)
for _ in range(50):
    g = rng.standard_normal(7) * rng.choice([1e-3, 1.0, 100.0])
    fast.step(g.copy())
    ref.step([g[None, :], np.zeros(1)])
assert np.allclose(theta_fast, net.W[0][0], rtol=0, atol=1e-12)
assert np.allclose(fast.m, ref.m[0][0], atol=1e-12) and np.allclose(fast.v, ref.v[0][0], atol=1e-12)
print("exercise 1: optim.Adam and Algorithm 1 agree over 50 steps")

# 2. sample() draws rng.integers(0, self.size, ...): only the filled rows, never the empty tail.
buf = ReplayBuffer(capacity=100, n_agents=1, obs_dim=1, act_dim=1, dtype=np.float64)
buf.add(np.ones((3, 1, 1)), np.zeros((3, 1, 1)), np.full((3, 1), 7.0), np.zeros((3, 1, 1)), np.zeros((3, 1)))
assert (buf.sample(1000, rng).rew == 7.0).all()
print("exercise 2: with 3 of 100 rows filled, every sample is one of the 3")

# 3. tau = 1: the target is the live network itself, so every update of theta moves the target
#    it is fitted to. In a table (one state, below) that is harmless: the hard copy even converges
#    faster than tau = 0.01, whose target lags ~1/tau updates. The trouble comes with function
#    approximation: a step on one state also moves Q at the next state s', so y moves with
#    every step and errors feed back through gamma Q(s') ("deadly triad"); the slow copy holds y
#    still for ~100 updates, making each regression well posed. Measured below: the table case.
def run(tau, lr=0.5, gamma=0.99, steps=2000):
    q, q_target = np.array([0.0]), np.array([0.0])
    for _ in range(steps):
        q += lr * (1.0 + gamma * q_target - q)
        soft_update(q_target, q, tau)
    return abs(q[0] - 1.0 / (1 - gamma))


hard, slow = run(1.0), run(0.01)
assert hard < slow
print(f"exercise 3 (a table): |Q - Q*| after 2000 steps: tau = 1 {hard:.3g}, tau = 0.01 {slow:.3g}")
