"""MADDPG with policy estimation (Lowe et al. 2017, Sec. 4.2; the paper's Sec. III, Algorithm 1).

Every agent i has an actor mu_i(o_i), a centralised critic Q_i(s, a_1..a_N) with s the joint
observation, and for every other agent j an approximation mu^_i^j of j's policy. One update, on
a minibatch of S joint transitions shared by all agents:

1. **Approximators**, Eq. (12): a diagonal Gaussian N(tanh(m), exp(ls)^2) over j's replayed
   (noisy, squashed) action, fitted by L = -E[log mu^_i^j(a_j | o_j) + lambda H(mu^_i^j)].
2. **Critic target**, Eq. (13): y_i = r_i + gamma Q'_i(s', a'_1..a'_N), with a'_i = mu'_i(o'_i)
   (agent i's own target actor) and a'_j = the mean of agent i's *target approximator* of j.
   With ``policy_estimation=False`` a'_j = mu'_j(o'_j), the true target policies (plain MADDPG).
3. **Critic**, Eq. (11): minimise (Q_i(s, a) - y_i)^2.
4. **Actor**, Eq. (10): ascend Q_i(s, a_1, .., mu_i(o_i), .., a_N), the others' actions taken from
   the replay sample; dQ/da_i is back-propagated through the critic into the actor.
5. **Targets**: theta' <- tau theta + (1 - tau) theta' for actors, critics and approximators.

All N actors are one stacked :class:`~formation_np.ml.nn.MLP` (K = N), as are the N critics and
the N(N-1) approximators, so each step above is one batched forward/backward with no Python loop
over agents. Approximator k = i (N-1) + m belongs to agent i and models agent ``others[i][m]``.
Shapes: S batch, N agents, O observation, A action; critic input D = N (O + A), laid out as
[o_1 .. o_N, a_1 .. a_N].
"""
from __future__ import annotations

import numpy as np

from formation_np.ml.actor_critic import NETWORKS, ActorCritic, NonFiniteLossError  # noqa: F401
from formation_np.config import TrainConfig
from formation_np.ml.distributions import (clamp_log_std, gaussian_entropy,
                                           gaussian_log_prob_and_grads)
from formation_np.ml.nn import mse, ones_column_buffer
from formation_np.ml.replay import Batch


def network_sizes(n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig) -> dict:
    """The layer widths and stack size of the learner's three networks, the one place they are
    worked out: name -> (widths (in, *hidden, out), K). Actors (O, *H, A), K = N (their pre-tanh
    u); critics (D, *H, 1), K = N, with D = N (O + A) for joint critics [o_1 .. o_N, a_1 .. a_N]
    and O + A for ``critic_input="own"`` [o_i, a_i]; approximators (O, *H, 2 A) (mean and
    log-std of the Gaussian), K = N (N - 1)."""
    N, O, A, H = int(n_agents), int(obs_dim), int(act_dim), tuple(config.hidden)
    D = N * (O + A) if config.critic_input == "joint" else O + A
    return {"actors": ((O, *H, A), N), "critics": ((D, *H, 1), N),
            "approx": ((O, *H, 2 * A), N * (N - 1))}


