"""The swarm-scale crossing files (formation_np/scenarios/swarm/) and their generator."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from formation_np.world.env import nearest_distances
from formation_np.world.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("swarm_targets", ROOT / "benchmarks" / "swarm_targets.py")
swarm_targets = importlib.util.module_from_spec(spec)
spec.loader.exec_module(swarm_targets)
FILES = swarm_targets.swarm_files()


def test_one_file_for_every_size_of_the_issue():
    assert sorted(len(f) for f, _, _ in FILES.values()) == [12, 16, 24, 32, 48, 64]


@pytest.mark.parametrize("name", sorted(FILES))
def test_the_committed_file_is_the_generators(name):
    f, start, _ = FILES[name]
    sc = load_scenario(ROOT / "formation_np" / "scenarios" / "swarm" / f"{name}.json")
    np.testing.assert_allclose(sc.offsets, f, atol=1e-4)
    np.testing.assert_allclose(sc.initial_positions, start, atol=1e-4)


@pytest.mark.parametrize("name", sorted(FILES))
def test_every_start_is_a_crossing(name):
    """Targets at least the safe distance apart, starts 0.8 m apart, and most robots start far
    from their own target (at least 1 m: a crossing, not a settle-in)."""
    f, start, _ = FILES[name]
    assert nearest_distances(f[None]).min() >= 0.6 - 1e-9
    assert nearest_distances(start[None]).min() >= 0.8 - 1e-9
    travel = np.linalg.norm(start - f, axis=1)
    assert np.mean(travel >= 1.0) >= 0.75, travel
