"""The box of random starts (formation_np.world.scenario.start_box): it holds the targets, grows with N
at the stated density, and every random start of the package is drawn in it."""
import json

import numpy as np
import pytest

from formation_np.evaluation import rollouts as evaluate
from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv, nearest_distances
from formation_np.world.scenario import (Scenario, load_scenario, paper_scenario, random_positions,
                                         start_box)
from formation_np.world.tasks import random_task
from formation_np.world.tasks import start_box as task_start_box
from formation_np.config import TaskConfig


def grid(n: int, spacing: float = 1.2) -> np.ndarray:
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    f = np.stack([k % cols, k // cols], 1) * spacing
    return f - f.mean(0)


def test_the_rule_on_hand_made_formations():
    # the paper's square: targets at +-1.5 m, four robots: the configured 5 m box
    assert start_box(paper_scenario().targets()) == 2.5
    # a target 4 m out: the box holds it with 0.5 m to spare
    assert start_box(np.array([[4.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])) == 4.5
    # 64 robots on a 0.6 m grid (reach 2.1 m): the density decides, sqrt(64 / 0.32) / 2
    assert start_box(grid(64, 0.6)) == pytest.approx(np.sqrt(200) / 2)
    # eight robots stay in the 5 m box: 0.32 per m^2 is eight in 25 m^2
    assert start_box(grid(8, 0.9)) == 2.5
    assert start_box(grid(9, 0.9)) > 2.5
    # a lower density, a wider box; a wider configured box wins
    assert start_box(grid(16, 0.6), density=0.16) == pytest.approx(np.sqrt(100) / 2)
    assert start_box(grid(3), half_width=7.0) == 7.0


def test_every_shipped_formation_keeps_the_5m_box():
    """The study's and the targets' random starts of the shipped files (3-8 robots) are those
    they were before the rule: the box is 2.5 m for each."""
    from pathlib import Path
    import formation_np
    files = sorted((Path(formation_np.__file__).parent / "scenarios").glob("*.json"))
    assert files
    for f in files:
        assert start_box(load_scenario(f).targets()) == 2.5, f.name


@pytest.mark.parametrize("bad", [dict(targets=np.zeros((3,))), dict(targets=np.zeros((0, 2))),
                                 dict(targets=np.zeros((3, 2)), density=0.0)])
def test_bad_input_is_refused(bad):
    with pytest.raises(ValueError, match="targets|density"):
        start_box(**bad)


@pytest.mark.parametrize("n", [12, 16, 24, 32, 48, 64])
def test_large_teams_are_placed_in_their_box(n):
    sc = Scenario(initial_positions=grid(n) + 20.0, offsets=grid(n))
    cfg = EnvConfig()
    p, th = evaluate.random_starts(np.random.default_rng(n), 5, sc, cfg)
    w = start_box(sc.targets())
    assert p.shape == (5, n, 2) and th.shape == (5, n)
    assert np.abs(p).max() <= w
    assert nearest_distances(p).min() >= cfg.random_min_separation
    # the crowd is spread over the box, not piled in a corner: both halves hold robots
    assert (p[..., 0] > 0).mean() == pytest.approx(0.5, abs=0.15)


def test_small_teams_draw_what_whole_set_rejection_draws():
    """Up to the threshold every start is drawn whole and redrawn: the same numbers as the plain
    rejection loop (so the training starts of every preset are unchanged)."""
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    got = random_positions(rng_a, 20, 6, 2.5, 0.8)
    for b in range(20):
        while True:
            p = rng_b.uniform(-2.5, 2.5, (6, 2))
            if nearest_distances(p[None]).min() >= 0.8:
                break
        np.testing.assert_array_equal(got[b], p)


def test_an_impossible_box_is_refused():
    with pytest.raises(ValueError, match="could not place 64 robots"):
        random_positions(np.random.default_rng(0), 1, 64, 2.5, 0.8, max_tries=50)


def test_the_world_and_the_task_sampler_use_the_rule():
    sc = Scenario(initial_positions=grid(32) + 30.0, offsets=grid(32))
    env = FormationEnv(sc, EnvConfig(), 4)
    assert env.start_half_width == start_box(sc.targets())
    env.reset(np.random.default_rng(0), random_prob=1.0)
    assert np.abs(env.p).max() <= env.start_half_width + 1e-9
    task = random_task(np.random.default_rng(1), 8, TaskConfig())
    assert task_start_box(task, EnvConfig()) == start_box(task.initial_positions)


def _formation_file(tmp_path, n):
    f = grid(n)
    path = tmp_path / f"grid{n}.json"
    path.write_text(json.dumps({"initial_positions": (f + 30.0).tolist(), "offsets": f.tolist()}))
    return path


def test_evaluate_random_starts_of_64_robots(tmp_path, capsys):
    path = _formation_file(tmp_path, 64)
    code = evaluate.main(["--policy", "general", "--scenario", "random", "--formation", str(path),
                          "--episodes", "2", "--steps", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["episodes"] == 2


@pytest.mark.parametrize("argv, words", [
    (["--scenario", "random", "--start-box", "0.1"], "--start-box must be a half-width"),
    (["--scenario", "paper", "--start-box", "3"], "--start-box goes with --scenario random"),
    (["--scenario", "random", "--start-box", "nan"], "--start-box"),
])
def test_evaluate_start_box_refusals(argv, words, refused):
    assert words in refused(evaluate.main, argv)


def test_evaluate_start_box_too_small_for_the_team(tmp_path, refused):
    path = _formation_file(tmp_path, 64)
    line = refused(evaluate.main, ["--policy", "general", "--scenario", "random", "--formation",
                                   str(path), "--start-box", "3", "--episodes", "1"])
    assert line.startswith("error: --start-box 3: could not place 64 robots")


def test_evaluate_start_box_sets_the_box(tmp_path, capsys, monkeypatch):
    seen = {}
    real = evaluate.random_starts

    def spy(rng, k, sc, cfg, half_width=None):
        seen["w"] = half_width
        return real(rng, k, sc, cfg, half_width)
    monkeypatch.setattr(evaluate, "random_starts", spy)
    assert evaluate.main(["--scenario", "random", "--start-box", "4", "--episodes", "1",
                          "--steps", "2", "--json"]) == 0
    assert seen["w"] == 4.0
