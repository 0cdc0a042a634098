"""The formation world: reward (16), collision rule (§6.4), batching, observations, scenarios."""
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv, observation_map
from formation_np.world.scenario import Scenario, load_scenario, paper_scenario, random_positions

RNG = lambda s=0: np.random.default_rng(s)


def paper_env(B=1, **cfg):
    cfg.setdefault("random_headings", False)
    env = FormationEnv(config=EnvConfig(**cfg), n_envs=B)
    env.reset(RNG(), random_prob=0.0)
    return env


def test_paper_start_does_not_end_at_step_0_but_literal_rule_does():
    env = paper_env(robot="point")
    assert env.prev_nearest.min() == pytest.approx(np.hypot(2.135 - 1.78, 2.135 - 1.80))   # 0.49 m
    _, _, term, ended, _ = env.step(np.zeros((1, 4, 2)))
    assert not ended.any() and not term.any()
    lit = paper_env(robot="point", collision_rule="literal")
    _, r, term, ended, _ = lit.step(np.zeros((1, 4, 2)))
    assert ended[0] and term[0, 1] and term[0, 3] and r[0, 1] == -10.0


def test_reward_on_hand_worked_case():
    env = paper_env(robot="point")
    _, r, _, _, _ = env.step(np.zeros((1, 4, 2)))       # at rest: r_i = -(|dx| + |dy|)
    starts, targets = np.array(paper_scenario().initial_positions), np.array(paper_scenario().offsets)
    np.testing.assert_allclose(r[0], -np.abs(targets - starts).sum(1))
    np.testing.assert_allclose(r[0, 0], -(abs(1.5 + 1.83) + abs(1.5 + 1.82)))


def test_head_on_approach_triggers_collision_and_ends_episode():
    sc = Scenario(initial_positions=[[-1.0, 0.0], [1.0, 0.0]], offsets=[[1.0, 0.0], [-1.0, 0.0]])
    env = FormationEnv(sc, EnvConfig(robot="point", random_headings=False), 1)
    env.reset(RNG(), random_prob=0.0)
    push = np.array([[[1.0, 0.0], [-1.0, 0.0]]])
    for k in range(20):
        _, r, term, ended, info = env.step(push)
        if ended[0]:
            break
    assert ended[0] and term[0].all() and np.all(r[0] == -10.0)
    assert info["nearest"][0, 0] < 0.6


def test_time_limit_ends_without_terminal():
    env = paper_env(robot="point", episode_steps=3)
    for _ in range(3):
        _, _, term, ended, _ = env.step(np.zeros((1, 4, 2)))
    assert ended[0] and not term.any()


@given(st.sampled_from(["point", "unicycle"]), st.sampled_from(["all", "paper"]),
       st.integers(0, 2**31))
def test_batched_equals_one_by_one(robot, obs, seed):
    rng = RNG(seed)
    B = 3
    cfg = EnvConfig(robot=robot, observation=obs)
    p = random_positions(rng, B, 4)
    th = rng.uniform(-np.pi, np.pi, (B, 4))
    acts = rng.uniform(-1.5, 1.5, (5, B, 4, 2))
    big = FormationEnv(config=cfg, n_envs=B)
    big.set_state(np.arange(B), p, th)
    outs = [big.step(a) for a in acts]
    for b in range(B):
        one = FormationEnv(config=cfg, n_envs=1)
        one.set_state([0], p[b:b + 1], th[b:b + 1])
        for k, a in enumerate(acts):
            o, r, term, ended, _ = one.step(a[b:b + 1])
            np.testing.assert_allclose(o[0], outs[k][0][b], atol=1e-12)
            np.testing.assert_allclose(r[0], outs[k][1][b], atol=1e-12)
            assert (term[0] == outs[k][2][b]).all() and ended[0] == outs[k][3][b]


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi, np.pi), st.sampled_from(["point", "unicycle"]))
def test_observation_invariant_to_shifted_rotated_reference(x, y, th, robot):
    """The whole task moved by a rigid transform gives the same observations."""
    base = paper_scenario()
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = Scenario(initial_positions=base.initial_positions @ R.T + [x, y], offsets=base.offsets,
                     initial_headings=base.initial_headings + th, reference=[x, y, th])
    envs = []
    for sc in (base, moved):
        e = FormationEnv(sc, EnvConfig(robot=robot, random_headings=False), 1)
        envs.append((e, e.reset(RNG(), random_prob=0.0)))
    np.testing.assert_allclose(envs[0][1], envs[1][1], atol=1e-9)
    a = RNG(1).uniform(-1, 1, (1, 4, 2))
    o0, o1 = envs[0][0].step(a)[0], envs[1][0].step(a)[0]
    np.testing.assert_allclose(o0, o1, atol=1e-9)


