"""formation_np.reproduce: its options' ranges (refused in one line before anything is drawn), and
``--train`` run as the train CLI runs it (one BLAS thread; a stop saves, says how to go on, and
exits with 128 + the signal)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation_np.evaluation import plots
from formation_np import reproduce


def _refused(capsys, argv):
    """Run reproduce.main(argv); return its one stderr line (exit code 2 asserted)."""
    try:
        code = reproduce.main(argv)
    except SystemExit as e:                 # argparse's own checks exit from inside main
        code = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, (code, err)
    return lines[0]


@pytest.mark.parametrize("argv, needle", [
    (["--window", "99999999999999999999"], "--window"),          # >= 2**64: no C long holds it
    (["--window", str(reproduce.MAX_WINDOW + 1)], "--window"),
    (["--window", "0"], "--window"),
    (["--seed", "99999999999999999999999"], "--seed"),
    (["--seed", str(2 ** 63)], "--seed"),
    (["--resume"], "--resume"),                                  # only with --train
])
def test_out_of_range_options_are_refused_before_drawing(tmp_path, capsys, argv, needle):
    out = tmp_path / "o"
    line = _refused(capsys, ["--fig", "2", "--out", str(out), *argv])
    assert needle in line
    assert not out.exists()                                      # nothing made, nothing drawn


def test_the_largest_window_draws_the_running_mean(tmp_path, capsys):
    out = tmp_path / "o"
    assert reproduce.main(["--fig", "2", "--window", str(reproduce.MAX_WINDOW), "--out", str(out)]) == 0
    assert (out / reproduce.FILES["2"]).stat().st_size > 5000


def test_moving_average_window_longer_than_the_data_is_the_running_mean():
    x = np.array([1.0, 2.0, 3.0, 6.0])
    running = np.cumsum(x) / np.arange(1, 5)
    np.testing.assert_allclose(plots.moving_average(x, 4), running)
    np.testing.assert_allclose(plots.moving_average(x, 2 ** 70), running)     # no OverflowError
    with pytest.raises(ValueError, match="window"):
        plots.moving_average(x, 2.5)


# reproduce --train with the smoke preset's networks and a budget it never reaches: stopped
# by a signal once it is under way
_STOPPABLE = """
import sys
import formation_np.config as c
cfg = c.preset("smoke").replace(total_transitions=10 ** 7)
c.preset = lambda name: cfg
from formation_np import reproduce
sys.exit(reproduce.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stopped_train_saves_says_how_to_go_on_and_exits_128_plus_the_signal(tmp_path, sig):
    out = tmp_path / "rp"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])    # this checkout's package
    p = subprocess.Popen([sys.executable, "-c", _STOPPABLE, "--fig", "2", "--train", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    log = out / "reproduce_run" / "episodes.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and p.poll() is None:      # the loop is running: an
        if log.exists() and len(log.read_text().splitlines()) > 2:           # episode is logged
            break
        time.sleep(0.05)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    # one line: no traceback, and no BLAS-threads warning (one thread was set, as train sets it)
    assert p.returncode == 128 + sig and len(lines) == 1, (p.returncode, err)
    assert lines[0].startswith("stopped:") and signal.Signals(sig).name in lines[0]
    assert "--train" in lines[0] and lines[0].endswith("--resume")
    assert (out / "reproduce_run" / "resume.npz").is_file()
    assert not (out / reproduce.FILES["2"]).exists()            # stopped before drawing
