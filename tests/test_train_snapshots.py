"""train(snapshots=DIR): the policy of every periodic evaluation kept, nothing else changed."""
import csv

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.config import preset
from formation_np.evaluation.rollouts import load_policy
from formation_np.training.harness import train

CFG = preset("smoke").replace(total_transitions=1_600, warmup=300, eval_every=500)


def quiet(_):
    pass


def test_a_snapshot_at_every_evaluation_and_the_run_unchanged(tmp_path):
    snaps = tmp_path / "snaps"
    with_snaps = train(CFG, seed=3, out_dir=tmp_path / "a", snapshots=snaps, progress=quiet).agent
    plain = train(CFG, seed=3, out_dir=tmp_path / "b", progress=quiet).agent
    for name, value in plain.arrays().items():          # the snapshots change no number
        np.testing.assert_array_equal(with_snaps.arrays()[name], value, err_msg=name)
    with open(tmp_path / "a" / "evals.csv") as f:
        at = [int(float(row["transitions"])) for row in csv.DictReader(f)]
    assert len(at) >= 3
    assert sorted(p.name for p in snaps.iterdir()) == sorted(f"snapshot_{t}.npz" for t in at)
    arrays, cfg, meta = checkpoint.load(snaps / f"snapshot_{at[-1]}.npz")
    assert cfg == CFG and meta["transitions"] == at[-1] == CFG.total_transitions
    final, _, _ = checkpoint.load(tmp_path / "a" / "final.npz")   # the last one is the final policy
    for name, value in final.items():
        np.testing.assert_array_equal(arrays[name], value, err_msg=name)
    first, _, meta0 = checkpoint.load(snaps / f"snapshot_{at[0]}.npz")
    assert not np.array_equal(first["actors.params"], arrays["actors.params"])   # taken along the way
    policy, _, _ = load_policy(snaps / f"snapshot_{at[0]}.npz")
    assert policy(np.zeros((1, meta0["n_agents"], meta0["obs_dim"]))).shape == (1, meta0["n_agents"], 2)


def test_snapshots_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="snapshots"):
        train(CFG, seed=0, snapshots=tmp_path / "f", progress=quiet)