def test_observation_slices_match_docstring_table():
    env = paper_env(robot="unicycle")
    o = env.observe()[0]
    assert o.shape == (4, 20) == (4, env.obs_dim)
    np.testing.assert_allclose(o[0, 2:4], env.desired()[0, 0] - env.p[0, 0])      # theta_c = 0
    np.testing.assert_allclose(o[0, 4:6], env.p[0, 1] - env.p[0, 0])
    np.testing.assert_allclose(o[0, 18:20], [1.0, 0.0])                           # heading 0
    assert FormationEnv(config=EnvConfig(robot="point", observation="paper")).obs_dim == 6


def test_unicycle_limits_hold_in_env():
    env = paper_env(B=4, robot="unicycle")
    env.reset(RNG(3), random_prob=1.0)
    for _ in range(30):
        th = env.theta.copy()
        r = env.axle.copy()
        env.step(RNG().uniform(-5, 5, (4, 4, 2)))
        dth = (env.theta - th + np.pi) % (2 * np.pi) - np.pi
        assert np.all(np.abs(dth) <= 0.2 * 1.0 + 1e-9)
        assert np.all(np.linalg.norm(env.axle - r, axis=-1) <= 0.2 * 1.0 + 1e-9)


def test_consensus_in_env_converges_from_own_estimates():
    env = paper_env(robot="point", initial_estimate="own", episode_steps=500)
    for _ in range(300):
        env.step(np.zeros((1, 4, 2)))
    np.testing.assert_allclose(env.est[0], np.zeros((4, 3)), atol=1e-3)


def test_moving_reference_moves_the_targets():
    sc = Scenario(reference_velocity=[0.1, 0.0, 0.0])
    env = FormationEnv(sc, EnvConfig(robot="point", random_headings=False), 1)
    env.reset(RNG(), random_prob=0.0)
    for _ in range(10):
        env.step(np.zeros((1, 4, 2)))
    np.testing.assert_allclose(env.desired()[0], np.array(sc.offsets) + [0.2, 0.0], atol=1e-9)


