"""Classical baselines: PD convergence without obstacles; ORCA keeps a head-on pair apart."""
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from formation_np.baselines import _closest_feasible, orca, pd_potential
from formation_np.config import EnvConfig
from formation_np.evaluate import metrics, rollout
from formation_np.scenario import Scenario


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
    with pytest.raises(ValueError, match="neighbours"):
        orca(EnvConfig(observation="paper"))
