"""The weights shipped in the package meet the results the MADDPG issue asks for (a)-(c)."""
import numpy as np
import pytest

from formation_np.evaluate import load_policy, metrics, random_starts, rollout, shipped_checkpoint
from formation_np.scenario import paper_scenario

ROBOTS = ["unicycle", "point"]
STEPS = 200    # 40 s at dt = 0.2 s


@pytest.fixture(scope="module", params=ROBOTS)
def shipped(request):
    policy, cfg, meta = load_policy(shipped_checkpoint(request.param))
    assert cfg.env.robot == request.param
    return policy, cfg


def test_shipped_files_are_small():
    for robot in ROBOTS:
        assert shipped_checkpoint(robot).stat().st_size < 2 * 2**20


def test_paper_start_criterion(shipped):
    """(a) unicycle with the limits, (b) point mass: every robot within 0.05 m, no pair below 0.45 m."""
    policy, cfg = shipped
    m = metrics(rollout(policy, paper_scenario(), cfg.env, STEPS))
    assert m["final_error_max"] <= 0.05, m
    assert m["min_pair_distance"] >= 0.45, m


@pytest.mark.parametrize("shift", [(1.0, -0.5, 0.6), (-2.0, 3.0, -2.5)])
def test_shifted_and_rotated_reference(shipped, shift):
    """(c) the same policy around a moved, turned formation (observations are frame-invariant)."""
    policy, cfg = shipped
    x, y, t = shift
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    sc = paper_scenario()
    m = metrics(rollout(policy, sc.with_reference([x, y, t]), cfg.env, STEPS,
                        sc.initial_positions[None] @ R.T + [x, y], sc.initial_headings[None] + t))
    assert m["final_error_max"] <= 0.05 and m["min_pair_distance"] >= 0.45, m


def test_random_starts_success(shipped):
    """(c) success (all within 0.1 m at 40 s, no pair below 0.4 m) on >= 95% of 100 random starts."""
    policy, cfg = shipped
    sc = paper_scenario()
    p, th = random_starts(np.random.default_rng(0), 100, sc, cfg.env)
    m = metrics(rollout(policy, sc, cfg.env, STEPS, p, th))
    assert m["success_rate"] >= 0.95, m
