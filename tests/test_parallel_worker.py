"""The approximators' worker process (formation_np.learners.worker) under faults: a dead worker under the
training CLI; the same numbers whatever the BLAS threads (also changed after the start) and the
working directory; failed starts and systems without pass_fds; interrupts at any moment (also
ones that do not break the blocking read, as in Jupyter, and a second Ctrl-C) and errors
part-way; the main process's death and a small /dev/shm; a forked child and a closed stdin;
resuming with the other number of processes; copies of the learner."""
import gc
import os
import select
import shutil
import signal
import subprocess
import sys
import textwrap
import warnings
import copy
import pickle
import threading
import _thread
from contextlib import contextmanager

import numpy as np
import pytest

from formation_np.learners import worker as parallel
from formation_np import blas_threads as runtime
from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG, NonFiniteLossError
from formation_np.learners.worker import ApproxWorker, ParallelMADDPG
from formation_np.ml.replay import Batch

N, O, A = 4, 6, 2
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(parallel.__file__)))


def _cfg(**changes):
    return preset("smoke").replace(**{"hidden": (8, 8), **changes})


def _batch(rng, S=32, n=N, o=O, a=A):
    return Batch(rng.standard_normal((S, n, o)), rng.uniform(-1, 1, (S, n, a)),
                 rng.standard_normal((S, n)), rng.standard_normal((S, n, o)),
                 (rng.random((S, n)) < 0.1).astype(float))


def _run(agent, k, rng, **kw):
    return [agent.update(_batch(rng, **kw)) for _ in range(k)]


def _fds():
    return set(os.listdir("/proc/self/fd"))


class _Hung(Exception):
    pass


@contextmanager
def _no_hang(seconds):
    """A hang becomes a _Hung exception (SIGALRM interrupts the blocking read)."""
    def alarm(*_):
        raise _Hung(f"still blocked after {seconds} s")
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _clean(worker, wait=1.0):
    """No reply arrives once update() has returned (the worker is idle)."""
    return not select.select([worker._in], [], [], wait)[0]


posix_only = pytest.mark.skipif(not hasattr(signal, "setitimer"), reason="POSIX only")


# ---- the training CLI ------------------------------------------------------------------------
def test_a_worker_killed_during_cli_training_is_one_line_and_a_nonzero_exit(tmp_path, monkeypatch,
                                                                            capsys):
    """kill -9 of the worker mid-run: the CLI's promise is one line on stderr, no traceback."""
    from formation_np.training import harness as train_mod
    go, calls = ApproxWorker.go, []

    def go_then_die(self, *args, **kw):
        calls.append(1)
        if len(calls) == 3:
            self._proc.kill()
            self._proc.wait()
        return go(self, *args, **kw)
    monkeypatch.setattr(ApproxWorker, "go", go_then_die)
    rc = train_mod.main(["--preset", "smoke", "--transitions", "1200", "--out", str(tmp_path / "r"),
                         "--set", "hidden=[8,8]"])
    err = capsys.readouterr().err
    assert rc not in (0, None)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "worker" in lines[0], err
    runtime.set_threads(1)


# ---- the same numbers ------------------------------------------------------------------------
BIG_O, BIG_S = 30, 256          # a size at which OpenBLAS's numbers depend on its thread count


def _big_cfg():
    return preset("unicycle").replace(hidden=(64, 64), batch_size=BIG_S)


def _one_process_at(threads):
    """Three one-process updates at the big size with ``threads`` BLAS threads: the losses, and
    every array after them; skips if the thread count does not change the numbers here."""
    if runtime.get_threads() is None:
        pytest.skip("this numpy's BLAS is not OpenBLAS")
    out = {}
    for n in (1, 2):
        runtime.set_threads(n)
        ag = MADDPG(N, BIG_O, A, _big_cfg(), np.random.default_rng(0))
        out[n] = (_run(ag, 3, np.random.default_rng(1), S=BIG_S, o=BIG_O),
                  {k: v.copy() for k, v in ag.arrays().items()})
    runtime.set_threads(1)
    if out[1][0] == out[2][0]:
        pytest.skip("this BLAS gives the same numbers on 1 and 2 threads here")
    return out[threads]


