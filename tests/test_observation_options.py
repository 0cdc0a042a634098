"""Two options of the "nearest" observation. The crowd map (``EnvConfig.crowd_sectors``,
``observation.crowd_map``): its defining equations written out robot by robot, its invariants
(renumbering the robots permutes its rows and nothing else; turning the world and the frames
together leaves it; the sectors of a robot sum to its neighbours' weights), its place in the
observation and the adapters' bounds, and its refusals. The capped error
(``EnvConfig.error_clip``): its length and direction, and a policy exported to be deployed
with it (``checkpoint.export_policy(..., env=...)``)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_np.adapters.vector import observation_bounds
from formation_np.config import EnvConfig, preset
from formation_np.world.env import FormationEnv
from formation_np.world.observation import crowd_map, pair_distances, config_width
from formation_np.world.scenario import Scenario


def plain_crowd_map(p, vel, frame, S, R, relative):
    """The docstring's sums, one robot pair and one sector at a time."""
    B, N, _ = p.shape
    crowd, closing = np.zeros((B, N, S)), np.zeros((B, N, S))
    for b in range(B):
        for i in range(N):
            c, s = frame[0][b, i], frame[1][b, i]
            for j in range(N):
                d = np.hypot(*(p[b, j] - p[b, i]))
                if j == i or not 0 < d < R:
                    continue
                u = (p[b, j] - p[b, i]) / d
                u_i = np.array([c * u[0] + s * u[1], c * u[1] - s * u[0]])     # R(-theta_ci) u
                v = vel[b, j] - (vel[b, i] if relative else 0.0)
                w = (1 - d / R) ** 2
                for k in range(S):
                    e = np.array([np.cos(2 * np.pi * k / S), np.sin(2 * np.pi * k / S)])
                    g = 4.0 / S * max(0.0, u_i @ e) ** 2
                    crowd[b, i, k] += w * g
                    closing[b, i, k] += w * g * -(u @ v)
    return crowd, closing


def _draw(seed, B, N):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-3, 3, (B, N, 2))
    vel = rng.uniform(-1, 1, (B, N, 2))
    th = rng.uniform(-np.pi, np.pi, (B, N))
    return p, vel, (np.cos(th), np.sin(th))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 16), B=st.integers(1, 3), N=st.integers(2, 9),
       S=st.sampled_from([4, 6, 8, 12]), R=st.floats(0.5, 6.0), relative=st.booleans())
def test_the_crowd_map_is_its_defining_sums(seed, B, N, S, R, relative):
    p, vel, frame = _draw(seed, B, N)
    got = crowd_map(p, vel, pair_distances(p), frame, S, R, relative)
    want = plain_crowd_map(p, vel, frame, S, R, relative)
    for g, w, name in zip(got, want, ("crowd", "closing")):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12, err_msg=name)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 16), N=st.integers(2, 12), S=st.sampled_from([4, 8, 16]),
       turn=st.floats(-np.pi, np.pi))
def test_renumbering_permutes_the_rows_and_turning_everything_changes_nothing(seed, N, S, turn):
    p, vel, (c, s) = _draw(seed, 2, N)
    base = crowd_map(p, vel, pair_distances(p), (c, s), S, 3.0)
    perm = np.random.default_rng(seed + 1).permutation(N)
    renumbered = crowd_map(p[:, perm], vel[:, perm], pair_distances(p[:, perm]), (c[:, perm], s[:, perm]), S, 3.0)
    for a, b in zip(renumbered, base):
        np.testing.assert_allclose(a, b[:, perm], rtol=1e-12, atol=1e-12)
    # the world and every robot's frame turned by one angle: the map, seen from each robot, is the same
    R = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    th = np.arctan2(s, c) + turn
    turned = crowd_map(p @ R.T, vel @ R.T, pair_distances(p @ R.T), (np.cos(th), np.sin(th)), S, 3.0)
    for a, b in zip(turned, base):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    # a robot's sectors sum to the nearness weights of the others within the radius
    d = pair_distances(p)
    w = np.where(d < 3.0, (1 - np.minimum(d, 3.0) / 3.0) ** 2, 0.0).sum(-1)
    np.testing.assert_allclose(base[0].sum(-1), w, rtol=1e-12, atol=1e-12)


