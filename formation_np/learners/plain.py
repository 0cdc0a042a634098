"""The plain reference: what the chapters teach, one network at a time, with no speed tricks.

Everything here is written to be read against the equations; nothing here trains (the fast,
stacked code of :mod:`formation_np.ml.nn`, :mod:`formation_np.ml.optim` and :mod:`formation_np.learners.maddpg`
does). ``tests/test_plain.py`` runs this module and :class:`formation_np.learners.maddpg.MADDPG` from the
same parameters on the same batches and requires the same numbers to 1e-10 (float64), so
reading this code is reading what the fast code computes.

* :class:`Net`, :func:`forward`, :func:`backward`: one multi-layer perceptron and the four
  equations of back-propagation.
* :class:`Adam`: Algorithm 1 of Kingma & Ba (2015), line by line.
* :func:`update`: one MADDPG-with-policy-estimation update, Eqs. (10)-(13), a Python loop over
  the agents.

Shapes: S batch, N agents, O observation, A action.
"""
from __future__ import annotations

import math

import numpy as np

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0          # the approximators' clamped log-std (distributions)


# ---- one network ------------------------------------------------------------------------------
class Net:
    """One MLP: layer l computes z_l = h_{l-1} W_l + b_l and h_l = act_l(z_l); ReLU hidden
    layers, an identity output layer. ``W[l]`` is (in, out), ``b[l]`` is (out,)."""

    def __init__(self, W: list, b: list):
        self.W = [np.array(w, dtype=float) for w in W]
        self.b = [np.array(v, dtype=float) for v in b]

    def copy(self) -> "Net":
        return Net(self.W, self.b)

    def params(self) -> list:
        """Every parameter array, in the order W_1, b_1, W_2, b_2, ..."""
        return [p for wb in zip(self.W, self.b) for p in wb]


def from_stack(mlp, k: int) -> Net:
    """Network k of a stacked :class:`formation_np.ml.nn.MLP` as a plain Net (a copy)."""
    return Net([W[k] for W in mlp.weights], [b[k, 0] for b in mlp.biases])


def relu(z):
    return np.maximum(z, 0.0)


def forward(net: Net, x: np.ndarray):
    """x (S, in) -> y (S, out), and the cache (h_0 = x, z_1, h_1, ..., z_L, h_L = y) for backward."""
    h, cache = x, [x]
    L = len(net.W)
    for l in range(L):
        z = h @ net.W[l] + net.b[l]
        h = z if l == L - 1 else relu(z)
        cache += [z, h]
    return h, cache


def backward(net: Net, cache: list, dy: np.ndarray):
    """The four equations of back-propagation, dy = dLoss/dy (S, out):

        (BP1) delta_L = dLoss/dy * act_L'(z_L)                (act_L = identity: delta_L = dy)
        (BP2) delta_l = (delta_{l+1} W_{l+1}^T) * relu'(z_l)
        (BP3) dLoss/db_l = sum over the batch of delta_l
        (BP4) dLoss/dW_l = h_{l-1}^T delta_l

    Returns (dW list, db list, dLoss/dx (S, in))."""
    L = len(net.W)
    dW, db = [None] * L, [None] * L
    delta = dy                                                  # (BP1), identity output layer
    for l in range(L - 1, -1, -1):
        h_prev = cache[2 * l]                                   # h_{l-1}, the layer's input
        dW[l] = h_prev.T @ delta                                # (BP4)
        db[l] = delta.sum(axis=0)                               # (BP3)
        dh_prev = delta @ net.W[l].T
        if l > 0:
            z_prev = cache[2 * l - 1]
            delta = dh_prev * (z_prev > 0)                      # (BP2)
    return dW, db, dh_prev


def clip_by_norm(grads: list, max_norm: float) -> list:
    """Scale one network's gradients so that their joint Euclidean norm is at most max_norm."""
    norm = math.sqrt(sum(float((g * g).sum()) for g in grads))
    if norm > max_norm:
        grads = [g * (max_norm / norm) for g in grads]
    return grads


