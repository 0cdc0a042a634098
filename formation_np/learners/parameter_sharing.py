"""One learner for every robot: parameter sharing, a neighbourhood critic, shared policy estimation.

The per-agent learner (:mod:`formation_np.learners.maddpg`) gives robot i its own actor, a critic over
the joint observation of all N robots and N - 1 approximators of the others: N^2 networks whose
input widths depend on N. This learner keeps the paper's structure — deterministic actors,
centralised critics, critic targets built from *estimated* policies, Eq. (13) — but makes every
part independent of N and of the robots' numbering, so one set of weights drives any formation:

* **One actor** mu(o) for all robots (parameter sharing: Gupta, Egorov & Kochenderfer 2017,
  "Cooperative multi-agent control using deep reinforcement learning"; Terry et al. 2020 on
  why it works for homogeneous agents). o is the ``"nearest"`` observation of
  :mod:`formation_np.world.env`, whose width does not depend on N.
* **A neighbourhood critic** Q(o_i, a_i, o_j1, a_j1, .., o_jk, a_jk, m): robot i's own
  observation and action and those of its k nearest neighbours j_1..j_k *in the order of
  distance used by its observation*, with the mask m of the slots that hold a robot. It is
  centralised as MADDPG's (Lowe et al. 2017) — it reads the others' actions, so their learning
  does not look like noise to it — but over the neighbourhood that can affect robot i's next
  reward, as the localised critics of Qu, Wierman & Li (2020, "Scalable reinforcement learning
  of localized policies for multi-agent networked systems") and the mean-field critics of Yang
  et al. (2018) do. A distance-ordered, masked list was preferred to a permutation-invariant
  mean embedding (Huettenrauch, Sosic & Neumann 2019, "Deep RL for swarm systems"; Zaheer et
  al. 2017's deep sets) or attention (Iqbal & Sha 2019, MAAC): with k = 3 neighbours the order
  by distance is itself a canonical numbering, the critic stays a plain MLP that the chapters
  already teach, and the nearest neighbour — the one that decides a collision — always sits in
  the same slot.
* **One shared approximator** mu^(a_j | o_j), Eq. (12): a diagonal Gaussian N(tanh(m),
  exp(ls)^2) fitted to the neighbours' replayed actions from their observations, and used for
  the neighbours' target actions in Eq. (13) exactly as the paper's approximators are: robot i
  never reads another robot's policy, it predicts it from what it observes.

One update on a minibatch of S robot-transitions (:class:`formation_np.ml.replay.NeighbourhoodReplay`):

1. Approximator, Eq. (12): L = -sum_{s, m} w_sm [log mu^(a_jm | o_jm) + lambda H] / sum w over
   the neighbour slots that hold a robot (w = the mask).
2. Target, Eq. (13): y = c r + gamma (1 - d) Q'(o'_i, mu'(o'_i), {o'_jm, mean mu^'(o'_jm)}, m'),
   the neighbours at the *next* step, in their order then; the absorbing term for a collision
   as in :mod:`formation_np.learners.maddpg`. Without policy estimation a'_jm = mu'(o'_jm).
3. Critic, Eq. (11): minimise (Q(o_i, a_i, {o_jm, a_jm}, m) - y)^2 on the replayed actions.
4. Actor, Eq. (10): ascend Q(o_i, tanh(u_i), {o_jm, a_jm}, m), u_i = mu(o_i), the neighbours'
   actions from the replay; dQ/da_i through the critic into the actor (plus the penalty on u).
5. Targets: theta' <- tau theta + (1 - tau) theta' for the actor, critic and approximator.

Its cost grows with S (k + 1), not with N^2: the update at N = 8 does per robot what it does
at N = 4 (``python -m formation_np.bench --learner shared --agents 8``).
``formation_np.learners.plain_shared.update`` is the same update written plainly, slot by slot;
``tests/test_shared.py`` holds the two equal to 1e-10 over 20 float64 updates.

Shapes: S robot-transitions, k neighbour slots, O observation, A action; the critic's input
D = (k + 1)(O + A) + k is laid out [o_i, a_i, o_j1, a_j1, .., o_jk, a_jk, m_1 .. m_k].
"""
from __future__ import annotations

