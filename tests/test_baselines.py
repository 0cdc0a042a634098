"""Classical baselines: PD convergence without obstacles; ORCA keeps a head-on pair apart."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_np.evaluation.baselines import _closest_feasible, orca, pd_potential
from formation_np.config import EnvConfig
from formation_np.evaluation.rollouts import metrics, rollout
from formation_np.world.scenario import Scenario


@pytest.mark.parametrize("robot", ["point", "unicycle"])
def test_pd_converges_with_nobody_in_the_way(robot):
    sc = Scenario(initial_positions=[[-2.0, 1.5], [-2.0, -1.5]], offsets=[[1.5, 1.5], [1.5, -1.5]])
    cfg = EnvConfig(robot=robot, random_headings=False)
    m = metrics(rollout(pd_potential(cfg), sc, cfg, 200))
    assert m["final_error_max"] < 0.01 and m["min_pair_distance"] > 2.5


@pytest.mark.parametrize("robot", ["point", "unicycle"])
@pytest.mark.parametrize("offset", [0.0, 0.05])
def test_orca_keeps_head_on_pair_apart(robot, offset):
    """Two robots swapping places head on (exactly, and slightly off axis). Exactly head-on can
    hit ORCA's symmetric deadlock (both stop apart, safely), so only safety is asserted there."""
    sc = Scenario(initial_positions=[[-2.0, 0.0], [2.0, offset]], offsets=[[2.0, 0.0], [-2.0, 0.0]],
                  initial_headings=[0.0, np.pi])
    cfg = EnvConfig(robot=robot, random_headings=False)
    m = metrics(rollout(orca(cfg), sc, cfg, 200))
    assert m["min_pair_distance"] >= 0.6, m
    if offset:
        assert m["final_error_max"] < 0.05, m


@given(st.integers(0, 2**31), st.integers(1, 4))
def test_closest_feasible_is_feasible_and_optimal(seed, K):
    """Against brute force on a fine grid of the speed disc."""
    rng = np.random.default_rng(seed)
    v_pref = rng.uniform(-1.5, 1.5, (1, 2))
    ang = rng.uniform(0, 2 * np.pi, (1, K))
    direction = np.stack([np.cos(ang), np.sin(ang)], -1)
    point = rng.uniform(-0.5, 0.5, (1, K, 2))
    v = _closest_feasible(v_pref, point, direction, 1.0)[0]
    g = np.linspace(-1, 1, 401)
    G = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    rel = point[0][None] - G[:, None]
    ok = np.all(direction[0][None, :, 0] * rel[..., 1] - direction[0][None, :, 1] * rel[..., 0] <= 0, 1)
    ok &= np.linalg.norm(G, axis=1) <= 1.0
    if ok.any():
        rel_v = point[0] - v
        assert np.all(direction[0, :, 0] * rel_v[:, 1] - direction[0, :, 1] * rel_v[:, 0] <= 1e-6)
        assert np.linalg.norm(v) <= 1.0 + 1e-6
        best = np.linalg.norm(G[ok] - v_pref[0], axis=1).min()
        assert np.linalg.norm(v - v_pref[0]) <= best + 1e-9


def test_baselines_need_neighbours_observation():
    with pytest.raises(ValueError, match="all"):
        orca(EnvConfig(observation="paper"))


def _far_apart_moving(vel):
    """Two robots 4 m apart that start on their targets while the reference moves at ``vel``:
    nobody is ever in anybody's way, so only the tracking law shows."""
    return Scenario(initial_positions=[[0.0, 2.0], [0.0, -2.0]], offsets=[[0.0, 2.0], [0.0, -2.0]],
                    reference_velocity=vel)