# ---- Adam ----------------------------------------------------------------------------------
class Adam:
    """Adam, Algorithm 1 of Kingma & Ba (2015), for the parameters of one network."""

    def __init__(self, net: Net, lr: float, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8):
        self.net, self.lr, self.b1, self.b2, self.eps = net, lr, b1, b2, eps
        self.m = [np.zeros_like(p) for p in net.params()]      # 1st moment vector m_0 = 0
        self.v = [np.zeros_like(p) for p in net.params()]      # 2nd moment vector v_0 = 0
        self.t = 0

    def step(self, grads: list) -> None:
        self.t += 1
        b1, b2, t = self.b1, self.b2, self.t
        for k, (theta, g) in enumerate(zip(self.net.params(), grads)):
            self.m[k] = b1 * self.m[k] + (1 - b1) * g            # biased first moment
            self.v[k] = b2 * self.v[k] + (1 - b2) * g * g        # biased second raw moment
            m_hat = self.m[k] / (1 - b1 ** t)                    # bias-corrected
            v_hat = self.v[k] / (1 - b2 ** t)
            theta -= self.lr * m_hat / (np.sqrt(v_hat) + self.eps)   # in place: net's arrays


def soft_update(target: Net, net: Net, tau: float) -> None:
    """theta' <- tau theta + (1 - tau) theta', written theta' + tau (theta - theta')."""
    for p_target, p in zip(target.params(), net.params()):
        p_target += tau * (p - p_target)


# ---- one MADDPG update, Eqs. (10)-(13) -------------------------------------------------------
class Agents:
    """The networks of N agents, each a list: ``actor[i]``, ``critic[i]``, and ``approx[i][j]``
    for j != i (agent i's model of agent j's policy); targets ``*_t`` and one Adam per network.
    ``cfg`` is a :class:`formation_np.config.TrainConfig`."""

    def __init__(self, actor: list, critic: list, approx: list, cfg):
        self.cfg, self.N = cfg, len(actor)
        self.actor, self.critic, self.approx = actor, critic, approx
        self.actor_t = [n.copy() for n in actor]
        self.critic_t = [n.copy() for n in critic]
        self.approx_t = [{j: n.copy() for j, n in row.items()} for row in approx]
        self.actor_opt = [Adam(n, cfg.actor_lr) for n in actor]
        self.critic_opt = [Adam(n, cfg.critic_lr) for n in critic]
        self.approx_opt = [{j: Adam(n, cfg.approx_lr) for j, n in row.items()} for row in approx]

    @classmethod
    def from_fast(cls, fast) -> "Agents":
        """The same networks as a fresh :class:`formation_np.learners.maddpg.MADDPG` ``fast`` (its live
        networks; targets start equal to them, as the fast learner's do). Approximator
        k = i (N - 1) + m of the stack is agent i's model of agent ``fast.others[i][m]``."""
        N = fast.N
        approx = [{int(j): from_stack(fast.approx, i * (N - 1) + m)
                   for m, j in enumerate(fast.others[i])} for i in range(N)]
        return cls([from_stack(fast.actors, i) for i in range(N)],
                   [from_stack(fast.critics, i) for i in range(N)], approx, fast.config)


def critic_input(cfg, i: int, obs: np.ndarray, acts: list) -> np.ndarray:
    """Critic i's input: [o_1 .. o_N, a_1 .. a_N] (S, N (O + A)), or [o_i, a_i] with
    ``critic_input="own"``. obs (S, N, O); acts a list of N actions (S, A)."""
    if cfg.critic_input == "own":
        return np.concatenate([obs[:, i], acts[i]], axis=1)
    return np.concatenate([obs[:, j] for j in range(len(acts))] + acts, axis=1)


def step(net: Net, opt: Adam, dW: list, db: list, max_norm: float) -> None:
    """Clip the network's gradient to max_norm, then one Adam step."""
    grads = [g for pair in zip(dW, db) for g in pair]            # the order of Net.params()
    opt.step(clip_by_norm(grads, max_norm))


