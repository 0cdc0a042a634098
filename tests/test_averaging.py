"""Weight averaging of the deployed actor (``TrainConfig.average_from``,
formation_np.training.averaging): the running mean is the mean of the deployed actors at the
evaluations it covers; it is passive (the learner's numbers are those of a run without it); when
it scores best, best.npz holds it; and a stopped run resumes with the same average, bit for bit."""
import os
import signal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_np.config import preset
from formation_np.learners import shared as shared_spec
from formation_np.training import checkpoint
from formation_np.training.averaging import ActorAverage
from formation_np.training.harness import TrainingStopped, train

CFG = preset("general").replace(
    total_transitions=3300, warmup=660, batch_size=64, hidden=(8, 8), eval_every=330,
    eval_random_starts=1, n_envs=6, buffer_size=20_000, env={"dt": 1.0, "episode_steps": 10},
    average_from=0.5)


def quiet(s):
    pass


@settings(max_examples=30, deadline=None)
@given(k=st.integers(1, 6), shape=st.tuples(st.integers(1, 3), st.integers(1, 7)), seed=st.integers(0, 999))
def test_the_running_mean_is_the_mean(k, shape, seed):
    rng = np.random.default_rng(seed)
    xs = rng.normal(size=(k, *shape)).astype(np.float32)
    avg = ActorAverage(start=0)
    for x in xs:
        avg.add(x)
    assert avg.count == k
    np.testing.assert_allclose(avg.mean, xs.astype(np.float64).mean(axis=0), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="actor must have shape"):
        avg.add(np.zeros((shape[0] + 1, shape[1])))


def test_average_from_must_be_a_fraction():
    for bad in (-0.1, 1.0, 2.0):
        with pytest.raises(ValueError, match="average_from must lie in"):
            CFG.replace(average_from=bad)
    assert ActorAverage.from_config(CFG.replace(average_from=0.0)) is None


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("avg")
    res = train(CFG, seed=3, out_dir=out, progress=quiet, snapshots=out)
    return out, res


def test_the_average_is_the_mean_of_the_deployed_actors_it_covers(run):
    out, res = run
    snaps = sorted((int(p.stem.split("_")[1]), p) for p in out.glob("snapshot_*.npz"))
    covered = [checkpoint.load(p)[0]["actors.target"] for t, p in snaps if t >= res.average.start]
    assert res.average.start == 1650 and len(covered) == res.average.count == len(res.average_evals) >= 4
    np.testing.assert_allclose(res.average.mean, np.mean([c.astype(np.float64) for c in covered], axis=0),
                               rtol=1e-12, atol=1e-12)
    assert all(ev["averaged"] == i + 1 for i, ev in enumerate(res.average_evals))


def test_the_average_is_passive(run):
    _, res = run
    off = train(CFG.replace(average_from=0.0), seed=3, progress=quiet)
    a, b = res.agent.arrays(), off.agent.arrays()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not off.average_evals


def test_best_npz_holds_the_average_when_it_scores_best(tmp_path, monkeypatch):
    # a score that prefers the average, the later the better: best.npz must be the last average
    monkeypatch.setattr(shared_spec, "_score", lambda ev: (ev.get("averaged", 0), ev["transitions"]))
    res = train(CFG, seed=3, out_dir=tmp_path, progress=quiet)
    arrays, _, meta = checkpoint.load(tmp_path / "best.npz")
    assert meta["averaged"] == res.average.count and res.best is res.average_evals[-1]
    want = res.average.mean.astype(np.float32)
    np.testing.assert_array_equal(arrays["actors.params"], want)
    np.testing.assert_array_equal(arrays["actors.target"], want)
    np.testing.assert_array_equal(arrays["critics.params"], res.agent.arrays()["critics.params"])


def test_a_stopped_run_resumes_with_the_same_average(run, tmp_path):
    out, straight = run
    calls = []

    def stop_late(line):
        calls.append(line)
        if sum("averaged over" in c for c in calls) == 2 and len(calls) < 10_000:
            calls.append("stopped")
            if calls.count("stopped") == 1:
                os.kill(os.getpid(), signal.SIGTERM)
    with pytest.raises(TrainingStopped):
        train(CFG, seed=3, out_dir=tmp_path, progress=stop_late, progress_every=0.0)
    _, _, meta = checkpoint.load(tmp_path / "resume.npz")
    assert meta["average_count"] >= 2
    res = train(CFG, seed=3, out_dir=tmp_path, resume=True, progress=quiet)
    assert res.average.count == straight.average.count
    np.testing.assert_array_equal(res.average.mean, straight.average.mean)
    a, _, _ = checkpoint.load(out / "best.npz")
    b, _, _ = checkpoint.load(tmp_path / "best.npz")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