@pytest.mark.parametrize("robot", ["point", "unicycle"])
@pytest.mark.parametrize("vel", [(0.1, 0.0, 0.0), (0.1, 0.05, 0.02)])
def test_feedforward_removes_the_tracking_lag(robot, vel):
    """Without feed-forward ORCA settles where kp e = v_d (a lag |v_d| / kp, here 0.1-0.16 m,
    at or above the 0.1 m success tolerance) and PD where kp e = kd v_d; with the desired
    point's velocity fed forward both end far inside the tolerance."""
    from formation_np.evaluation.baselines import ReferenceFeedForward, desired_point_velocity
    sc = _far_apart_moving(vel)
    cfg = EnvConfig(robot=robot, random_headings=False)
    steps = 200                                                   # 40 s
    theta_end = sc.reference[2] + vel[2] * steps * cfg.dt
    v_d = np.linalg.norm(desired_point_velocity(sc.offsets, vel, theta_end, cfg.dt), axis=1)  # (N,)
    for make, lag in ((orca, v_d / 1.0), (pd_potential, 1.6 * v_d / 1.0)):
        ro = rollout(make(cfg), sc, cfg, steps)
        final = np.linalg.norm(ro.p[-1, 0] - ro.desired[-1, 0], axis=-1)
        np.testing.assert_allclose(final, lag, rtol=0.15, err_msg=make.__name__)
        m = metrics(rollout(make(cfg, feedforward=ReferenceFeedForward(sc, cfg.dt)), sc, cfg, steps))
        assert m["final_error_max"] < 0.01, (make.__name__, m)
        assert m["min_pair_distance"] > 3.5


def test_feedforward_checks_its_shape_and_counts_steps():
    from formation_np.evaluation.baselines import ReferenceFeedForward
    cfg = EnvConfig(robot="point", random_headings=False)
    obs = np.zeros((3, 2, 8))                     # point robots, N = 2: O = 8
    with pytest.raises(ValueError, match="feedforward"):
        orca(cfg, feedforward=np.zeros(3))(obs)
    ff = ReferenceFeedForward(_far_apart_moving((0.0, 0.0, 0.5)), cfg.dt)
    first = ff(obs).copy()
    ff(obs)
    assert ff.t == 2
    ff.reset()
    np.testing.assert_array_equal(ff(obs), first)
    # a pure turn: robot 0 at f = (0, 2) moves along -x at omega |f| = 1 m/s (first order)
    np.testing.assert_allclose(first[0, 0], [-1.0, 0.0], atol=0.06)


def test_pd_potential_is_finite_for_robots_at_the_same_point():
    # chapter 10's hand example: robot 1 has a neighbour 0.5 m to its left, the other rows are
    # all zeros (every relative position 0): no NaN, no warning, and coincident robots add no push
    import warnings

    from formation_np.world.env import observation_slices
    cfg = EnvConfig(robot="point", random_headings=False)
    sl = observation_slices(4, "all", "point")
    obs = np.zeros((1, 4, 4 + 4 * 3))
    obs[0, 0, sl["rel_pos"]] = [-0.5, 0.0, 5.0, 5.0, 5.0, -5.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = pd_potential(cfg)(obs)
    assert np.all(np.isfinite(a))
    assert np.allclose(a[0, 0], [0.8, 0.0])          # 0.6 (1/0.5 - 1) / 0.25 / a_max, to the right
    assert np.allclose(a[0, 1:], 0.0)                # at rest on target, only coincident neighbours


def test_baseline_world_of_every_preset_is_a_valid_world():
    # every observation option of a learned policy's world is reset for the baselines (the
    # general preset's absolute neighbour velocities once made baseline_world raise)
    from formation_np.evaluation.baselines import baseline_world
    from formation_np.config import PRESETS
    deployed = {f"{name} with the nearest options": cfg.replace(env={"error_clip": 0.75, "crowd_sectors": 8})
                for name, cfg in PRESETS.items() if cfg.env.observation == "nearest"}
    for name, cfg in {**PRESETS, **deployed}.items():
        w = baseline_world(cfg.env)
        assert (w.observation, w.action, w.own_state, w.neighbour_velocity, w.error_clip, w.crowd_sectors) == \
            ("all", "acceleration", True, "relative", 0.0, 0), name
