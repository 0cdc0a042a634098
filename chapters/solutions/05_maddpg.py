"""Solutions of chapter 05's exercises (run: python chapters/solutions/05_maddpg.py)."""
import numpy as np

from formation_np.learners import plain
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG
from formation_np.ml.replay import Batch

# 1. A constant target approximator: agent 0's model of agent 2 is approximator k = 1.
N, O, A, S = 4, 6, 2, 3
rng = np.random.default_rng(0)
agent = MADDPG(N, O, A, preset("smoke").replace(dtype="float64"), rng)
k, m = 1, np.array([0.3, -0.7])
assert agent.others[0][1] == 2
t = agent.targets["approx"]
t.weights[-1][k][...] = 0.0
t.biases[-1][k, 0, :A] = m                                   # mean columns: tanh(m) whatever o'_2
b = Batch(rng.standard_normal((S, N, O)), rng.uniform(-1, 1, (S, N, A)), rng.standard_normal((S, N)),
          rng.standard_normal((S, N, O)), np.array([[0.0] * N, [1.0] * N, [0.0] * N]))
ref = plain.Agents.from_fast(agent)
ref.approx_t[0][2] = plain.from_stack(t, k)                  # the constant one, as a plain Net
o2 = b.next_obs
acts = [np.tanh(plain.forward(ref.actor_t[0], o2[:, 0])[0])]
acts += [np.tanh(plain.forward(ref.approx_t[0][j], o2[:, j])[0][:, :A]) for j in (1, 2, 3)]
assert np.allclose(acts[2], np.tanh(m))                      # a'_2 = tanh(m) for every sample
q2 = plain.forward(ref.critic_t[0], plain.critic_input(agent.config, 0, o2, acts))[0][:, 0]
c, g = agent.config.reward_scale, agent.config.gamma
d, r = b.done[:, 0], b.rew[:, 0]
y = c * r + g * (1 - d) * q2 + d * g / (1 - g) * c * r       # the target as implemented
np.testing.assert_allclose(agent.critic_target(b.next_obs, b.rew, b.done)[0, :, 0], y, atol=1e-12)
print("exercise 1: y_0 by hand =", np.round(y, 6), "= MADDPG.critic_target")

# 2. At gamma = 0.001 the bootstrap term is ~0.1 % of y: which actions enter Q' hardly matters.
share = np.abs(g * q2) / np.abs(y)
print(f"exercise 2: |gamma Q'| / |y| = {share.max():.1e} at most, on these samples")
assert share.max() < 0.01

# 3. If the actor's step also moved the critic along -Q, the critic would learn to report a
#    large Q whatever the action (raise its output bias), not to be right: the actor's gradient
#    dQ/da would carry no information. Shown: the gradient of -mean Q w.r.t. critic 0's output
#    bias is -1 whatever the data, so that step only inflates Q.
x = plain.critic_input(agent.config, 0, b.obs, [b.act[:, j] for j in range(N)])
q, cache = plain.forward(ref.critic[0], x)
dW, db, _ = plain.backward(ref.critic[0], cache, np.full_like(q, -1.0 / S))
assert np.isclose(db[-1][0], -1.0)
print("exercise 3: d(-mean Q)/d(output bias) =", db[-1][0], "-> the critic would just inflate Q")
