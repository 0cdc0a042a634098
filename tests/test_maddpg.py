"""MADDPG with policy estimation: every loss's gradient against FD, and the behaviours of Eqs. (10)-(13)."""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from formation_np.training import checkpoint
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG, NonFiniteLossError
from formation_np.ml.replay import Batch
from formation_np.ml.gradcheck import min_abs_preactivation, numerical_grad, rel_error

pytestmark = pytest.mark.learner

N, O, A = 3, 4, 2


def agent(seed=0, **changes):
    cfg = preset("smoke").replace(**{"dtype": "float64", "hidden": (6, 5), **changes})
    return MADDPG(N, O, A, cfg, np.random.default_rng(seed))


def batch(rng, S=7):
    return Batch(rng.standard_normal((S, N, O)), rng.uniform(-0.9, 0.9, (S, N, A)),
                 rng.standard_normal((S, N)), rng.standard_normal((S, N, O)),
                 (rng.random((S, N)) < 0.2).astype(float))


def spread(ag, rng):
    """Give every network O(1) weights so the FD check is not dominated by the tiny final layer."""
    for net in (ag.actors, ag.critics, ag.approx):
        net.params[:] = rng.uniform(-0.8, 0.8, net.params.shape)


def kinks_ok(ag, b):
    caches = [ag.actors.forward(b.obs.transpose(1, 0, 2))[1],
              ag.approx.forward(b.obs[:, ag.modelled].transpose(1, 0, 2))[1]]
    nets = [ag.actors, ag.approx]
    return all(min_abs_preactivation(n, c) > 1e-4 for n, c in zip(nets, caches))


@given(st.integers(0, 2**31), st.integers(2, 6))
def test_approximator_loss_gradient(seed, S):
    rng = np.random.default_rng(seed)
    ag, b = agent(seed), batch(rng, S)
    spread(ag, rng)
    assume(kinks_ok(ag, b))
    ag.approx_loss(b.obs, b.act)
    f = lambda: ag.approx_loss(b.obs, b.act)
    g = ag.approx.grads.copy()
    assert rel_error(g, numerical_grad(f, ag.approx.params)) < 1e-6


@given(st.integers(0, 2**31), st.integers(2, 6))
def test_critic_loss_gradient(seed, S):
    rng = np.random.default_rng(seed)
    ag, b = agent(seed), batch(rng, S)
    spread(ag, rng)
    y = rng.standard_normal((N, S, 1))
    ag.critic_loss(b.obs, b.act, y)
    g = ag.critics.grads.copy()
    x = ag._critic_input(b.obs, np.broadcast_to(b.act, (N, *b.act.shape)))
    assume(min_abs_preactivation(ag.critics, ag.critics.forward_ones(x)[1]) > 1e-4)
    assert rel_error(g, numerical_grad(lambda: ag.critic_loss(b.obs, b.act, y)[0], ag.critics.params)) < 1e-6


@given(st.integers(0, 2**31), st.integers(2, 6))
def test_actor_loss_gradient_through_critic(seed, S):
    """Eq. (10): the actor's gradient back-propagated through the critic, against FD."""
    rng = np.random.default_rng(seed)
    ag, b = agent(seed, action_reg=0.05), batch(rng, S)
    spread(ag, rng)
    assume(kinks_ok(ag, b))
    _, a_new = ag.actor_loss(b.obs, b.act)
    acts = np.array(np.broadcast_to(b.act, (N, S, N, A)))
    acts[np.arange(N), :, np.arange(N)] = a_new
    assume(min_abs_preactivation(ag.critics, ag.critics.forward_ones(ag._critic_input(b.obs, acts))[1]) > 1e-4)
    g = ag.actors.grads.copy()
    assert rel_error(g, numerical_grad(lambda: ag.actor_loss(b.obs, b.act)[0], ag.actors.params)) < 1e-6


