"""benchmarks/far_targets.py: the scenes it builds are what the world observes, the capped
error makes every far row the row at the cap, and bad input is refused in one line."""
import json
import runpy
from pathlib import Path

import numpy as np

from formation_np.evaluation.rollouts import load_policy, shipped_checkpoint
from formation_np.world.env import FormationEnv
from formation_np.world.scenario import Scenario

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "far_targets.py"
far = runpy.run_path(str(SCRIPT))
from formation_np.evaluation.probes import SCENES, scene as far_scene  # noqa: E402


def test_a_scene_is_the_observation_of_the_world_it_describes():
    _, cfg, _ = load_policy(shipped_checkpoint("general"))
    env_cfg = cfg.env.replace(error_clip=1.5)
    d = 4.0
    obs = far_scene(env_cfg, d, [((0.8, 0.05), (0.0, 0.0))], directions=4)
    # the same scene as a world: the robot at the origin, its target d m ahead along x (the
    # first direction), the neighbour 0.8 m ahead standing still, their frames at angle 0
    sc = Scenario(initial_positions=np.array([[0.0, 0.0], [0.8, 0.05]]),
                  offsets=np.array([[d, 0.0], [0.8 + d, 0.05]]), initial_headings=np.zeros(2))
    world = FormationEnv(sc, env_cfg, 1)
    world.set_state(np.arange(1), sc.initial_positions[None], np.zeros((1, 2)))
    np.testing.assert_allclose(obs[0, 0], world.observe()[0, 0], atol=1e-12)


def test_the_capped_rows_repeat_the_row_at_the_cap(tmp_path):
    out = tmp_path / "far.json"
    assert far["main"](["--policy", "general", "--error-clip", "1.0", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    capped = {r["distance"]: r for r in res["fields"]["error_clip 1 m"]}
    exact = {r["distance"]: r for r in res["fields"]["as trained"]}
    for d in (1.5, 3.0, 12.0):
        for name in SCENES:
            assert capped[d][name] == capped[1.0][name]
    assert exact[12.0] != exact[1.0]
    assert exact[0.5] == capped[0.5]                                  # below the cap: unchanged
    lo, mid, hi = res["start_distances"]["training (3-8 robots)"]
    assert 0 < lo <= mid <= hi


def test_bad_input_is_refused_in_one_line(capsys):
    assert far["main"](["--policy", "horizon"]) == 2           # the "all" observation
    assert "must observe 'nearest'" in capsys.readouterr().err