def test_with_two_blas_threads_two_processes_still_equal_one():
    """The worker pinned itself to one BLAS thread whatever this process used; OpenBLAS's
    results depend on the thread count, so with two threads here (a library user's default on
    a 2-core machine, or ``--blas-threads 2``) processes=2 matched no one-process run."""
    ref_out, ref_arrays = _one_process_at(2)
    try:
        runtime.set_threads(2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            two = ParallelMADDPG(N, BIG_O, A, _big_cfg(), np.random.default_rng(0))
        with two:
            assert _run(two, 3, np.random.default_rng(1), S=BIG_S, o=BIG_O) == ref_out
            for k, v in ref_arrays.items():
                np.testing.assert_array_equal(two.arrays()[k], v, err_msg=k)
    finally:
        runtime.set_threads(1)


def test_the_worker_runs_this_very_package_whatever_the_cwd(tmp_path, monkeypatch):
    """``python -m`` puts the cwd first on sys.path: a cwd holding another formation_np (an
    older checkout, a worktree) made the worker run that code instead of this one."""
    shadow = tmp_path / "formation_np"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ImportError('the shadow copy in the cwd')\n")
    (shadow / "learners").mkdir()
    (shadow / "learners" / "__init__.py").write_text("")
    (shadow / "learners" / "worker.py").write_text("")
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ag = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    with ag:
        assert ag.worker is not None, [str(w.message) for w in caught]


def test_blas_threads_changed_after_the_worker_started_still_equal_one_process():
    """The worker took this process's BLAS thread count once, at its start; a set_threads()
    later (chapter 11 does it between updates) made processes=2 match no one-process run."""
    ref_out, _ = _one_process_at(2)
    try:
        with ParallelMADDPG(N, BIG_O, A, _big_cfg(), np.random.default_rng(0)) as two:
            runtime.set_threads(2)
            assert _run(two, 3, np.random.default_rng(1), S=BIG_S, o=BIG_O) == ref_out
    finally:
        runtime.set_threads(1)


# ---- starting --------------------------------------------------------------------------------
@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="reads /proc")
def test_a_worker_that_cannot_start_leaks_no_descriptors(monkeypatch):
    monkeypatch.setattr(sys, "executable", "/nonexistent/python")
    gc.collect()
    before = _fds()
    for _ in range(3):
        with pytest.warns(RuntimeWarning, match="could not start"):
            ag = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
        assert ag.worker is None
        del ag
    gc.collect()
    assert _fds() - before == set()


def test_a_system_without_pass_fds_falls_back_to_one_process(no_pass_fds):
    """On Windows, CPython's Popen *asserts* that pass_fds is empty (an AssertionError, not an
    OSError): the documented fallback ('a system without pass_fds') must still happen."""
    with pytest.warns(RuntimeWarning, match="could not start"):
        ag = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    assert ag.worker is None
    assert _run(ag, 2, np.random.default_rng(1)) == _run(one, 2, np.random.default_rng(1))