def test_critic_step_lowers_critic_loss():
    rng = np.random.default_rng(1)
    ag, b = agent(1, critic_lr=1e-2), batch(rng, 64)
    y = ag.critic_target(b.next_obs, b.rew, b.done)
    before, _ = ag.critic_loss(b.obs, b.act, y)
    ag.take_step("critics", before)
    after, _ = ag.critic_loss(b.obs, b.act, y)
    assert after < before


def test_actor_step_raises_q_of_its_action():
    rng = np.random.default_rng(2)
    ag, b = agent(2, actor_lr=1e-2, action_reg=0.0), batch(rng, 64)
    spread(ag, rng)

    def q_of_actor():
        acts = np.array(np.broadcast_to(b.act, (N, 64, N, A)))
        acts[np.arange(N), :, np.arange(N)] = np.tanh(ag.actors(b.obs.transpose(1, 0, 2)))
        return ag.critics.forward_ones(ag._critic_input(b.obs, acts))[0].mean(axis=(1, 2))   # Q_i per agent

    before = q_of_actor()
    loss, _ = ag.actor_loss(b.obs, b.act)
    ag.take_step("actors", loss)
    assert np.all(q_of_actor() > before)


def test_approximators_recover_a_known_linear_gaussian_policy():
    rng = np.random.default_rng(3)
    ag = agent(3, approx_lr=3e-3, entropy_weight=0.0, grad_clip=np.inf, hidden=(32, 32))
    W = rng.uniform(-0.3, 0.3, (N, O, A))            # agent j acts a_j = o_j W_j + 0.1 eps
    std = 0.1

    def draw(S):
        o = rng.standard_normal((S, N, O)) * 0.5
        mean = np.einsum("sno,noa->sna", o, W)
        return o, mean, mean + std * rng.standard_normal(mean.shape)

    for _ in range(1500):
        o, _, a = draw(128)
        ag.take_step("approx", ag.approx_loss(o, a))
    o, mean, _ = draw(500)
    out = ag.approx(o[:, ag.modelled].transpose(1, 0, 2))
    est_mean = np.tanh(out[..., :A])
    true_mean = mean[:, ag.modelled].transpose(1, 0, 2)
    assert np.abs(est_mean - true_mean).mean() < 0.03
    assert np.exp(out[..., A:]).mean() == pytest.approx(std, rel=0.25)


def test_critic_target_uses_the_approximators():
    rng = np.random.default_rng(4)
    ag, b = agent(4, gamma=0.5), batch(rng, 5)
    t = ag.targets
    # a distinctive constant output for every target approximator: mean tanh(atanh(0.7)) = 0.7
    t["approx"].weights[-1][:] = 0.0
    t["approx"].biases[-1][:] = np.arctanh(0.7)
    y = ag.critic_target(b.next_obs, b.rew, b.done)
    own = np.tanh(t["actors"](b.next_obs.transpose(1, 0, 2)))
    for i in range(N):
        acts = np.full((5, N, A), 0.7)
        acts[:, i] = own[i]
        x = np.concatenate([b.next_obs.reshape(5, -1), acts.reshape(5, -1)], 1)
        q2 = t["critics"](x[None].repeat(N, 0))[i]
        r, d = 0.1 * b.rew[:, i:i + 1], b.done[:, i:i + 1]
        expect = r + 0.5 * (1 - d) * q2 + d * (0.5 / 0.5) * r
        np.testing.assert_allclose(y[i], expect, rtol=1e-12)
    plain = agent(4, gamma=0.5, policy_estimation=False)
    plain.targets = ag.targets
    assert not np.allclose(plain.critic_target(b.next_obs, b.rew, b.done), y)


def test_update_runs_and_reports(tmp_path):
    rng = np.random.default_rng(5)
    ag = agent(5)
    out = ag.update(batch(rng, 16))
    assert set(out) == {"approx", "critic", "q", "actor", "approx_error"} and ag.updates == 1
    assert all(np.isfinite(v) for v in out.values())


