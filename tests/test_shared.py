"""The shared learner (formation_np.learners.parameter_sharing), its replay rows and the "nearest" observation."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_np.learners import plain, plain_shared
from formation_np.config import EnvConfig, TrainConfig, preset
from formation_np.world.env import FormationEnv, observation_slices
from formation_np.ml.replay import NeighbourhoodReplay
from formation_np.world.scenario import Scenario
from formation_np.learners.parameter_sharing import SharedMADDPG, critic_width

LOCAL = EnvConfig(observation="nearest", robot="unicycle", k_nearest=3)


def _world(n, rng, cfg=LOCAL, B=3):
    starts = np.stack([np.cos(np.arange(n)), np.sin(1.7 * np.arange(n))], 1) * np.arange(1, n + 1)[:, None]
    offsets = 1.2 * np.stack([np.cos(2 * np.pi * np.arange(n) / n), np.sin(2 * np.pi * np.arange(n) / n)], 1) * max(1, n / 4)
    sc = Scenario(initial_positions=starts, offsets=offsets)
    env = FormationEnv(sc, cfg, B)
    return env, env.reset(rng, random_prob=1.0)


def _fill(buf, rng, n=4, steps=30, cfg=LOCAL, B=4):
    env, obs = _world(n, rng, cfg, B)
    for _ in range(steps):
        nbr, m = env.neighbours.copy(), env.neighbour_mask.copy()
        a = rng.uniform(-1, 1, (B, n, 2))
        o2, r, term, ended, _ = env.step(a)
        term = term | (rng.random(term.shape) < 0.1)          # some terminal rows, as collisions give
        buf.add_world(obs, a, r, o2, term, nbr, m, env.neighbours, env.neighbour_mask)
        obs = env.reset(rng, mask=ended) if ended.any() else o2


# ---- the local observation -------------------------------------------------------------------
def test_local_observation_on_a_hand_made_scene_pads_and_masks():
    # three robots on the x-axis at 0, 1, 3 m; k = 3 > N - 1 = 2: one padded slot
    sc = Scenario(initial_positions=[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]],
                  offsets=[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    env = FormationEnv(sc, EnvConfig(observation="nearest", robot="point", random_headings=False), 1)
    env.set_state([0], sc.initial_positions[None], np.zeros((1, 3)))
    obs = env.observe()[0, 0]                                     # robot 0
    sl = observation_slices(3, "nearest", "point", 3)
    assert obs.shape == (max(s.stop for s in sl.values()),)
    np.testing.assert_allclose(obs[sl["rel_pos"]], [1.0, 0.0, 3.0, 0.0, 0.0, 0.0])      # nearest first
    np.testing.assert_allclose(obs[sl["mask"]], [1.0, 1.0, 0.0])
    rob2 = env.observe()[0, 2]
    np.testing.assert_allclose(rob2[sl["rel_pos"]], [-2.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(rob2[sl["error"]], [-1.0, 0.0])                          # target at 2 m
    assert env.neighbours[0, 2, :2].tolist() == [1, 0]


def test_local_observation_is_in_the_estimate_frame():
    # the same scene turned by 90 degrees with the reference: the observation does not change
    p = np.array([[0.0, 0.0], [1.0, 0.3], [3.0, -0.5]])
    f = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    cfg = EnvConfig(observation="nearest", robot="point", random_headings=False)
    obs = []
    for th in (0.0, np.pi / 2):
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        sc = Scenario(initial_positions=p @ R.T, offsets=f, reference=[0.0, 0.0, th])
        env = FormationEnv(sc, cfg, 1)
        env.set_state([0], sc.initial_positions[None], np.zeros((1, 3)))
        obs.append(env.observe())
    np.testing.assert_allclose(obs[0], obs[1], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 8), seed=st.integers(0, 10_000))
def test_local_observation_is_invariant_to_renumbering(n, seed):
    """Renumbering the robots (their starts, headings and offsets) permutes the rows of the
    observation and changes nothing else, at the start and after steps."""
    rng = np.random.default_rng(seed)
    # x at least 1 m apart: a valid start for every draw (starts closer than a scenario allows
    # were drawn now and then, and the test failed on them)
    p = np.stack([2.0 * np.arange(n) + rng.uniform(-0.5, 0.5, n), rng.uniform(-3, 3, n)], 1)
    f = 1.5 * np.stack([np.arange(n), np.zeros(n)], 1)
    th = rng.uniform(-np.pi, np.pi, n)
    perm = rng.permutation(n)
    envs = []
    for order in (np.arange(n), perm):
        sc = Scenario(initial_positions=p[order], offsets=f[order], initial_headings=th[order])
        env = FormationEnv(sc, LOCAL, 1)
        env.set_state([0], sc.initial_positions[None], sc.initial_headings[None])
        envs.append(env)
    o0, o1 = envs[0].observe(), envs[1].observe()
    np.testing.assert_allclose(o1[0], o0[0][perm], atol=1e-12)
    for _ in range(3):
        a = rng.uniform(-1, 1, (1, n, 2))
        o0 = envs[0].step(a)[0]
        o1 = envs[1].step(a[:, perm])[0]
        np.testing.assert_allclose(o1[0], o0[0][perm], atol=1e-9)


def test_desired_velocity_entry_is_the_reference_feed_forward():
    sc = Scenario(initial_positions=[[0.0, 0.0], [2.0, 0.0]], offsets=[[-1.0, 0.0], [1.0, 0.0]],
                  reference_velocity=[0.1, -0.05, 0.0])
    env = FormationEnv(sc, EnvConfig(observation="nearest", robot="point"), 1)
    env.set_state([0], sc.initial_positions[None], np.zeros((1, 2)))
    sl = env.obs_slices()
    np.testing.assert_allclose(env.observe()[0, :, sl["ref_vel"]], [[0.1, -0.05], [0.1, -0.05]])
    # a turning reference: the desired points move by (R(w dt) - I) f / dt on top
    env.set_task([0], reference_velocity=[[0.0, 0.0, 0.05]])
    env.set_state([0], sc.initial_positions[None], np.zeros((1, 2)))
    d0 = env.desired().copy()
    v = env.observe()[0, :, sl["ref_vel"]]
    env.step(np.zeros((1, 2, 2)))
    np.testing.assert_allclose(v, (env.desired() - d0)[0] / env.config.dt, atol=1e-12)


# ---- the replay rows ---------------------------------------------------------------------
def test_neighbourhood_rows_hold_the_neighbours_in_distance_order():
    rng = np.random.default_rng(0)
    env, obs = _world(5, rng, B=2)
    buf = NeighbourhoodReplay(100, env.obs_dim, 2, 3, np.float64)
    nbr, m = env.neighbours.copy(), env.neighbour_mask.copy()
    a = rng.uniform(-1, 1, (2, 5, 2))
    o2, r, term, _, _ = env.step(a)
    buf.add_world(obs, a, r, o2, term, nbr, m, env.neighbours, env.neighbour_mask)
    rows = buf.sample(1, rng)
    b = buf.batch_type(*buf._split(buf.rows[:10]))
    # robot i of world 0 is row i: its slot m holds the m-th nearest robot's observation and action
    for i in range(5):
        order = nbr[0, i]
        np.testing.assert_allclose(b.nbr_obs[i], obs[0, order])
        np.testing.assert_allclose(b.nbr_act[i], a[0, order])
        np.testing.assert_allclose(b.next_nbr_obs[i], o2[0, env.neighbours[0, i]])
    assert rows.obs.shape == (1, env.obs_dim)


def test_critic_input_is_ordered_by_distance():
    """The critic's slot 1 is the nearest neighbour, slot 2 the second nearest, ...: the
    distances of the stored neighbours' relative positions increase slot by slot."""
    rng = np.random.default_rng(3)
    env, obs = _world(6, rng, B=4)
    sl = env.obs_slices()
    dist = np.linalg.norm(obs[..., sl["rel_pos"]].reshape(4, 6, 3, 2), axis=-1)
    assert np.all(np.diff(dist, axis=-1) >= 0)
    buf = NeighbourhoodReplay(200, env.obs_dim, 2, 3, np.float64)
    _fill(buf, rng, n=6)
    b = buf.batch_type(*buf._split(buf.rows[:len(buf)]))
    ag = SharedMADDPG(env.obs_dim, 2, 3, TrainConfig(dtype="float64"), rng)
    x = ag._critic_input(b.obs, b.act, b.nbr_obs, b.nbr_act, b.nbr_mask)[0]
    O = env.obs_dim
    own = x[:, :O]
    for m in range(3):
        slot = x[:, (m + 1) * (O + 2):(m + 1) * (O + 2) + O]
        np.testing.assert_allclose(slot, b.nbr_obs[:, m])
    # the own observation's rel_pos entries say the slots' robots are nearest first
    rel = own[:, sl["rel_pos"]].reshape(-1, 3, 2)
    assert np.all(np.diff(np.linalg.norm(rel, axis=-1), axis=-1) >= 0)
    assert x.shape[1] == critic_width(O, 2, 3) + 1


