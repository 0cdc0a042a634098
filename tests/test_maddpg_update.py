"""MADDPG.update against its equations, through public behaviour: the soft updates of the target
networks (step 5), the critic target of Eq. (13) from target networks only, the caller's batch
left alone, each network's gradient clipped, the float32 path, exploration clipped to the
action box.

Each test names the one-line breaks of the learner it catches: ``benchmarks/mutation_check.py``
applies those breaks to a copy of the package and checks that the tests marked ``breaks`` fail
for every one. Everything is observed from outside: the networks' ``params``,
``MADDPG.targets``, ``critic_target``, ``update``, ``act``, and the optimisers' first moments
(Adam's m after one step is (1 - b1) times the gradient it was given).
"""
import numpy as np
import pytest

from formation_np.config import preset
from formation_np.learners.maddpg import NETWORKS, MADDPG
from formation_np.ml.replay import Batch

pytestmark = pytest.mark.breaks

N, O, A = 3, 4, 2


def agent(seed=0, **changes):
    cfg = preset("smoke").replace(**{"dtype": "float64", "hidden": (8, 8), **changes})
    return MADDPG(N, O, A, cfg, np.random.default_rng(seed))


def batch(rng, S=16, p_done=0.3):
    """A random batch; done has some ones and some zeros in every agent's column."""
    done = (rng.random((S, N)) < p_done).astype(float)
    done[0], done[1] = 0.0, 1.0
    return Batch(rng.standard_normal((S, N, O)), rng.uniform(-0.9, 0.9, (S, N, A)),
                 rng.standard_normal((S, N)), rng.standard_normal((S, N, O)), done)


def perturb(net, rng, scale=0.3):
    """Move every parameter of a (stacked) network by O(scale), in place."""
    net.params += scale * rng.standard_normal(net.params.shape)


def separate_targets(ag, rng):
    """Live networks that differ from their targets (a fresh agent's are equal copies), so that
    using one for the other changes the numbers."""
    for name in NETWORKS:
        perturb(getattr(ag, name), rng)
        perturb(ag.targets[name], rng)


# ---- 5. target networks: theta' <- tau theta + (1 - tau) theta' ---------------------------------
@pytest.mark.parametrize("tau", [0.01, 0.3])
def test_every_target_moves_by_exactly_tau_of_the_gap(tau):
    """Catches: soft update direction swapped (the live net pulled to its target), tau set to 1
    (hard copy), tau dropped or squared, any of the three target sets never updated."""
    rng = np.random.default_rng(1)
    ag = agent(1, tau=tau)
    separate_targets(ag, rng)
    before = {name: ag.targets[name].params.copy() for name in NETWORKS}
    ag.update(batch(rng))
    for name in NETWORKS:
        live = getattr(ag, name).params                      # after this update's Adam step
        gap = live - before[name]
        assert np.abs(gap).max() > 0.1, name                 # a visible gap, so the test can fail
        np.testing.assert_allclose(ag.targets[name].params, before[name] + tau * gap,
                                   rtol=1e-12, atol=1e-14, err_msg=name)


def test_live_networks_are_trained_not_pulled_to_the_targets():
    """One update moves each live network by at most ~lr per parameter (Adam's first step is
    lr sign(g)), never by a fraction of its distance to the target (a swapped soft update)."""
    rng = np.random.default_rng(2)
    ag = agent(2, tau=0.3)
    separate_targets(ag, rng)
    live_before = {name: getattr(ag, name).params.copy() for name in NETWORKS}
    ag.update(batch(rng))
    for name, lr in (("actors", ag.config.actor_lr), ("critics", ag.config.critic_lr),
                     ("approx", ag.config.approx_lr)):
        step = np.abs(getattr(ag, name).params - live_before[name])
        assert 0 < step.max() <= lr * (1 + 1e-6), name


def test_without_estimation_the_approximators_are_left_alone():
    rng = np.random.default_rng(3)
    ag = agent(3, policy_estimation=False)
    separate_targets(ag, rng)
    live, target = ag.approx.params.copy(), ag.targets["approx"].params.copy()
    out = ag.update(batch(rng))
    assert "approx" not in out and "approx_error" not in out
    np.testing.assert_array_equal(ag.approx.params, live)
    np.testing.assert_allclose(ag.targets["approx"].params, target + ag.config.tau * (live - target),
                               rtol=1e-12, atol=1e-14)