def test_non_finite_loss_stops_with_the_network_named():
    rng = np.random.default_rng(6)
    ag, b = agent(6), batch(rng, 8)
    b = b._replace(rew=np.full_like(b.rew, 1e308))
    with pytest.raises(NonFiniteLossError, match="critics loss"):
        with np.errstate(over="ignore", invalid="ignore"):
            ag.update(b)


def test_checkpoint_round_trip_reproduces_actions(tmp_path):
    rng = np.random.default_rng(7)
    ag = agent(7)
    ag.update(batch(rng, 16))
    path = checkpoint.save(tmp_path / "c.npz", ag.arrays(), ag.config, {"n_agents": N, "obs_dim": O})
    arrays, cfg, meta = checkpoint.load(path)
    assert cfg == ag.config and meta["obs_dim"] == O
    other = MADDPG(N, O, A, cfg, np.random.default_rng(99))
    other.load_arrays(arrays)
    obs = rng.standard_normal((10, N, O))
    np.testing.assert_array_equal(other.act(obs), ag.act(obs))
    np.testing.assert_array_equal(other.opts["critics"].m, ag.opts["critics"].m)
    assert other.updates == 1


def test_checkpoint_rejections(tmp_path):
    ag = agent(8)
    path = checkpoint.save(tmp_path / "c.npz", ag.arrays(), ag.config, {"n_agents": N, "obs_dim": O})
    wrong = MADDPG(N, O + 1, A, ag.config, np.random.default_rng(0))
    arrays, _, _ = checkpoint.load(path)
    with pytest.raises(ValueError, match=r"actors.params.*has shape"):
        wrong.load_arrays(arrays)
    data = dict(np.load(path, allow_pickle=False))
    data["format_version"] = np.array(99)
    np.savez(tmp_path / "v.npz", **data)
    with pytest.raises(ValueError, match="format version 99"):
        checkpoint.load(tmp_path / "v.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        checkpoint.load(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="does not exist"):
        checkpoint.load(tmp_path / "missing.npz")
    assert not list(tmp_path.glob("*.tmp.npz"))        # atomic writes leave no temporaries


def test_bad_arguments():
    ag = agent(9)
    with pytest.raises(ValueError, match=r"obs must have shape \(B, 3, 4\)"):
        ag.act(np.zeros((2, 4, 4)))
    with pytest.raises(ValueError, match="batch must hold"):
        ag.update(Batch(np.zeros((2, N, O)), np.zeros((2, N, 1)), np.zeros((2, N)),
                        np.zeros((2, N, O)), np.zeros((2, N))))
    with pytest.raises(ValueError, match="n_agents >= 2"):
        MADDPG(1, O, A, ag.config, np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown preset"):
        preset("fast")
    with pytest.raises(ValueError, match="gamma"):
        preset("paper").replace(gamma=1.0)


def test_public_losses_equal_the_phases_update_composes():
    """update() adds the ones column to the observations once (MADDPG.prepare) and composes
    the phases; the loss methods take (S, N, O) observations and must give the same losses
    and gradients. An observation of the wrong width is refused, not guessed at."""
    rng = np.random.default_rng(7)
    ag, b = agent(7), batch(rng, 9)
    spread(ag, rng)
    xo, act, rew, xn, done = ag.prepare(b)
    assert xo.shape == (9, N, O + 1) and (xo[..., -1] == 1).all()
    np.testing.assert_array_equal(xo[..., :-1], b.obs)
    np.testing.assert_array_equal(xn[..., :-1], b.next_obs)
    runs = []
    for public in (True, False):
        if public:
            y = ag.critic_target(b.next_obs, b.rew, b.done)
            losses = (ag.approx_loss(b.obs, b.act), ag.critic_loss(b.obs, b.act, y)[0],
                      ag.actor_loss(b.obs, b.act)[0])
        else:
            y = ag.target_values(xn, rew, done, ag.target_actions(xn), ag.target_means(xn))
            losses = (ag.approx_gradient(xo, act)[0], ag.critic_gradient(ag.critic_forward(xo, act), y)[0],
                      ag.actor_gradient(xo, act, ag.actor_forward(xo))[0])
        runs.append((y, losses, ag.approx.grads.copy(), ag.critics.grads.copy(), ag.actors.grads.copy()))
    for first, second in zip(*runs):
        np.testing.assert_array_equal(first, second)
    with pytest.raises(ValueError, match="obs must be an array"):
        ag.approx_loss(xo, b.act)
    with pytest.raises(ValueError, match="next_obs"):
        ag.critic_target(xn, b.rew, b.done)


def test_critic_target_leaves_the_callers_rewards_alone():
    """Issue 15: with S = 1 (or Fortran order) rew.T is contiguous already; the target must not
    scale the caller's array in place, so two calls give the same target."""
    rng = np.random.default_rng(3)
    for S, order in ((1, "C"), (5, "F")):
        ag, b = agent(3), batch(rng, S)
        rew = np.array(b.rew, order=order)
        keep = rew.copy()
        y1 = ag.critic_target(b.next_obs, rew, b.done)
        y2 = ag.critic_target(b.next_obs, rew, b.done)
        np.testing.assert_array_equal(rew, keep)
        np.testing.assert_array_equal(y1, y2)


def test_own_critics_ignore_the_other_agents():
    """critic_input="own" (independent DDPG): Q_i reads [o_i, a_i] only, so perturbing every
    other agent's observation and action leaves Q_i and its target unchanged."""
    rng = np.random.default_rng(4)
    ag, b = agent(4, critic_input="own"), batch(rng)
    spread(ag, rng)
    assert ag.critics.sizes[0] == O + A
    q = lambda obs, act: ag.critics.forward_ones(ag._critic_input(obs, act.transpose(1, 0, 2)))[0]
    for i in range(N):
        obs, act, nxt = b.obs.copy(), b.act.copy(), b.next_obs.copy()
        others = [j for j in range(N) if j != i]
        obs[:, others] += 5.0
        act[:, others] *= -1.0
        nxt[:, others] -= 3.0
        np.testing.assert_allclose(q(obs, act)[i], q(b.obs, b.act)[i], rtol=0, atol=1e-12)
        y0 = ag.critic_target(b.next_obs, b.rew, b.done)[i]
        np.testing.assert_allclose(ag.critic_target(nxt, b.rew, b.done)[i], y0, rtol=0, atol=1e-12)
        # ... while its own observation does move it
        obs[:, i] += 1.0
        assert np.abs(q(obs, act)[i] - q(b.obs, b.act)[i]).max() > 1e-6
    out = ag.update(b)
    assert np.isfinite(out["critic"]) and np.isfinite(out["actor"])
    with pytest.raises(ValueError, match="critic_input"):
        preset("smoke").replace(critic_input="both")


@given(st.integers(0, 2**31), st.integers(2, 6))
@settings(max_examples=10, deadline=None)
def test_own_critic_actor_loss_gradients(seed, S):
    rng = np.random.default_rng(seed)
    ag, b = agent(seed, critic_input="own"), batch(rng, S)
    spread(ag, rng)
    y = rng.standard_normal((N, S, 1))
    ag.critic_loss(b.obs, b.act, y)
    g = ag.critics.grads.copy()
    assert rel_error(g, numerical_grad(lambda: ag.critic_loss(b.obs, b.act, y)[0], ag.critics.params)) < 1e-6
    assume(kinks_ok(ag, b))
    ag.actor_loss(b.obs, b.act)
    g = ag.actors.grads.copy()
    assert rel_error(g, numerical_grad(lambda: ag.actor_loss(b.obs, b.act)[0], ag.actors.params)) < 1e-6