def test_bad_actions_and_arguments():
    env = paper_env()
    with pytest.raises(ValueError, match=r"action must have shape \(B, N, 2\) = \(1, 4, 2\)"):
        env.step(np.zeros((1, 3, 2)))
    bad = np.zeros((1, 4, 2))
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(bad)
    bad[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(bad)
    with pytest.raises(ValueError, match="robot must be one of"):
        EnvConfig(robot="tank")
    with pytest.raises(ValueError, match="collision_rule"):
        EnvConfig(collision_rule="soft")
    with pytest.raises(ValueError, match="safe_distance"):
        Scenario(safe_distance=-0.6)
    with pytest.raises(ValueError, match="offsets must have one"):
        Scenario(offsets=[[1, 1]] * 3)
    with pytest.raises(ValueError, match="N >= 2"):
        Scenario(initial_positions=[[0, 0]], offsets=[[0, 0]])
    with pytest.raises(ValueError, match="n_envs"):
        FormationEnv(n_envs=0)


def write(tmp_path, obj, text=None):
    f = tmp_path / "s.json"
    f.write_text(text if text is not None else json.dumps(obj))
    return f


def test_scenario_file_round_trip_any_n(tmp_path):
    ang = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    hexagon = np.stack([np.cos(ang), np.sin(ang)], 1) * 1.5
    f = write(tmp_path, {"initial_positions": (hexagon * 1.6).tolist(), "offsets": hexagon.tolist(),
                         "graph": "complete", "safe_distance": 0.5, "reference": [1, 2, 0.3]})
    sc = load_scenario(f)
    assert sc.n_agents == 6 and sc.safe_distance == 0.5
    env = FormationEnv(sc, EnvConfig(robot="point"), 2)
    assert env.reset(RNG()).shape == (2, 6, env.obs_dim) and env.obs_dim == 24


@pytest.mark.parametrize("obj, text, match", [
    ({"offsets": [[0, 0], [1, 1]]}, None, "missing key 'initial_positions'"),
    ({"initial_positions": [[0, 0], [1, 1]], "offsets": [[0, 0]]}, None, "offsets must have one"),
    ({"initial_positions": [[0, 0], [1, 1]], "offsets": [[0, 0], [1, 1]], "speed": 2}, None, "unknown key"),
    ({"initial_positions": [[0, 0], [1, 1]], "offsets": [[0, 0], [1, 1]], "v_max": "fast"}, None, "'v_max' must be a number"),
    ({"initial_positions": [[0, 0], [1, "a"]], "offsets": [[0, 0], [1, 1]]}, None, "'initial_positions' must hold numbers"),
    ({"initial_positions": [[0, 0], [1, 1]], "offsets": [[0, 0], [1, 1]], "reference": [0, 0]}, None, "reference must be"),
    ({"initial_positions": [[0, 0], [1, 1]], "offsets": [[0, 0], [1, 1]], "graph": [[0, 3]]}, None, "graph edge"),
    (None, "{not json", "not valid JSON"),
    (None, "[1, 2]", "must hold a JSON object"),
])
def test_malformed_scenario_files(tmp_path, obj, text, match):
    with pytest.raises(ValueError, match=match):
        load_scenario(write(tmp_path, obj, text))


def test_random_starts_respect_separation_and_seed():
    a = random_positions(RNG(5), 20, 4, 2.5, 0.8)
    b = random_positions(RNG(5), 20, 4, 2.5, 0.8)
    np.testing.assert_array_equal(a, b)
    d = np.linalg.norm(a[:, :, None] - a[:, None], axis=-1) + np.eye(4) * 9
    assert d.min() >= 0.8 and np.abs(a).max() <= 2.5
    with pytest.raises(ValueError, match="could not place"):
        random_positions(RNG(), 1, 30, 0.5, 0.8, max_tries=20)


@pytest.mark.parametrize("changes", [{"link_dropout": 0.5}, {"switch_every": 5}, {"link_dropout": 0.3, "switch_every": 3}])
def test_consensus_converges_with_intermittent_or_switching_links(changes):
    cfg = EnvConfig(robot="point", initial_estimate="own", episode_steps=1000, random_headings=False, **changes)
    env = FormationEnv(config=cfg, n_envs=2)
    env.reset(RNG(), random_prob=0.0)
    for _ in range(500):
        env.step(np.zeros((2, 4, 2)))
    np.testing.assert_allclose(env.est, 0.0, atol=1e-3)


@given(st.sampled_from(["point", "unicycle"]), st.sampled_from(["all", "paper"]),
       st.integers(0, 2**31))
def test_observation_equals_the_table_robot_by_robot(robot, observation, seed):
    """observe() (one matrix product and a rotation) against the docstring's table, written out
    for each robot with its rotation matrix, after a few steps with turned estimates."""
    rng = RNG(seed)
    env = FormationEnv(config=EnvConfig(robot=robot, observation=observation), n_envs=2)
    env.set_state(np.arange(2), random_positions(rng, 2, 4), rng.uniform(-np.pi, np.pi, (2, 4)))
    env.est = env.est + rng.uniform(-1, 1, env.est.shape) * [0.5, 0.5, 3.0]   # turned frames
    env._set_frame()
    for _ in range(3):
        obs = env.step(rng.uniform(-1, 1, (2, 4, 2)))[0]
    for b in range(2):
        for i in range(4):
            th = env.est[b, i, 2]
            Rt = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])   # R(-theta_ci)
            p, v = env.p[b], env.vel[b]
            err = env.desired()[b, i] - p[i]
            if observation == "all":
                others = [j for j in range(4) if j != i]
                vecs = [env.q[b, i], err] + [p[j] - p[i] for j in others] + [v[j] - v[i] for j in others]
            else:
                vecs = [p[i] - env.est[b, i, :2], env.q[b, i], err]
            if robot == "unicycle":
                vecs.append(v[i])
            want = np.concatenate([Rt @ x for x in vecs])
            if robot == "unicycle":
                rel = env.theta[b, i] - th
                want = np.concatenate([want, [np.cos(rel), np.sin(rel)]])
            np.testing.assert_allclose(obs[b, i], want, atol=1e-12)


