"""Every figure function renders a non-empty PNG from small data; the reproduce CLI works."""
import subprocess
import sys

import matplotlib.pyplot as plt
import numpy as np
import pytest

from formation_np.evaluation import plots
from formation_np.config import EnvConfig
from formation_np.evaluation.rollouts import rollout
from formation_np.reproduce import closest_approach_step
from formation_np.world.scenario import paper_scenario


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


def test_approx_error_curve_draws_the_log_it_is_given(tmp_path):
    t = np.array([10_000, 20_000, 30_000])
    err, success = np.array([0.7, 0.4, 0.2]), np.array([0.0, 0.5, 0.9])
    fig = plots.approx_error_curve(t, err, success, "a run")
    main, twin = fig.axes
    np.testing.assert_array_equal(main.lines[0].get_xdata(), t)
    np.testing.assert_array_equal(main.lines[0].get_ydata(), err)
    np.testing.assert_array_equal(twin.lines[0].get_ydata(), success)
    assert main.get_yscale() == "log" and "a run" in main.get_title()
    png_ok(fig, tmp_path, "approx.png")
    assert len(plots.approx_error_curve(t, err).axes) == 1          # no success: no second axis
    with pytest.raises(ValueError, match="approx_error"):
        plots.approx_error_curve(t, err[:2])
    with pytest.raises(ValueError, match="success"):
        plots.approx_error_curve(t, err, success[:1])


def test_off_axle_geometry_draws_the_velocity_of_the_kinematics(tmp_path):
    from matplotlib.text import Annotation

    from formation_np.world.kinematics import off_axle_jacobian, off_axle_point
    theta, d, v, w = 0.6, 0.15, 0.4, 1.5
    fig = plots.off_axle_geometry(theta, d, v, w)
    arrows = [a for a in fig.axes[0].texts if isinstance(a, Annotation)]
    x = off_axle_point(np.zeros(2), np.array(theta), d)
    xdot = off_axle_jacobian(np.array(theta), d) @ np.array([v, w])
    # the red arrow starts at the off-axle point and is J(theta) [v, w] long (drawn over 1 s)
    assert any(np.allclose(a.xyann, x) and np.allclose(np.subtract(a.xy, a.xyann), xdot) for a in arrows)
    png_ok(fig, tmp_path, "axle.png")


def test_maddpg_data_flow_has_every_network_and_link(tmp_path):
    fig = plots.maddpg_data_flow()
    texts = [t.get_text() for t in fig.axes[0].texts]
    for _, _, label in plots._FLOW_BOXES.values():
        assert label in texts
    arrows = [t for t in fig.axes[0].texts if not t.get_text()]       # the annotations' arrows
    assert len(arrows) == len(plots._FLOW_ARROWS)
    names = {a for a, b, *_ in plots._FLOW_ARROWS} | {b for a, b, *_ in plots._FLOW_ARROWS}
    assert names == set(plots._FLOW_BOXES)                            # no box left unconnected
    png_ok(fig, tmp_path, "flow.png")
