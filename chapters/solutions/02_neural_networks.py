"""Solutions of chapter 02's exercises (run: python chapters/solutions/02_neural_networks.py)."""
import numpy as np

from formation_np.learners import plain
from formation_np.ml.gradcheck import numerical_grad, rel_error
from formation_np.ml.nn import MLP

rng = np.random.default_rng(0)

# 1. d tanh(z)/dz = 1 - tanh(z)^2 = 1 - h^2: a function of the output alone; relu'(z) = 1[z > 0]
#    = 1[h > 0]. So backward needs only the stored outputs h_l, not z_l.
z = rng.standard_normal(5)
num = (np.tanh(z + 1e-6) - np.tanh(z - 1e-6)) / 2e-6
assert np.allclose(num, 1 - np.tanh(z) ** 2, atol=1e-8)

# 2. a broken backward (no ReLU mask in BP2) fails the gradient check
net = plain.Net([rng.standard_normal((3, 6)), rng.standard_normal((6, 2))],
                [rng.standard_normal(6), rng.standard_normal(2)])
x, w = rng.standard_normal((4, 3)), rng.standard_normal((4, 2))


def broken_backward(net, cache, dy):
    delta = dy
    dW1 = cache[2].T @ delta
    delta = delta @ net.W[1].T                       # BP2 without "* (z_1 > 0)"
    return cache[0].T @ delta, dW1


W0 = net.W[0]
num = numerical_grad(lambda: float((plain.forward(net, x)[0] * w).sum()), W0)
good = plain.backward(net, plain.forward(net, x)[1], w)[0][0]
bad = broken_backward(net, plain.forward(net, x)[1], w)[0]
assert rel_error(good, num) < 1e-6 and rel_error(bad, num) > 1e-3
print(f"exercise 2: correct rel. error {rel_error(good, num):.1e}, broken {rel_error(bad, num):.1e}")

# 3. stacking is exact: network 0 of a stack of 3 has the gradient of its lone copy
stack = MLP((3, 5, 2), K=3, rng=rng, final_init=0.5)
xs, dy = rng.standard_normal((3, 4, 3)), rng.standard_normal((3, 4, 2))
stack.backward(stack.forward(xs)[1], dy)
lone = plain.from_stack(stack, 0)
dW, db, _ = plain.backward(lone, plain.forward(lone, xs[0])[1], dy[0])
assert np.allclose(stack.dweights[0][0], dW[0]) and np.allclose(stack.dbiases[1][0, 0], db[1])
print("exercise 3: network 0's gradient in the stack equals the lone network's")