def _script(code, shell_redirect=""):
    script = f'cd {ROOT} && exec {sys.executable} -c "$0" {shell_redirect}'
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    env.pop("FORMATION_NP_WORKER_DELAY", None)
    return subprocess.run(["sh", "-c", script, textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=60, env=env)


_SETUP = """
    import os, sys, warnings, numpy as np
    from formation_np.config import preset
    from formation_np.learners.worker import ParallelMADDPG
    from formation_np.ml.replay import Batch
    r = np.random.default_rng(1)
    b = Batch(r.standard_normal((32, 4, 6)), r.uniform(-1, 1, (32, 4, 2)), r.standard_normal((32, 4)),
              r.standard_normal((32, 4, 6)), np.zeros((32, 4)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ag = ParallelMADDPG(4, 6, 2, preset('smoke').replace(hidden=(8, 8)), np.random.default_rng(0))
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_that_exits_does_not_stop_the_parents_worker():
    """The child of an os.fork() inherits the worker's finalizer: its normal exit (atexit)
    sent QUIT down the parent's pipe, and the parent's next update was a WorkerError."""
    r = _script(_SETUP + """
    ag.update(b)
    pid = os.fork()
    if pid == 0:
        sys.exit(0)
    os.waitpid(pid, 0)
    ag.update(b)
    print("ok", ag.worker._proc.poll() is None)
    """)
    assert r.returncode == 0 and r.stdout.split() == ["ok", "True"], r.stderr[-800:]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX shell redirections")
def test_a_closed_stdin_still_starts_the_worker():
    """Started with fd 0 closed (``<&-``, some service managers), the shared block's file got
    descriptor 0, which Popen's stdin pipe replaced in the worker: a PermissionError traceback
    from the worker, and training silently in one process."""
    r = _script(_SETUP + """
    print(ag.worker is not None, [str(w.message) for w in caught])
    ag.close()
    """, shell_redirect="<&-")
    assert r.returncode == 0, r.stderr[-800:]
    assert r.stdout.startswith("True"), r.stdout + r.stderr[-800:]
    assert "Traceback" not in r.stderr, r.stderr[-800:]


# ---- interrupts and errors part-way ----------------------------------------------------------
def test_an_interrupt_just_after_the_go_message_leaves_no_stale_reply():
    """A Ctrl-C landing between the "go" message and the bookkeeping of the replies it owes:
    the next update read the interrupted one's replies as its own and returned while the worker
    was still computing (then went on racing it, silently, for ever)."""
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        w = two.worker
        send = w._send

        def send_then_interrupt(*args):
            w._send = send
            send(*args)
            raise KeyboardInterrupt
        w._send = send_then_interrupt
        rng = np.random.default_rng(1)
        with pytest.raises(KeyboardInterrupt):
            two.update(_batch(rng))
        two.update(_batch(rng))
        # the update has returned: the worker must be idle, its reply pipe empty
        readable, _, _ = select.select([w._in], [], [], 0.5)
        assert not readable, "a reply arrived after update() returned: replies out of step"


def test_after_a_critic_error_the_approximators_step_count_is_as_in_one_process():
    """A critic loss gone NaN: the worker has taken the approximators' Adam step (moments and
    weights as in one process), but opts['approx'].t was not advanced; a checkpoint then
    holds an Adam count that does not match its moments, and a caller who repairs the critics
    and goes on takes every later approximator step with the wrong bias correction."""
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        for ag in (one, two):
            rng = np.random.default_rng(1)
            _run(ag, 3, rng)
            ag.critics.params[:] = np.nan
            with pytest.raises(NonFiniteLossError, match="critics"):
                ag.update(_batch(rng))
        for k in ("approx.params", "approx.adam.M", "approx.adam.V"):
            np.testing.assert_array_equal(one.arrays()[k], two.arrays()[k], err_msg=k)
        assert two.opts["approx"].t == one.opts["approx"].t


def test_an_empty_batch_does_not_kill_the_worker():
    """One process refuses a batch of 0 transitions and goes on; two processes lost their
    worker to it (a ZeroDivisionError in the worker) and every later update failed."""
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        outs = []
        for ag in (one, two):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                with pytest.raises(Exception):
                    ag.update(_batch(np.random.default_rng(1), S=0))
            outs.append(_run(ag, 3, np.random.default_rng(2)))
        assert outs[0] == outs[1]


@posix_only
def test_an_interrupt_that_does_not_break_the_read_does_not_hang(monkeypatch):
    """In a Jupyter kernel about one interrupt in six of a loop of updates hung the kernel for
    good in drain(): the KeyboardInterrupt is raised *after* os.read has consumed the reply
    (the signal reached another thread, or _thread.interrupt_main, which never breaks a
    blocking read), so _pending counts a reply that will never come."""
    monkeypatch.setenv("FORMATION_NP_WORKER_DELAY", "0.3")
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        rng = np.random.default_rng(1)
        timer = threading.Timer(0.1, _thread.interrupt_main)   # while update() waits for MEANS
        try:
            with _no_hang(4.0):
                timer.start()
                with pytest.raises(KeyboardInterrupt):
                    two.update(_batch(rng))
        except _Hung:
            pytest.fail("update() hung in drain() after an interrupt")
        finally:
            timer.cancel()
        with _no_hang(4.0):
            two.update(_batch(rng))
        assert _clean(two.worker)


@posix_only
def test_an_interrupt_before_the_go_message_is_written_does_not_hang():
    """The other side of "owed before sent": a KeyboardInterrupt between counting the replies
    and writing the message (e.g. at _send's first bytecode) left drain() waiting for replies
    to a message the worker never got."""
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        w, calls = two.worker, []
        send = w._send

        def interrupted_before_write(*args):
            calls.append(args)
            w._send = send
            raise KeyboardInterrupt
        w._send = interrupted_before_write
        rng = np.random.default_rng(1)
        try:
            with _no_hang(3.0):
                with pytest.raises(KeyboardInterrupt):
                    two.update(_batch(rng))
        except _Hung:
            pytest.fail("update() hung in drain() waiting for replies to a message never sent")
        assert calls, "ApproxWorker._send no longer sends the go message: adapt this test"
        with _no_hang(3.0):
            two.update(_batch(rng))
        assert _clean(w)


@posix_only
def test_a_second_ctrl_c_during_drain_leaves_no_stale_reply(monkeypatch):
    """Ctrl-C twice (the second while drain() collects the first's replies): the replies still
    owed stayed in the pipe, the next update took them as its own and returned while the
    worker was still computing, and from then on the two processes raced silently."""
    monkeypatch.setenv("FORMATION_NP_WORKER_DELAY", "0.3")
    main = threading.main_thread().ident
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        rng = np.random.default_rng(1)
        timers = [threading.Timer(t, signal.pthread_kill, (main, signal.SIGINT)) for t in (0.1, 0.2)]
        with _no_hang(5.0):
            for t in timers:
                t.start()
            try:
                with pytest.raises(KeyboardInterrupt):
                    two.update(_batch(rng))
            finally:
                for t in timers:
                    t.join()
            two.update(_batch(rng))
        assert _clean(two.worker), "a reply arrived after update() returned: replies out of step"


# ---- the main process's death, the shared memory ---------------------------------------------
@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="POSIX only")
def test_the_main_process_killed_mid_update_leaves_no_worker_traceback():
    """The worker, mid-step when its main process dies, wrote its reply into a pipe nobody
    reads: a BrokenPipeError traceback on the terminal after the run was gone."""
    code = textwrap.dedent("""
        import sys, numpy as np
        from formation_np.blas_threads import set_threads; set_threads(1)
        from formation_np.config import preset
        from formation_np.learners.worker import ParallelMADDPG
        from formation_np.ml.replay import Batch
        ag = ParallelMADDPG(4, 6, 2, preset('smoke').replace(hidden=(8, 8)), np.random.default_rng(0))
        r = np.random.default_rng(1)
        b = Batch(r.standard_normal((32, 4, 6)), r.uniform(-1, 1, (32, 4, 2)), r.standard_normal((32, 4)),
                  r.standard_normal((32, 4, 6)), np.zeros((32, 4)))
        print('go', flush=True)
        ag.update(b)
    """)
    env = {**os.environ, "FORMATION_NP_WORKER_DELAY": "0.6", "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    assert p.stdout.readline().strip() == "go"
    select.select([], [], [], 0.15)
    p.kill()
    p.wait()
    # the worker shares the child's stderr: EOF once the worker has ended too
    err = p.stderr.read()
    p.stdout.close()
    p.stderr.close()
    assert "Traceback" not in err, err


def _can_unshare():
    if shutil.which("unshare") is None or not sys.platform.startswith("linux"):
        return False
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                        "mount -t tmpfs -o size=1m tmpfs /dev/shm"], capture_output=True)
    return r.returncode == 0


@pytest.mark.skipif(not _can_unshare(), reason="needs a private mount namespace (root, Linux)")
def test_a_small_dev_shm_is_not_a_bus_error():
    """Docker's /dev/shm is 64 MiB by default; the block was only ftruncate'd (sparse), so
    touching its pages beyond the free space killed the process with SIGBUS instead of a
    Python error or the documented fallback. Here /dev/shm is 1 MiB, the block about 1.4 MiB."""
    code = ("import numpy as np, warnings\n"
            "from formation_np.blas_threads import set_threads; set_threads(1)\n"
            "from formation_np.config import preset\n"
            "from formation_np.learners.worker import ParallelMADDPG\n"
            "warnings.simplefilter('ignore')\n"
            "ag = ParallelMADDPG(4, 26, 2, preset('unicycle').replace(hidden=(64, 64)), "
            "np.random.default_rng(0))\n"
            "ag.close(); print('ok')\n")
    script = (f"mount -t tmpfs -o size=1m tmpfs /dev/shm && cd {ROOT} && "
              f"exec {sys.executable} -c \"$0\"")
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", script, code],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", (r.returncode, r.stderr[-500:])


# ---- resume across a change of processes -----------------------------------------------------
@pytest.mark.parametrize("first, then", [(2, 1), (1, 2)])
def test_resume_with_the_other_number_of_processes_is_bit_identical(tmp_path, first, then):
    from formation_np.training import checkpoint
    from formation_np.training.harness import train
    cfg = preset("smoke").replace(total_transitions=1200, warmup=200, eval_every=400,
                                  hidden=(8, 8), eval_random_starts=1)
    quiet = lambda s: None  # noqa: E731
    train(cfg.replace(processes=first), seed=3, out_dir=tmp_path / "straight", progress=quiet)
    part = tmp_path / "part"
    train(cfg.replace(processes=first, total_transitions=800), seed=3, out_dir=part, progress=quiet)
    train(cfg.replace(processes=then), seed=3, out_dir=part, resume=True, progress=quiet)
    a, _, _ = checkpoint.load(tmp_path / "straight" / "final.npz")
    b, _, _ = checkpoint.load(part / "final.npz")
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_learning_rate_changed_on_the_optimiser_counts_in_the_worker_too():
    """A schedule that sets ``opts["approx"].lr`` between updates: the worker's own Adam used
    the configuration's rate (this process's is sent with every step now)."""
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        outs = []
        for ag in (one, two):
            rng = np.random.default_rng(1)
            out = _run(ag, 2, rng)
            ag.opts["approx"].lr *= 0.1
            outs.append(out + _run(ag, 3, rng))
        assert outs[0] == outs[1]
        np.testing.assert_array_equal(one.approx.params, two.approx.params)


# ---- copies ----------------------------------------------------------------------------------
_COPIES = {"deepcopy": copy.deepcopy, "pickle": lambda x: pickle.loads(pickle.dumps(x))}


@pytest.mark.parametrize("how", sorted(_COPIES))
def test_a_copy_of_the_learner_train_returns_learns_like_the_original(how):
    """train() returns its ParallelMADDPG closed; a deep copy (or a pickled one) of it had
    weight views (MLP.layers) and gradient views (MLP.dlayers) that no longer aliased its
    params and grads: the copy's updates read stale weights and stepped on zero gradients."""
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    two = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    two.close()
    dup = _COPIES[how](two)
    assert not np.shares_memory(dup.approx.params, two.approx.params)
    assert _run(dup, 3, np.random.default_rng(1)) == _run(one, 3, np.random.default_rng(1))
    np.testing.assert_array_equal(dup.actors.params, one.actors.params)


@pytest.mark.parametrize("how", sorted(_COPIES))
def test_a_copy_of_a_live_parallel_learner_is_a_clear_error_or_an_independent_learner(how):
    """With its worker live: a TypeError that says what to do, or a learner of its own (no
    memory shared with the original) that learns as one process does; not 'cannot pickle
    '_thread.lock' object'."""
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as live:
        try:
            dup = _COPIES[how](live)
        except TypeError as e:
            assert "ParallelMADDPG" in str(e) or "worker" in str(e), str(e)
            return
        assert not np.shares_memory(dup.approx.params, live.approx.params)
        try:
            assert _run(dup, 3, np.random.default_rng(1)) == _run(one, 3, np.random.default_rng(1))
        finally:
            if getattr(dup, "worker", None) is not None:
                dup.close()