def test_a_robot_ahead_and_closing_fills_the_sector_ahead():
    # robot 1 one metre ahead of robot 0 (frame angle 0), driving at it at 0.5 m/s
    p = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    vel = np.array([[[0.0, 0.0], [-0.5, 0.0]]])
    frame = (np.ones((1, 2)), np.zeros((1, 2)))
    crowd, closing = crowd_map(p, vel, pair_distances(p), frame, 8, 2.0)
    assert crowd[0, 0, 0] == pytest.approx(0.25 * 0.5)        # (1 - 1/2)^2 g_0 = 0.25 * 4/8
    assert crowd[0, 0, 1:].sum() == pytest.approx(0.25 - 0.125)
    assert closing[0, 0, 0] == pytest.approx(0.125 * 0.5)     # closing at 0.5 m/s
    assert crowd[0, 1, 4] == pytest.approx(0.125)             # robot 0 behind robot 1 ...
    assert closing[0, 1, 4] == pytest.approx(0.0)             # ... standing still


def test_two_robots_on_one_point_give_no_nan():
    p = np.zeros((1, 3, 2))
    p[0, 2] = [0.5, 0.0]
    crowd, closing = crowd_map(p, np.ones((1, 3, 2)), pair_distances(p), (np.ones((1, 3)), np.zeros((1, 3))), 4, 3.0)
    assert np.isfinite(crowd).all() and np.isfinite(closing).all()


def test_the_crowd_map_in_the_observation_and_the_adapters_bounds():
    cfg = preset("general").env.replace(crowd_sectors=8)
    ang = 2 * np.pi * np.arange(12) / 12
    ring = 1.2 * np.stack([np.cos(ang), np.sin(ang)], 1)
    sc = Scenario(initial_positions=2 * ring, offsets=ring)
    rng = np.random.default_rng(3)
    p, th = 2 * ring + rng.uniform(-0.3, 0.3, (2, 12, 2)), rng.uniform(-np.pi, np.pi, (2, 12))
    actions = rng.uniform(-1, 1, (2, 12, 2))

    def world(c):
        env = FormationEnv(sc, c, 2)
        env.set_state(np.arange(2), p, th)
        env.step(actions)                                # moving: the closing map is not zero
        return env
    env = world(cfg)
    obs = env.observe()
    sl = env.obs_slices()
    assert obs.shape[-1] == config_width(12, cfg) == config_width(12, cfg.replace(crowd_sectors=0)) + 16
    assert sl["crowd"].start == sl["mask"].stop and sl["crowd_closing"].start == sl["crowd"].stop
    c, s = env.frame(slice(None))
    want = crowd_map(env.p, env.vel, pair_distances(env.p), (c, s), 8, cfg.crowd_radius, relative=False)
    np.testing.assert_array_equal(obs[..., sl["crowd"]], want[0])
    np.testing.assert_array_equal(obs[..., sl["crowd_closing"]], want[1])
    assert obs[..., sl["crowd"]].sum() > 0 and np.abs(obs[..., sl["crowd_closing"]]).sum() > 0
    low, high = observation_bounds(env)
    assert np.isfinite(low).all() and np.isfinite(high).all()
    assert (obs >= low).all() and (obs <= high).all()
    # without it the observation is what it was, the same numbers in the same places
    plain = world(cfg.replace(crowd_sectors=0)).observe()
    np.testing.assert_array_equal(np.delete(obs, np.r_[sl["crowd"], sl["crowd_closing"]], -1), plain)


