"""The study's off-the-shelf learners: their files checked before the work, their rows, and the
learning-curves section (general, PPO, MAPPO on the same starts)."""
import json

import pytest

from formation_np.evaluation import study
from formation_np.evaluation.study import (curve_rows, learner_file, learner_row, main,
                                           section_curves)
from test_study import no_work  # noqa: F401  (the fixture: the study's first work raises)

STARTS = "formation_np.evaluation.rollouts.evaluate_policy, random, seed 1, 50 starts, 40 s"


def learner(tmp_path, name, curve, evaluation=True, starts=STARTS):
    data = {"curve": curve, "curve_starts": starts}
    if evaluation:
        data |= {"evaluation": {"success_rate": 0.5, "collision_rate": 0.25}, "robot_steps": 624_000,
                 "train_seconds": 900.0}
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def pt(steps, success, collisions=0.0):
    return {"robot_steps": steps, "success_rate": success, "collision_rate": collisions}


def test_curve_rows_join_points_within_ten_percent_and_keep_the_others_apart():
    rows = curve_rows({"general": [pt(200_178, 0.1), pt(400_356, 0.9)],
                       "PPO": [pt(400_000, 0.0, 0.4), pt(800_000, 0.6, 0.4)],
                       "MAPPO": [pt(216_000, 0.02, 0.5)]})
    assert [r["robot-steps"] for r in rows] == ["200,178", "400,000", "800,000"]
    assert rows[0]["general: success"] == 0.1 and rows[0]["MAPPO: success"] == 0.02
    assert "PPO: success" not in rows[0]
    assert rows[1]["general: success"] == 0.9 and rows[1]["PPO: collisions"] == 0.4
    assert "general: success" not in rows[2] and rows[2]["PPO: success"] == 0.6


def test_curve_rows_keep_every_point_of_a_dense_curve():
    """Points 400k apart at 4M lie within 10 % of each other: each still gets its own row."""
    ppo = [pt(400_000 * i, 0.01 * i) for i in range(1, 16)]
    rows = curve_rows({"PPO": ppo, "general": [pt(4_000_100, 0.9)]})
    assert [r["PPO: success"] for r in rows] == [c["success_rate"] for c in ppo]
    assert rows[9]["robot-steps"] == "4,000,000" and rows[9]["general: success"] == 0.9


def test_curve_rows_a_12_percent_gap_is_two_rows():
    rows = curve_rows({"a": [pt(100_000, 0.1)], "b": [pt(112_000, 0.2)]})
    assert len(rows) == 2


def test_the_section_has_one_column_pair_per_learner_and_draws_its_plot(tmp_path):
    md, _ = section_curves({"general": [pt(400_356, 0.9)], "PPO": [pt(400_000, 0.25, 0.4)]}, STARTS, tmp_path)
    text = "\n".join(md)
    assert "| robot-steps | general: success | general: collisions | PPO: success | PPO: collisions |" in text
    assert "| 400,000 | 0.900 | 0.000 | 0.250 | 0.400 |" in text
    assert STARTS in text
    assert (tmp_path / "study_curves.png").stat().st_size > 1000


def test_a_learner_row_names_its_budget_and_script(tmp_path):
    row = learner_row(learner_file(learner(tmp_path, "m.json", [pt(24_000, 0.0)]), "--benchmarl"),
                      "MAPPO, BenchMARL")
    assert row["controller"] == "MAPPO, BenchMARL (624,000 robot-steps, 900 s; benchmarks/benchmarl_mappo.py)"
    assert row["success_rate"] == 0.5 and row["random: collision_rate"] == 0.25


@pytest.mark.parametrize("curve, needle", [
    ("x", "'curve' must be a list"),
    ([{"robot_steps": 1.5, "success_rate": 0.1}], "curve[0].robot_steps must be an integer"),
    ([{"robot_steps": True, "success_rate": 0.1}], "curve[0].robot_steps must be an integer"),
    ([{"robot_steps": -3, "success_rate": 0.1}], "curve[0].robot_steps must be a number"),
    ([pt(10, 1.5)], "curve[0].success_rate"),
    ([{"robot_steps": 10}], "curve[0].success_rate"),
    ([pt(10, 0.5, float("nan"))], "curve[0].collision_rate"),
])
def test_a_bad_curve_is_refused_naming_flag_file_and_key(tmp_path, curve, needle):
    path = learner(tmp_path, "bad.json", curve)
    with pytest.raises(ValueError, match="--ppo") as e:
        learner_file(path, "--ppo")
    assert needle in str(e.value) and "bad.json" in str(e.value)


def test_a_general_curve_file_needs_points(tmp_path):
    with pytest.raises(ValueError, match="--general-curve .*no 'curve' points"):
        learner_file(learner(tmp_path, "g.json", [], evaluation=False), "--general-curve", evaluation=False)


def test_curves_on_different_starts_are_refused_before_the_work(tmp_path, refused, no_work):
    g = learner(tmp_path, "g.json", [pt(200_000, 0.5)], evaluation=False)
    p = learner(tmp_path, "p.json", [pt(400_000, 0.5)], starts=STARTS.replace("seed 1", "seed 2"))
    line = refused(main, ["--quick", "--out", str(tmp_path / "o"), "--general-curve", str(g), "--ppo", str(p)])
    assert "different starts" in line


@pytest.mark.parametrize("flag", ["--benchmarl", "--general-curve"])
def test_a_missing_learner_file_is_refused_naming_its_flag(tmp_path, refused, no_work, flag):
    line = refused(main, ["--quick", "--out", str(tmp_path / "o"), flag, str(tmp_path / "missing.json")])
    assert flag in line and "missing.json" in line


def test_the_curves_plot_is_an_output_checked_before_the_work(tmp_path, refused, no_work):
    out, victim = tmp_path / "o", tmp_path / "victim"
    out.mkdir()
    victim.write_text("precious")
    (out / "study_curves.png").symlink_to(victim)
    g = learner(tmp_path, "g.json", [pt(200_000, 0.5)], evaluation=False)
    line = refused(main, ["--quick", "--out", str(out), "--general-curve", str(g)])
    assert "study_curves.png" in line and "symlink" in line and victim.read_text() == "precious"
