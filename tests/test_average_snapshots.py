"""benchmarks/average_snapshots.py: the averaged actor is the weight-by-weight mean of the
snapshots' deployed actors (one snapshot: the snapshot's own policy), and bad input is refused."""
import runpy
from pathlib import Path

import numpy as np
import pytest

from formation_np import learners
from formation_np.config import preset
from formation_np.evaluation.rollouts import load_policy
from formation_np.training import checkpoint
from formation_np.training.harness import train

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "average_snapshots.py"
CFG = preset("general").replace(
    total_transitions=1980, warmup=660, batch_size=64, hidden=(8, 8), eval_every=660,
    eval_random_starts=1, n_envs=6, buffer_size=20_000, env={"dt": 1.0, "episode_steps": 10})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("snaps")
    train(CFG, seed=0, out_dir=out, progress=lambda s: None, snapshots=out)
    return out


@pytest.fixture(scope="module")
def mod():
    return runpy.run_path(str(SCRIPT))


def test_the_average_is_the_mean_of_the_deployed_actors(run, mod):
    found = mod["snapshots"](run)
    assert len(found) >= 2 and [t for t, _ in found] == sorted(t for t, _ in found)
    paths = [p for _, p in found[-2:]]
    pol1, _ = mod["averaged_policy"](paths[-1:])
    single, _, _ = load_policy(paths[-1])
    x = np.random.default_rng(1).normal(size=(7, checkpoint.load(paths[-1])[2]["obs_dim"]))
    np.testing.assert_array_equal(pol1(x), single(x))
    acts = [checkpoint.load(p)[0]["actors.target"] for p in paths]
    assert not np.array_equal(acts[0], acts[1])          # two different policies
    pol2, cfg = mod["averaged_policy"](paths)
    ag = learners.get(cfg.learner).from_meta(cfg, checkpoint.load(paths[-1])[2], np.random.default_rng(0))
    mean = ((acts[0].astype(np.float64) + acts[1]) / 2).astype(acts[0].dtype)
    ag.load_arrays({"actors.params": mean, "actors.target": mean}, policy_only=True)
    np.testing.assert_array_equal(pol2(x), ag.policy(x))
    assert not np.allclose(pol2(x), pol1(x))


def test_bad_input_is_refused_in_one_line(run, mod, tmp_path, capsys):
    assert mod["main"]([str(tmp_path)]) == 2
    assert "no snapshot_T.npz" in capsys.readouterr().err
    assert mod["main"]([str(run), "--last", "99"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--last 99" in err[0]