@pytest.mark.parametrize("changes, match", [
    ({"crowd_sectors": 5}, "even number >= 4"), ({"crowd_sectors": 2}, "even number >= 4"),
    ({"crowd_sectors": 8, "observation": "all"}, "option of the 'nearest' observation"),
    ({"crowd_sectors": 8, "observation": "nearest", "crowd_radius": 0.0}, "crowd_radius"),
    ({"crowd_sectors": 1.5}, "crowd_sectors must be an integer")])
def test_bad_crowd_settings_are_refused(changes, match):
    with pytest.raises((ValueError, TypeError), match=match):
        EnvConfig(**{"observation": "nearest", **changes})


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 16), most=st.floats(0.1, 5.0))
def test_the_observed_error_is_capped_in_length_and_keeps_its_direction(seed, most):
    base = preset("general").env
    ang = 2 * np.pi * np.arange(6) / 6
    ring = 1.2 * np.stack([np.cos(ang), np.sin(ang)], 1)
    sc = Scenario(initial_positions=2 * ring, offsets=ring)
    rng = np.random.default_rng(seed)
    p, th = rng.uniform(-8, 8, (3, 6, 2)), rng.uniform(-np.pi, np.pi, (3, 6))
    obs = []
    for cfg in (base, base.replace(error_clip=most)):
        env = FormationEnv(sc, cfg, 3)
        env.set_state(np.arange(3), p, th)
        obs.append(env.observe())
    sl = env.obs_slices()["error"]
    exact, capped = obs[0][..., sl], obs[1][..., sl]
    n = np.linalg.norm(exact, axis=-1)
    np.testing.assert_allclose(np.linalg.norm(capped, axis=-1), np.minimum(n, most), rtol=1e-12)
    np.testing.assert_allclose(capped * n[..., None], exact * np.linalg.norm(capped, axis=-1)[..., None],
                               rtol=1e-10, atol=1e-12)                         # the same direction
    np.testing.assert_array_equal(np.delete(obs[1], np.r_[sl], -1), np.delete(obs[0], np.r_[sl], -1))
    low, high = observation_bounds(env)
    assert (obs[1] >= low).all() and (obs[1] <= high).all() and high[sl].max() == np.float32(most)
    with pytest.raises(ValueError, match="error_clip is an option of the 'nearest'"):
        EnvConfig(error_clip=3.0)
    with pytest.raises(ValueError, match="error_clip"):
        EnvConfig(observation="nearest", error_clip=-1.0)


def test_a_policy_exported_with_a_deployment_setting_carries_it(tmp_path):
    from formation_np.evaluation.rollouts import load_policy
    from formation_np.training import checkpoint
    from formation_np.training.harness import train
    cfg = preset("general").replace(total_transitions=660, warmup=330, batch_size=32, hidden=(8, 8),
                                    eval_every=660, eval_random_starts=1, n_envs=6, buffer_size=5_000,
                                    processes=1, env={"dt": 1.0, "episode_steps": 10})
    train(cfg, seed=0, out_dir=tmp_path / "run", progress=lambda s: None)
    plain = checkpoint.export_policy(tmp_path / "run" / "final.npz", tmp_path / "plain.npz")
    clipped = checkpoint.export_policy(tmp_path / "run" / "final.npz", tmp_path / "clipped.npz",
                                       env={"error_clip": 0.75})
    (pa, pc, pm), (ca, cc, cm) = checkpoint.load(plain), checkpoint.load(clipped)
    np.testing.assert_array_equal(pa["actors.params"], ca["actors.params"])     # the same actor
    assert pc.env.error_clip == 0.0 and cc.env.error_clip == 0.75
    assert "deployed_with" not in pm and cm["deployed_with"] == {"error_clip": 0.75}
    assert cc.replace(env={"error_clip": 0.0}) == pc                          # nothing else changed
    assert load_policy(clipped)[1].env.error_clip == 0.75                      # evaluate's world
    with pytest.raises(ValueError, match="env: error_clip must lie in"):
        checkpoint.export_policy(tmp_path / "run" / "final.npz", tmp_path / "bad.npz", env={"error_clip": -1.0})


