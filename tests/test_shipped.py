"""The weights shipped in the package meet the results the MADDPG issue asks for (a)-(c)."""
import numpy as np
import pytest

from formation_np.config import preset
from formation_np.world.env import pair_distances
from formation_np.evaluation.rollouts import (MIN_PAIR, SUCCESS_TOL, load_policy, metrics,
                                              random_starts, rollout, shipped_checkpoint)
from formation_np.world.scenario import paper_scenario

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


#: every success counted below must clear both criteria by this much (m): the verdict ">= 95 %"
#: must not hang on a rollout at the edge. Measured when this was written (seed-0 starts):
#: point 95 successes, the closest one's smallest pair distance 0.4026 m (2.6 mm clear), its
#: final errors <= 0.018 m; observation noise of 1e-4 (1e-6) moves the rollouts' pair minima by
#: at most 0.65 mm (0.02 mm) and keeps 95. Unicycle 96 successes, all clear by >= 65 mm (errors
#: <= 0.034 m, pairs >= 0.49 m), but the unicycle's rollouts are chaotic: the same 1e-6 noise
#: turns one success into a failure and one failure into a success (still 96), 1e-4 gives 99.
#: So the unicycle passes by one rollout, the point by none: both exactly as measured.
MARGIN = 0.002


def test_random_starts_success(shipped):
    """(c) success (all within SUCCESS_TOL = 0.1 m at 40 s, no pair ever below MIN_PAIR = 0.4 m)
    on >= 95 % of 100 random starts, and >= 95 of them clear both criteria by MARGIN."""
    policy, cfg = shipped
    sc = paper_scenario()
    p, th = random_starts(np.random.default_rng(0), 100, sc, cfg.env)
    ro = rollout(policy, sc, cfg.env, STEPS, p, th)
    m = metrics(ro)
    final = np.linalg.norm(ro.p[-1] - ro.desired[-1], axis=-1).max(-1)     # (100,) worst robot, m
    pair = pair_distances(ro.p).min(axis=(0, 2, 3))                       # (100,) closest pair, m
    success = (final <= SUCCESS_TOL) & (pair >= MIN_PAIR)
    assert success.mean() == m["success_rate"]                  # the criterion as metrics() counts it
    assert m["success_rate"] >= 0.95, m
    clear = (final <= SUCCESS_TOL - MARGIN) & (pair >= MIN_PAIR + MARGIN)
    assert clear.sum() >= 95, (success.sum(), np.sort(pair[success])[:3], np.sort(final[success])[-3:])


def test_the_horizon_preset_is_what_its_name_says():
    cfg = preset("horizon")
    assert cfg.gamma >= 0.9 and cfg.policy_estimation and cfg.env.robot == "unicycle"
    assert cfg.env.w_max > 0 and preset("unicycle").gamma == 0.001 and preset("paper").gamma == 0.001


def test_the_shipped_horizon_policy_meets_its_quality_targets():
    """The numbers figures/horizon.md reports for the shipped horizon policy (deterministic
    rollouts: exact to rounding, so the bounds below are the issue's targets, not loosened)."""
    pol, cfg, _ = load_policy(shipped_checkpoint("horizon"))
    assert cfg.gamma == 0.9 and cfg.policy_estimation and cfg.env.action == "velocity"
    sc = paper_scenario()
    paper = metrics(rollout(pol, sc, cfg.env, 200))
    assert paper["final_error_max"] <= 0.05 and paper["min_pair_distance"] >= 0.45
    p, th = random_starts(np.random.default_rng(0), 100, sc, cfg.env)
    rnd = metrics(rollout(pol, sc, cfg.env, 200, p, th))
    assert rnd["success_rate"] >= 0.99
    assert rnd["steady_speed_rms"] <= 0.005 and rnd["action_sign_flip_rate"] <= 0.10
    assert rnd["path_length_ratio"] <= 1.2