import numpy as np

from formation_np.config import TrainConfig
from formation_np.ml.distributions import (clamp_log_std, gaussian_entropy,
                                           gaussian_log_prob_and_grads)
from formation_np.ml.actor_critic import NETWORKS, ActorCritic
from formation_np.ml.nn import MLP, mse, widen_input
from formation_np.world.observation import config_width, error_capped, observation_slices


#: neighbour slots on which ``approx_error`` is measured each update
APPROX_ERROR_ROWS = 256


def critic_width(obs_dim: int, act_dim: int, k: int) -> int:
    """D, the shared critic's input width: (k + 1)(O + A) own and neighbour slots + k mask bits."""
    return (k + 1) * (obs_dim + act_dim) + k


def network_sizes(obs_dim: int, act_dim: int, k: int, config: TrainConfig) -> dict:
    """The shared learner's three networks, one of each for any N, as
    :func:`formation_np.learners.maddpg.network_sizes` gives the per-agent one's: name -> (widths, K = 1).
    Actor (O, *H, A), critic (D, *H, 1) with D = :func:`critic_width`, approximator (O, *H, 2 A)."""
    O, A, H = int(obs_dim), int(act_dim), tuple(config.hidden)
    return {"actors": ((O, *H, A), 1), "critics": ((critic_width(O, A, k), *H, 1), 1),
            "approx": ((O, *H, 2 * A), 1)}


def neighbour_rows(k_old: int, k_new: int, act_dim: int, robot: str = "unicycle",
                   own_state: bool = True, crowd_old: int = 0, crowd_new: int = 0) -> dict:
    """Where every input of the networks for ``k_old`` neighbour slots (and a crowd map of
    ``crowd_old`` sectors, 0: none) sits in the networks for ``k_new >= k_old`` (and
    ``crowd_new``): name -> (rows (in_old,), in_new), for :func:`formation_np.ml.nn.widen_input`.
    The k slots are in the order of distance (nearest first) in the observation and the critic
    alike, so old slot s is new slot s and the new slots are the farther neighbours; a crowd map
    can only be added (``crowd_old`` 0) or kept."""
    if crowd_old not in (0, crowd_new):
        raise ValueError(f"crowd_sectors: a checkpoint's crowd map of {crowd_old} sectors can only be "
                         f"kept, got {crowd_new}")
    old, new = (observation_slices(2, "nearest", robot, k, own_state, c)
                for k, c in ((k_old, crowd_old), (k_new, crowd_new)))
    obs = np.concatenate([np.arange(s.stop - s.start) + new[name].start for name, s in old.items()])
    O_new = max(s.stop for s in new.values())
    slot = np.concatenate([obs, O_new + np.arange(act_dim)])          # [o_j, a_j] of one slot
    critic = np.concatenate([s * (O_new + act_dim) + slot for s in range(k_old + 1)]
                            + [(k_new + 1) * (O_new + act_dim) + np.arange(k_old)])   # the mask bits
    return {"actors": (obs, O_new), "approx": (obs, O_new),
            "critics": (critic, critic_width(O_new, act_dim, k_new))}