def test_the_actors_error_cap_is_refused_where_no_actor_reads_it():
    from formation_np.config import TrainConfig
    with pytest.raises(ValueError, match="actor_error_clip is an option of the shared learner"):
        TrainConfig(actor_error_clip=1.0)                               # the per-agent learner
    with pytest.raises(ValueError, match="actor_error_clip must lie in"):
        preset("general").replace(actor_error_clip=-0.5)
    assert preset("general").replace(actor_error_clip=0.75).actor_error_clip == 0.75


def test_the_look_ahead_flag_is_refused_where_it_would_change_nothing_or_break_the_policy(tmp_path):
    from formation_np.evaluation.rollouts import load_policy, shipped_checkpoint, with_error_clip
    from formation_np.training import checkpoint
    _, cfg, _ = load_policy(shipped_checkpoint("general"))
    assert with_error_clip(cfg, None) == cfg.env and with_error_clip(cfg, -0.0).error_clip == 0.0
    assert str(with_error_clip(cfg, -0.0).error_clip) == "0.0"                 # not "-0.0"
    with pytest.raises(ValueError, match="this policy was trained seeing its target at most 0.75 m"):
        with_error_clip(cfg.replace(actor_error_clip=0.75), 0.0)
    with pytest.raises(ValueError, match="--error-clip is a setting of a learned policy of the 'nearest'"):
        with_error_clip(load_policy(shipped_checkpoint("horizon"))[1], 1.0)
    for bad in (-1.0, 1e-5, 2e4):
        with pytest.raises(ValueError, match=r"--error-clip must be 0 \(the exact error\) or a distance"):
            with_error_clip(cfg, bad)
    # export_policy: a policy file re-exported keeps its actor; what would break it is refused
    again = checkpoint.export_policy(shipped_checkpoint("general"), tmp_path / "g.npz", env={"error_clip": 1.0})
    np.testing.assert_array_equal(checkpoint.load(again)[0]["actors.params"],
                                  checkpoint.load(shipped_checkpoint("general"))[0]["actors.params"])
    assert checkpoint.load(again)[1].env.error_clip == 1.0
    with pytest.raises(ValueError, match="only error_clip may change at deployment"):
        checkpoint.export_policy(again, tmp_path / "k.npz", env={"k_nearest": 5})
    with pytest.raises(ValueError, match="is the checkpoint it exports from"):
        checkpoint.export_policy(again, again, env={"error_clip": 0.5})
    with pytest.raises(ValueError, match="error_clip must be a finite number"):
        EnvConfig(observation="nearest", error_clip=10 ** 400)                # not an OverflowError
    with pytest.raises(ValueError, match="at least 0.01 m"):
        EnvConfig(observation="nearest", error_clip=1e-300)


def test_the_benchmarks_refuse_an_output_that_would_replace_their_input(tmp_path, capsys):
    import runpy
    from pathlib import Path
    from formation_np.evaluation.rollouts import shipped_checkpoint
    from formation_np.training import checkpoint
    victim = checkpoint.export_policy(shipped_checkpoint("general"), tmp_path / "victim.npz")
    before = victim.read_bytes()
    root = Path(__file__).resolve().parents[1] / "benchmarks"
    for script, extra in (("far_targets.py", []), ("swarm_targets.py", ["--sizes", "12"]),
                          ("general_targets.py", [])):
        main = runpy.run_path(str(root / script))["main"]
        assert main(["--checkpoint", str(victim), "--json", str(victim), *extra]) == 2, script
        assert "name the same file" in capsys.readouterr().err, script
    assert victim.read_bytes() == before
    main = runpy.run_path(str(root / "swarm_targets.py"))["main"]
    for bad in ("13", "abc", "12,x"):
        assert main(["--sizes", bad]) == 2
        assert "--sizes must be team sizes" in capsys.readouterr().err
