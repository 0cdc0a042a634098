"""Every wait on the approximators' worker process (formation_np.learners.worker) has a deadline: a
worker stopped with ``kill -STOP`` or wedged becomes a WorkerError (exit code 4 from the train
CLI, with the hint to resume), and SIGTERM and Ctrl-C are honoured within a few seconds even
while the main process waits on such a worker."""
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from formation_np.learners import worker as parallel
from formation_np.config import preset
from formation_np.learners.worker import ParallelMADDPG, WorkerError
from formation_np.ml.replay import Batch

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self/task"),
                                reason="stops processes and reads /proc: Linux only")
N, O, A = 4, 6, 2
ROOT = Path(parallel.__file__).resolve().parents[2]


def _cfg():
    return preset("smoke").replace(hidden=(8, 8))


def _batch(rng, S=32):
    return Batch(rng.standard_normal((S, N, O)), rng.uniform(-1, 1, (S, N, A)),
                 rng.standard_normal((S, N)), rng.standard_normal((S, N, O)),
                 (rng.random((S, N)) < 0.1).astype(float))


def _state(pid: int) -> str:
    """The process's state letter from /proc (T stopped, Z zombie, ...); "X" once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return "X"


def _stopped(pid: int) -> bool:
    return _state(pid) in "Tt"


def test_a_stopped_worker_is_a_worker_error_at_the_reply_deadline():
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        rng = np.random.default_rng(1)
        two.update(_batch(rng))
        two.worker.reply_timeout = 1.0
        proc = two.worker._proc
        os.kill(proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        try:
            with pytest.raises(WorkerError, match="did not reply"):
                two.update(_batch(rng))
        finally:
            if proc.poll() is None:            # (the broken version: let the test end)
                os.kill(proc.pid, signal.SIGCONT)
        assert time.monotonic() - t0 < 6.0
        assert proc.poll() is not None, "the stuck worker was left running"
        with pytest.raises(WorkerError):       # and the learner does not go on silently
            two.update(_batch(rng))
        t0 = time.monotonic()
    assert time.monotonic() - t0 < 2.0, "close() waited on a dead worker"


def test_a_stop_request_cuts_a_wait_on_a_stopped_worker_short():
    """Once should_stop() is true the worker has STOP_GRACE, not the (long) reply deadline."""
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        rng = np.random.default_rng(1)
        two.update(_batch(rng))
        two.worker.reply_timeout = 600.0
        requested = []
        two.stop_when(lambda: bool(requested))
        proc = two.worker._proc
        os.kill(proc.pid, signal.SIGSTOP)
        requested.append(1)
        t0 = time.monotonic()
        try:
            with pytest.raises(WorkerError, match="stop request"):
                two.update(_batch(rng))
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
        assert time.monotonic() - t0 < parallel.STOP_GRACE + 3.0


def test_a_healthy_worker_is_not_given_up_after_a_stop_request(monkeypatch):
    """The grace is for a stuck worker only: an update that replies in time completes."""
    monkeypatch.setenv("FORMATION_NP_WORKER_DELAY", "0.3")
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        two.stop_when(lambda: True)
        rng = np.random.default_rng(1)
        for _ in range(3):
            two.update(_batch(rng))


def test_a_worker_that_never_starts_is_the_one_process_fallback_within_the_deadline(
        tmp_path, monkeypatch):
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\nexec sleep 60\n")
    fake.chmod(0o755)
    monkeypatch.setattr(sys, "executable", str(fake))
    monkeypatch.setattr(parallel, "START_TIMEOUT", 1.0)
    t0 = time.monotonic()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        agent = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    assert time.monotonic() - t0 < 8.0
    assert agent.worker is None
    assert any("could not start" in str(w.message) for w in caught)
    agent.update(_batch(np.random.default_rng(1)))


def _two_process_training(out):
    """A long smoke training into ``out`` with its approximators' worker (the train CLI)."""
    return subprocess.Popen(
        [sys.executable, "-m", "formation_np.train", "--preset", "smoke", "--transitions",
         "400000", "--out", str(out), "--set", "hidden=[8,8]", "--set", "processes=2"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)


def _signal_and_wait(proc, names) -> tuple:
    """Send the signals ``names`` 0.3 s apart and wait for the end: (exit code, seconds from the
    first signal, stderr); a failure if it has not ended within 20 s."""
    t0 = time.monotonic()
    for name in names:
        proc.send_signal(getattr(signal, name))
        time.sleep(0.3)
    try:
        rc = proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{list(names)} not honoured within 20 s")
    return rc, time.monotonic() - t0, proc.stderr.read()


def _end(proc, worker) -> None:
    """After a test: the training and its worker gone, whatever the code under test did."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    proc.stderr.close()
    if worker is not None:
        try:
            os.kill(worker, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            out += [int(x) for x in f.read().split()]
    return out


@pytest.mark.parametrize("signals", [("SIGTERM",), ("SIGINT",), ("SIGINT", "SIGINT")])
def test_the_train_cli_with_a_stopped_worker_honours_a_stop_in_seconds_with_exit_4(
        tmp_path, signals):
    out = tmp_path / "run"
    proc, worker = _two_process_training(out), None
    try:
        deadline = time.monotonic() + 120
        while not (out / "resume.npz").is_file():       # the first evaluation has saved
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no resume.npz after 120 s"
            time.sleep(0.1)
        kids = _children(proc.pid)
        assert len(kids) == 1, kids
        worker = kids[0]
        os.kill(worker, signal.SIGSTOP)
        time.sleep(0.5)                    # the main process is now blocked on the worker
        assert _stopped(worker)
        rc, took, err = _signal_and_wait(proc, signals)
    finally:
        _end(proc, worker)
    assert took < 8.0, took
    assert rc == 4, (rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "worker" in lines[0] and f"resume with --resume --out {out}" in lines[0], err


@pytest.mark.parametrize("argv, fragment", [([], "not a command"), (["x"], "not a command"),
                                            (["1", "2"], "not a command"),
                                            (["987"], "not an open descriptor")])
def test_the_worker_module_run_by_hand_is_one_line_and_exit_2(argv, fragment):
    r = subprocess.run([sys.executable, "-m", "formation_np.learners.worker", *argv], cwd=ROOT,
                       capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=60)
    assert r.returncode == 2, r
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and fragment in lines[0], r.stderr


def test_the_worker_module_given_garbage_for_its_start_message_is_one_line_and_exit_2():
    read, write = os.pipe()
    try:
        r = subprocess.run([sys.executable, "-m", "formation_np.learners.worker", str(write)], cwd=ROOT,
                           input="garbage\n", capture_output=True, text=True, timeout=60,
                           pass_fds=(write,))
    finally:
        os.close(read)
        os.close(write)
    assert r.returncode == 2, r
    assert "Traceback" not in r.stderr and "start message" in r.stderr


@pytest.mark.parametrize("fd", ["0", "1", "2"])
def test_the_worker_module_on_a_terminal_or_a_standard_stream_does_not_wait(fd):
    """Run by hand it would wait for ever on stdin for a start message, ignoring Ctrl-C (it
    ignores SIGINT and SIGTERM, which are the learner's): refused at once unless it has the
    learner's pipes. A pseudo-terminal on stdin stands for a user's shell."""
    import pty
    master, slave = pty.openpty()
    try:
        r = subprocess.run([sys.executable, "-m", "formation_np.learners.worker", fd], cwd=ROOT,
                           stdin=slave, capture_output=True, text=True, timeout=30)
    finally:
        os.close(master)
        os.close(slave)
    assert r.returncode == 2, r
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "pipes" in lines[0], r.stderr


@pytest.mark.parametrize("name", ["SIGTERM", "SIGINT"])
def test_a_stop_while_the_worker_starts_ends_the_run_in_one_line_and_kills_the_worker(tmp_path, name):
    """SIGTERM or Ctrl-C while the worker process starts (here: stopped as soon as it exists, so
    it never says ready): the run stops within seconds with one line, and no worker is left
    behind (SIGTERM killed the main process silently, leaving the stopped worker orphaned;
    Ctrl-C printed a traceback)."""
    out = tmp_path / "run"
    proc, worker = _two_process_training(out), None
    try:
        deadline = time.monotonic() + 60
        while worker is None:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no worker after 60 s"
            kids = [k for k in _children(proc.pid) if _runs_the_worker(k)]
            if kids:
                worker = kids[0]
                os.kill(worker, signal.SIGSTOP)
            else:
                time.sleep(0.002)
        time.sleep(0.5)
        rc, took, err = _signal_and_wait(proc, [name])
        time.sleep(0.2)
        left = _state(worker) not in "ZX"
    finally:
        _end(proc, worker)
    assert took < 8.0, took
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert rc in (128 + getattr(signal, name), 4), (rc, err)      # (4: the worker had started)
    assert not left, "the stopped worker was left behind"


def _runs_the_worker(pid: int) -> bool:
    """The child has exec'd the worker module (stopped between its fork and exec, it would hold
    the parent inside vfork, where no signal reaches a process: not a case a user can make)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"formation_np.learners.worker" in f.read()
    except FileNotFoundError:
        return False