def widen_neighbours(arrays: dict, old: TrainConfig, cfg: TrainConfig, act_dim: int = 2) -> dict:
    """A checkpoint's arrays for ``old.env.k_nearest`` neighbour slots fitted to the networks of
    ``cfg`` with more: every network, its target and Adam's moments widened by
    :func:`formation_np.ml.nn.widen_input` (zero weights on the new slots, so at the start the
    wider policy and critic compute what the checkpoint's did: the farther neighbours are
    learned from there). The "network surgery" by which OpenAI Five (Berner et al. 2019) kept
    training through changes of its observation; here a second stage that sees more of a crowd
    starts from a first stage that saw three (or none of the crowd map)."""
    k_old, k_new = old.env.k_nearest, cfg.env.k_nearest
    if k_new < k_old:
        raise ValueError(f"k_nearest: a checkpoint of {k_old} neighbour slots can only be widened, "
                         f"got {k_new}")
    for field in ("robot", "observation", "own_state"):
        if getattr(old.env, field) != getattr(cfg.env, field):
            raise ValueError(f"env.{field}: the checkpoint has {getattr(old.env, field)!r}, this run "
                             f"{getattr(cfg.env, field)!r}; only k_nearest may differ")
    if old.env.crowd_sectors and old.env.crowd_radius != cfg.env.crowd_radius:
        raise ValueError(f"env.crowd_radius: the checkpoint's crowd map has {old.env.crowd_radius} m, this "
                         f"run {cfg.env.crowd_radius} m")
    if tuple(old.hidden) != tuple(cfg.hidden):
        raise ValueError(f"hidden: the checkpoint has {tuple(old.hidden)}, this run {tuple(cfg.hidden)}")
    O_old = config_width(2, old.env)
    sizes = network_sizes(O_old, act_dim, k_old, old)
    out = dict(arrays)
    for name, (rows, n_in) in neighbour_rows(k_old, k_new, act_dim, cfg.env.robot, cfg.env.own_state,
                                             old.env.crowd_sectors, cfg.env.crowd_sectors).items():
        for key in ("params", "target", "adam.M", "adam.V"):
            if f"{name}.{key}" in arrays:
                out[f"{name}.{key}"] = widen_input(arrays[f"{name}.{key}"], sizes[name][0], rows, n_in)
    return out


