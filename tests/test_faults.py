"""Faults: kills at random moments leave loadable checkpoints and a run that --resume finishes;
signals save (or say truthfully that nothing was saved); logs, locks, symlinks, temporaries."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np import cli
from formation_np.config import preset
from formation_np.training.harness import (EPISODE_COLUMNS, TrainingStopped, eval_columns, read_log,
                                           train)

CFG = preset("smoke").replace(total_transitions=800, warmup=200, eval_every=400, hidden=(8, 8),
                              eval_random_starts=1)


def quiet(s):
    pass


def cli_train(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "formation_np.train", "--preset", "smoke", *args],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def check_logs(out):
    episodes = read_log(out / "episodes.csv")
    assert [int(r["episode"]) for r in episodes] == list(range(1, len(episodes) + 1))   # none twice
    t = [int(r["transitions"]) for r in read_log(out / "evals.csv")]
    assert t == sorted(set(t))
    assert (out / "episodes.csv").read_text().count("episode,transitions") == 1


def test_sigkill_at_random_moments_leaves_loadable_checkpoints_and_resume_finishes(tmp_path):
    """Three runs of 3000 transitions are killed by SIGKILL at random moments (0-0.8 s after
    their first evaluation, so possibly while a checkpoint or a log is being written); every
    .npz left in the folder loads, and --resume takes the run to its budget with logs that
    hold every episode once."""
    rng = np.random.default_rng(2024)
    budget = 3000
    for k, delay in enumerate(rng.uniform(0.0, 0.8, 3)):
        out = tmp_path / f"k{k}"
        proc = subprocess.Popen([sys.executable, "-m", "formation_np.train", "--preset", "smoke", "--out",
                                 str(out), "--transitions", str(budget)], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True,
                                env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
        for line in proc.stdout:
            if "eval @" in line:
                break
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        for f in out.glob("*.npz"):
            checkpoint.load(f)                                   # raises if damaged
        _, _, meta = checkpoint.load(out / "resume.npz")
        p = cli_train("--out", str(out), "--transitions", str(budget), "--resume")
        assert p.returncode == 0, p.stderr
        assert f"resumed at {meta['transitions']} transitions" in p.stdout
        _, _, meta = checkpoint.load(out / "final.npz")
        assert meta["transitions"] == budget
        assert not list(out.glob(".*.tmp.*"))                   # orphans removed at the restart
        check_logs(out)


def test_one_ctrl_c_saves_and_a_second_saves_nothing_and_says_so(tmp_path):
    def one(line, calls=[]):
        calls.append(line)
        if len(calls) == 20:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingStopped) as e:
        train(CFG, seed=1, out_dir=tmp_path / "a", progress=one, progress_every=0.0)
    assert e.value.saved == tmp_path / "a" / "resume.npz" and e.value.saved.exists()
    assert e.value.signum == signal.SIGINT and "saved" in str(e.value)

    def two(line):                      # two Ctrl-C before the first evaluation
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingStopped) as e:
        train(CFG, seed=1, out_dir=tmp_path / "b", progress=two, progress_every=0.0)
    assert e.value.saved is None and "nothing saved" in str(e.value) and "no checkpoint" in str(e.value)
    assert not (tmp_path / "b" / "resume.npz").exists()
    # the logs have their headers although no evaluation ran
    assert (tmp_path / "b" / "evals.csv").read_text().splitlines() == [",".join(eval_columns(CFG))]
    assert read_log(tmp_path / "b" / "evals.csv") == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler     # handlers restored


def test_sigterm_from_outside_saves_and_the_cli_says_how_to_resume(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "formation_np.train", "--preset", "smoke", "--out",
                             str(tmp_path), "--transitions", "40000"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    for line in proc.stdout:                 # wait until it trains
        if "eval @" in line:
            break
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "SIGTERM" in err and "--resume" in err and "Traceback" not in err
    _, _, meta = checkpoint.load(tmp_path / "resume.npz")
    assert 0 < meta["transitions"] < 40000 and not (tmp_path / "final.npz").exists()


def test_read_log_refuses_a_log_without_header(tmp_path):
    p = tmp_path / "evals.csv"
    p.write_text("1.0,2.0,3\n4.0,5.0,6\n")
    with pytest.raises(ValueError, match="no header"):
        read_log(p)


def test_temporaries_of_a_killed_writer_are_removed_at_the_next_start(tmp_path):
    stale = [tmp_path / ".resume.npz.999.dead.tmp.npz", tmp_path / ".episodes.csv.999.tmp.csv"]
    for s in stale:
        s.write_bytes(b"half")
    train(CFG, seed=0, out_dir=tmp_path, progress=quiet)
    assert not any(s.exists() for s in stale)


def test_a_second_run_into_the_same_folder_is_refused(tmp_path):
    with cli.FolderLock(tmp_path):
        with pytest.raises(ValueError, match="in use by another process"):
            train(CFG, seed=0, out_dir=tmp_path, progress=quiet)
    train(CFG, seed=0, out_dir=tmp_path, progress=quiet)       # free again


def test_logs_do_not_follow_symlinks(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    out = tmp_path / "run"
    out.mkdir()
    (out / "episodes.csv").symlink_to(target)
    with pytest.raises(ValueError, match="symlink"):
        train(CFG, seed=0, out_dir=out, progress=quiet)
    assert target.read_text() == "keep me"


def test_resume_refuses_a_log_of_another_layout(tmp_path):
    train(CFG, seed=0, out_dir=tmp_path, progress=quiet)
    (tmp_path / "evals.csv").write_text("a,b,transitions\n1,2,3\n")
    with pytest.raises(ValueError, match="columns"):
        train(CFG.replace(total_transitions=1200), seed=0, out_dir=tmp_path, resume=True, progress=quiet)


def test_eval_columns_are_the_evaluation_keys(tmp_path):
    res = train(CFG, seed=0, out_dir=tmp_path, progress=quiet)
    assert list(res.evals[0]) == eval_columns(CFG)
    assert list(read_log(tmp_path / "evals.csv")[0]) == eval_columns(CFG)
    assert list(read_log(tmp_path / "episodes.csv")[0]) == EPISODE_COLUMNS
