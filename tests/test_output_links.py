"""Every file a CLI writes goes through one writer (formation_np.cli.write_atomic, or
open_nofollow for the logs a run appends to): atomic, and never through a symlink planted at the
target, which must keep its target's content."""
import os

import numpy as np
import pytest

from formation_np.evaluation import ablation
from formation_np.training import checkpoint
from formation_np import cli, reproduce
from formation_np.config import preset


@pytest.fixture
def victim(tmp_path):
    v = tmp_path / "victim.txt"
    v.write_text("precious")
    return v


def _plant(link, victim):
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(victim, link)
    return link


def _one_line(capsys):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("fig, name", [("1", "fig1_formation.png"), ("gif", "crossing.gif"),
                                       ("all", "fig7_trajectories.png")])
def test_reproduce_refuses_a_planted_link_before_drawing(tmp_path, victim, capsys, fig, name):
    out = tmp_path / "figs"
    _plant(out / name, victim)
    assert reproduce.main(["--fig", fig, "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert "symlink" in line and name in line and ".tmp" not in line
    assert victim.read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == [name], "drew figures before refusing"


def test_reproduce_writes_regular_files(tmp_path, capsys):
    out = tmp_path / "figs"
    assert reproduce.main(["--fig", "1", "--out", str(out)]) == 0
    f = out / "fig1_formation.png"
    assert f.is_file() and not f.is_symlink() and f.read_bytes()[:4] == b"\x89PNG"
    assert [p.name for p in out.iterdir()] == ["fig1_formation.png"], "a temporary file was left"


@pytest.mark.parametrize("flag, name", [("--json", "a.json"), ("--figure", "a.png")])
def test_ablation_refuses_a_planted_link_before_training(tmp_path, victim, capsys, flag, name):
    link = _plant(tmp_path / name, victim)
    out = tmp_path / "runs"
    rc = ablation.main(["--preset", "smoke", "--seeds", "1", "--transitions", "600", "--jobs", "1",
                        "--out", str(out), flag, str(link)])
    assert rc == 2
    assert "symlink" in _one_line(capsys)
    assert victim.read_text() == "precious"
    assert not any(out.glob("*_s0")), "trained before refusing"


def test_ablation_does_not_write_its_training_log_through_a_link(tmp_path, victim):
    out = tmp_path / "runs"
    _plant(out / "estimated_s0" / "train.log", victim)
    with pytest.raises(ValueError, match="symlink"):
        ablation.run_all("smoke", [0], 600, 1, out, {"estimated": []})
    assert victim.read_text() == "precious"


def test_a_checkpoint_is_not_saved_through_a_link(tmp_path, victim):
    link = _plant(tmp_path / "best.npz", victim)
    with pytest.raises(ValueError, match="symlink"):
        checkpoint.save(link, {"x": np.zeros(3)}, preset("smoke"))
    assert victim.read_text() == "precious" and link.is_symlink()
    assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name] == []


@pytest.mark.parametrize("content", [b"bytes", "text", lambda f: f.write(b"by a callable")])
def test_write_atomic_writes_the_whole_file_and_leaves_no_temporary(tmp_path, content):
    p = cli.write_atomic(tmp_path / "f.json", content)
    assert p.read_bytes() in (b"bytes", b"text", b"by a callable")
    assert [q.name for q in tmp_path.iterdir()] == ["f.json"]


def test_write_atomic_refuses_a_link_planted_while_it_writes(tmp_path, victim):
    target = tmp_path / "study.md"

    def plant_then_write(f):
        os.symlink(victim, target)
        f.write(b"new")
    with pytest.raises(ValueError, match="symlink") as e:
        cli.write_atomic(target, plant_then_write)
    assert ".tmp" not in str(e.value)
    assert victim.read_text() == "precious"
    assert [q.name for q in tmp_path.iterdir() if ".tmp" in q.name] == []


def test_write_atomic_names_the_target_not_the_temporary_when_it_fails(tmp_path):
    (tmp_path / "final.npz").mkdir()
    with pytest.raises(ValueError) as e:
        cli.write_atomic(tmp_path / "final.npz", b"x")
    assert "final.npz" in str(e.value) and ".tmp" not in str(e.value)
    with pytest.raises(ValueError) as e:
        cli.write_atomic(tmp_path / "missing" / "x.json", b"x")
    assert "missing" in str(e.value) and ".tmp" not in str(e.value)


def test_save_figure_goes_through_the_writer(tmp_path, victim):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure()
    with pytest.raises(ValueError, match="symlink"):
        cli.save_figure(fig, _plant(tmp_path / "study_noise.png", victim))
    with pytest.raises(ValueError, match=r"\.png"):
        cli.save_figure(fig, tmp_path / "no_suffix")
    assert cli.save_figure(fig, tmp_path / "ok.svg").read_bytes().lstrip().startswith(b"<?xml")
    plt.close(fig)
    assert victim.read_text() == "precious"


def test_the_study_writes_only_through_the_safe_writer():
    """study.py's own file writes (its figures, study.md, the exported episode logs) are calls
    of the safe writer: no savefig, write_text or copyfile of its own."""
    import inspect

    from formation_np.evaluation import study
    src = inspect.getsource(study)
    for raw in (".savefig(", ".write_text(", "copyfile(", "open("):
        assert raw not in src, raw
    assert src.count("cli.save_figure(") == 4 and src.count("cli.write_atomic(") == 2   # 4: study_curves.png