class SharedMADDPG(ActorCritic):
    """The shared learner (module docstring): one actor, one critic, one approximator.

    Parameters
    ----------
    obs_dim, act_dim : O (the "nearest" observation's width), A
    k : neighbour slots of the critic (``EnvConfig.k_nearest``)
    config : the learner's settings (learning rates, gamma, tau, ...)
    rng : numpy.random.Generator for the initial weights

    The networks are :class:`formation_np.ml.nn.MLP` stacks of one (K = 1): acting, the
    optimiser's step, the targets, the learning-rate schedule and the weights are
    :class:`formation_np.ml.actor_critic.ActorCritic`'s, as the per-agent learner's, under the
    same names and layout, so checkpoints, export_policy and Adam's exact state treat both alike.
    """
    #: the first update is in the vector step whose store completes the warm-up (the per-agent
    #: learner's: the first step that begins with it stored); formation_np.training.loop reads it
    learns_after_store = True

    def __init__(self, obs_dim: int, act_dim: int, k: int, config: TrainConfig,
                 rng: np.random.Generator):
        O, A, k = self.O, self.A, self.k = int(obs_dim), int(act_dim), int(k)
        if O < 1 or A < 1 or k < 1:
            raise ValueError(f"need obs_dim, act_dim, k >= 1, got {obs_dim}, {act_dim}, {k}")
        self._build_networks(network_sizes(O, A, k, config), config, rng)   # actors, critics, approx
        # the critic's input columns of slot m (m = 0: robot i itself)
        self._own_action_cols = np.arange(O, O + A)[None]                 # (1, A)
        e = config.env
        self._error = (observation_slices(2, "nearest", e.robot, e.k_nearest, e.own_state,
                                          e.crowd_sectors)["error"] if config.actor_error_clip else None)

    def view(self, obs: np.ndarray) -> np.ndarray:
        """What the actor and the approximator see of observations (..., O): ``obs`` with the
        error capped at ``config.actor_error_clip`` m (``obs`` itself when that is 0); the
        critic reads ``obs`` whole."""
        return error_capped(obs, self._error, self.config.actor_error_clip)

    # ---- acting ---------------------------------------------------------------------------
    def _actions(self, net: MLP, obs: np.ndarray) -> np.ndarray:
        """tanh(net(o)) for observations (..., O) -> (..., A), any leading shape."""
        obs = np.asarray(obs)
        if obs.ndim < 1 or obs.shape[-1] != self.O:
            raise ValueError(f"obs must have shape (..., {self.O}), got {obs.shape}")
        flat = self.view(obs.reshape(-1, self.O).astype(net.dtype))
        return np.tanh(net(flat)).reshape(*obs.shape[:-1], self.A)

    # acting (formation_np.ml.actor_critic), through _actions above: any number of robots,
    # act(obs (..., O), noise, rng) -> (..., A) explores with the live actor, policy(obs) is the
    # deployed one (the target actor if config.deploy_target_actor)

    # ---- one update -----------------------------------------------------------------------
    def update(self, batch) -> dict:
        """One update on ``batch`` (a :class:`formation_np.ml.replay.NeighbourBatch`), steps 1-5 of
        the module docstring, composed of the public phases below (as
        :meth:`formation_np.learners.maddpg.MADDPG.update` is). Returns floats: "approx" (Eq. 12),
        "critic" (Eq. 11), "actor" (-Q plus the action penalty), "q" (mean Q of the replayed
        actions), "approx_error" (mean |mean mu^(o_j) - mu(o_j)| over the neighbour slots: how
        well the robots know the shared policy). ``formation_np.learners.worker.ParallelSharedMADDPG``
        runs the same phases on two cores, bit for bit the same."""
        b = self.prepare(batch)
        out = {}
        if self.config.policy_estimation:                                 # 1. Eq. (12)
            out["approx"], mean = self.approx_gradient(b.nbr_obs, b.nbr_act, b.nbr_mask)
            out["approx_error"] = self.approx_error(mean, self.neighbour_actions(b), b)
            self.take_step("approx", out["approx"])
        a_next = self.target_actions(b)                                   # 2. Eq. (13)
        m_next = self.target_means(b.next_nbr_obs) if self.needs_means else None
        y = self.target_values(b, a_next, m_next)
        out["critic"], out["q"] = self.critic_gradient(self.critic_forward(b), y)   # 3. Eq. (11)
        self.take_step("critics", out["critic"])
        out["actor"] = self.actor_gradient(b, self.actor_forward(b))     # 4. Eq. (10)
        self.take_step("actors", out["actor"])
        self.soft_updates(NETWORKS)                                       # 5. targets
        self.updates += 1
        return out

    # ---- the update's phases --------------------------------------------------------------
    # Those of the approximator (approx_gradient, target_means) take plain arrays, not the
    # batch: they are what formation_np.learners.worker's worker runs, on arrays in shared memory.
    @property
    def needs_means(self) -> bool:
        """Whether the critic targets read the target approximator's means (Eq. 13): with
        policy estimation (without it they read the shared target actor)."""
        return self.config.policy_estimation

    def prepare(self, batch):
        """The minibatch checked (shapes) and cast to the networks' dtype: a NeighbourBatch of
        new arrays (or the caller's own when they already have that dtype)."""
        dt, (O, A, k) = self.actors.dtype, (self.O, self.A, self.k)
        b = type(batch)(*(np.asarray(x, dt) for x in batch))
        S = b.obs.shape[0]
        if S < 1:
            raise ValueError("batch must hold at least one robot-transition (S >= 1), got S = 0")
        want = {"obs": (S, O), "act": (S, A), "rew": (S,), "next_obs": (S, O), "done": (S,),
                "nbr_obs": (S, k, O), "nbr_act": (S, k, A), "nbr_mask": (S, k),
                "next_nbr_obs": (S, k, O), "next_nbr_mask": (S, k)}
        for name, shape in want.items():
            if getattr(b, name).shape != shape:
                raise ValueError(f"batch.{name} must have shape {shape}, got {getattr(b, name).shape}")
        return b

    def _critic_input(self, obs, act, nbr_obs, nbr_act, mask) -> np.ndarray:
        """[o_i, a_i, o_j1, a_j1, .., o_jk, a_jk, m, 1] (1, S, D + 1) with the ones column of
        :meth:`formation_np.ml.nn.MLP.forward_ones`; padded slots are zero (obs, actions) x mask."""
        O, A, k = self.O, self.A, self.k
        S = obs.shape[0]
        x = self.critics.input_buffer(S)
        slots = x[0, :, :(k + 1) * (O + A)].reshape(S, k + 1, O + A)
        slots[:, 0, :O], slots[:, 0, O:] = obs, act
        m = mask[..., None]
        np.multiply(nbr_obs, m, out=slots[:, 1:, :O])
        np.multiply(nbr_act, m, out=slots[:, 1:, O:])
        x[0, :, (k + 1) * (O + A):-1] = mask
        return x

    def approx_gradient(self, nbr_obs: np.ndarray, nbr_act: np.ndarray, nbr_mask: np.ndarray):
        """Step 1 without its Adam step: Eq. (12) on the neighbour slots that hold a robot,
        nbr_obs (S, k, O), nbr_act (S, k, A), nbr_mask (S, k); the gradient left in
        ``approx.grads``. Returns (loss, the approximator's means tanh(m) on the first
        ``min(APPROX_ERROR_ROWS, S k)`` slots (r, A), for :meth:`approx_error`)."""
        A, lam, k = self.A, self.config.entropy_weight, self.k
        S = nbr_obs.shape[0]
        xj = self.view(nbr_obs.reshape(1, S * k, self.O))
        o, cache = self.approx.forward(xj)                                # (1, S k, 2A)
        w = nbr_mask.reshape(S * k, 1)
        n = max(float(w.sum()), 1.0)
        mean = np.tanh(o[0, :, :A])
        log_std, clamp = clamp_log_std(o[0, :, A:])
        target = nbr_act.reshape(S * k, A)
        log_p, dmean, dls = gaussian_log_prob_and_grads(target, mean, log_std)
        ent = gaussian_entropy(log_std)
        loss = -float((w[:, 0] * (log_p + lam * ent)).sum()) / n
        dout = np.empty((1, S * k, 2 * A), o.dtype)
        dout[0, :, :A] = dmean * (mean * mean - 1.0) * (w / n)            # through tanh, negated
        dout[0, :, A:] = -(dls + lam) * clamp * (w / n)                   # through the clamp
        self.approx.backward(cache, dout, input_grad=False, release=True)
        return loss, mean[:self.error_rows(S)]

    def error_rows(self, S: int) -> int:
        """r, the neighbour slots on which :meth:`approx_error` is measured: the first
        ``APPROX_ERROR_ROWS`` of the S k (a report, not a step of the update: a sample keeps
        its cost small)."""
        return min(APPROX_ERROR_ROWS, S * self.k)

    def neighbour_actions(self, b) -> np.ndarray:
        """The live actor's actions tanh(mu(o_j)) on the first r neighbour slots (r, A), the
        truth :meth:`approx_error` compares the approximator with (before the actor's step of
        this update)."""
        r = self.error_rows(b.obs.shape[0])
        # the first -(-r // k) robots' slots hold them: reshaping only those copies no more
        # than it needs when the batch is a strided view of the replay's rows
        return np.tanh(self.actors(self.view(b.nbr_obs[:-(-r // self.k)].reshape(-1, self.O)[:r])))

    def approx_error(self, mean: np.ndarray, true: np.ndarray, b) -> float:
        """Mean |mean mu^(o_j) - mu(o_j)| over the slots that hold a robot among the first r:
        ``mean`` (r, A) of :meth:`approx_gradient`, ``true`` (r, A) of
        :meth:`neighbour_actions`."""
        r = mean.shape[0]
        wr = b.nbr_mask.reshape(-1, 1)[:r]
        return float((np.abs(mean - true) * wr).sum()) / (max(float(wr.sum()), 1.0) * self.A)

    def target_actions(self, b) -> np.ndarray:
        """The shared target actor's own actions a'_i = tanh(mu'(o'_i)) of Eq. (13): (S, A)."""
        return np.tanh(self.targets["actors"](self.view(b.next_obs)))

    def target_means(self, next_nbr_obs: np.ndarray) -> np.ndarray:
        """The target approximator's mean actions tanh(m) on the neighbours' next observations
        o'_j (S, k, O): the a'_j of Eq. (13), (S k, A)."""
        xj = self.view(next_nbr_obs.reshape(-1, self.O))
        return np.tanh(self.targets["approx"](xj)[:, :self.A])

    def target_values(self, b, a_next: np.ndarray, m_next: np.ndarray | None) -> np.ndarray:
        """Step 2, Eq. (13), from the target actions: y = c r + gamma (1 - d) Q'(o', mu'(o'),
        {o'_j, a'_j}, m') (S, 1). ``a_next`` (S, A) of :meth:`target_actions`; ``m_next``
        (S k, A) of :meth:`target_means` when :attr:`needs_means`, else None (a'_j is then the
        shared target actor's). A collision (d = 1) gets c r / (1 - gamma) if
        ``absorbing_collision``."""
        cfg, S, k, A = self.config, b.obs.shape[0], self.k, self.A
        t = self.targets
        if self.needs_means:
            if m_next is None:
                raise ValueError("with policy estimation the critic targets need m_next, the "
                                 "target approximator's means (target_means)")
            a_nbr = m_next
        else:
            a_nbr = np.tanh(t["actors"](self.view(b.next_nbr_obs.reshape(S * k, self.O))))
        x = self._critic_input(b.next_obs, a_next, b.next_nbr_obs, a_nbr.reshape(S, k, A),
                               b.next_nbr_mask)
        q2 = t["critics"].forward_ones(x)[0][0]                           # (S, 1)
        r = (cfg.reward_scale * b.rew)[:, None]
        d = b.done[:, None]
        y = r + cfg.gamma * (1.0 - d) * q2
        if cfg.absorbing_collision:
            y = y + d * (cfg.gamma / (1.0 - cfg.gamma)) * r
        return y

    def critic_target(self, batch) -> np.ndarray:
        """Eq. (13) for a minibatch: y = c r + gamma (1 - d) Q'(o', mu'(o'), {o'_j, a'_j}, m')
        (S, 1), with a'_j the mean of the target approximator on o'_j (the shared target actor
        without policy estimation): :meth:`target_values` of the target actions."""
        b = self.prepare(batch)
        m_next = self.target_means(b.next_nbr_obs) if self.needs_means else None
        return self.target_values(b, self.target_actions(b), m_next)

    def critic_forward(self, b):
        """Q(o_i, a_i, {o_j, a_j}, m) of the replayed actions, (1, S, 1), and the cache for
        :meth:`critic_gradient` (it reads no step of this update, so it may run early)."""
        return self.critics.forward_ones(
            self._critic_input(b.obs, b.act, b.nbr_obs, b.nbr_act, b.nbr_mask))

    def critic_gradient(self, forward, y: np.ndarray) -> tuple[float, float]:
        """Step 3 without its Adam step: Eq. (11) on the replayed actions, from the forward pass
        ``forward`` = (q, cache) of :meth:`critic_forward`; leaves its gradient in
        ``critics.grads``. Returns (loss, mean Q)."""
        q, cache = forward
        loss, dq = mse(q, y[None])
        self.critics.backward(cache, dq, input_grad=False, release=True)
        return loss, float(q.mean())

    def actor_forward(self, b):
        """The actor's pre-tanh outputs u_i = mu(o_i), (1, S, A), and their cache (it reads no
        step of this update, so it may run early)."""
        return self.actors.forward(self.view(b.obs)[None])

    def actor_gradient(self, b, forward) -> float:
        """Step 4 without its Adam step: Eq. (10) as a loss, -mean_S Q(o_i, tanh(u_i), {o_j,
        a_j}, m) + reg mean u^2, from ``forward`` = (u, cache) of :meth:`actor_forward`,
        through the critic as it is now (after its step), held fixed; leaves the gradient in
        ``actors.grads``."""
        cfg, S, A = self.config, b.obs.shape[0], self.A
        u, cache_a = forward                                              # (1, S, A)
        a_new = np.tanh(u)
        x = self._critic_input(b.obs, a_new[0], b.nbr_obs, b.nbr_act, b.nbr_mask)
        qa, cache_q = self.critics.forward_ones(x)
        reg = cfg.action_reg / (S * A)
        loss = float(-qa.sum() / S + reg * np.vdot(u, u))
        da = self.critics.backward(cache_q, np.full_like(qa, -1.0 / S), param_grads=False,
                                   input_grad=self._own_action_cols, release=True)
        du = da * (1.0 - a_new * a_new) + (2.0 * reg) * u
        self.actors.backward(cache_a, du, input_grad=False, release=True)
        return loss
