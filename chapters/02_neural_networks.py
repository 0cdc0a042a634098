# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 02 · Neural networks and backpropagation by hand, with the gradient check
#
# Every network in the paper — actors, critics, policy approximators — is a multi-layer
# perceptron. A layer maps $h_{l-1}$ to
#
# $$z_l = h_{l-1} W_l + b_l, \qquad h_l = \sigma(z_l),$$
#
# and backpropagation applies the chain rule from the loss backwards, the four equations
# (BP1)-(BP4), with $\delta_l = \partial L / \partial z_l$:
#
# $$\text{(BP1)}\ \delta_L = \frac{\partial L}{\partial h_L} \odot \sigma_L'(z_L), \qquad
# \text{(BP2)}\ \delta_l = (\delta_{l+1} W_{l+1}^\top) \odot \sigma'(z_l),$$
# $$\text{(BP3)}\ \frac{\partial L}{\partial b_l} = \textstyle\sum_B \delta_l, \qquad
# \text{(BP4)}\ \frac{\partial L}{\partial W_l} = h_{l-1}^\top \delta_l, \qquad
# \frac{\partial L}{\partial x} = \delta_1 W_1^\top .$$
#
# The last one, the gradient with respect to the *input*, is what MADDPG's actor update needs:
# $\partial Q / \partial a$ flows through the critic into the actor (chapter 05).
# Here is the whole forward and backward pass, from the plain reference `formation_np.learners.plain`
# (one network, ReLU hidden layers, an identity output: what every network here uses). The
# fast, stacked `formation_np.ml.nn.MLP` that trains computes the same numbers
# (`tests/test_plain.py`); chapter 11 shows how it is made fast.

# %%
import numpy as np

from formation_np.book import chapter as book
from formation_np.learners import plain
from formation_np.ml.gradcheck import numerical_grad, rel_error
from formation_np.ml.nn import MLP

book.show(plain.forward)
book.show(plain.backward)

# %% [markdown]
# ## Stacks: K networks in one matmul
# MADDPG here has 4 actors, 4 critics and 12 approximators of identical shape. One `MLP` holds
# a stack of K of them: weights $(K, \text{in}, \text{out})$, inputs $(K, B, \text{in})$, one
# batched matmul per layer. Network $k$ only ever touches row $k$. The actors output the
# *pre-tanh* value $u = \mu(o)$ (an identity output layer); the action is $a = \tanh(u)$,
# applied by the learner, so that $u$ itself can be penalised (chapter 05).

# %%
rng = np.random.default_rng(0)
actors = MLP((16, 64, 64, 2), K=4, output="identity", rng=rng)
print("weights of layer 1:", actors.weights[0].shape, "| all parameters:", actors.params.shape)
obs = rng.standard_normal((4, 32, 16))
u = actors(obs)
print("pre-tanh outputs u:", u.shape, "| actions tanh(u) in", (-1, 1))
lone = plain.from_stack(actors, 2)                  # network 2 of the stack, as a plain Net
assert np.allclose(plain.forward(lone, obs[2])[0], u[2])

# %% [markdown]
# ## The bias trick
# Each layer's bias is stored as one more row under its weights, so `net.layers[l]` is the
# matrix $[W_l; b_l]$ of shape $(K, \text{in} + 1, \text{out})$, and every activation that feeds
# a layer carries a trailing column of ones. Then one product does both jobs,
#
# $$[h, 1] \begin{bmatrix} W \\ b \end{bmatrix} = h W + b, \qquad
# [h, 1]^\top \delta = \begin{bmatrix} h^\top \delta \\ \textstyle\sum_B \delta \end{bmatrix}
# = \begin{bmatrix} \partial L / \partial W \\ \partial L / \partial b \end{bmatrix},$$
#
# and no separate pass over the activations adds the bias or sums its gradient (6 % of an
# update, measured in `benchmarks/README.md`). That is why the cache entries of `forward` are
# one column wider than the layers' widths.