def update(ag: Agents, obs, act, rew, next_obs, done) -> None:
    """One update of every agent on a minibatch: obs, next_obs (S, N, O), act (S, N, A),
    rew, done (S, N). The same steps, in the same order, as MADDPG.update."""
    cfg, N = ag.cfg, ag.N
    S, A = act.shape[0], act.shape[2]
    lam, c, gamma = cfg.entropy_weight, cfg.reward_scale, cfg.gamma

    # 1. Policy approximators, Eq. (12): agent i fits N(tanh(m), exp(ls)^2) to j's replayed action
    #    by minimising L = -(1/S) sum_s [log mu^_i^j(a_j | o_j) + lam H(mu^_i^j)]
    if cfg.policy_estimation:
        for i in range(N):
            for j in ag.approx[i]:
                net = ag.approx[i][j]
                out, cache = forward(net, obs[:, j])                      # (S, 2A)
                mean = np.tanh(out[:, :A])
                raw = out[:, A:]
                log_std = np.clip(raw, LOG_STD_MIN, LOG_STD_MAX)
                std = np.exp(log_std)
                z = (act[:, j] - mean) / std
                # d/dmean log N = z / std; d/dlog_std log N = z^2 - 1; d/dlog_std H = 1
                dmean = -(z / std) / S
                dls = -(z * z - 1.0 + lam) / S * (raw == log_std)           # the clamp's gradient
                dout = np.concatenate([dmean * (1.0 - mean * mean), dls], axis=1)
                dW, db, _ = backward(net, cache, dout)
                step(net, ag.approx_opt[i][j], dW, db, cfg.grad_clip)

    # 2. Critic targets, Eq. (13) as implemented:
    #    y_i = c r_i + gamma (1 - d_i) Q'_i(s', a'_1 .. a'_N) + d_i gamma / (1 - gamma) c r_i
    #    a'_i = tanh(mu'_i(o'_i)); a'_j = tanh(m'), the mean of the Gaussian of agent i's *target
    #    approximator* of j (m' its first A outputs; j's own target actor without policy
    #    estimation); the last term (absorbing_collision)
    #    makes a collision's target c r_i / (1 - gamma), as if it lasted for ever
    y = []
    for i in range(N):
        a_next = []
        for j in range(N):
            if j == i or not cfg.policy_estimation or cfg.critic_input == "own":
                a_next.append(np.tanh(forward(ag.actor_t[j], next_obs[:, j])[0]))
            else:
                a_next.append(np.tanh(forward(ag.approx_t[i][j], next_obs[:, j])[0][:, :A]))
        q_next = forward(ag.critic_t[i], critic_input(cfg, i, next_obs, a_next))[0][:, 0]
        r, d = c * rew[:, i], done[:, i]
        y_i = r + gamma * (1.0 - d) * q_next
        if cfg.absorbing_collision:
            y_i = y_i + d * gamma / (1.0 - gamma) * r
        y.append(y_i)

    # 3. Critics, Eq. (11): minimise (1/S) sum_s (Q_i(s, a) - y_i)^2 on the replayed actions
    replayed = [act[:, j] for j in range(N)]
    for i in range(N):
        q, cache = forward(ag.critic[i], critic_input(cfg, i, obs, replayed))
        dq = 2.0 * (q - y[i][:, None]) / S
        dW, db, _ = backward(ag.critic[i], cache, dq)
        step(ag.critic[i], ag.critic_opt[i], dW, db, cfg.grad_clip)

    # 4. Actors, Eq. (10), as a loss on the pre-tanh output u_i = mu_i(o_i), a_i = tanh(u_i):
    #    L_i = -(1/S) sum_s Q_i(s, a_1 .. a_i .. a_N) + action_reg (1/(S A)) sum u_i^2,
    #    the others' actions from the replay, critic i just updated and held fixed
    for i in range(N):
        u, cache_a = forward(ag.actor[i], obs[:, i])                     # (S, A)
        a_i = np.tanh(u)
        acts = list(replayed)
        acts[i] = a_i
        x = critic_input(cfg, i, obs, acts)
        q, cache_q = forward(ag.critic[i], x)
        _, _, dx = backward(ag.critic[i], cache_q, np.full_like(q, -1.0 / S))
        col = N * obs.shape[2] + i * A if cfg.critic_input == "joint" else obs.shape[2]
        da = dx[:, col:col + A]                                          # dL/da_i
        du = da * (1.0 - a_i * a_i) + 2.0 * cfg.action_reg / (S * A) * u
        dW, db, _ = backward(ag.actor[i], cache_a, du)
        step(ag.actor[i], ag.actor_opt[i], dW, db, cfg.grad_clip)

    # 5. Soft target updates of every actor, critic and approximator
    tau = cfg.tau
    for i in range(N):
        soft_update(ag.actor_t[i], ag.actor[i], tau)
        soft_update(ag.critic_t[i], ag.critic[i], tau)
        for j in ag.approx[i]:
            soft_update(ag.approx_t[i][j], ag.approx[i][j], tau)