@pytest.mark.parametrize("robot", ["point", "unicycle"])
def test_reset_of_some_environments_returns_the_fresh_observation(robot):
    """reset(mask) recomputes only the reset rows of the last step's observation: it must
    equal observe() from scratch, and leave the array step() returned untouched."""
    rng = RNG(4)
    env = FormationEnv(config=EnvConfig(robot=robot), n_envs=5)
    env.reset(rng)
    for _ in range(3):
        stepped = env.step(rng.uniform(-1, 1, (5, 4, 2)))[0]
    kept = stepped.copy()
    mask = np.array([True, False, True, False, False])
    obs = env.reset(rng, mask=mask)
    np.testing.assert_array_equal(stepped, kept)
    np.testing.assert_allclose(obs, env.observe(), atol=1e-12)
    assert not np.allclose(obs[mask], kept[mask]) and np.array_equal(obs[~mask], kept[~mask])


def test_nearest_distances_equal_the_pair_distance_minimum():
    from formation_np.world.env import nearest_distances, pair_distances
    p = random_positions(RNG(5), 7, 5, min_separation=0.1)
    np.testing.assert_allclose(nearest_distances(p), pair_distances(p).min(-1), rtol=1e-13)


@pytest.mark.parametrize("robot", ["point", "unicycle"])
def test_state_and_load_state_continue_the_run_bit_for_bit(robot):
    """state() -> load_state() into a fresh world of the same configuration: the next steps
    and restarts (link dropout draws included) are bit for bit those of the world that was
    never copied; a state of another size is refused, naming the entry."""
    cfg = EnvConfig(robot=robot, link_dropout=0.3, reward="progress")
    a, b = FormationEnv(None, cfg, 3), FormationEnv(None, cfg, 3)
    rng = np.random.default_rng(0)
    a.reset(rng)
    for _ in range(4):
        a.step(rng.uniform(-1, 1, (3, 4, 2)))
    b.load_state(a.state())
    acts = rng.uniform(-1, 1, (5, 3, 4, 2))
    rng_b = np.random.default_rng()
    rng_b.bit_generator.state = rng.bit_generator.state
    for k in range(5):
        outs = [env.step(acts[k]) for env in (a, b)]
        for x, y in zip(outs[0][:4], outs[1][:4]):
            np.testing.assert_array_equal(x, y)
        mask = np.array([k % 2 == 0, False, True])
        np.testing.assert_array_equal(a.reset(rng, mask), b.reset(rng_b, mask))
    sa, sb = a.state(), b.state()
    assert sa.keys() == sb.keys() and set(FormationEnv.STATE_FIELDS) < set(sa)
    for k in sa:
        if k != "link_rng":
            np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    assert sa["link_rng"] == sb["link_rng"]
    with pytest.raises(ValueError, match="'p' has shape"):
        FormationEnv(None, cfg, 2).load_state(sa)
    with pytest.raises(ValueError, match="no 'theta'"):
        b.load_state({k: v for k, v in sa.items() if k != "theta"})


