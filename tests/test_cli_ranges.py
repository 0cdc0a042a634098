"""The integer options every CLI shares have one documented range, refused in one line naming
the flag (exit 2, no traceback) before any work: --blas-threads in [1, runtime.MAX_BLAS_THREADS],
--seed in [0, 2**63 - 1], train's --transitions in TrainConfig's range of total_transitions;
and a garbage OPENBLAS_NUM_THREADS is ignored with one note line (one thread is used)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from formation_np import blas_threads as runtime
from formation_np.training import bench, harness as train
from formation_np.evaluation import rollouts as evaluate

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("value", ["99999999999999999999", "9223372036854775807", "4294967297",
                                   "100000", str(runtime.MAX_BLAS_THREADS + 1), "0"])
@pytest.mark.parametrize("main, extra", [(train.main, ["--preset", "smoke"]),
                                         (bench.main, ["--learner", "per_agent", "--quick"])])
def test_blas_threads_outside_the_range_are_refused(tmp_path, refused, main, extra, value):
    out = tmp_path / "r"
    argv = extra + ["--blas-threads", value] + (["--out", str(out)] if main is train.main else [])
    line = refused(main, argv)
    assert "--blas-threads" in line and f"[1, {runtime.MAX_BLAS_THREADS}]" in line
    assert not out.exists()


def test_set_threads_refuses_a_count_a_c_int_cannot_hold():
    for n in (0, 2 ** 63, runtime.MAX_BLAS_THREADS + 1, 1.5, True):
        with pytest.raises(ValueError, match=r"integer in \[1, 256\]"):
            runtime.set_threads(n)


@pytest.mark.parametrize("value", ["abc", "0", "99999999999999999999", "-3", "1e20"])
def test_a_garbage_openblas_num_threads_is_ignored_with_one_note(value):
    env = {**os.environ, "OPENBLAS_NUM_THREADS": value, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "formation_np.bench", "--learner", "maddpg", "--quick",
                        "--json"], capture_output=True, text=True, env=env, timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 0 and len(lines) == 1, p.stderr
    assert lines[0].startswith("note:") and "OPENBLAS_NUM_THREADS" in lines[0]
    threads = json.loads(p.stdout)["blas_threads"]
    assert threads in (1, None)                       # None: a numpy without OpenBLAS


@pytest.mark.parametrize("value", ["1", "2", ""])
def test_env_threads_reads_only_a_count_in_range(monkeypatch, value):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", value)
    assert runtime.env_threads() == (int(value) if value else None)


@pytest.mark.parametrize("main, extra", [
    (train.main, ["--preset", "smoke"]),
    (evaluate.main, ["--scenario", "random", "--episodes", "2", "--steps", "3", "--json"])])
@pytest.mark.parametrize("value", ["99999999999999999999999", str(2 ** 63), "-1"])
def test_seed_outside_zero_to_2_63_is_refused_naming_seed(tmp_path, refused, main, extra, value):
    out = tmp_path / "r"
    argv = extra + ["--seed", value] + (["--out", str(out)] if main is train.main else [])
    line = refused(main, argv)
    assert "--seed" in line and "link_seed" not in line
    assert not out.exists()
    if value != "-1":
        assert "2**63 - 1" in line


def test_the_largest_seed_is_taken(capsys):
    assert evaluate.main(["--scenario", "random", "--episodes", "2", "--steps", "3", "--json",
                          "--seed", str(2 ** 63 - 1)]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2


def test_train_transitions_beyond_its_range_names_transitions(tmp_path, refused):
    out = tmp_path / "r"
    line = refused(train.main, ["--preset", "smoke", "--out", str(out),
                                         "--transitions", "99999999999999999999999999999"])
    assert "--transitions" in line and "--set" not in line
    assert not out.exists()


@pytest.mark.parametrize("value", ["", "  "])
def test_train_refuses_an_empty_scenario_naming_it(tmp_path, refused, value):
    out = tmp_path / "r"
    line = refused(train.main, ["--preset", "smoke", "--out", str(out), "--scenario", value])
    assert "--scenario" in line and "empty" in line and "scenario file ." not in line
    assert not out.exists()