# ---- the update: plain == fast ------------------------------------------------------------
CAPPED = {"actor_error_clip": 1.0, "learner": "shared", "env": LOCAL}    # the actor's view capped


@pytest.mark.parametrize("changes", [{}, {"policy_estimation": False}, {"absorbing_collision": False},
                                     CAPPED, {**CAPPED, "policy_estimation": False}])
def test_plain_shared_update_equals_the_fast_one(changes):
    rng = np.random.default_rng(1)
    cfg = TrainConfig(dtype="float64", hidden=(16, 16), gamma=0.9, **changes)
    env, _ = _world(4, rng)
    buf = NeighbourhoodReplay(2000, env.obs_dim, 2, 3, np.float64)
    _fill(buf, rng, n=3)                       # N - 1 < k: padded slots
    _fill(buf, rng, n=5)
    fast = SharedMADDPG(env.obs_dim, 2, 3, cfg, np.random.default_rng(7))
    ref = plain_shared.SharedAgent.from_fast(fast)
    errors = []
    for _ in range(20):
        b = buf.sample(64, rng)
        errors.append(np.linalg.norm(b.obs[:, env.obs_slices()["error"]], axis=-1))
        fast.update(b)
        plain_shared.update(ref, b)
    if cfg.actor_error_clip:            # the cap was at work: the actor saw other inputs than the critic
        assert (np.concatenate(errors) > cfg.actor_error_clip).mean() > 0.3
        obs = b.obs[:8]
        seen = fast.view(obs)
        assert not np.array_equal(seen, obs) and np.linalg.norm(seen[:, env.obs_slices()["error"]], axis=-1).max() <= 1.0 + 1e-12
        np.testing.assert_array_equal(fast.policy(obs), fast.policy(seen))     # deployed: the same view
    for name, net in (("actors", ref.actor), ("critics", ref.critic), ("approx", ref.approx)):
        got = plain.from_stack(getattr(fast, name), 0)
        for x, y in zip(got.params(), net.params()):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-10, err_msg=name)
        tgt = {"actors": ref.actor_t, "critics": ref.critic_t, "approx": ref.approx_t}[name]
        for x, y in zip(plain.from_stack(fast.targets[name], 0).params(), tgt.params()):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-10, err_msg=name + " target")