# ---- 2. the critic target, Eq. (13), from target networks only ---------------------------------
CRITIC_SETTINGS = [dict(policy_estimation=True), dict(policy_estimation=False),
                   dict(critic_input="own")]


@pytest.mark.parametrize("settings", CRITIC_SETTINGS, ids=["estimated", "true", "own"])
def test_critic_target_reads_target_networks_only(settings):
    """Perturb every live network: the target must not move (exactly). Perturb a target network
    that enters Eq. (13): it must move. Catches: the live actor, the live critic or the live
    approximators used in the target."""
    rng = np.random.default_rng(4)
    ag, b = agent(4, gamma=0.9, **settings), batch(rng)
    separate_targets(ag, rng)
    y = ag.critic_target(b.next_obs, b.rew, b.done)
    for name in NETWORKS:
        perturb(getattr(ag, name), rng)
        np.testing.assert_array_equal(ag.critic_target(b.next_obs, b.rew, b.done), y, err_msg=name)
    used = ["actors", "critics"]
    if ag.config.policy_estimation and ag.config.critic_input == "joint":
        used.append("approx")
    for name in NETWORKS:
        saved = ag.targets[name].params.copy()
        perturb(ag.targets[name], rng)
        moved = np.abs(ag.critic_target(b.next_obs, b.rew, b.done) - y)
        ag.targets[name].params[...] = saved
        live_rows = b.done.T == 0                                # bootstrapped (agent, sample) pairs
        if name in used:
            assert moved[..., 0][live_rows].min() > 1e-6, name
        else:
            assert moved.max() == 0.0, name                     # e.g. approximators when plain MADDPG
        assert moved[..., 0][~live_rows].max() < 1e-12, name     # done: nothing of Q' is left


def expected_target(ag, b):
    """Eq. (13) written out with loops, from the target networks: for critic i, a'_i = mu'_i(o'_i)
    and a'_j = the mean of agent i's target approximator of j (estimation) or mu'_j(o'_j) (plain
    MADDPG); y_i = c r_i + gamma (1 - d_i) Q'_i(o'_1..o'_N, a'_1..a'_N) + d_i c r_i gamma/(1 - gamma)
    (the absorbing value of a collision, if absorbing_collision)."""
    cfg, t = ag.config, ag.targets
    S = b.obs.shape[0]
    own = np.tanh(t["actors"](np.ascontiguousarray(b.next_obs.transpose(1, 0, 2))))   # (N, S, A)
    est = np.tanh(t["approx"](np.ascontiguousarray(b.next_obs[:, ag.modelled].transpose(1, 0, 2))))
    y = np.empty((N, S, 1))
    for i in range(N):
        acts = np.empty((S, N, A))
        for j in range(N):
            if j == i or not cfg.policy_estimation:
                acts[:, j] = own[j]
            else:
                k = i * (N - 1) + list(ag.others[i]).index(j)        # agent i's model of agent j
                assert ag.modelled[k] == j
                acts[:, j] = est[k, :, :A]
        x = np.concatenate([b.next_obs.reshape(S, -1), acts.reshape(S, -1)], 1)
        q2 = t["critics"](np.repeat(x[None], N, 0))[i, :, 0]
        r, d = cfg.reward_scale * b.rew[:, i], b.done[:, i]
        y[i, :, 0] = r + cfg.gamma * (1 - d) * q2
        if cfg.absorbing_collision:
            y[i, :, 0] += d * r * cfg.gamma / (1 - cfg.gamma)
    return y


@pytest.mark.parametrize("estimation", [True, False])
@pytest.mark.parametrize("absorbing", [True, False])
def test_critic_target_is_eq_13_by_hand(estimation, absorbing):
    """Catches: the live actor/critic in the target, the true target actors with estimation on,
    the approximators (or the own actor for everyone) with ``policy_estimation=False``, a missing
    (1 - d) mask, another agent's done, a wrong absorbing factor, gamma or reward_scale dropped."""
    rng = np.random.default_rng(5)
    ag, b = agent(5, gamma=0.6, policy_estimation=estimation, absorbing_collision=absorbing), batch(rng)
    separate_targets(ag, rng)
    np.testing.assert_allclose(ag.critic_target(b.next_obs, b.rew, b.done), expected_target(ag, b),
                               rtol=1e-12, atol=1e-14)


