"""The study command writes its tables and figures (quick mode, evaluation only)."""
from formation_np.study import main, with_noise
import numpy as np


def test_study_quick_writes_tables(tmp_path):
    assert main(["--quick", "--out", str(tmp_path), "--runs", str(tmp_path / "none")]) == 0
    md = (tmp_path / "study.md").read_text()
    for section in ("## a, b.", "## c.", "## d.", "## e.", "## f.", "## The discount question",
                    "## Where a classical controller wins"):
        assert section in md
    assert "not trained" in md          # no runs in the empty folder: said, not faked
    assert (tmp_path / "study_noise.png").stat().st_size > 5000


def test_noise_wrapper_changes_only_positions():
    seen = []
    base = lambda obs: (seen.append(obs), np.zeros(obs.shape[:2] + (2,)))[1]
    obs = np.zeros((1, 4, 20))
    with_noise(base, 4, "unicycle", np.random.default_rng(0), sense=0.1)(obs)
    o = seen[0]
    assert np.all(o[..., 0:2] == 0) and np.any(o[..., 2:10] != 0) and np.all(o[..., 10:] == 0)
    a = with_noise(lambda ob: np.zeros(ob.shape[:2] + (2,)), 4, "unicycle", np.random.default_rng(0), act=0.5)(obs)
    assert np.any(a != 0) and np.all(np.abs(a) <= 1)
