"""Every figure function renders a non-empty PNG from small data; the reproduce CLI works."""
import subprocess
import sys

import matplotlib.pyplot as plt
import numpy as np
import pytest

from formation_np import plots
from formation_np.config import EnvConfig
from formation_np.evaluate import rollout
from formation_np.reproduce import closest_approach_step
from formation_np.scenario import paper_scenario


@pytest.fixture(scope="module")
def ro():
    sc = paper_scenario()
    goal = sc.offsets
    # a simple proportional controller stands in for a learned policy: small data, real shapes
    def policy(obs):
        return np.clip(obs[..., 2:4] - 0.8 * obs[..., 0:2], -1, 1)
    return rollout(policy, sc, EnvConfig(robot="unicycle", random_headings=False), 30)


def png_ok(fig, tmp_path, name):
    path = tmp_path / name
    fig.savefig(path)
    plt.close(fig)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_every_figure_function_renders(ro, tmp_path):
    sc = paper_scenario()
    png_ok(plots.formation_diagram(sc.offsets, sc.reference, sc.initial_positions), tmp_path, "1.png")
    rng = np.random.default_rng(0)
    png_ok(plots.learning_curve({"a": [rng.standard_normal(50), rng.standard_normal(60)]}, 10), tmp_path, "2.png")
    for q in ("x", "y", "vx", "vy"):
        png_ok(plots.time_series(ro, q), tmp_path, f"{q}.png")
    png_ok(plots.trajectories(ro), tmp_path, "7.png")
    png_ok(plots.snapshot(ro, 5), tmp_path, "8.png")
    plots.save_animation(ro, tmp_path / "a.gif", every=10)
    assert (tmp_path / "a.gif").read_bytes()[:6] == b"GIF89a"
    with pytest.raises(ValueError, match="quantity"):
        plots.time_series(ro, "z")


def test_moving_average():
    np.testing.assert_allclose(plots.moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])
    with pytest.raises(ValueError, match="window"):
        plots.moving_average([1.0], 0)


def test_closest_approach_ignores_the_close_start(ro):
    assert closest_approach_step(ro) > 0


def test_reproduce_cli_writes_a_figure(tmp_path):
    p = subprocess.run([sys.executable, "-m", "formation_np.reproduce", "--fig", "7", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "fig7_trajectories.png").stat().st_size > 5000
    assert str(tmp_path / "fig7_trajectories.png") in p.stdout


def test_reproduce_cli_bad_figure_number(tmp_path):
    p = subprocess.run([sys.executable, "-m", "formation_np.reproduce", "--fig", "11", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "valid: 1, 2" in p.stderr and "Traceback" not in p.stderr