def test_shared_update_learns_and_refuses_bad_batches():
    rng = np.random.default_rng(2)
    cfg = TrainConfig(hidden=(16, 16))
    env, _ = _world(4, rng)
    buf = NeighbourhoodReplay(2000, env.obs_dim, 2, 3)
    _fill(buf, rng, n=4)
    ag = SharedMADDPG(env.obs_dim, 2, 3, cfg, rng)
    losses = [ag.update(buf.sample(128, rng))["approx"] for _ in range(150)]
    assert np.mean(losses[-20:]) < np.mean(losses[:20])          # the approximator fits the actions
    b = buf.sample(8, rng)
    with pytest.raises(ValueError, match="nbr_obs"):
        ag.update(b._replace(nbr_obs=b.nbr_obs[:, :2]))
    with pytest.raises(TypeError, match="add_world"):
        buf.add(*b[:5])
    # any number of robots: the policy takes (B, N, O) for N = 3 and N = 8 alike
    for n in (3, 8):
        e, o = _world(n, rng, B=2)
        assert ag.policy(o).shape == (2, n, 2)


def test_shared_checkpoint_round_trip(tmp_path):
    from formation_np.training import checkpoint
    from formation_np.evaluation.rollouts import load_policy
    cfg = preset("general").replace(hidden=(16, 16))
    rng = np.random.default_rng(0)
    ag = SharedMADDPG(25, 2, 3, cfg, rng)
    checkpoint.save(tmp_path / "g.npz", ag.arrays(), cfg, {"obs_dim": 25, "learner": "shared"})
    policy, cfg2, meta = load_policy(tmp_path / "g.npz")
    obs = rng.standard_normal((2, 7, 25))
    np.testing.assert_array_equal(policy(obs), ag.policy(obs))
    assert cfg2 == cfg