def test_plain_maddpg_targets_ignore_the_approximators():
    """policy_estimation=False: a'_j are the true target actors mu'_j; the target approximators,
    however wild, change nothing."""
    rng = np.random.default_rng(6)
    ag, b = agent(6, gamma=0.9, policy_estimation=False), batch(rng)
    separate_targets(ag, rng)
    y = ag.critic_target(b.next_obs, b.rew, b.done)
    ag.targets["approx"].params[...] = 50 * rng.standard_normal(ag.targets["approx"].params.shape)
    np.testing.assert_array_equal(ag.critic_target(b.next_obs, b.rew, b.done), y)
    est = agent(6, gamma=0.9)                          # the same weights, estimation on
    for name in NETWORKS:
        est.targets[name].params[...] = ag.targets[name].params
    assert np.abs(est.critic_target(b.next_obs, b.rew, b.done) - y).max() > 1e-3


@pytest.mark.parametrize("S", [1, 5])
def test_update_leaves_the_callers_batch_alone(S):
    """critic_target and update must not scale the caller's rewards (or anything else) in place:
    with S = 1 or a Fortran-ordered reward array rew.T is contiguous, and np.ascontiguousarray
    returns a view (the bug of issue 15, fixed in d56de8d). Two calls give the same target."""
    rng = np.random.default_rng(7)
    ag, b = agent(7), batch(rng, S=max(S, 2))
    b = Batch(*(np.asfortranarray(x[:S]) for x in b))
    copies = [x.copy() for x in b]
    y1 = ag.critic_target(b.next_obs, b.rew, b.done)
    y2 = ag.critic_target(b.next_obs, b.rew, b.done)
    np.testing.assert_array_equal(y1, y2)
    ag.update(b)
    for x, c in zip(b, copies):
        np.testing.assert_array_equal(x, c)


# ---- clipping: each network's gradient norm is at most grad_clip --------------------------------
def used_gradient(ag, name):
    """The gradient the first Adam step of network ``name`` was given: m_1 = (1 - b1) g."""
    opt = ag.opts[name]
    assert opt.t == 1
    return opt.m / (1 - opt.b1)


def test_update_clips_the_critic_gradient_per_network():
    """The critics' step takes g min(1, c / |g|) of each critic's own gradient g of Eq. (11), with
    c = grad_clip chosen between the critics' norms so that some are clipped and some not.
    Catches: no clipping, one norm over all networks, a wrong target (e.g. from s, not s')."""
    rng = np.random.default_rng(8)
    b = batch(rng, S=32)
    probe = agent(8, gamma=0.5)                     # the same weights as ``ag`` below
    separate_targets(probe, np.random.default_rng(80))
    probe.critic_loss(b.obs, b.act, probe.critic_target(b.next_obs, b.rew, b.done))
    raw = probe.critics.grads.copy()
    norms = np.linalg.norm(raw, axis=1)
    clip = float(np.sort(norms)[1])                 # the middle of the three: one clipped, one not
    assert norms.max() > 1.2 * clip and norms.min() < 0.8 * clip
    ag = agent(8, gamma=0.5, grad_clip=clip)
    separate_targets(ag, np.random.default_rng(80))
    ag.update(b)
    expect = raw * np.minimum(1.0, clip / norms)[:, None]
    np.testing.assert_allclose(used_gradient(ag, "critics"), expect, rtol=1e-9, atol=1e-15)


def test_every_network_stays_within_the_clip():
    """A small grad_clip: every actor's, critic's and approximator's step is taken on a gradient
    of norm exactly grad_clip (all are longer)."""
    rng = np.random.default_rng(9)
    ag = agent(9, grad_clip=1e-4)
    separate_targets(ag, rng)
    ag.update(batch(rng))
    for name in NETWORKS:
        np.testing.assert_allclose(np.linalg.norm(used_gradient(ag, name), axis=1), 1e-4,
                                   rtol=1e-9, err_msg=name)


