"""EnvConfig.own_state: the local observation without the robot's own motion."""
import numpy as np
import pytest

from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv, observation_slices
from formation_np.world.scenario import load_scenario, paper_scenario

LOCAL = EnvConfig(observation="nearest", action="velocity")


def test_the_layout_drops_exactly_the_own_motion():
    full = observation_slices(4, "nearest", "unicycle", 3)
    lean = observation_slices(4, "nearest", "unicycle", 3, own_state=False)
    assert set(full) - set(lean) == {"q", "vel", "heading"}
    assert max(s.stop for s in lean.values()) == max(s.stop for s in full.values()) - 6
    # the point robot has no entries of its own: only q goes
    assert set(observation_slices(4, "nearest", "point", 3)) - \
        set(observation_slices(4, "nearest", "point", 3, own_state=False)) == {"q"}


def test_the_entries_kept_are_the_full_observations():
    rng = np.random.default_rng(0)
    sc = load_scenario("formation_np/scenarios/hexagon6.json")
    envs = [FormationEnv(sc, LOCAL.replace(own_state=s), 3) for s in (True, False)]
    for env in envs:
        env.reset(np.random.default_rng(1), random_prob=1.0)
    a = rng.uniform(-1, 1, (3, 6, 2))
    full, lean = (env.step(a)[0] for env in envs)
    sf, sl = envs[0].obs_slices(), envs[1].obs_slices()
    assert lean.shape[-1] == envs[1].obs_dim == full.shape[-1] - 6
    for name, s in sl.items():
        np.testing.assert_array_equal(lean[..., s], full[..., sf[name]], err_msg=name)


def test_renumbering_permutes_rows_only():
    env = FormationEnv(paper_scenario(), LOCAL.replace(own_state=False), 1)
    env.reset(np.random.default_rng(2), random_prob=1.0)
    perm = np.array([2, 0, 3, 1])
    sc = paper_scenario()
    from dataclasses import replace
    sc2 = replace(sc, initial_positions=sc.initial_positions[perm], offsets=sc.offsets[perm],
                  graph="complete")
    e1 = FormationEnv(replace(sc, graph="complete"), LOCAL.replace(own_state=False), 1)
    e2 = FormationEnv(sc2, LOCAL.replace(own_state=False), 1)
    p = env.p.copy()
    th = np.zeros((1, 4))
    e1.set_state([0], p, th)
    e2.set_state([0], p[:, perm], th)
    np.testing.assert_allclose(e2.observe()[0], e1.observe()[0][perm], atol=1e-12)


def test_only_the_local_observation_has_the_option():
    with pytest.raises(ValueError, match="own_state=False is an option of the 'nearest' observation"):
        EnvConfig(observation="all", own_state=False)
    with pytest.raises(ValueError, match="own_state"):
        observation_slices(4, "paper", "unicycle", own_state=False)


def test_absolute_neighbour_velocities_are_the_relative_ones_plus_the_own():
    """neighbour_velocity="absolute": slot m holds v_j (estimate frame), i.e. the relative entry
    v_j - v_i plus the robot's own velocity, in the slots that hold a robot."""
    sc = load_scenario("formation_np/scenarios/hexagon6.json")
    envs = [FormationEnv(sc, LOCAL.replace(neighbour_velocity=v), 2) for v in ("relative", "absolute")]
    for env in envs:
        env.reset(np.random.default_rng(4), random_prob=1.0)
    a = np.random.default_rng(5).uniform(-1, 1, (2, 6, 2))
    rel, ab = (env.step(a)[0] for env in envs)
    sl = envs[0].obs_slices()
    own = rel[..., sl["vel"]]                                        # v_i in the estimate frame
    k = sl["mask"].stop - sl["mask"].start
    d = (ab[..., sl["rel_vel"]] - rel[..., sl["rel_vel"]]).reshape(2, 6, k, 2)
    np.testing.assert_allclose(d, np.broadcast_to(own[:, :, None, :], d.shape), atol=1e-12)
    others = [n for n in sl if n != "rel_vel"]
    for n in others:
        np.testing.assert_array_equal(ab[..., sl[n]], rel[..., sl[n]], err_msg=n)


def test_neighbour_velocity_is_an_option_of_the_local_observation():
    with pytest.raises(ValueError, match="neighbour_velocity"):
        EnvConfig(observation="all", neighbour_velocity="absolute")
    with pytest.raises(ValueError, match="neighbour_velocity must be one of"):
        EnvConfig(observation="nearest", neighbour_velocity="both")


@pytest.mark.parametrize("own_state", [True, False])
@pytest.mark.parametrize("n", [2, 4, 7])
@pytest.mark.parametrize("robot", ["point", "unicycle"])
def test_observation_width_is_the_worlds_without_building_it(own_state, n, robot):
    # the memory bounds of evaluate, bench and vector read observation_width: it must count
    # what the world observes, own motion left out or not
    from formation_np.world.env import FormationEnv
    from formation_np.world.observation import observation_width
    from formation_np.world.scenario import Scenario
    f = 1.5 * np.stack([np.arange(n), np.zeros(n)], 1)
    cfg = EnvConfig(observation="nearest", robot=robot, own_state=own_state, k_nearest=3)
    world = FormationEnv(Scenario(initial_positions=f + [0.0, 3.0], offsets=f), cfg)
    assert observation_width(n, "nearest", robot, 3, own_state) == world.obs_dim
