"""The shared learner with its approximator in the worker process (ParallelSharedMADDPG): the
same numbers as one process, bit for bit, whatever the timing and the learning rates; the
fallback to one process; an update interrupted part-way caught up with."""
import select
import time

import numpy as np
import pytest

from formation_np.config import preset
from formation_np.learners.worker import ParallelSharedMADDPG
from formation_np.ml.replay import NeighbourBatch
from formation_np.learners.parameter_sharing import SharedMADDPG
from formation_np.training.harness import train

O, A, K = 14, 2, 3                        # observation, action, neighbour slots
S = 64                                    # S k = 192 neighbour rows: approx_error reads 192


def _cfg(**changes):
    return preset("general").replace(**{"hidden": (16, 16), "batch_size": S, **changes})


def _batch(rng, n=S):
    """Random robot-transitions with some empty neighbour slots and some collisions."""
    return NeighbourBatch(rng.standard_normal((n, O)), rng.uniform(-1, 1, (n, A)),
                          rng.standard_normal(n), rng.standard_normal((n, O)),
                          (rng.random(n) < 0.1).astype(float), rng.standard_normal((n, K, O)),
                          rng.uniform(-1, 1, (n, K, A)), (rng.random((n, K)) < 0.8).astype(float),
                          rng.standard_normal((n, K, O)), (rng.random((n, K)) < 0.8).astype(float))


def _run(agent, n, seed=1, sizes=(S,)):
    """``n`` updates; the learning rates changed before each, as train_shared's lr_end does."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        for opt in agent.opts.values():
            opt.lr *= 0.9
        out.append(agent.update(_batch(rng, sizes[i % len(sizes)])))
    return out


def _arrays(agent):
    return {k: v.copy() for k, v in agent.arrays().items()}


def _same(a, b, skip=()):
    assert a.keys() == b.keys()
    for k in a:
        if k not in skip:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _pair(cfg):
    return (SharedMADDPG(O, A, K, cfg, np.random.default_rng(0)),
            ParallelSharedMADDPG(O, A, K, cfg, np.random.default_rng(0)))


@pytest.mark.parametrize("dtype, clip", [("float32", 0.0), ("float64", 0.0), ("float32", 0.5)])
def test_two_process_shared_update_equals_one_process_bit_for_bit(dtype, clip):
    """20 updates with a learning rate that changes every update, full and smaller batches:
    every loss (approx_error included) and every array, to the last bit (also with the
    actor's and the approximator's view of the error capped, ``actor_error_clip``)."""
    one, two = _pair(_cfg(dtype=dtype, actor_error_clip=clip))
    with two:
        assert two.worker is not None
        sizes = (S, S, 40)                    # a smaller batch uses the start of the block
        assert _run(one, 20, sizes=sizes) == _run(two, 20, sizes=sizes)
        _same(_arrays(one), _arrays(two))
        assert two.opts["approx"].lr == one.opts["approx"].lr


def test_the_result_does_not_depend_on_which_side_finishes_first(monkeypatch):
    """The main side slowed (the worker finishes first), then the worker (main waits)."""
    one = SharedMADDPG(O, A, K, _cfg(), np.random.default_rng(0))
    ref = _run(one, 8)
    with ParallelSharedMADDPG(O, A, K, _cfg(), np.random.default_rng(0)) as slow_main:
        target_values = slow_main.target_values

        def late(*args):
            time.sleep(0.005)
            return target_values(*args)
        slow_main.target_values = late
        assert _run(slow_main, 8) == ref
        _same(_arrays(one), _arrays(slow_main))
    monkeypatch.setenv("FORMATION_NP_WORKER_DELAY", "0.005")      # the worker sleeps each step
    with ParallelSharedMADDPG(O, A, K, _cfg(), np.random.default_rng(0)) as slow_worker:
        assert _run(slow_worker, 8) == ref
        _same(_arrays(one), _arrays(slow_worker))


def test_a_batch_larger_than_the_shared_block_and_close_run_in_this_process():
    one, two = _pair(_cfg())
    proc = two.worker._proc
    ref = _run(one, 3, sizes=(S + 8,)) + _run(one, 3, seed=2)
    got = _run(two, 3, sizes=(S + 8,))
    two.close()
    assert two.worker is None and proc.wait(timeout=10) == 0
    got += _run(two, 3, seed=2)
    assert got == ref
    _same(_arrays(one), _arrays(two))


def test_short_shared_training_is_bit_identical_with_one_or_two_processes():
    """train_shared builds the parallel learner for processes=2 and closes it at the end."""
    base = preset("general").replace(total_transitions=3_000, warmup=1_000, eval_every=3_000,
                                     batch_size=128, hidden=(16, 16), n_envs=4,
                                     eval_random_starts=1, buffer_size=20_000,
                                     tasks={"n_min": 3, "n_max": 4})
    runs = []
    for p in (1, 2):
        res = train(base.replace(processes=p), seed=0, progress=lambda s: None)
        assert isinstance(res.agent, ParallelSharedMADDPG) == (p == 2)
        assert getattr(res.agent, "worker", None) is None             # closed by the loop
        assert res.agent.updates > 50
        runs.append((_arrays(res.agent), res.episodes, res.evals))
    _same(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert [{k: v for k, v in e.items() if k != "seconds"} for e in runs[0][2]] == \
        [{k: v for k, v in e.items() if k != "seconds"} for e in runs[1][2]]


def test_a_worker_that_cannot_start_falls_back_to_one_process(no_pass_fds):
    with pytest.warns(RuntimeWarning, match="could not start"):
        two = ParallelSharedMADDPG(O, A, K, _cfg(), np.random.default_rng(0))
    one = SharedMADDPG(O, A, K, _cfg(), np.random.default_rng(0))
    assert two.worker is None
    assert _run(two, 3) == _run(one, 3)
    _same(_arrays(one), _arrays(two))


def test_an_update_interrupted_while_waiting_is_resynced():
    """A Ctrl-C while this process waits for the worker's last reply: both halves of that
    update were done, the reply owed is dropped (the pipe empty, the worker idle), and later
    updates go on exactly as in one process (only the update counter misses that one)."""
    one, two = _pair(_cfg())
    ref = _run(one, 6)
    rng = np.random.default_rng(1)
    batches = [_batch(rng) for _ in range(6)]             # those _run drew

    def step(b):
        for opt in two.opts.values():
            opt.lr *= 0.9
        return two.update(b)
    with two:
        got = [step(b) for b in batches[:2]]
        wait = two.worker.wait

        def interrupted(*args):
            two.worker.wait = wait
            raise KeyboardInterrupt              # before the reply is read
        two.worker.wait = interrupted
        with pytest.raises(KeyboardInterrupt):
            step(batches[2])
        assert not two.worker.dirty
        assert not select.select([two.worker._in], [], [], 0.3)[0]   # no stale reply
        assert two.opts["approx"].t == 3                             # the worker took its step
        got += [step(b) for b in batches[3:]]
        assert got == ref[:2] + ref[3:]
        _same(_arrays(one), _arrays(two), skip=("updates",))
        assert two.updates == one.updates - 1


def test_the_shared_learner_takes_two_processes_and_still_refuses_own_critics():
    assert preset("general").replace(processes=2).processes == 2
    with pytest.raises(ValueError, match='critic_input = "joint"'):
        preset("general").replace(critic_input="own")