# ---- the float32 path ---------------------------------------------------------------------------
def test_float32_update_agrees_with_float64():
    """The same weights in float32 and float64, one update on the same batch: the losses, the
    clipped gradients of all networks and the critic targets agree to float32 precision, and the
    float32 learner stays float32."""
    rng = np.random.default_rng(10)
    a64, a32 = agent(10, dtype="float64"), agent(10, dtype="float32")
    separate_targets(a64, rng)
    for name in NETWORKS:
        getattr(a32, name).params[...] = getattr(a64, name).params
        a32.targets[name].params[...] = a64.targets[name].params
    b = batch(rng, S=32)
    y64 = a64.critic_target(b.next_obs, b.rew, b.done)
    b32 = Batch(*(x.astype(np.float32) for x in b))              # what update() hands it
    y32 = a32.critic_target(b32.next_obs, b32.rew, b32.done)
    assert y32.dtype == np.float32
    np.testing.assert_allclose(y32, y64, rtol=1e-5, atol=1e-6)
    o64, o32 = a64.update(b), a32.update(b)
    assert set(o64) == set(o32)
    for k in o64:
        assert o32[k] == pytest.approx(o64[k], rel=1e-4, abs=1e-6), k
    for name in NETWORKS:
        g64, g32 = used_gradient(a64, name), used_gradient(a32, name)
        assert g32.dtype == np.float32 and getattr(a32, name).params.dtype == np.float32
        assert np.linalg.norm(g32 - g64) < 1e-4 * np.linalg.norm(g64), name
        # the targets moved by the same tau-fraction of (almost) the same gap
        np.testing.assert_allclose(a32.targets[name].params, a64.targets[name].params,
                                   rtol=0, atol=1e-5, err_msg=name)


# ---- exploration ------------------------------------------------------------------------------
def test_exploration_noise_is_clipped_to_the_action_box():
    """Catches: exploration actions left unclipped (or clipped to another box)."""
    rng = np.random.default_rng(11)
    ag = agent(11)
    separate_targets(ag, rng)
    obs = rng.standard_normal((400, N, O))
    clean = ag.act(obs)
    live = np.tanh(ag.actors(np.ascontiguousarray(obs.transpose(1, 0, 2)))).transpose(1, 0, 2)
    np.testing.assert_allclose(clean, live, rtol=1e-12)
    noisy = ag.act(obs, noise=2.0, rng=np.random.default_rng(0))
    assert noisy.min() == -1.0 and noisy.max() == 1.0            # clipped, not squashed or cut off
    assert 0.3 < np.mean(np.abs(noisy) == 1.0) < 0.9
    inside = np.abs(noisy) < 1.0
    assert np.abs(noisy - clean)[inside].std() > 0.3             # the noise is there


# ---- what update reports ----------------------------------------------------------------------
@pytest.mark.parametrize("settings", CRITIC_SETTINGS, ids=["estimated", "true", "own"])
def test_update_reports_the_mean_q_of_the_replayed_actions(settings):
    """update()["q"] is the mean over agents and samples of Q_i(s, a) of the replayed actions,
    by the critics as the update found them (step 3 reads them before their step), computed
    here with the plain reference one critic at a time; it is not the mean target y of
    Eq. (13). Catches: the reported Q being the target's mean (or the critics' after the step)."""
    from formation_np.learners import plain
    rng = np.random.default_rng(12)
    ag, b = agent(12, gamma=0.9, **settings), batch(rng)
    separate_targets(ag, rng)
    cfg = ag.config
    acts = [b.act[:, j] for j in range(N)]
    q = np.mean([plain.forward(plain.from_stack(ag.critics, i), plain.critic_input(cfg, i, b.obs, acts))[0]
                 for i in range(N)])
    y = float(ag.critic_target(b.next_obs, b.rew, b.done).mean())
    assert abs(q - y) > 1e-2                                         # the two can be told apart
    out = ag.update(b)
    assert out["q"] == pytest.approx(q, rel=1e-12, abs=1e-14)
