"""evaluate's study conditions as flags: --reference-velocity, --act-noise, --sense-noise,
--own-estimates, --link-dropout, --switch-every, --shift, and the general policy."""
import json

import numpy as np
import pytest

from formation_np.evaluation import rollouts as ev
from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv
from formation_np.world.scenario import Scenario, paper_scenario


def _run(capsys, *args):
    assert ev.main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_a_constant_reference_velocity_moves_the_desired_points_by_v_t():
    v = np.array([0.1, -0.05, 0.0])
    sc = Scenario(reference_velocity=v)
    ro = ev.rollout(lambda o: np.zeros(o.shape[:2] + (2,)), sc, EnvConfig(robot="point"), 25)
    t = np.arange(26) * 0.2
    np.testing.assert_allclose(ro.desired[:, 0] - ro.desired[0, 0],
                               np.broadcast_to(t[:, None, None] * v[:2], (26, 4, 2)), atol=1e-12)


def test_reference_velocity_flag_moves_the_formation(capsys):
    still = _run(capsys, "--controller", "orca", "--episodes", "1", "--steps", "20")
    moving = _run(capsys, "--controller", "orca", "--episodes", "1", "--steps", "20",
                  "--reference-velocity", "0.2", "0", "0")
    assert moving["reference_velocity"] == [0.2, 0.0, 0.0] and still["reference_velocity"] is None
    assert moving["final_error_max"] != still["final_error_max"]


@pytest.mark.parametrize("flag", [("--act-noise", "0"), ("--sense-noise", "0"), ("--link-dropout", "0"),
                                  ("--switch-every", "0")])
def test_a_zero_condition_equals_no_flag(capsys, flag):
    base = ["--policy", "horizon", "--scenario", "random", "--episodes", "3", "--steps", "15"]
    a, b = _run(capsys, *base), _run(capsys, *base, *flag)
    keys = ("success_rate", "final_error_max", "min_pair_distance", "control_effort_mean")
    assert [a[k] for k in keys] == [b[k] for k in keys]


def test_noise_and_links_change_the_rollout(capsys):
    base = ["--policy", "horizon", "--scenario", "random", "--episodes", "3", "--steps", "15"]
    a = _run(capsys, *base)
    for extra in (["--act-noise", "0.1"], ["--own-estimates"], ["--own-estimates", "--link-dropout", "0.3",
                                                                 "--switch-every", "5"]):
        assert _run(capsys, *base, *extra)["control_effort_mean"] != a["control_effort_mean"], extra


def test_own_estimates_flag_starts_each_robot_from_its_own_estimate():
    cfg = EnvConfig(initial_estimate="own")
    env = FormationEnv(paper_scenario(), cfg)
    env.set_state([0], paper_scenario().initial_positions[None], np.zeros((1, 4)))
    assert np.allclose(env.est[0, 0], 0.0)                         # robot 1 is the leader
    np.testing.assert_allclose(env.est[0, 1:, :2], paper_scenario().initial_positions[1:])


@pytest.mark.parametrize("args, fragment", [
    (["--act-noise", "-0.1"], "--act-noise"), (["--act-noise", "11"], "--act-noise"),
    (["--link-dropout", "1"], "--link-dropout"), (["--link-dropout", "-0.2"], "--link-dropout"),
    (["--switch-every", "-1"], "--switch-every"), (["--reference-velocity", "2", "0", "0"], "--reference-velocity"),
    (["--reference-velocity", "0", "0"], "--reference-velocity"), (["--reference-velocity", "nan", "0", "0"], "finite"),
    (["--checkpoint", ""], "--checkpoint"), (["--checkpoint", "  "], "--checkpoint"),
])
def test_bad_condition_values_are_one_line_and_exit_2(capsys, args, fragment):
    with pytest.raises(SystemExit) as e:
        rc = ev.main(args)
        raise SystemExit(rc)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1, err


def test_shift_moves_the_hard_families_with_the_task(capsys):
    args = ["--controller", "orca", "--scenario", "hard", "--episodes", "2", "--steps", "200"]
    here = _run(capsys, *args)
    far = _run(capsys, *args, "--shift", "100", "100", "0")
    for fam in ("paper_transformed", "reference_moved"):
        assert far["families"][fam]["final_error_max"] < 1.0, fam   # they were ~176 m off
        assert abs(far["families"][fam]["success_rate"] - here["families"][fam]["success_rate"]) < 1e-9


def test_shift_scenario_is_a_rigid_motion():
    sc = paper_scenario().with_reference([0.5, -0.2, 0.3])
    moved = ev.shift_scenario(sc, (1.0, 2.0, np.pi / 2))
    d0 = np.linalg.norm(sc.initial_positions - sc.reference[:2], axis=1)
    d1 = np.linalg.norm(moved.initial_positions - moved.reference[:2], axis=1)
    np.testing.assert_allclose(d0, d1)
    np.testing.assert_allclose(moved.reference, [1.2, 2.5, 0.3 + np.pi / 2])


def test_general_policy_drives_any_n(capsys, tmp_path):
    """A shared learner's checkpoint is accepted for a formation of any N (the per-agent
    learner's are refused for another N)."""
    from formation_np.training import checkpoint
    from formation_np.config import preset
    from formation_np.learners.parameter_sharing import SharedMADDPG
    cfg = preset("general").replace(hidden=(8, 8))
    O = FormationEnv(paper_scenario(), cfg.env).obs_dim            # the preset's local observation
    ag = SharedMADDPG(O, 2, 3, cfg, np.random.default_rng(0))
    path = checkpoint.save(tmp_path / "g.npz", ag.arrays(), cfg, {"obs_dim": O, "learner": "shared"})
    for f in ("line3", "hexagon6", "octagon8"):
        out = _run(capsys, "--checkpoint", str(path), "--scenario", "random", "--episodes", "2", "--steps", "3",
                   "--formation", f"formation_np/scenarios/{f}.json")
        assert out["episodes"] == 2
