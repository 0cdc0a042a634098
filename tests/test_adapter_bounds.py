"""The adapters' observation spaces: finite bounds the world guarantees (vector.observation_bounds).

Sampling a space must never give NaN (TorchRL samples a Box uniformly between its bounds), and
no observation may leave its space: at the farthest starts the adapters accept, with random
actions, a moving and turning reference, for every observation kind."""
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("pettingzoo")

from formation_np.pettingzoo import parallel_env  # noqa: E402
from formation_np.world.scenario import MAX_COORD, paper_scenario  # noqa: E402
from formation_np.vector import observation_bounds, robot_speed, vector_env  # noqa: E402

WORLDS = [dict(preset="horizon"), dict(preset="unicycle"), dict(preset="point"),
          dict(preset="general"), dict(preset="general", own_state=False, neighbour_velocity="absolute"),
          dict(preset="horizon", observation="paper")]


def moving():
    sc = paper_scenario()
    return replace(sc, reference_velocity=np.array([0.3, -0.2, 0.2]))


@pytest.mark.parametrize("kw", WORLDS, ids=str)
def test_every_bound_is_finite_and_sampling_gives_no_nan(kw):
    env = vector_env(2, **kw)
    sp = env.single_observation_space
    assert np.isfinite(sp.low).all() and np.isfinite(sp.high).all() and (sp.low <= sp.high).all()
    sp.seed(0)
    assert np.isfinite(env.observation_space.sample()).all()
    u = np.random.default_rng(0).random((100, sp.shape[0]), dtype=np.float32)
    assert np.isfinite(sp.low + (sp.high - sp.low) * u).all()          # TorchRL's uniform sample
    st = env.single_state_space
    assert np.isfinite(st.low).all() and np.isfinite(st.high).all()


@pytest.mark.parametrize("kw", WORLDS, ids=str)
def test_observations_stay_inside_their_space_at_the_farthest_starts(kw):
    rng = np.random.default_rng(1)
    env = parallel_env(moving(), **kw)
    sp = env.observation_space("robot_0")
    corner = np.array([[MAX_COORD, MAX_COORD], [-MAX_COORD, MAX_COORD], [MAX_COORD, -MAX_COORD],
                       [-MAX_COORD, -MAX_COORD]])
    for starts in (corner, None):
        obs, _ = env.reset(seed=0, options=None if starts is None else {"starts": starts})
        while env.agents:
            for a, o in obs.items():
                assert sp.contains(o), (a, o)
            obs, *_ = env.step({a: rng.choice([-1.0, 1.0], 2) for a in env.agents})
    venv = vector_env(8, scenario=moving(), **kw)
    obs, _ = venv.reset(seed=2)
    for _ in range(2 * venv.max_steps + 2):                             # two episodes and their resets
        assert venv.observation_space.contains(obs)
        obs, *_ = venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)))


def test_the_velocity_bounds_are_reached_not_just_respected():
    """The own velocity state's bound is v_max itself: full set-points reach it (a bound set
    too tight would fail the containment test above; this one shows it is not too loose)."""
    env = parallel_env(preset="horizon")
    sl = env.world.obs_slices()["q"]
    obs, _ = env.reset(seed=0)
    top = 0.0
    while env.agents:
        obs, *_ = env.step({a: np.array([1.0, 0.0]) for a in env.agents})
        top = max([top] + [float(np.abs(o[sl]).max()) for o in obs.values()])
    assert top == pytest.approx(env.observation_space("robot_0").high[sl][0], rel=1e-3)


def test_the_unicycle_speed_counts_its_turn_rate():
    env = vector_env(1, preset="horizon")
    cfg = env.config
    assert robot_speed(cfg, 1.0) == pytest.approx(np.hypot(1.0, cfg.off_axle * cfg.w_max))
    assert robot_speed(cfg.replace(robot="point"), 1.0) == 1.0
    low, high = observation_bounds(env.world)
    assert (low[env.world.obs_slices()["heading"]] == -1).all()
