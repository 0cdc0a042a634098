"""The shared learner's training keeps the per-agent learner's promises (issue 31, class 4): its
memory, its evaluation's work and every task setting are bounded, and every file it writes is
checked, all before the first step, refused in one line (exit 2) naming the setting or file."""
import pytest

from formation_np.training import harness as train_mod


def _refused(capsys, out, *argv):
    rc = train_mod.main(["--preset", "general", "--out", str(out), *argv])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("python -m formation_np.train: error:"), err
    assert not (out / "episodes.csv").is_file(), "trained before refusing"
    return lines[0]


@pytest.mark.parametrize("item, named", [
    ("hidden=[50000,50000]", "hidden (50000, 50000)"),          # was a MemoryError traceback
    ("buffer_size=10000000000", "buffer_size 10000000000"),
    ("eval_random_starts=100000", "eval_random_starts = 100000"),  # hung drawing validation starts
    ("env.dt=0.001", "env.dt = 0.001"),
    ("tasks.switch_every=100000000000000000000", "switch_every"),   # an OverflowError traceback
])
def test_bounds_are_refused_before_the_first_step(tmp_path, capsys, item, named):
    assert named in _refused(capsys, tmp_path / "r", "--set", item)


@pytest.mark.parametrize("name", ["final.npz", "best.npz", "resume.npz", "episodes.csv", "evals.csv"])
def test_a_folder_at_an_output_file_is_refused_before_the_first_step(tmp_path, capsys, name):
    """A folder where the run would write a file: refused before any work (it was refused only
    after the whole training, when final.npz was written)."""
    out = tmp_path / "r"
    (out / name).mkdir(parents=True)
    line = _refused(capsys, out, "--transitions", "198")
    assert str(out / name) in line