# %%
h = rng.standard_normal((4, 32, 16))
with_ones = np.concatenate([h, np.ones((4, 32, 1))], axis=2)
print("[W; b]:", actors.layers[0].shape, "| cache[0]:", actors.forward(h)[1][0].shape)
assert np.allclose(with_ones @ actors.layers[0], h @ actors.weights[0] + actors.biases[0])

# %% [markdown]
# ## The gradient check
# Trust no hand-written gradient until it matches central finite differences in float64:
# $\partial f/\partial x_k \approx (f(x + h e_k) - f(x - h e_k)) / 2h$, error $O(h^2)$.

# %%
book.show(numerical_grad)

net = MLP((3, 5, 4, 2), K=2, hidden="tanh", output="identity", rng=rng, final_init=0.5)
x = rng.standard_normal((2, 6, 3))
w = rng.standard_normal((2, 6, 2))          # the loss sum(w * y) probes every output
y, cache = net.forward(x)
dx = net.backward(cache, w)
loss = lambda: float((w * net(x)).sum())
print(f"weights: rel. error {rel_error(net.grads, numerical_grad(loss, net.params)):.1e}")
print(f"inputs:  rel. error {rel_error(dx, numerical_grad(loss, x)):.1e}")
assert rel_error(net.grads, numerical_grad(loss, net.params)) < 1e-6

# %% [markdown]
# The test suite runs this check over hypothesis-drawn shapes and values for every layer,
# activation, loss and for the MADDPG losses themselves (`tests/test_nn.py`,
# `tests/test_maddpg.py`). ReLU has a kink at 0: where a pre-activation lies within $h$ of it,
# the finite difference straddles the kink and the check is meaningless, so those draws are
# skipped (`min_abs_preactivation`).
#
# ## A picture: fitting a curve with the hand-written network
# Plain gradient descent on $\sin(x)$, to see the pieces work together before chapter 03 brings Adam.

# %%
import matplotlib.pyplot as plt

from formation_np.ml.nn import mse

f = MLP((1, 32, 32, 1), rng=np.random.default_rng(1), final_init=0.1)
xs = np.linspace(-3, 3, 128)[:, None]
losses = []
for step in range(book.budget(3000, 300)):
    pred, cache = f.forward(xs)
    loss, dpred = mse(pred, np.sin(xs))
    f.backward(cache, dpred)
    f.params -= 0.05 * f.grads
    losses.append(loss)
fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
ax[0].semilogy(losses); ax[0].set_xlabel("step"); ax[0].set_ylabel("MSE")
ax[1].plot(xs, np.sin(xs), "k--", label="sin x"); ax[1].plot(xs, f(xs), label="MLP"); ax[1].legend()
fig.tight_layout()
print(book.save(fig, "02_fit.png"), f"final MSE {losses[-1]:.4f}")
assert losses[-1] < losses[0]

# %% [markdown]
# > **What the paper does not say.** Network sizes and initialisation. This project uses the
# > MADDPG default of two hidden layers of 64 ReLU units (`TrainConfig.hidden`) and DDPG's
# > initialisation: fan-in uniform for hidden layers, $U(\pm 3\cdot10^{-3})$ for the output
# > layer so initial actions and Q-values start near zero.
#
# ## Exercises
# Hints are below; worked solutions are in `chapters/solutions/02_neural_networks.py`, run by
# `tests/test_chapters.py` (run it yourself: `python chapters/solutions/02_neural_networks.py`).
# 1. Derive $\sigma'$ for tanh in terms of the output $h$ alone. Why can `nn.activation_grad`
#    work from the stored outputs instead of the pre-activations?
#    *Hint:* differentiate $\tanh z = \sinh z / \cosh z$; for ReLU, when is $h > 0$?
# 2. Break `plain.backward` (e.g. drop the ReLU mask in (BP2)) in a copy and watch the gradient
#    check fail. *Hint:* wrap your broken copy in a function and compare with `numerical_grad`.
# 3. Show that stacking is exact: the gradient of network 0 in a stack of 3 equals that of a
#    lone copy. *Hint:* `plain.from_stack(stack, 0)` gives the lone copy; give the other networks
#    a zero `dy`.
