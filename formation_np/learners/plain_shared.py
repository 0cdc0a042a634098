"""The plain reference of the shared learner's update (formation_np.learners.parameter_sharing), slot by slot.

The networks, back-propagation and Adam are :mod:`formation_np.learners.plain`'s; this module writes
the five steps of one update of :class:`formation_np.learners.parameter_sharing.SharedMADDPG` with one Python loop
over the k neighbour slots where the fast code stacks them, and each equation on its own lines.
``tests/test_shared.py`` runs both from the same parameters on the same batches and requires
the same numbers to 1e-10 (float64).

Shapes: S robot-transitions, k neighbour slots, O observation, A action.
"""
from __future__ import annotations

import numpy as np

from formation_np.learners.plain import (LOG_STD_MAX, LOG_STD_MIN, Adam, Net, backward, forward,
                                         soft_update, step)
from formation_np.world.observation import error_capped, observation_slices


class SharedAgent:
    """The shared learner's three networks and their targets and optimisers: ``actor``,
    ``critic``, ``approx`` (plain :class:`formation_np.learners.plain.Net` each)."""

    def __init__(self, actor: Net, critic: Net, approx: Net, cfg, k: int):
        self.cfg, self.k = cfg, k
        self.actor, self.critic, self.approx = actor, critic, approx
        self.actor_t, self.critic_t, self.approx_t = actor.copy(), critic.copy(), approx.copy()
        self.actor_opt = Adam(actor, cfg.actor_lr)
        self.critic_opt = Adam(critic, cfg.critic_lr)
        self.approx_opt = Adam(approx, cfg.approx_lr)

    @classmethod
    def from_fast(cls, fast) -> "SharedAgent":
        """The same networks as a fresh :class:`formation_np.learners.parameter_sharing.SharedMADDPG`."""
        from formation_np.learners.plain import from_stack
        return cls(from_stack(fast.actors, 0), from_stack(fast.critics, 0),
                   from_stack(fast.approx, 0), fast.config, fast.k)


def critic_input(obs, act, nbr_obs, nbr_act, mask) -> np.ndarray:
    """[o_i, a_i, o_j1 b_1, a_j1 b_1, .., o_jk b_k, a_jk b_k, b_1 .. b_k] (S, D): the robot
    itself, then its neighbours nearest first (padded slots zero), then the mask bits b."""
    parts = [obs, act]
    for slot in range(nbr_obs.shape[1]):
        parts += [nbr_obs[:, slot] * mask[:, slot:slot + 1], nbr_act[:, slot] * mask[:, slot:slot + 1]]
    return np.concatenate(parts + [mask], axis=1)