# ---- the horizon preset's world: the velocity action, the progress reward, close-pair starts
def test_velocity_action_steers_q_to_the_set_point_within_a_max():
    cfg = EnvConfig(robot="point", action="velocity", random_headings=False, a_max=3.0)
    env = FormationEnv(None, cfg, 1)
    env.set_state([0], paper_scenario().initial_positions[None], np.zeros((1, 4)))
    a = np.array([[[0.5, 0.0], [0.0, -0.2], [1.0, 1.0], [0.0, 0.0]]])
    env.step(a)
    # 0.5 m/s needs 2.5 m/s^2 for one 0.2 s step: reached; (1, 1) is capped at |q| = v_max = 1 and
    # its 3.5 m/s^2 a component clipped to a_max = 3 m/s^2 (0.6 m/s a step)
    np.testing.assert_allclose(env.q[0, 0], [0.5, 0.0])
    np.testing.assert_allclose(env.q[0, 1], [0.0, -0.2])
    np.testing.assert_allclose(env.q[0, 2], [0.6, 0.6])
    np.testing.assert_allclose(env.q[0, 3], [0.0, 0.0])
    env.step(a)
    np.testing.assert_allclose(env.q[0, 2], [2 ** -0.5, 2 ** -0.5])


def test_progress_reward_on_a_hand_worked_step_and_non_terminal_collisions():
    cfg = EnvConfig(robot="point", action="velocity", reward="progress", collision_ends_episode=False,
                    random_headings=False, progress_weight=5.0, error_weight=0.1, effort_weight=0.05)
    env = FormationEnv(None, cfg, 1)
    start = np.array([[[1.5, 1.0], [-1.5, 1.5], [1.5, -1.5], [-1.5, -1.5]]])   # robot 1 0.5 m below
    env.set_state([0], start, np.zeros((1, 4)))
    a = np.array([[[0.0, 0.5], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])            # 0.5 m/s up, 0.2 s
    _, r, term, ended, _ = env.step(a)
    # ||e||_1: 0.5 -> 0.4; r = 5 (0.5 - 0.4) - 0.1 * 0.4 - 0.05 * 0.25
    assert r[0, 0] == pytest.approx(0.5 - 0.04 - 0.0125)
    np.testing.assert_allclose(r[0, 1:], 0.0)
    # two robots driven into each other: -10 each, but nothing is terminal and the episode goes on
    env.set_state([0], np.array([[[0.0, 0.0], [0.5, 0.0], [1.5, -1.5], [-1.5, -1.5]]]), np.zeros((1, 4)))
    _, r, term, ended, info = env.step(np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]]))
    assert info["collided"][0, :2].all() and np.all(r[0, :2] == -10.0)
    assert not term.any() and not ended.any()


def test_close_pair_starts_put_one_pair_inside_the_safe_distance_and_no_closer():
    from formation_np.world.env import CLOSE_PAIR, close_pair, nearest_distances
    rng = np.random.default_rng(0)
    from formation_np.world.scenario import random_positions
    p = random_positions(rng, 50, 4, 2.5, 0.8)
    q = np.array([close_pair(rng, x, 2.5) for x in p])
    d = nearest_distances(q)
    assert np.all(d.min(1) >= CLOSE_PAIR[0]) and np.all(d.min(1) <= CLOSE_PAIR[1])
    assert np.all(np.abs(q) <= 2.5)
    assert (np.abs(q - p) > 0).any(-1).sum(1).max() == 1          # exactly one robot moved
    # in the env: only training resets, and only as often as asked
    env = FormationEnv(None, EnvConfig(random_start_prob=1.0, close_pair_prob=0.5), 400)
    env.reset(np.random.default_rng(1))
    frac = (nearest_distances(env.p).min(1) < 0.8).mean()
    assert 0.4 < frac < 0.6


