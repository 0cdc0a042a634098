"""Checkpoints: shapes known before reading, damaged or hostile files refused with a clear
ValueError, atomic writes that follow the umask."""
import io
import json
import os
import zipfile

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.config import config_to_json, preset
from formation_np.learners.maddpg import MADDPG

CFG = preset("smoke").replace(hidden=(8, 8))
N, O = 4, 16


@pytest.fixture
def agent():
    return MADDPG(N, O, 2, CFG, np.random.default_rng(0))


@pytest.fixture
def good(tmp_path, agent):
    return checkpoint.save(tmp_path / "c.npz", agent.arrays(), CFG, {"n_agents": N, "obs_dim": O})


def rewrite(src, dst, change=None, drop=(), add=None, raw=None):
    """Copy the .npz ``src`` to ``dst`` with some arrays changed, dropped or added."""
    data = {k: v for k, v in np.load(src, allow_pickle=False).items() if k not in drop}
    data.update(change or {})
    np.savez(dst, **data, **(add or {}))
    if raw:
        with zipfile.ZipFile(dst, "a") as z:
            for name, payload in raw.items():
                z.writestr(name, payload, compress_type=zipfile.ZIP_DEFLATED)
    return dst


@pytest.mark.parametrize("name,critic_input", [("smoke", "joint"), ("unicycle", "joint"),
                                               ("point", "own"), ("paper", "joint")])
def test_learner_shapes_are_those_of_the_learner(name, critic_input):
    cfg = preset(name).replace(critic_input=critic_input, hidden=(5, 7))
    for n, o in ((2, 6), (4, 20), (5, 13)):
        ag = MADDPG(n, o, 2, cfg, np.random.default_rng(0))
        want = {k: np.shape(v) for k, v in ag.arrays().items()}
        assert checkpoint.learner_shapes(cfg, n, o) == want


def test_round_trip_and_unknown_members_are_not_read(tmp_path, good, agent):
    arrays, cfg, meta = checkpoint.load(good)
    assert cfg == CFG and meta == {"n_agents": N, "obs_dim": O}
    for k, v in agent.arrays().items():
        np.testing.assert_array_equal(arrays[k], v)
    # a 70 MB member of zeros (70 kB compressed) under a name nobody asked for: ignored, unread
    bomb = io.BytesIO()
    np.save(bomb, np.zeros(70 << 17))
    path = rewrite(good, tmp_path / "b.npz", raw={"junk.npy": bomb.getvalue()})
    arrays, _, _ = checkpoint.load(path)
    assert "junk" not in arrays and set(arrays) == set(agent.arrays())


def test_an_expected_name_inflating_beyond_its_shape_is_refused(tmp_path, good):
    bomb = io.BytesIO()
    np.save(bomb, np.zeros((70 << 17,), np.float32))
    path = rewrite(good, tmp_path / "b.npz", drop=("actors.params",), raw={"actors.params.npy": bomb.getvalue()})
    with pytest.raises(ValueError, match=r"actors.params.*shape"):
        checkpoint.load(path)


@pytest.mark.parametrize("kind", ["nan", "inf", "int", "bool", "complex", "float16", "shape", "object_str"])
def test_bad_weights_are_refused(tmp_path, good, kind):
    a = np.load(good)["actors.params"]
    bad = {"nan": np.where(np.arange(a.size).reshape(a.shape) == 3, np.nan, a),
           "inf": np.full_like(a, np.inf), "int": a.astype(np.int32), "bool": a > 0,
           "complex": a.astype(complex), "float16": a.astype(np.float16), "shape": a[:, :-1],
           "object_str": np.array(["x"] * a.size).reshape(a.shape)}[kind]
    path = rewrite(good, tmp_path / "x.npz", change={"actors.params": bad})
    with pytest.raises(ValueError, match="actors.params"):
        checkpoint.load(path)


@pytest.mark.parametrize("meta", [{"n_agents": "4", "obs_dim": O}, {"n_agents": 4.0, "obs_dim": O},
                                  {"n_agents": True, "obs_dim": O}, {"n_agents": 10**9, "obs_dim": O},
                                  {"n_agents": N, "obs_dim": -1}, [1, 2], "text",
                                  {"n_agents": N, "obs_dim": O, "transitions": -5}])
def test_mistyped_metadata_is_refused(tmp_path, good, meta):
    path = rewrite(good, tmp_path / "m.npz", change={"meta_json": np.array(json.dumps(meta))})
    with pytest.raises(ValueError, match="meta"):
        checkpoint.load(path)


@pytest.mark.parametrize("change", [{"gamma": "x"}, {"hidden": [1.5]}, {"batch_size": True},
                                    {"policy_estimation": "False"}, {"no_such_field": 1}, {"env": 3}])
