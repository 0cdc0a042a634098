"""Exact resume: a run stopped and resumed ends with bit-identical weights to the straight run
(networks, targets, Adam moments, counters, replay, generators, environments all restored)."""
import os
import signal

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.config import config_from_json, config_to_json, preset
from formation_np.world.env import FormationEnv
from formation_np.training.harness import TrainingStopped, read_log, train

CFG = preset("smoke").replace(total_transitions=1200, warmup=200, eval_every=400, hidden=(8, 8),
                              eval_random_starts=1)


def quiet(s):
    pass


def weights(path):
    arrays, _, meta = checkpoint.load(path)
    return arrays, meta


def assert_same_learner(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    res = train(CFG, seed=3, out_dir=out, progress=quiet)
    return out, res


def test_stop_at_an_evaluation_and_resume_is_bit_identical(straight, tmp_path):
    out, res = straight
    train(CFG.replace(total_transitions=400), seed=3, out_dir=tmp_path, progress=quiet)
    logs = []
    train(CFG, seed=3, out_dir=tmp_path, resume=True, progress=logs.append)
    assert any("resumed at 400" in s and "not exact" not in s for s in logs)
    a, meta_a = weights(out / "final.npz")
    b, meta_b = weights(tmp_path / "final.npz")
    assert_same_learner(a, b)
    assert meta_a["transitions"] == meta_b["transitions"] == 1200
    assert meta_a["rng_state"] == meta_b["rng_state"]
    # the logs of the two runs agree row for row (apart from the wall-clock seconds)
    assert (out / "episodes.csv").read_text() == (tmp_path / "episodes.csv").read_text()
    ev_a, ev_b = read_log(out / "evals.csv"), read_log(tmp_path / "evals.csv")
    assert [dict(e, seconds=0) for e in ev_a] == [dict(e, seconds=0) for e in ev_b]


def test_sigterm_mid_interval_then_resume_is_bit_identical(straight, tmp_path):
    """SIGTERM arrives between two evaluations (at the 30th progress line, one a vector step):
    the run finishes the step, saves resume.npz, raises TrainingStopped; the resumed run ends
    where the straight run ends, bit for bit."""
    out, _ = straight
    calls = []

    def progress(line):
        calls.append(line)
        if len(calls) == 30:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(TrainingStopped) as e:
        train(CFG, seed=3, out_dir=tmp_path, progress=progress, progress_every=0.0)
    assert e.value.saved == tmp_path / "resume.npz" and e.value.signum == signal.SIGTERM
    stopped_at = e.value.transitions
    assert 0 < stopped_at < CFG.total_transitions and stopped_at % 400 != 0
    _, meta = weights(tmp_path / "resume.npz")
    assert meta["transitions"] == stopped_at and meta["replay_saved"]
    assert not (tmp_path / "final.npz").exists()
    train(CFG, seed=3, out_dir=tmp_path, resume=True, progress=quiet)
    a, _ = weights(out / "final.npz")
    b, _ = weights(tmp_path / "final.npz")
    assert_same_learner(a, b)
    assert (out / "episodes.csv").read_text() == (tmp_path / "episodes.csv").read_text()


def test_resume_without_replay_is_not_exact_and_says_so(straight, tmp_path):
    out, _ = straight
    train(CFG.replace(total_transitions=400), seed=3, out_dir=tmp_path, progress=quiet, save_replay="never")
    logs = []
    train(CFG, seed=3, out_dir=tmp_path, resume=True, progress=logs.append, save_replay="never")
    assert any("not exact" in s for s in logs)
    a, _ = weights(out / "final.npz")
    b, _ = weights(tmp_path / "final.npz")
    assert int(b["updates"]) < int(a["updates"])           # the refill costs updates
    assert not np.array_equal(a["actors.params"], b["actors.params"])


def test_resume_refuses_another_configuration(straight, tmp_path):
    train(CFG.replace(total_transitions=400), seed=3, out_dir=tmp_path, progress=quiet)
    with pytest.raises(ValueError, match=r"another configuration.*gamma"):
        train(CFG.replace(gamma=0.5), seed=3, out_dir=tmp_path, resume=True, progress=quiet)
    with pytest.raises(ValueError, match="resume.npz"):
        train(CFG, seed=3, out_dir=tmp_path / "empty", resume=True, progress=quiet)


def _as_format_1(src, dst):
    """Rewrite a resume.npz as the previous version (format 1) wrote it: Algorithm 1's Adam
    moments m = M (1 - b1), v = V (1 - b2) plus ``exact.*`` copies of M and V, and the
    environment's attributes under their own names."""
    z = dict(np.load(src, allow_pickle=False))
    env_names = {"heading_cos": "_heading.0", "heading_sin": "_heading.1", "frame_cos": "_frame.0",
                 "frame_sin": "_frame.1", "last_obs": "_last_obs"}
    out = {}
    for k, v in z.items():
        net, _, part = k.partition(".")
        if part in ("adam.M", "adam.V"):
            out[f"exact.{k}"] = v
            b = 0.9 if part == "adam.M" else 0.999
            out[f"{net}.adam.{part[-1].lower()}"] = v * (1 - b)
        elif net == "env" and part in env_names:
            out[f"env.{env_names[part]}"] = v
        elif net == "env" and part in FormationEnv.TASK_FIELDS:
            continue                                  # format 1 had one task for all environments
        else:
            out[k] = v
    out["format_version"] = np.array(1)
    np.savez(dst, **out)
    return sorted(out)


def test_a_resume_file_of_format_1_resumes_bit_identical(straight, tmp_path):
    """Files the previous version wrote (format 1: exact.* Adam copies, the environment's
    private attribute names) still resume exactly."""
    out, _ = straight
    train(CFG.replace(total_transitions=400), seed=3, out_dir=tmp_path, progress=quiet)
    names = _as_format_1(tmp_path / "resume.npz", tmp_path / "resume.npz")
    assert "exact.approx.adam.M" in names and "env._heading.0" in names and "env.offsets" not in names
    train(CFG, seed=3, out_dir=tmp_path, resume=True, progress=quiet)
    a, _ = weights(out / "final.npz")
    b, _ = weights(tmp_path / "final.npz")
    assert_same_learner(a, b)


def test_resume_npz_holds_the_owners_state_and_no_side_arrays(straight):
    """Adam's exact moments are the learner's own arrays (no exact.* copies beside them), and
    the environment's state is what FormationEnv.state() names."""
    out, _ = straight
    names = set(np.load(out / "resume.npz").keys())
    assert not [k for k in names if k.startswith("exact.") or k.startswith("env._")]
    assert {"approx.adam.M", "approx.adam.V", "env.p", "env.heading_cos", "env.last_obs"} <= names
    _, _, meta = checkpoint.load(out / "resume.npz")
    assert set(meta["env_generators"]) == {"link_rng"}


def _with_old_names(path):
    """Rewrite checkpoint ``path`` as a run from before issue 29 wrote it: its configuration
    with the observation and the learner under their old names ("neighbours", "maddpg")."""
    import json
    with np.load(path, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    d = json.loads(str(members["config_json"]))
    assert d["env"]["observation"] == "all" and d["learner"] == "per_agent"
    d["env"]["observation"], d["learner"] = "neighbours", "maddpg"
    members["config_json"] = np.array(json.dumps(d, sort_keys=True))
    np.savez_compressed(path, **members)


def test_a_checkpoint_with_the_old_names_resumes_bit_identical(straight, tmp_path):
    """Issue 29 renamed observation "neighbours" -> "all" and learner "maddpg" -> "per_agent":
    a resume checkpoint whose configuration holds the old names is the same run (the resume's
    configuration comparison sees no difference) and ends bit-identical."""
    out, _ = straight
    train(CFG.replace(total_transitions=400), seed=3, out_dir=tmp_path, progress=quiet)
    for p in tmp_path.glob("*.npz"):
        _with_old_names(p)
    logs = []
    train(CFG, seed=3, out_dir=tmp_path, resume=True, progress=logs.append)
    assert any("resumed at 400" in s and "not exact" not in s for s in logs)
    assert_same_learner(weights(out / "final.npz")[0], weights(tmp_path / "final.npz")[0])


def test_the_old_names_are_accepted_by_set_and_stored_as_the_new():
    from formation_np.config import EnvConfig, TrainConfig
    from formation_np.training.overrides import parse_override
    for old, new in (("neighbours", "all"), ("local", "nearest")):
        key, value = parse_override(f"env.observation={old}")
        assert EnvConfig(**{key[4:]: value}).observation == new
        assert EnvConfig(observation=old) == EnvConfig(observation=new)
    assert TrainConfig(learner="maddpg") == TrainConfig(learner="per_agent")
    assert config_from_json(config_to_json(
        TrainConfig(learner="maddpg"))).learner == "per_agent"
    with pytest.raises(ValueError, match="observation"):
        EnvConfig(observation="neighbors")