# ---- what the world carries from one step to the next: the progress reward's and the deepening
# rule's "last step", the links of the consensus step
@pytest.mark.breaks
@pytest.mark.parametrize("robot", ["point", "unicycle"])
def test_progress_reward_pays_the_distance_closed_since_the_last_step(robot):
    """reward="progress": r_t = k_p (||e_t-1|| - ||e_t||) - k_e ||e_t|| - k_a ||a_t||^2
    - k_q ||(q_t - q_t-1) / (a_max dt)||^2, where e_t-1 is the error after the *last* step (after
    a reset: at the new start), on a random walk; a colliding robot gets -10 instead."""
    cfg = EnvConfig(robot=robot, reward="progress", error_norm="l2", collision_ends_episode=False,
                    episode_steps=1000, progress_weight=5.0, error_weight=0.3, effort_weight=0.05,
                    accel_weight=0.2)
    B, rng = 6, RNG(2)
    env = FormationEnv(None, cfg, B)
    env.reset(rng, random_prob=1.0)
    error = lambda: np.linalg.norm(env.desired() - env.p, axis=-1)    # ||e_i||_2, (B, N) m
    e_prev, paid = error(), 0
    for t in range(12):
        if t == 6:                                                     # some episodes start anew
            mask = np.arange(B) % 2 == 0
            env.reset(rng, mask=mask, random_prob=1.0)
            e_prev = np.where(mask[:, None], error(), e_prev)
        a, q_old = rng.uniform(-1, 1, (B, 4, 2)), env.q.copy()
        _, r, _, _, info = env.step(a)
        e = error()
        dq = (env.q - q_old) / (cfg.a_max * cfg.dt)
        want = 5.0 * (e_prev - e) - 0.3 * e - 0.05 * (a * a).sum(-1) - 0.2 * (dq * dq).sum(-1)
        ok = ~info["collided"]
        np.testing.assert_allclose(r[ok], want[ok], rtol=0, atol=1e-12, err_msg=f"step {t}")
        np.testing.assert_array_equal(r[~ok], cfg.collision_reward)
        paid += ok.sum()
        e_prev = e
    assert paid >= 0.8 * 12 * B * 4                                     # mostly progress, few -10


@pytest.mark.breaks
def test_deepening_rule_compares_with_the_last_steps_distance():
    """collision_rule="deepening": robot i collides at step t iff its nearest-neighbour distance
    L_t is below the safe distance and below L_t-1, the distance after the *last* step (at the
    start for the first step). A random walk from starts with one pair inside the safe distance,
    on which comparing with the start's distance would decide otherwise often."""
    cfg = EnvConfig(robot="point", collision_ends_episode=False, episode_steps=1000,
                    random_start_prob=1.0, close_pair_prob=1.0)
    B, rng = 16, RNG(5)
    env = FormationEnv(None, cfg, B)
    env.reset(rng)
    from formation_np.world.env import nearest_distances
    d = env.scenario.safe_distance
    start = prev = nearest_distances(env.p)
    assert (start < d).any(1).all()                                    # one close pair in each
    differs = 0
    for t in range(15):
        _, r, _, _, info = env.step(0.3 * rng.uniform(-1, 1, (B, 4, 2)))
        near = info["nearest"]
        np.testing.assert_allclose(near, nearest_distances(env.p), rtol=0, atol=1e-12)
        want = (near < d) & (near < prev)
        np.testing.assert_array_equal(info["collided"], want, err_msg=f"step {t}")
        np.testing.assert_array_equal(r[want], cfg.collision_reward)
        differs += np.sum(want != ((near < d) & (near < start)))
        prev = near
    assert differs >= 10


RING4_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0)]          # graph_edges("ring", 4)


def ring_links_used(before, after, eps):
    """The links of the 4-ring's edges (B, 4), in RING4_EDGES order, that a consensus step from
    estimates ``before`` to ``after`` (B, 4, 3) used, read off the followers 1, 2, 3 (no pinning):
    x'_i - x_i = eps sum_j l_ij (x_j - x_i) for the planar parts, two equations in the two links
    of robot i. Also returns each solve's condition number; edges 1 and 2 are read twice (robots
    1 and 2, robots 2 and 3), and must agree."""
    x, y = before[..., :2], after[..., :2]
    links, conds, again = np.zeros((len(x), 4)), [], {}
    for i, (j, k, ej, ek) in {1: (0, 2, 0, 1), 2: (1, 3, 1, 2), 3: (2, 0, 2, 3)}.items():
        M = eps * np.stack([x[:, j] - x[:, i], x[:, k] - x[:, i]], -1)        # (B, 2, 2)
        conds.append(np.linalg.cond(M))
        ll = np.linalg.solve(M, (y[:, i] - x[:, i])[..., None])[..., 0]       # (B, 2)
        if i == 2:
            again = {ej: ll[:, 0], ek: ll[:, 1]}
        else:
            links[:, ej], links[:, ek] = ll[:, 0], ll[:, 1]
    for e, ll in again.items():
        np.testing.assert_allclose(ll, links[:, e], atol=1e-6)               # a link is symmetric
    return links, np.max(conds)


