"""The approximators' worker process (formation_np.learners.worker): the same numbers, bit for bit,
whichever process finishes first; clear errors when the worker fails; no stray processes."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from formation_np.config import preset
from formation_np.learners.maddpg import MADDPG, NonFiniteLossError
from formation_np.learners.worker import ParallelMADDPG
from formation_np.ml.replay import Batch
from formation_np.training.harness import train

N, O, A = 4, 6, 2


def _cfg(**changes):
    base = dict(hidden=(16, 16), batch_size=24, dtype="float32")
    return preset("unicycle").replace(**{**base, **changes})


def _batch(rng, S=24):
    return Batch(rng.standard_normal((S, N, O)), rng.uniform(-1, 1, (S, N, A)),
                 rng.standard_normal((S, N)), rng.standard_normal((S, N, O)),
                 (rng.random((S, N)) < 0.1).astype(float))


def _run(agent, n, seed=1, S=24):
    rng = np.random.default_rng(seed)
    return [agent.update(_batch(rng, S)) for _ in range(n)]


def _same_state(a, b):
    sa, sb = a.arrays(), b.arrays()
    assert sa.keys() == sb.keys()
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    for name in ("approx", "critics", "actors"):
        assert a.opts[name].t == b.opts[name].t
        np.testing.assert_array_equal(a.opts[name].state()["M"], b.opts[name].state()["M"])
        np.testing.assert_array_equal(a.opts[name].state()["V"], b.opts[name].state()["V"])


@pytest.mark.parametrize("changes", [{}, {"dtype": "float64"}, {"critic_input": "own"},
                                     {"absorbing_collision": False, "gamma": 0.9}])
def test_parallel_update_equals_one_process_bit_for_bit(changes):
    cfg = _cfg(**changes)
    one = MADDPG(N, O, A, cfg, np.random.default_rng(0))
    with ParallelMADDPG(N, O, A, cfg, np.random.default_rng(0)) as two:
        assert two.worker is not None
        out1, out2 = _run(one, 30), _run(two, 30)
        assert out1 == out2                      # every loss, to the last bit
        _same_state(one, two)


def test_the_result_does_not_depend_on_which_side_finishes_first(monkeypatch):
    """Slow the main side (the worker finishes first), then the worker (main waits)."""
    cfg = _cfg()
    one = MADDPG(N, O, A, cfg, np.random.default_rng(0))
    ref = _run(one, 12)
    with ParallelMADDPG(N, O, A, cfg, np.random.default_rng(0)) as slow_main:
        target = slow_main.target_values

        def late(*args):
            time.sleep(0.005)
            return target(*args)
        slow_main.target_values = late
        assert _run(slow_main, 12) == ref
        _same_state(one, slow_main)
    monkeypatch.setenv("FORMATION_NP_WORKER_DELAY", "0.005")      # the worker sleeps each step
    with ParallelMADDPG(N, O, A, cfg, np.random.default_rng(0)) as slow_worker:
        assert _run(slow_worker, 12) == ref
        _same_state(one, slow_worker)


def test_training_is_bit_identical_with_one_or_two_processes():
    digests = []
    for p in (1, 2):
        res = train(preset("smoke").replace(processes=p), seed=3, progress=lambda s: None)
        digests.append({k: v.tobytes() for k, v in res.agent.arrays().items()})
        assert isinstance(res.agent, ParallelMADDPG) == (p == 2)
    assert digests[0] == digests[1]


def test_after_close_updates_run_in_this_process_with_the_same_numbers():
    cfg = _cfg()
    one = MADDPG(N, O, A, cfg, np.random.default_rng(0))
    two = ParallelMADDPG(N, O, A, cfg, np.random.default_rng(0))
    proc = two.worker._proc
    a, b = _run(one, 5, seed=1) + _run(one, 5, seed=2), _run(two, 5, seed=1)
    two.close()
    assert two.worker is None and proc.poll() is not None          # the worker has ended
    b += _run(two, 5, seed=2)
    assert a == b
    _same_state(one, two)


def test_a_batch_larger_than_the_shared_block_is_done_in_this_process():
    cfg = _cfg()
    one = MADDPG(N, O, A, cfg, np.random.default_rng(0))
    with ParallelMADDPG(N, O, A, cfg, np.random.default_rng(0)) as two:
        assert _run(one, 3, S=40) + _run(one, 3, S=10) == _run(two, 3, S=40) + _run(two, 3, S=10)
        _same_state(one, two)


def test_a_non_finite_approximator_loss_stops_with_the_same_error():
    cfg = _cfg()
    with ParallelMADDPG(N, O, A, cfg, np.random.default_rng(0)) as two:
        two.approx.params[0, 0] = np.nan
        with pytest.raises(NonFiniteLossError, match="approx loss became nan"):
            _run(two, 1)


def _nan_critics(agent):
    saved = agent.critics.params.copy()
    agent.critics.params[:] = np.nan
    with pytest.raises(NonFiniteLossError, match="critics loss"):
        _run(agent, 1)
    agent.critics.params[:] = saved              # the critics repaired, training goes on


def _interrupt_while_waiting(agent):
    wait = agent.worker.wait

    def interrupted(*args):
        agent.worker.wait = wait
        raise KeyboardInterrupt                  # a Ctrl-C before the reply is read
    agent.worker.wait = interrupted
    with pytest.raises(KeyboardInterrupt):
        _run(agent, 1)


@pytest.mark.parametrize("fault", [_nan_critics, _interrupt_while_waiting])
def test_an_error_in_this_process_leaves_the_worker_ready(fault):
    """An update stopped part-way in this process (a critic loss gone NaN, a Ctrl-C): the
    worker's replies still owed are collected, and the next updates run as usual, the same on
    every run."""
    runs = []
    for _ in range(2):
        with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
            fault(two)
            assert not two.worker.dirty
            out = _run(two, 4)
            assert all(np.isfinite(list(o.values())).all() for o in out)
            runs.append((out, {k: v.tobytes() for k, v in two.arrays().items()}))
    assert runs[0] == runs[1]


def test_a_dead_worker_gives_a_clear_error():
    with ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)) as two:
        two.worker._proc.kill()
        two.worker._proc.wait()
        with pytest.raises(RuntimeError, match="worker process ended"):
            _run(two, 2)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
def test_the_worker_ends_with_its_main_process():
    """Killed without any clean-up, the main process leaves no worker behind."""
    code = ("import numpy as np, sys, time\n"
            "from formation_np.config import preset\n"
            "from formation_np.learners.worker import ParallelMADDPG\n"
            "ag = ParallelMADDPG(4, 6, 2, preset('smoke'), np.random.default_rng(0))\n"
            "print(ag.worker._proc.pid, flush=True)\n"
            "time.sleep(60)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pid = int(p.stdout.readline())
    p.stdout.close()
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    for _ in range(100):
        if not _running(pid):
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"worker {pid} still running after its main process was killed")


def _running(pid):
    """Alive and not a zombie (an orphan's exit status waits for whoever adopts it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_processes_must_be_one_or_two():
    with pytest.raises(ValueError, match="processes must be 1 or 2"):
        preset("smoke").replace(processes=3)


def test_more_than_one_blas_thread_is_warned_about():
    from formation_np import blas_threads as runtime
    if runtime.get_threads() is None:
        pytest.skip("this numpy's BLAS is not OpenBLAS")
    runtime.set_threads(2)
    try:
        with pytest.warns(RuntimeWarning, match="2 BLAS threads"):
            ParallelMADDPG(N, O, A, _cfg(), np.random.default_rng(0)).close()
    finally:
        runtime.set_threads(1)
