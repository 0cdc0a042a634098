"""ORCA with a bounded neighbour set (formation_np.evaluation.baselines.orca): O(N) work and memory per
robot, RVO2's maxNeighbors / neighborDist, and the full-set numbers while the bound does not
bind."""
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_np.evaluation import baselines
from formation_np.evaluation.baselines import nearest_neighbours, orca
from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv, observation_slices
from formation_np.evaluation.rollouts import metrics, rollout
from formation_np.world.scenario import Scenario


def _grid(n, spacing=1.2):
    side = int(np.ceil(np.sqrt(n)))
    ij = np.stack(np.divmod(np.arange(n), side), -1).astype(float)
    f = (ij - ij.mean(0)) * spacing
    return Scenario(initial_positions=-f + 0.05, offsets=f)


def _obs(n, B=1, seed=0, half=None):
    """Random 'all' observations of n unicycles (B, n, O)."""
    rng = np.random.default_rng(seed)
    half = np.sqrt(n) if half is None else half
    O = observation_slices(n, "all", "unicycle")["vel"].stop + 2
    return rng.uniform(-half, half, (B, n, O))


def test_a_step_of_256_robots_needs_little_memory():
    """The full-set version enumerated every pair of the 255 neighbours' lines against every
    line: 32 GiB for one environment of 256 robots (a MemoryError)."""
    cfg = EnvConfig()
    obs = _obs(256)
    pol = orca(cfg)
    tracemalloc.start()
    try:
        a = pol(obs)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert a.shape == (1, 256, 2) and np.isfinite(a).all()
    assert peak < 64 * 2 ** 20, f"{peak / 2 ** 20:.0f} MiB for one step of 256 robots"


@settings(max_examples=15, deadline=None)
@given(st.integers(2, 14), st.integers(1, 15), st.floats(0.5, 8.0), st.integers(0, 2 ** 31))
def test_the_neighbour_set_is_the_k_nearest_within_the_distance(n, k, dist, seed):
    rng = np.random.default_rng(seed)
    rel_p = rng.uniform(-4, 4, (2, n, n - 1, 2))
    rel_v = rng.standard_normal((2, n, n - 1, 2))
    p, v, far = nearest_neighbours(rel_p, rel_v, k, dist)
    K = min(k, n - 1)
    assert p.shape == v.shape == (2, n, K, 2) and far.shape == (2, n, K, 1)
    d = np.linalg.norm(rel_p, axis=-1)
    for b in range(2):
        for i in range(n):
            keep = np.sort(np.argsort(d[b, i], kind="stable")[:K])
            # ties aside, the kept ones are the K nearest, in their original order
            assert np.allclose(np.sort(np.linalg.norm(p[b, i], axis=-1)), np.sort(d[b, i])[:K])
            if len(np.unique(d[b, i])) == n - 1:
                assert np.array_equal(p[b, i], rel_p[b, i, keep])
                assert np.array_equal(v[b, i], rel_v[b, i, keep])
            assert np.array_equal(far[b, i, :, 0], np.linalg.norm(p[b, i], axis=-1) > dist)


def test_while_the_bound_does_not_bind_the_neighbour_set_is_the_input_itself():
    """What keeps ORCA's numbers at N <= 11 those of the full set, bit for bit."""
    rel_p, rel_v = np.random.default_rng(1).standard_normal((2, 4, 8, 7, 2))
    p, v, far = nearest_neighbours(rel_p, rel_v, 7, 100.0)
    assert p is rel_p and v is rel_v and not far.any()


@pytest.mark.parametrize("n", [4, 6, 9])
def test_chunked_solves_give_the_numbers_of_one_pass(monkeypatch, n):
    cfg = EnvConfig()
    obs = _obs(n, B=16, seed=n)
    whole = orca(cfg)(obs)
    monkeypatch.setattr(baselines, "_CHUNK_BYTES", 30_000)  # 2-7 robots a chunk
    assert np.array_equal(orca(cfg)(obs), whole)


def test_a_neighbour_beyond_neighbor_dist_is_ignored_and_within_it_is_not():
    """Two robots 20 m apart closing at 16 m/s (they would touch within ORCA's horizon)."""
    cfg = EnvConfig(robot="point", random_headings=False)
    sc = Scenario(initial_positions=[[-10.0, 0.0], [10.0, 0.0]],
                  offsets=[[1.0, 0.0], [-1.0, 0.0]], reference=[0.0, 0.0, 0.0])
    env = FormationEnv(sc, cfg, 1)
    env.reset(np.random.default_rng(0))
    env.set_state(np.arange(1), sc.initial_positions[None], np.zeros((1, 2)))
    env.q[...] = [[[8.0, 0.0], [-8.0, 0.0]]]
    env.vel[...] = env.q
    obs = env.observe()
    alone = orca(cfg, v_max=1.0, neighbor_dist=15.0)(obs)
    seen = orca(cfg, v_max=1.0, neighbor_dist=30.0)(obs)
    # ignored: the preferred velocity (towards the target, +x for robot 0), reached in one step
    v_pref = np.array([1.0, 0.0])
    assert np.allclose(alone[0, 0], np.clip((v_pref - env.q[0, 0]) / (cfg.dt * cfg.a_max), -1, 1))
    assert not np.allclose(alone, seen)


def test_a_crowded_swap_of_20_robots_with_the_bound_binding_stays_apart():
    sc = _grid(20)
    cfg = EnvConfig(robot="point", random_headings=False)
    m = metrics(rollout(orca(cfg, max_neighbors=5), sc, cfg, 80))
    assert m["min_pair_distance"] > 0.4, m


@pytest.mark.parametrize("kw", [{"max_neighbors": 0}, {"max_neighbors": True},
                                {"max_neighbors": 2.5}, {"neighbor_dist": 0.0},
                                {"neighbor_dist": float("nan")}, {"neighbor_dist": "15"}])
def test_bad_neighbour_bounds_are_refused_by_name(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        orca(EnvConfig(), **kw)