def lossy_env(B=8, **changes):
    """Point robots on the paper's 4-ring, each starting from its own estimate (so that the
    estimates disagree and every working link moves them), at random starts. (As they converge,
    the differences line up with the slowest mode and the links can no longer be read off: a
    few steps only.)"""
    cfg = EnvConfig(robot="point", initial_estimate="own", episode_steps=1000, **changes)
    env = FormationEnv(None, cfg, B)
    env.reset(RNG(3), random_prob=1.0)
    assert env.scenario.graph == "ring" and env.config.leaders == (0,)
    return env


def links_per_step(env, steps):
    """The links (steps, B, 4) that ``steps`` zero-action steps of ``lossy_env`` used in their
    consensus steps, read off the estimates (ring_links_used); each one is 0 or 1."""
    out = []
    for _ in range(steps):
        before = env.est.copy()
        env.step(np.zeros((env.B, 4, 2)))
        links, cond = ring_links_used(before, env.est, env.config.consensus_eps)
        assert cond < 1e7                   # the links can be read off (not collinear)
        np.testing.assert_allclose(links, np.round(links), atol=1e-6)
        out.append(np.round(links))
    return np.array(out)


@pytest.mark.breaks
def test_link_dropout_fails_each_link_with_its_probability_in_the_consensus_step():
    """link_dropout = 0.4: in the consensus step of every env step each link of G is either
    working (l = 1) or failed (l = 0), both ends agree, and about 40 % fail (1280 links drawn:
    the standard error of the share is 0.014). Without dropout every link works."""
    for p in (0.4, 0.0):
        failed = 1.0 - links_per_step(lossy_env(B=32, link_dropout=p), 10).mean()
        assert (0.33 < failed < 0.47) if p else failed == 0.0, (p, failed)


