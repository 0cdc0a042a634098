"""``train(init=CKPT)`` / ``--init``: a new run starting from another run's networks (a
curriculum's second stage). Before its warm-up ends a run takes no update, so its final
networks must be the checkpoint's, bit for bit, in one process and with the approximator's
worker; what cannot be a warm start is refused in one message."""
import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.training import harness as train_mod
from formation_np.config import preset
from formation_np.training.harness import train

# 6 environments of 3..8 robots (33 robot-transitions a vector step), 10-step episodes
CFG = preset("general").replace(
    total_transitions=1320, warmup=660, batch_size=64, hidden=(8, 8), eval_every=1320,
    eval_random_starts=1, n_envs=6, buffer_size=20_000, env={"dt": 1.0, "episode_steps": 10})


def quiet(s):
    pass


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    out = tmp_path_factory.mktemp("first")
    train(CFG, seed=1, out_dir=out, progress=quiet)
    return out / "final.npz"


def _nets(arrays):
    return {k: v for k, v in arrays.items() if k.endswith((".params", ".target"))}


@pytest.mark.parametrize("processes", [1, 2])
def test_a_run_before_its_warmup_ends_keeps_the_initial_networks(first, tmp_path, processes):
    start, _, _ = checkpoint.load(first)
    # other large teams, other seed, a budget inside the warm-up: no update is taken
    cfg = CFG.replace(total_transitions=300, warmup=660, processes=processes, n_envs=7,
                      tasks={"large_sizes": (12,)})
    res = train(cfg, seed=5, out_dir=tmp_path, progress=quiet, init=first)
    got = _nets(res.agent.arrays())
    want = _nets(start)
    assert sorted(got) == sorted(want)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    assert res.agent.updates == 0


def test_an_initialised_run_differs_from_a_fresh_one(first, tmp_path):
    a = train(CFG, seed=3, progress=quiet, init=first).agent.arrays()
    b = train(CFG, seed=3, progress=quiet).agent.arrays()
    assert not np.array_equal(a["actors.params"], b["actors.params"])


def test_init_refuses_what_cannot_start_a_run(first, tmp_path, capsys):
    with pytest.raises(ValueError, match="give one of them"):
        train(CFG, out_dir=tmp_path, resume=True, init=first, progress=quiet)
    with pytest.raises(ValueError, match="init: .*shape"):
        train(CFG.replace(hidden=(16, 16)), init=first, progress=quiet)
    policy = checkpoint.export_policy(first, tmp_path / "policy.npz")
    with pytest.raises(ValueError, match="only a policy"):
        train(CFG, init=policy, progress=quiet)
    with pytest.raises(ValueError, match="'per_agent' learner"):
        train(CFG, init=train_mod.Path(train_mod.__file__).parents[1] / "weights" / "horizon.npz",
              progress=quiet)
    rc = train_mod.main(["--preset", "general", "--out", str(tmp_path / "o"), "--init",
                         str(tmp_path / "missing.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "missing.npz" in err[0] and "does not exist" in err[0]