def update(ag: SharedAgent, b) -> None:
    """One update on a :class:`formation_np.ml.replay.NeighbourBatch` ``b``: the steps of
    :meth:`formation_np.learners.parameter_sharing.SharedMADDPG.update`, in the same order."""
    cfg, k = ag.cfg, ag.k
    S, O = b.obs.shape
    A = b.act.shape[1]
    lam, c, gamma = cfg.entropy_weight, cfg.reward_scale, cfg.gamma
    e = cfg.env
    error = observation_slices(2, "nearest", e.robot, e.k_nearest, e.own_state, e.crowd_sectors)["error"]

    def view(obs):          # what the actor and the approximator see: the error capped (or whole)
        return error_capped(obs, error, cfg.actor_error_clip)

    # 1. The shared approximator, Eq. (12): N(tanh(m), exp(l)^2) (mean m, log-std l) fitted to
    #    every neighbour's replayed action from its observation, over the slots that hold a robot
    #    (n of them): L = -(1/n) sum_{rows, slots l} b_l [log mu^(a_jl | o_jl) + lam H(mu^)]
    if cfg.policy_estimation:
        n = max(float(b.nbr_mask.sum()), 1.0)
        grads = None
        for slot in range(k):
            w = b.nbr_mask[:, slot:slot + 1]                               # (S, 1)
            out, cache = forward(ag.approx, view(b.nbr_obs[:, slot]))
            mean = np.tanh(out[:, :A])
            raw = out[:, A:]
            log_std = np.clip(raw, LOG_STD_MIN, LOG_STD_MAX)
            std = np.exp(log_std)
            z = (b.nbr_act[:, slot] - mean) / std
            # d/dmean log N = z / std; d/dlog_std log N = z^2 - 1; d/dlog_std H = 1
            dmean = -(z / std) * w / n
            dls = -(z * z - 1.0 + lam) * w / n * (raw == log_std)
            dout = np.concatenate([dmean * (1.0 - mean * mean), dls], axis=1)
            dW, db, _ = backward(ag.approx, cache, dout)
            g = [x for pair in zip(dW, db) for x in pair]
            grads = g if grads is None else [a + x for a, x in zip(grads, g)]
        dW, db = grads[0::2], grads[1::2]
        step(ag.approx, ag.approx_opt, dW, db, cfg.grad_clip)

    # 2. Critic target, Eq. (13): y = c r + gamma (1 - delta) Q'(o', mu'(o'), {o'_j, a'_j}, b')
    #    + delta gamma / (1 - gamma) c r (delta: the transition ended in a collision); a'_j the
    #    mean of the target approximator on o'_j (the shared target actor itself without policy
    #    estimation), neighbours of the next step
    a_own = np.tanh(forward(ag.actor_t, view(b.next_obs))[0])
    a_nbr = np.empty((S, k, A))
    for slot in range(k):
        if cfg.policy_estimation:
            a_nbr[:, slot] = np.tanh(forward(ag.approx_t, view(b.next_nbr_obs[:, slot]))[0][:, :A])
        else:
            a_nbr[:, slot] = np.tanh(forward(ag.actor_t, view(b.next_nbr_obs[:, slot]))[0])
    x2 = critic_input(b.next_obs, a_own, b.next_nbr_obs, a_nbr, b.next_nbr_mask)
    q_next = forward(ag.critic_t, x2)[0][:, 0]
    r, delta = c * b.rew, b.done
    y = r + gamma * (1.0 - delta) * q_next
    if cfg.absorbing_collision:
        y = y + delta * gamma / (1.0 - gamma) * r

    # 3. Critic, Eq. (11): minimise (1/S) sum_rows (Q(o_i, a_i, {o_j, a_j}, b) - y)^2
    x = critic_input(b.obs, b.act, b.nbr_obs, b.nbr_act, b.nbr_mask)
    q, cache = forward(ag.critic, x)
    dW, db, _ = backward(ag.critic, cache, 2.0 * (q - y[:, None]) / S)
    step(ag.critic, ag.critic_opt, dW, db, cfg.grad_clip)

    # 4. Actor, Eq. (10): L = -(1/S) sum_rows Q(o_i, tanh(u_i), {o_j, a_j}, b) + rho (1/(S A)) sum u^2,
    #    u_i = mu(o_i), the neighbours' actions from the replay, the critic just updated held fixed
    u, cache_a = forward(ag.actor, view(b.obs))
    a_i = np.tanh(u)
    xq = critic_input(b.obs, a_i, b.nbr_obs, b.nbr_act, b.nbr_mask)
    qa, cache_q = forward(ag.critic, xq)
    _, _, dx = backward(ag.critic, cache_q, np.full_like(qa, -1.0 / S))
    da = dx[:, O:O + A]                                                  # dL/da_i, the own slot
    du = da * (1.0 - a_i * a_i) + 2.0 * cfg.action_reg / (S * A) * u
    dW, db, _ = backward(ag.actor, cache_a, du)
    step(ag.actor, ag.actor_opt, dW, db, cfg.grad_clip)

    # 5. Soft target updates
    for target, net in ((ag.actor_t, ag.actor), (ag.critic_t, ag.critic), (ag.approx_t, ag.approx)):
        soft_update(target, net, cfg.tau)