def test_mistyped_configuration_is_refused(tmp_path, good, change):
    d = json.loads(config_to_json(CFG))
    d.update(change)
    path = rewrite(good, tmp_path / "c2.npz", change={"config_json": np.array(json.dumps(d))})
    with pytest.raises(ValueError, match="configuration"):
        checkpoint.load(path)


@pytest.mark.parametrize("version", [np.array(99), np.array("1"), np.array(1.0), np.array([1, 1])])
def test_wrong_format_version_is_refused(tmp_path, good, version):
    path = rewrite(good, tmp_path / "v.npz", change={"format_version": version})
    with pytest.raises(ValueError, match="format"):
        checkpoint.load(path)


def test_truncated_files_are_refused(tmp_path, good):
    data = good.read_bytes()
    for k in range(1, 10):
        p = tmp_path / f"t{k}.npz"
        p.write_bytes(data[:len(data) * k // 10])
        with pytest.raises(ValueError, match="not a readable|no format_version|truncated"):
            checkpoint.load(p)


@pytest.mark.parametrize("umask,mode", [(0o077, 0o600), (0o022, 0o644), (0o002, 0o664)])
def test_save_follows_the_umask(tmp_path, agent, umask, mode):
    old = os.umask(umask)
    try:
        p = checkpoint.save(tmp_path / "u.npz", agent.arrays(), CFG, {})
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == mode
    assert not list(tmp_path.glob(".*.tmp.npz"))


def test_save_writes_strict_json_and_clean_temporaries(tmp_path, agent):
    p = checkpoint.save(tmp_path / "s.npz", agent.arrays(), CFG, {"loss": float("nan"), "x": [float("inf")]})
    _, _, meta = checkpoint.load(p)
    assert meta == {"loss": None, "x": [None]}
    stale = tmp_path / ".s.npz.123.abcd.tmp.npz"
    stale.write_bytes(b"partial")
    assert checkpoint.clean_temporaries(tmp_path) == [stale] and not stale.exists() and p.exists()


def test_a_learner_too_large_to_build_is_refused_before_anything_is_read(tmp_path, good):
    path = rewrite(good, tmp_path / "huge.npz",
                   change={"meta_json": np.array(json.dumps({"n_agents": 256, "obs_dim": 4000}))})
    with pytest.raises(ValueError, match="GiB"):
        checkpoint.load(path)


def test_a_format_1_learner_file_still_loads(tmp_path, agent):
    """Format 1 stored Algorithm 1's Adam moments m, v (and the shipped policies are format 1):
    such a file loads, its moments converted; this version writes format 2 with the exact M, V."""
    rng = np.random.default_rng(1)
    for name in ("actors", "critics", "approx"):
        agent.opts[name].step(rng.standard_normal(agent.opts[name].params.shape))
    path = checkpoint.save(tmp_path / "new.npz", agent.arrays(), CFG, {"n_agents": N, "obs_dim": O})
    assert int(np.load(path)["format_version"]) == checkpoint.FORMAT_VERSION == 2
    old = {k: v for k, v in np.load(path, allow_pickle=False).items() if ".adam.M" not in k and ".adam.V" not in k}
    for name in ("actors", "critics", "approx"):
        old[f"{name}.adam.m"], old[f"{name}.adam.v"] = agent.opts[name].m, agent.opts[name].v
    old["format_version"] = np.array(1)
    np.savez(tmp_path / "old.npz", **old)
    arrays, _, _ = checkpoint.load(tmp_path / "old.npz")
    assert "approx.adam.m" in arrays and "approx.adam.M" not in arrays
    other = MADDPG(N, O, 2, CFG, np.random.default_rng(5))
    other.load_arrays(arrays)
    for name in ("actors", "critics", "approx"):
        np.testing.assert_array_equal(other.targets[name].params, agent.targets[name].params)
        np.testing.assert_allclose(other.opts[name].state()["M"], agent.opts[name].state()["M"], rtol=1e-6)
        assert other.opts[name].t == agent.opts[name].t == 1
    exact = MADDPG(N, O, 2, CFG, np.random.default_rng(5))
    exact.load_arrays(checkpoint.load(path)[0])
    for name in ("actors", "critics", "approx"):
        np.testing.assert_array_equal(exact.opts[name].state()["V"], agent.opts[name].state()["V"])


def test_a_garbage_npy_header_names_the_file_and_the_member(tmp_path):
    """A member whose .npy header is garbage (or holds a 5000-digit integer) is refused with one
    ValueError that names the checkpoint file and the member, not NumPy's bare message."""
    import zipfile as _zip

    from formation_np.training import checkpoint as ck
    from formation_np.config import preset as _preset
    from formation_np.learners.maddpg import MADDPG as _M
    cfg = _preset("smoke")
    agent = _M(4, 20, 2, cfg, np.random.default_rng(0))
    good = ck.save(tmp_path / "good.npz", agent.arrays(), cfg, {"n_agents": 4, "obs_dim": 20})
    for name, header in (("garbage", b"{'descr': <f4', 'fortran_order': False, 'shape': (, }"),
                         ("huge", ("{'descr': '<f4', 'fortran_order': False, 'shape': (" + "9" * 5000 + ",), }").encode())):
        bad = tmp_path / f"{name}.npz"
        with _zip.ZipFile(good) as src, _zip.ZipFile(bad, "w") as dst:
            for info in src.infolist():
                data = src.read(info)
                if info.filename == "actors.params.npy":
                    pad = 64 - (10 + len(header) + 1) % 64
                    body = header + b" " * pad + b"\n"
                    data = b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body if len(body) < 65536 \
                        else b"\x93NUMPY\x02\x00" + len(body).to_bytes(4, "little") + body
                dst.writestr(info.filename, data)
        with pytest.raises(ValueError) as e:
            ck.load(bad)
        msg = str(e.value)
        assert str(bad) in msg and "actors.params" in msg and len(msg.splitlines()) == 1, msg


@pytest.mark.parametrize("member", ["actors.params", "actors.target"])
@pytest.mark.parametrize("scale", [1e7, 1e30, -3e38])
def test_huge_finite_weights_are_refused_naming_the_member(tmp_path, good, member, scale):
    a = np.load(good)[member]
    big = a.copy()
    big.flat[5] = scale
    path = rewrite(good, tmp_path / "x.npz", change={member: big})
    with pytest.raises(ValueError, match=f"{member}.*magnitude"):
        checkpoint.load(path)


def test_weights_at_the_bound_load_and_act_without_overflow(tmp_path, good, agent):
    """Every weight at +-MAX_WEIGHT: the file loads, and the actors' forward pass on observations
    of a few hundred metres stays finite with no warning (warnings are errors here)."""
    rng = np.random.default_rng(1)
    a = np.load(good)["actors.params"]
    edge = checkpoint.MAX_WEIGHT * np.where(rng.random(a.shape) < 0.5, -1.0, 1.0).astype(a.dtype)
    arrays, _, _ = checkpoint.load(rewrite(good, tmp_path / "x.npz", change={"actors.params": edge}))
    agent.load_arrays(arrays)
    obs = rng.uniform(-300.0, 300.0, (2, N, O)).astype(a.dtype)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        act = agent.act(obs, 0.0, rng)
    assert np.all(np.isfinite(act))


def _actor_actions(stack, obs):
    """tanh(mu_i(o_i)) of every agent's network in the stacked actors ``stack``, computed with
    the plain reference one network at a time: obs (B, N, O) -> (B, N, A)."""
    from formation_np.learners import plain
    return np.stack([np.tanh(plain.forward(plain.from_stack(stack, i), obs[:, i])[0])
                     for i in range(obs.shape[1])], axis=1)


@pytest.mark.breaks
@pytest.mark.parametrize("deploy_target", [True, False])
def test_the_deployed_policy_is_the_one_the_config_names(tmp_path, deploy_target):
    """TrainConfig.deploy_target_actor: the policy a learner deploys (``MADDPG.policy``, what
    training evaluates and keeps as best.npz), the one a saved checkpoint loads as
    (``evaluate.load_policy``) and the one ``export_policy`` ships are the target actors mu'_i
    when it is True and the live actors mu_i when it is False. Catches: the live actors deployed
    (or exported) when the config asks for the target ones."""
    from formation_np.evaluation.rollouts import load_policy
    cfg = CFG.replace(dtype="float64", deploy_target_actor=deploy_target)
    rng = np.random.default_rng(5)
    ag = MADDPG(N, O, 2, cfg, rng)
    for net in (ag.actors, ag.targets["actors"]):                  # live and target well apart
        net.params[:] = rng.uniform(-0.8, 0.8, net.params.shape)
    obs = rng.standard_normal((6, N, O))
    live, target = _actor_actions(ag.actors, obs), _actor_actions(ag.targets["actors"], obs)
    assert np.abs(live - target).max() > 0.1                        # the two policies differ
    want = target if deploy_target else live
    np.testing.assert_allclose(ag.policy(obs), want, rtol=0, atol=1e-12)
    meta = {"n_agents": N, "obs_dim": O}
    full = checkpoint.save(tmp_path / "best.npz", ag.arrays(), cfg, meta)
    shipped = checkpoint.export_policy(full, tmp_path / "policy.npz")
    for path in (full, shipped):
        policy, _, _ = load_policy(path)
        np.testing.assert_allclose(policy(obs), want, rtol=0, atol=1e-6, err_msg=str(path.name))