@pytest.mark.breaks
def test_plain_shared_update_equals_the_fast_one_when_the_log_std_is_clamped():
    """The shared approximator's raw log-std outside [LOG_STD_MIN, LOG_STD_MAX] (one output 6
    above the top on every row, the other about half its rows below the bottom): the plain
    reference's updates still equal the fast ones, and the wholly clamped output gets no
    gradient. Catches: a clamp that passes the gradient outside its range (plain or fast)."""
    rng = np.random.default_rng(3)
    cfg = TrainConfig(dtype="float64", hidden=(16, 16), gamma=0.9)
    env, _ = _world(4, rng)
    buf = NeighbourhoodReplay(2000, env.obs_dim, 2, 3, np.float64)
    _fill(buf, rng, n=3)
    _fill(buf, rng, n=5)
    fast = SharedMADDPG(env.obs_dim, 2, 3, cfg, np.random.default_rng(7))
    lo, hi = plain.LOG_STD_MIN, plain.LOG_STD_MAX
    fast.approx.params[:] = rng.uniform(-0.3, 0.3, fast.approx.params.shape)   # O(1) outputs
    fast.approx.biases[-1][0, 0, 2:] = [hi + 6.0, lo]
    fast.targets["approx"].params[:] = fast.approx.params
    ref = plain_shared.SharedAgent.from_fast(fast)
    b = buf.sample(64, rng)
    raw = fast.approx(b.nbr_obs[b.nbr_mask > 0][None])[0, :, 2:]
    assert (raw[:, 0] > hi).all() and 0.2 < (raw[:, 1] < lo).mean() < 0.8
    for _ in range(5):
        fast.update(b)
        plain_shared.update(ref, b)
        b = buf.sample(64, rng)
    got = plain.from_stack(fast.approx, 0)
    for x, y in zip(got.params(), ref.approx.params()):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-10)
    # the wholly clamped output's bias never moved (its gradient is zero, so is its Adam step)
    assert got.b[-1][2] == hi + 6.0


@pytest.mark.breaks
@pytest.mark.parametrize("estimation", [True, False])
def test_shared_update_reports_the_mean_q_of_the_replayed_actions(estimation):
    """SharedMADDPG.update()["q"] is the mean over the batch of Q(o_i, a_i, {o_j, a_j}, m) of
    the replayed actions, by the critic as the update found it, computed here with the plain
    reference; not the mean target y of Eq. (13). Catches: the reported Q being the target's
    mean."""
    rng = np.random.default_rng(4)
    cfg = TrainConfig(dtype="float64", hidden=(16, 16), gamma=0.9, policy_estimation=estimation)
    env, _ = _world(4, rng)
    buf = NeighbourhoodReplay(2000, env.obs_dim, 2, 3, np.float64)
    _fill(buf, rng, n=4)
    fast = SharedMADDPG(env.obs_dim, 2, 3, cfg, np.random.default_rng(8))
    for net in (fast.critics, fast.targets["critics"]):              # O(1) values, apart
        net.params[:] = rng.uniform(-0.5, 0.5, net.params.shape)
    b = buf.sample(64, rng)
    x = plain_shared.critic_input(b.obs, b.act, b.nbr_obs, b.nbr_act, b.nbr_mask)
    q = float(plain.forward(plain.from_stack(fast.critics, 0), x)[0].mean())
    y = float(fast.critic_target(b).mean())
    assert abs(q - y) > 1e-2
    assert fast.update(b)["q"] == pytest.approx(q, rel=1e-12, abs=1e-14)
