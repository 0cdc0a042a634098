"""Faults of the approximators' worker process (formation_np.parallel) found by a hostile review:
a dead worker under the CLI, the worker's BLAS threads, the worker's import path, failed
starts, interrupts at the wrong moment, error paths that drift from one process, bad batches,
the main process's death, a small /dev/shm."""
import gc
import os
import select
import shutil
import signal
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from formation_np import parallel, runtime
from formation_np.config import preset
from formation_np.maddpg import MADDPG, NonFiniteLossError
from formation_np.parallel import ApproxWorker, ParallelMADDPG
from formation_np.replay import Batch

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


# ---- the CLI ---------------------------------------------------------------------------------
def test_a_worker_killed_during_cli_training_is_one_line_and_a_nonzero_exit(tmp_path, monkeypatch,
                                                                            capsys):
    """kill -9 of the worker mid-run: the CLI's promise is one line on stderr, no traceback."""
    from formation_np import train as train_mod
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
def test_with_two_blas_threads_two_processes_still_equal_one():
    """The worker pins itself to one BLAS thread whatever this process uses; OpenBLAS's results
    depend on the thread count, so with two threads here (a library user's default on a 2-core
    machine, or ``--blas-threads 2``) processes=2 matched no one-process run."""
    if runtime.get_threads() is None:
        pytest.skip("this numpy's BLAS is not OpenBLAS")
    n, o, S = 4, 30, 256
    cfg = preset("unicycle").replace(hidden=(64, 64), batch_size=S)

    def one_process(threads):
        runtime.set_threads(threads)
        ag = MADDPG(n, o, A, cfg, np.random.default_rng(0))
        out = _run(ag, 3, np.random.default_rng(1), S=S, o=o)
        return out, {k: v.copy() for k, v in ag.arrays().items()}
    try:
        ref1, ref2 = one_process(1), one_process(2)
        if ref1[0] == ref2[0]:
            pytest.skip("this BLAS gives the same numbers on 1 and 2 threads here")
        runtime.set_threads(2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            two = ParallelMADDPG(n, o, A, cfg, np.random.default_rng(0))
        with two:
            out = _run(two, 3, np.random.default_rng(1), S=S, o=o)
            assert out == ref2[0]
            for k, v in ref2[1].items():
                np.testing.assert_array_equal(two.arrays()[k], v, err_msg=k)
    finally:
        runtime.set_threads(1)


def test_the_worker_runs_this_very_package_whatever_the_cwd(tmp_path, monkeypatch):
    """``python -m`` puts the cwd first on sys.path: a cwd holding another formation_np (an
    older checkout, a worktree) made the worker run that code instead of this one."""
    shadow = tmp_path / "formation_np"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ImportError('the shadow copy in the cwd')\n")
    (shadow / "parallel.py").write_text("")
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ag = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    with ag:
        assert ag.worker is not None, [str(w.message) for w in caught]


# ---- starting -------------------------------------------------------------------------------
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


def test_a_system_without_pass_fds_falls_back_to_one_process(monkeypatch):
    """On Windows, CPython's Popen *asserts* that pass_fds is empty (an AssertionError, not an
    OSError): the documented fallback ('a system without pass_fds') must still happen."""
    real = subprocess.Popen

    def windows_popen(*args, **kw):
        assert not kw.get("pass_fds"), "pass_fds not supported on Windows."   # as CPython does
        return real(*args, **kw)
    monkeypatch.setattr(parallel.subprocess, "Popen", windows_popen)
    with pytest.warns(RuntimeWarning, match="could not start"):
        ag = ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    one = MADDPG(N, O, A, _cfg(), np.random.default_rng(0))
    assert ag.worker is None
    assert _run(ag, 2, np.random.default_rng(1)) == _run(one, 2, np.random.default_rng(1))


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
        for k in ("approx.params", "approx.adam.m", "approx.adam.v"):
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


# ---- the main process's death, the shared memory ---------------------------------------------
@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="POSIX only")
def test_the_main_process_killed_mid_update_leaves_no_worker_traceback():
    """The worker, mid-step when its main process dies, wrote its reply into a pipe nobody
    reads: a BrokenPipeError traceback on the terminal after the run was gone."""
    code = textwrap.dedent("""
        import sys, numpy as np
        from formation_np.runtime import set_threads; set_threads(1)
        from formation_np.config import preset
        from formation_np.parallel import ParallelMADDPG
        from formation_np.replay import Batch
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
            "from formation_np.runtime import set_threads; set_threads(1)\n"
            "from formation_np.config import preset\n"
            "from formation_np.parallel import ParallelMADDPG\n"
            "warnings.simplefilter('ignore')\n"
            "ag = ParallelMADDPG(4, 26, 2, preset('unicycle').replace(hidden=(64, 64)), "
            "np.random.default_rng(0))\n"
            "ag.close(); print('ok')\n")
    script = (f"mount -t tmpfs -o size=1m tmpfs /dev/shm && cd {ROOT} && "
              f"exec {sys.executable} -c \"$0\"")
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", script, code],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", (r.returncode, r.stderr[-500:])


# ---- resume across a change of processes (worked in the review; not tested elsewhere) ---------
@pytest.mark.parametrize("first, then", [(2, 1), (1, 2)])
def test_resume_with_the_other_number_of_processes_is_bit_identical(tmp_path, first, then):
    from formation_np import checkpoint
    from formation_np.train import train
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