@pytest.mark.breaks
def test_switching_graph_uses_its_even_then_its_odd_edges():
    """switch_every = 3: the steps t = 0, 1, 2 (t counted in the episode before the step) mix over
    the even-numbered edges of the ring only ((0, 1), (2, 3)), t = 3, 4, 5 over the odd ones
    ((1, 2), (3, 0)), and so on; with dropout on top, a link works only in its own phase."""
    even, odd = np.array([1.0, 0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0, 1.0])
    phase = np.array([even if (t // 3) % 2 == 0 else odd for t in range(12)])[:, None]   # (12, 1, 4)
    for p in (0.0, 0.3):
        links = links_per_step(lossy_env(switch_every=3, link_dropout=p), 12)           # (12, B, 4)
        np.testing.assert_array_equal(links * (1 - phase), 0.0)
        working = (links * phase).sum() / (phase.sum() * links.shape[1])  # share of the phase's links
        assert working == 1.0 if p == 0 else 0.55 < working < 0.85, working


def grid_scenario(n: int) -> Scenario:
    """n robots on a square grid, 2 m apart, to reach the same grid at 1 m."""
    side = int(np.ceil(np.sqrt(n)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n].astype(float)
    return Scenario(initial_positions=2.0 * g, offsets=1.0 * g)


@pytest.mark.parametrize("n", range(3, 9))
def test_observation_gathers_exactly_what_the_dense_observation_map_gives(n):
    """observe() picks the two states of each entry (observation_terms) instead of the product
    with the dense (N P, 5 N) map: every robot type and observation, the same floats."""
    rng = RNG(n)
    for robot in ("point", "unicycle"):
        for observation in ("all", "paper"):
            env = FormationEnv(grid_scenario(n), EnvConfig(robot=robot, observation=observation), n_envs=3)
            env.reset(rng, random_prob=0.0)
            env.est = env.est + rng.uniform(-1, 1, env.est.shape) * [0.5, 0.5, 3.0]   # turned frames
            env._set_frame()
            for _ in range(3):
                env.step(rng.uniform(-1, 1, (3, n, 2)))
            gathered = env.observe()
            L = observation_map(n, observation)
            env._observation.planar = lambda S: L @ S[:, :-1]   # the dense product, the zero row dropped
            dense = env.observe()
            assert np.count_nonzero(dense) > dense.size // 2          # not a world at rest
            np.testing.assert_array_equal(gathered, dense)
            # and the table itself, for any N: with unturned frames (theta_ci = 0) no rotation
            del env._observation.planar
            env.est[..., 2] = 0.0
            env._set_frame()
            obs, sl, p, v = env.observe(), env.obs_slices(), env.p, env.vel
            for i in range(n):
                others = [j for j in range(n) if j != i]
                want = {"q": env.q[:, i], "error": env.desired()[:, i] - p[:, i],
                        "rel_pos": p[:, others] - p[:, i:i + 1], "rel_vel": v[:, others] - v[:, i:i + 1],
                        "pos": p[:, i] - env.est[:, i, :2], "vel": v[:, i]}
                for name, x in want.items():
                    if name in sl:
                        np.testing.assert_array_equal(obs[:, i, sl[name]], x.reshape(3, -1), err_msg=name)


def test_a_world_of_max_robots_robots_takes_megabytes_not_gigabytes():
    """The neighbours observation of N robots has O(N^2) numbers; the world's own memory must
    be of that order, not the O(N^3) of a dense observation map (160 MiB at N = 128)."""
    import tracemalloc
    n = 128
    tracemalloc.start()
    try:
        env = FormationEnv(grid_scenario(n), EnvConfig(robot="unicycle"), n_envs=1)
        env.reset(RNG(), random_prob=0.0)
        env.step(np.zeros((1, n, 2)))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert env.obs_dim == 4 * n + 4 and peak < 16 * 2 ** 20, peak / 2 ** 20


# ---- the "nearest" observation's neighbourhood (issue 31: a mask set on padded slots and a
# neighbourhood that is not the observed one went unnoticed here)
@pytest.mark.parametrize("n, k", [(3, 5), (4, 3), (2, 4)])
def test_local_neighbours_are_the_observed_robots_and_padded_slots_are_empty(n, k):
    from formation_np.world.consensus import rotate
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    sc = Scenario(initial_positions=2.0 * ring, offsets=1.2 * ring)
    env = FormationEnv(sc, EnvConfig(observation="nearest", k_nearest=k, action="velocity"), 3)
    rng = np.random.default_rng(n)
    obs = env.reset(rng, random_prob=1.0)
    sl, m = env.obs_slices(), min(k, n - 1)
    for _ in range(6):
        nbr, mask = env.neighbours, env.neighbour_mask
        rows = np.arange(3)[:, None, None]
        # slot j of robot i holds robot nbr[i, j]: its relative position and velocity, in the frame
        # of robot i's estimate, nearest first
        c, s = env._frame
        back = (c[..., None], -s[..., None])
        rel_p = rotate(env.p[rows, nbr[..., :m]] - env.p[:, :, None], None, back)
        rel_v = rotate(env.vel[rows, nbr[..., :m]] - env.vel[:, :, None], None, back)
        got_p = obs[..., sl["rel_pos"]].reshape(3, n, k, 2)
        got_v = obs[..., sl["rel_vel"]].reshape(3, n, k, 2)
        np.testing.assert_allclose(got_p[:, :, :m], rel_p, atol=1e-12)
        np.testing.assert_allclose(got_v[:, :, :m], rel_v, atol=1e-12)
        d = np.linalg.norm(got_p[:, :, :m], axis=-1)
        assert np.all(np.diff(d, axis=-1) >= -1e-12)                   # nearest first
        assert np.all(nbr[..., :m] != np.arange(n)[None, :, None])     # never itself
        # padded slots: mask 0 in the observation and in neighbour_mask, zeros, index 0
        assert np.all(obs[..., sl["mask"]][..., :m] == 1.0) and np.all(obs[..., sl["mask"]][..., m:] == 0.0)
        np.testing.assert_array_equal(mask, obs[..., sl["mask"]])
        assert np.all(got_p[:, :, m:] == 0.0) and np.all(got_v[:, :, m:] == 0.0)
        assert np.all(nbr[..., m:] == 0)
        obs, *_ = env.step(rng.uniform(-1, 1, (3, n, 2)))
