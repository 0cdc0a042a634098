"""benchmarks/overestimation.py: Q beside the return on a tiny shared checkpoint, and its refusals."""
import runpy
from pathlib import Path

import numpy as np
import pytest

from formation_np.config import preset
from formation_np.training.harness import train

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "overestimation.py"
CFG = preset("general").replace(
    total_transitions=1320, warmup=660, batch_size=64, hidden=(8, 8), eval_every=1320,
    eval_random_starts=1, n_envs=6, buffer_size=20_000, env={"dt": 1.0, "episode_steps": 30})


@pytest.fixture(scope="module")
def mod():
    return runpy.run_path(str(SCRIPT))


def test_q_and_return_on_a_tiny_checkpoint(mod, tmp_path):
    train(CFG, seed=0, out_dir=tmp_path, progress=lambda s: None)
    m = mod["measure"](tmp_path / "final.npz", steps=40, seed=1)
    # 40 steps -> 2 whole 30-step episodes, FIRST steps of each, 33 robots a step
    assert m["robot_transitions"] == 2 * mod["FIRST"] * 33
    assert all(np.isfinite(v) for v in m.values())
    assert m["bias"] == pytest.approx(m["Q_mean"] - m["G_mean"])


def test_a_policy_only_file_is_refused_in_one_line(mod, capsys):
    shipped = Path(__file__).resolve().parents[1] / "formation_np" / "weights" / "general.npz"
    assert mod["main"](["--checkpoint", str(shipped)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "training checkpoint" in err[0]