class MADDPG(ActorCritic):
    """N agents learning together by MADDPG with policy estimation.

    Parameters
    ----------
    n_agents, obs_dim, act_dim : N, O, A
    config : the learner's settings (learning rates, gamma, tau, ...)
    rng : numpy.random.Generator for the initial weights
    """

    def __init__(self, n_agents: int, obs_dim: int, act_dim: int, config: TrainConfig,
                 rng: np.random.Generator):
        if n_agents < 2:
            raise ValueError(f"MADDPG needs n_agents >= 2, got {n_agents}")
        N, O, A = self.N, self.O, self.A = int(n_agents), int(obs_dim), int(act_dim)
        cfg = config
        # actors output the pre-tanh u (a = tanh(u) is applied in _actions, so u can be
        # penalised); critics, approximators and the optimisers: formation_np.ml.actor_critic
        self._build_networks(network_sizes(N, O, A, cfg), cfg, rng)
        # "joint": critic i reads [o_1 .. o_N, a_1 .. a_N]; "own" (independent DDPG): [o_i, a_i]
        self.joint = cfg.critic_input == "joint"
        others = np.array([[j for j in range(N) if j != i] for i in range(N)], int).reshape(N, N - 1)
        self.others = others
        self.modelled = others.reshape(-1)                       # (N(N-1),) agent each approx models
        # slot[i, j]: which row of [target actors (N) ; target approximators (N(N-1))] gives a'_j
        # in critic i's target, Eq. (13): its own target actor for j == i, else its approximation
        slot = np.empty((N, N), int)
        for i in range(N):
            slot[i, i] = i
            for m, j in enumerate(others[i]):
                slot[i, j] = N + i * (N - 1) + m if cfg.policy_estimation else j
        self.slot = slot
        # critic i's input columns that hold its own action a_i (for dQ_i/da_i, Eq. 10)
        self._agents = np.arange(N)
        if self.joint:
            self._own_action_cols = N * O + A * self._agents[:, None] + np.arange(A)
        else:
            self._own_action_cols = np.tile(O + np.arange(A), (N, 1))

    # ---- acting: act(obs (B, N, O), noise, rng) explores, policy(obs) is the deployed policy,
    # both (B, N, A) (formation_np.ml.actor_critic), through _actions ------------------------------
    def _actions(self, net, obs: np.ndarray) -> np.ndarray:
        """tanh(net(o_i)) for every agent: obs (B, N, O) -> (B, N, A)."""
        if obs.ndim != 3 or obs.shape[1:] != (self.N, self.O):
            raise ValueError(f"obs must have shape (B, {self.N}, {self.O}), got {obs.shape}")
        return np.tanh(net(obs.transpose(1, 0, 2).astype(net.dtype))).transpose(1, 0, 2)

    # ---- one update -----------------------------------------------------------------------
    def update(self, batch: Batch) -> dict:
        """One update of every agent on ``batch`` (steps 1-5 of the module docstring), composed
        of the public phases below.

        Returns a dict of floats: "approx" (Eq. 12 loss), "critic" (Eq. 11), "actor" (-Q plus
        the action penalty), "q" (mean Q of the replayed actions) and "approx_error" (mean
        |mu^_i^j(o_j) - mu_j(o_j)| over the batch: how well agent i knows agent j).
        The networks' ``grads`` arrays serve as scratch once their step is taken: after an
        update they hold no gradient. ``formation_np.learners.plain.update`` is the same update written
        plainly, one agent at a time; ``tests/test_plain.py`` checks that both agree.
        ``formation_np.learners.worker.ParallelMADDPG`` runs the same phases on two cores (what
        training uses), bit for bit the same.
        """
        xo, act, rew, xn, done = self.prepare(batch)
        out = {}
        if self.config.policy_estimation:                                 # 1. Eq. (12)
            out["approx"], mean = self.approx_gradient(xo, act)
            self.take_step("approx", out["approx"])
        a_next = self.target_actions(xn)                                  # 2. Eq. (13)
        m_next = self.target_means(xn) if self.needs_means else None
        y = self.target_values(xn, rew, done, a_next, m_next)
        out["critic"], out["q"] = self.critic_gradient(self.critic_forward(xo, act), y)   # 3. (11)
        self.take_step("critics", out["critic"])
        out["actor"], a_new = self.actor_gradient(xo, act, self.actor_forward(xo))        # 4. (10)
        self.take_step("actors", out["actor"])
        if self.config.policy_estimation:
            out["approx_error"] = self.approx_error(mean, a_new)
        self.soft_updates(NETWORKS)                                       # 5. targets
        self.updates += 1
        return out

    # ---- the update's phases --------------------------------------------------------------
    # They take the observations with their ones column, xo and xn (S, N, O + 1), as prepare()
    # gives them (the bias trick of formation_np.ml.nn: added once, read by every network).
    @property
    def needs_means(self) -> bool:
        """Whether the critic targets read the target approximators' means (Eq. 13): with
        policy estimation and joint critics."""
        return self.config.policy_estimation and self.joint

    def prepare(self, batch: Batch) -> tuple:
        """The minibatch checked and cast to the networks' dtype: (xo, act, rew, xn, done), the
        observations o and o' with their ones column (S, N, O + 1) (new arrays), act
        (S, N, A), rew and done (S, N)."""
        obs, act, rew, next_obs, done = self._as_batch(batch)
        return self._with_ones(obs), act, rew, self._with_ones(next_obs), done

    def approx_gradient(self, xo: np.ndarray, act: np.ndarray):
        """Step 1 without its Adam step: Eq. (12) summed over the N(N-1) approximators, the
        gradient left in ``approx.grads``. Returns (loss, the approximators' mean actions
        tanh(m) (N(N-1), A, S), for :meth:`approx_error`).

        Per approximator: L = -mean_S [log N(a_j; tanh(m), exp(ls)^2) + lambda H]."""
        A, lam = self.A, self.config.entropy_weight
        # np.take rather than obs[:, modelled]: the same gather, 2x faster in NumPy 2.x
        xj = np.take(xo, self.modelled, axis=1).transpose(1, 0, 2)        # o_j for approx k
        o, cache = self.approx.forward_ones(xj)                          # (N(N-1), S, 2A)
        S = o.shape[1]
        # the Gaussian's arithmetic runs on (N(N-1), A, S) blocks: on (.., S, A) slices NumPy
        # pays its per-row overhead every A = 2 numbers (measured 2.3x slower)
        oT = np.ascontiguousarray(o.transpose(0, 2, 1))                   # (N(N-1), 2A, S)
        target = np.take(act, self.modelled, axis=1).transpose(1, 2, 0)    # (N(N-1), A, S)
        mean = np.tanh(oT[:, :A])
        log_std, mask = clamp_log_std(oT[:, A:])
        log_p, dmean, dls = gaussian_log_prob_and_grads(target, mean, log_std, axis=1)
        # the entropy's gradient w.r.t. log_std is 1 (distributions.gaussian_entropy)
        loss = -(log_p.sum() + lam * gaussian_entropy(log_std, axis=1).sum()) / S
        dout = np.empty_like(oT)
        np.multiply(dmean, (mean * mean - 1.0) / S, out=dout[:, :A])      # through tanh, negated
        np.multiply(dls + lam, mask, out=dout[:, A:])                     # through the clamp
        dout[:, A:] *= -1.0 / S
        self.approx.backward(cache, dout.transpose(0, 2, 1), input_grad=False, release=True)
        return float(loss), mean

    def target_actions(self, xn: np.ndarray) -> np.ndarray:
        """The target actors' actions a'_i = tanh(mu'_i(o'_i)) of Eq. (13): (N, S, A)."""
        t = self.targets
        return np.tanh(t["actors"].forward_ones(xn.transpose(1, 0, 2))[0])

    def target_means(self, xn: np.ndarray) -> np.ndarray:
        """The target approximators' mean actions tanh(m) on o'_j, the a'_j (j != i) of
        Eq. (13): (N(N-1), S, A)."""
        t = self.targets
        x_next = np.take(xn, self.modelled, axis=1).transpose(1, 0, 2)
        # tanh of the whole contiguous output, then the mean columns: faster than on the slice
        return np.tanh(t["approx"].forward_ones(x_next)[0])[..., :self.A]

    def target_values(self, xn: np.ndarray, rew: np.ndarray, done: np.ndarray,
                      a_next: np.ndarray, m_next: np.ndarray | None) -> np.ndarray:
        """Step 2, Eq. (13), from the target actions: y_i = c r_i + gamma (1 - d_i) Q'_i(s', a')
        (N, S, 1). ``a_next`` (N, S, A) from :meth:`target_actions`; ``m_next`` (N(N-1), S, A)
        from :meth:`target_means` when :attr:`needs_means`, else None (critic i then reads
        the true target actions a'_j, or with ``critic_input="own"`` only its own)."""
        t = self.targets
        if not self.joint:
            # independent critics need no other agent's action: a'_i = mu'_i(o'_i) alone
            q2 = t["critics"].forward_ones(self._critic_input(xn, a_next))[0]
            return self._target_from(q2, rew, done)
        if self.needs_means:
            if m_next is None:
                raise ValueError("with policy estimation the critic targets need m_next, the "
                                 "target approximators' means (target_means)")
            a_next = np.concatenate([a_next, m_next], 0)                   # (N + N(N-1), S, A)
        a2 = np.take(a_next, self.slot, axis=0).transpose(0, 2, 1, 3)      # (N, S, N, A)
        q2 = t["critics"].forward_ones(self._critic_input(xn, a2))[0]     # (N, S, 1)
        return self._target_from(q2, rew, done)

    def critic_forward(self, xo: np.ndarray, act: np.ndarray):
        """Q_i(s, a) of the replayed actions, (N, S, 1), and the cache for
        :meth:`critic_gradient` (it reads no step of this update, so it may run early)."""
        acts = act if self.joint else act.transpose(1, 0, 2)
        return self.critics.forward_ones(self._critic_input(xo, acts))

    def actor_forward(self, xo: np.ndarray):
        """The actors' pre-tanh outputs u_i = mu_i(o_i), (N, S, A), and their cache (it reads
        no step of this update, so it may run early)."""
        return self.actors.forward_ones(xo.transpose(1, 0, 2))

    def critic_gradient(self, forward, y: np.ndarray):
        """Step 3 without its Adam step: Eq. (11), (Q_i(s, a) - y_i)^2 summed over the N
        critics, from their forward pass ``forward`` = (q, cache) of :meth:`critic_forward`;
        the gradient left in ``critics.grads``. Returns (loss, mean Q)."""
        q, cache = forward
        loss, dq = mse(q, y)
        self.critics.backward(cache, dq, input_grad=False, release=True)
        return loss, float(q.sum()) / q.size

    def actor_gradient(self, xo: np.ndarray, act: np.ndarray, forward):
        """Step 4 without its Adam step: Eq. (10) as a loss, from the actors' forward pass
        ``forward`` = (u, cache) of :meth:`actor_forward`, through the critics as they are now
        (after their step: this phase comes after step 3); the gradient left in
        ``actors.grads``. Returns (loss, the new actions (N, S, A))."""
        cfg, N, O, A = self.config, self.N, self.O, self.A
        S = xo.shape[0]
        u, cache_a = forward                                              # (N, S, A)
        a_new = np.tanh(u)
        if self.joint:
            x = self._critic_input(xo, act)
            own = self._agents
            x[..., N * O:-1].reshape(N, S, N, A)[own, :, own] = a_new      # critic i's a_i slot
        else:
            x = self._critic_input(xo, a_new)
        qa, cache_q = self.critics.forward_ones(x)
        reg = cfg.action_reg / (S * A)
        loss = float(-qa.sum() / S + reg * np.vdot(u, u))
        # dLoss/da_i: only the A input columns of a_i in critic i
        da = self.critics.backward(cache_q, np.full_like(qa, -1.0 / S), param_grads=False,
                                   input_grad=self._own_action_cols, release=True)
        du = da * (1.0 - a_new * a_new)
        du += (2.0 * reg) * u
        self.actors.backward(cache_a, du, input_grad=False, release=True)
        return loss, a_new

    def approx_error(self, mean: np.ndarray, a_new: np.ndarray) -> float:
        """Mean |mu^_i^j(o_j) - mu_j(o_j)|: the approximators' means (N(N-1), A, S) from
        :meth:`approx_gradient` against the actors' actions (N, S, A) of the same batch."""
        true = np.take(a_new, self.modelled, axis=0).transpose(0, 2, 1)    # (N(N-1), A, S)
        err = np.abs(mean - true)
        return float(err.sum()) / err.size

    # ---- the losses on plain observations -------------------------------------------------
    # The same arithmetic as the phases, for observations (S, N, O) without the ones column
    # (checked): what a reader or a test calls one at a time.
    def approx_loss(self, obs: np.ndarray, act: np.ndarray) -> float:
        """Eq. (12) summed over the N(N-1) approximators; leaves its gradient in ``approx.grads``.

        Per approximator: L = -mean_S [log N(a_j; tanh(m), exp(ls)^2) + lambda H]."""
        return self.approx_gradient(self._with_ones(self._check_obs(obs)), act)[0]

    def critic_target(self, next_obs: np.ndarray, rew: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Eq. (13): y_i = c r_i + gamma (1 - d_i) Q'_i(s', a'), (N, S, 1), c = reward_scale.

        a'_i is agent i's own target actor; a'_j (j != i) the mean of its target approximator of
        j (or j's true target actor when ``policy_estimation`` is False; unused with
        ``critic_input="own"``). A colliding robot (d_i = 1) gets the absorbing value
        c r_i / (1 - gamma) if ``absorbing_collision``."""
        xn = self._with_ones(self._check_obs(next_obs, "next_obs"))
        m_next = self.target_means(xn) if self.needs_means else None
        return self.target_values(xn, rew, done, self.target_actions(xn), m_next)

    def critic_loss(self, obs: np.ndarray, act: np.ndarray, y: np.ndarray):
        """Eq. (11), summed over the N critics; leaves its gradient in ``critics.grads``.
        Returns (loss, mean Q)."""
        return self.critic_gradient(self.critic_forward(self._with_ones(self._check_obs(obs)), act), y)

    def actor_loss(self, obs: np.ndarray, act: np.ndarray):
        """Eq. (10) as a loss: sum_i -mean_S Q_i(s, a_1, .., tanh(u_i), .., a_N) + reg mean u_i^2,
        u_i = mu_i(o_i) pre-tanh, the others' actions from the replay sample. dQ_i/da_i is
        back-propagated through critic i (whose weights stay) into actor i; the gradient is left
        in ``actors.grads``. Returns (loss, the new actions (N, S, A))."""
        xo = self._with_ones(self._check_obs(obs))
        return self.actor_gradient(xo, act, self.actor_forward(xo))

    # ---- helpers --------------------------------------------------------------------------
    def _check_obs(self, obs: np.ndarray, name: str = "obs") -> np.ndarray:
        if not isinstance(obs, np.ndarray) or obs.ndim != 3 or obs.shape[1:] != (self.N, self.O):
            raise ValueError(f"{name} must be an array (S, {self.N}, {self.O}), "
                             f"got {getattr(obs, 'shape', type(obs).__name__)}")
        return obs

    def _as_batch(self, batch: Batch):
        N, O, A = self.N, self.O, self.A
        obs, act, rew, next_obs, done = (np.asarray(x, self.actors.dtype) for x in batch)
        S = obs.shape[0]
        if S < 1:
            raise ValueError("batch must hold at least one transition (S >= 1), got S = 0")
        if (obs.shape != (S, N, O) or next_obs.shape != (S, N, O) or act.shape != (S, N, A)
                or rew.shape != (S, N) or done.shape != (S, N)):
            raise ValueError(f"batch must hold obs and next_obs (S, {N}, {O}), act (S, {N}, {A}), "
                             f"rew and done (S, {N}); got {obs.shape}, {act.shape}, {rew.shape}")
        return obs, act, rew, next_obs, done

    def _with_ones(self, obs: np.ndarray) -> np.ndarray:
        """obs (S, N, O) -> (S, N, O + 1) with a trailing ones column (a new array)."""
        x = ones_column_buffer(obs.shape[:-1], self.O, self.actors.dtype)
        x[..., :-1] = obs
        return x

    def _critic_input(self, obs: np.ndarray, acts: np.ndarray) -> np.ndarray:
        """[o_1 .. o_N, a_1 .. a_N, 1] for each critic: obs (S, N, O) shared by all; acts either
        (S, N, A), the same actions for every critic, or (N, S, N, A), critic i's own view of
        them -> (N, S, D + 1), with the ones column of ``MLP.forward_ones``. Only the first O
        columns of ``obs`` are read, so it may carry its ones column."""
        N, S = self.N, obs.shape[0]
        NO = N * self.O
        x = self.critics.input_buffer(S)
        if not self.joint:
            # independent critics: [o_i, a_i, 1]; acts here is (N, S, A), agent i's own action
            x[..., :self.O] = obs[..., :self.O].transpose(1, 0, 2)
            x[..., self.O:-1] = acts
            return x
        # written through a (N, S, N, O) view, broadcast over the critics: a with-ones obs
        # slice would be copied once more by a reshape to (S, N O)
        x[..., :NO].reshape(N, S, N, self.O)[...] = obs[..., :self.O]
        x[..., NO:-1].reshape(N, S, N, self.A)[...] = acts
        return x

    def _target_from(self, q2: np.ndarray, rew: np.ndarray, done: np.ndarray) -> np.ndarray:
        """y = c r + gamma (1 - d) q2 (+ the absorbing term), (N, S, 1), from Q'_i (N, S, 1)."""
        cfg = self.config
        # contiguous (N, S, 1) copies: NumPy is slow on the strided transposes of (S, N) slices.
        # np.array always copies (np.ascontiguousarray would return the caller's own rewards
        # when rew.T is already contiguous, S = 1 or Fortran order, and scale them in place)
        r = np.array(rew.T, order="C")[..., None]
        r *= cfg.reward_scale
        d = np.ascontiguousarray(done.T)[..., None]
        y = (1.0 - d) * q2
        y *= cfg.gamma
        y += r
        if cfg.absorbing_collision:
            y += d * (cfg.gamma / (1.0 - cfg.gamma)) * r
        return y
