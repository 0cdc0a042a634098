"""formation_np.ablation refuses, before the first training starts (no run folder made, no
train.log), what a training would refuse later: --json and --figure naming one file, a budget
beyond train's range, a configuration train would refuse, a symlink or folder at a file a run
writes. One line naming the option or file, exit 2."""
import os

import pytest

from formation_np.evaluation import ablation

ABL = ["--preset", "smoke", "--seeds", "1", "--jobs", "1"]


def _no_run_started(out):
    assert not out.exists() or not any(out.glob("*_s*")), sorted(p.name for p in out.iterdir())


def test_json_and_figure_naming_one_file_are_refused(tmp_path, refused):
    out, same = tmp_path / "runs", tmp_path / "a.png"
    line = refused(ablation.main, ABL + ["--transitions", "600", "--out", str(out),
                                   "--json", str(same), "--figure", str(tmp_path / "." / "a.png")])
    assert "--figure" in line and "--json" in line and "same file" in line
    assert not out.exists()                                      # not even --out made
    assert not same.exists()


@pytest.mark.parametrize("value", ["99999999999999999999", "2000000000000", str(2 ** 40 + 1)])
def test_a_budget_beyond_trains_range_is_refused_naming_transitions(tmp_path, refused, value):
    out = tmp_path / "runs"
    line = refused(ablation.main, ABL + ["--out", str(out), "--transitions", value])
    assert "--transitions" in line and "1099511627776" in line       # train's bound, 2**40
    _no_run_started(out)


@pytest.mark.parametrize("what, needle", [("symlink", "symlink"), ("folder", "not a regular file")])
def test_a_bad_file_in_any_run_folder_is_refused_before_any_training(tmp_path, refused, what, needle):
    out, victim = tmp_path / "runs", tmp_path / "victim.csv"
    victim.write_text("precious")
    arm = out / "true_s0"                        # the second arm: the first must not start either
    arm.mkdir(parents=True)
    if what == "symlink":
        os.symlink(victim, arm / "episodes.csv")
    else:
        (arm / "episodes.csv").mkdir()
    line = refused(ablation.main, ABL + ["--transitions", "600", "--out", str(out)])
    assert str(arm / "episodes.csv") in line and needle in line
    assert sorted(p.name for p in out.iterdir()) == ["true_s0"]          # estimated_s0 not made
    assert not (arm / "train.log").exists() and victim.read_text() == "precious"


def test_run_all_refuses_an_arm_train_would_refuse_naming_it(tmp_path):
    out = tmp_path / "runs"
    with pytest.raises(ValueError, match="'bad' training .*gamma"):
        ablation.run_all("smoke", [0], 600, 1, out,
                         {"good": [], "bad": ["--no-estimation", "--set", "gamma=5"]})
    assert not out.exists()


def _descendants(pid):
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            for kid in map(int, f.read().split()):
                out += [kid] + _descendants(kid)
    return out


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in "ZX"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="reads /proc: Linux only")
@pytest.mark.parametrize("name", ["SIGTERM", "SIGINT"])
def test_a_stop_stops_every_training_and_says_how_to_go_on(tmp_path, name):
    """SIGTERM or Ctrl-C to ablation: its trainings save their state and end, then ablation
    says so in one line and exits 128 + the signal (SIGTERM left both trainings running as
    orphans, exit 143 with nothing said; Ctrl-C gave a traceback)."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path
    out = tmp_path / "runs"
    proc = subprocess.Popen([sys.executable, "-m", "formation_np.ablation", *ABL[:4], "--jobs", "2",
                             "--transitions", "400000", "--out", str(out), "--json",
                             str(tmp_path / "a.json"), "--figure", str(tmp_path / "a.png")],
                            cwd=Path(ablation.__file__).resolve().parents[2], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("started") and proc.stdout.readline().startswith("started")
        trainings = _descendants(proc.pid)
        deadline = time.monotonic() + 60
        while not all((out / f"{arm}_s0" / "episodes.csv").is_file() for arm in ("estimated", "true")):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
        proc.send_signal(getattr(signal, name))
        rc = proc.wait(timeout=60)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 128 + getattr(signal, name), (rc, err)
    assert len(lines) == 1 and lines[0].startswith("stopped:") and "same command" in lines[0], err
    assert trainings and not [p for p in trainings if _alive(p)], "a training was left running"
    assert all((out / f"{arm}_s0" / "resume.npz").is_file() for arm in ("estimated", "true"))
