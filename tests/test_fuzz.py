"""Hostile input, generated: scenario files, --set values, damaged checkpoints and arguments.

Every case is *invalid by construction*, and the CLI's ``main(argv)`` (called in-process, to stay
fast) must answer exactly with exit code 2 and one line on stderr, no traceback. (Damaged
checkpoints whose damage may be harmless, e.g. a flipped timestamp byte, may also load: then
the answer is exit 0 and strict JSON.)"""
import contextlib
import io
import json
import math
import os
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_np.evaluation import ablation, rollouts as evaluate, study
from formation_np.training import bench, checkpoint, harness as train
from formation_np import reproduce
from formation_np.config import EnvConfig, TrainConfig, preset
from formation_np.learners.maddpg import MADDPG
from formation_np.world.scenario import PAPER_OFFSETS, PAPER_STARTS

FIXTURE_OK = settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
                      deadline=None)


def call(main, argv):
    """(exit code, stdout, stderr) of ``main(argv)`` run in-process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def assert_refused(main, argv, name=None):
    rc, out, err = call(main, argv)
    assert rc == 2, (argv, rc, err[-500:])
    assert err.count("\n") == 1 and err.endswith("\n"), (argv, err)
    assert "Traceback" not in err
    if name is not None:
        assert name in err, (name, err)
    return err


# ---- scenario files ----------------------------------------------------------------------------
BASE = {"initial_positions": [list(p) for p in PAPER_STARTS], "offsets": [list(f) for f in PAPER_OFFSETS]}
BAD_NUMBERS = st.one_of(st.sampled_from([None, True, "1.0", [], [1.0], {"x": 1}, 1e300, -1e300, 1e20,
                                         10 ** 400, float("nan"), float("inf")]),
                        st.floats(min_value=1e4 + 1, max_value=1e308), st.text(max_size=5))
BAD_GRAPHS = st.one_of(st.sampled_from([[0, 1], [[None, 1]], [[0, 1.5]], [[0, 0]], [[0, 99]], [[-1, 2]],
                                        [[1e300, 1]], [[True, 1]], "nonsense", {}, 3, [[0, 1, 2]],
                                        [["0", "1"]]]),
                       st.integers(min_value=3, max_value=60).map(lambda d: [[[[0, 1]]]] if d < 4 else
                                                                   json.loads("[" * d + "]" * d)))


@st.composite
def hostile_scenarios(draw):
    d = json.loads(json.dumps(BASE))
    kind = draw(st.sampled_from(["number", "coincident_start", "close_start", "coincident_target",
                                 "graph", "missing", "unknown", "shape", "not_object", "safe", "deep",
                                 "repeated_key", "long_integer"]))
    i, j = draw(st.permutations(range(4)))[:2]
    key = draw(st.sampled_from(["initial_positions", "offsets"]))
    if kind == "number":
        d[key][i][draw(st.integers(0, 1))] = draw(BAD_NUMBERS)
    elif kind == "coincident_start":
        d["initial_positions"][j] = list(d["initial_positions"][i])
    elif kind == "close_start":
        eps = draw(st.floats(0.0, 0.099))
        d["initial_positions"][j] = [d["initial_positions"][i][0] + eps, d["initial_positions"][i][1]]
    elif kind == "coincident_target":
        eps = draw(st.floats(0.0, 0.59))
        d["offsets"][j] = [d["offsets"][i][0], d["offsets"][i][1] + eps]
    elif kind == "graph":
        d["graph"] = draw(BAD_GRAPHS)
    elif kind == "missing":
        del d[key]
    elif kind == "unknown":
        d[draw(st.text(min_size=1, max_size=8).filter(lambda k: k not in BASE))] = 1
    elif kind == "shape":
        d[key] = draw(st.sampled_from([d[key][:3], d[key] + [[0.0, 9.0]], [[1.0, 2.0, 3.0]] * 4, [1.0] * 8, [], [[]]]))
    elif kind == "not_object":
        return json.dumps(draw(st.sampled_from([[], 1, "x", None, [BASE]])))
    elif kind == "repeated_key":         # JSON keeps the last of a repeated key; a scenario refuses it
        again = draw(st.sampled_from(sorted(d)))
        return json.dumps(d)[:-1] + f', "{again}": ' + json.dumps(d[again]) + "}"
    elif kind == "long_integer":         # beyond Python's int digit limit (4300)
        text = json.dumps(d)
        at = text.index(json.dumps(d[key][i][0]))
        return text[:at] + "9" * draw(st.integers(4301, 20000)) + text[at + len(json.dumps(d[key][i][0])):]
    elif kind == "safe":
        d["safe_distance"] = draw(st.sampled_from([0, -1, "0.6", True, None, 1e300, [0.6]]))
    else:
        return "[" * draw(st.integers(1000, 100000))
    return json.dumps(d)         # Python's json writes NaN / Infinity, which it also reads back


@FIXTURE_OK
@given(text=hostile_scenarios())
def test_hostile_scenario_files_are_refused_in_one_line(tmp_path, text):
    p = tmp_path / "s.json"
    p.write_text(text)
    assert_refused(evaluate.main, ["--scenario", str(p), "--json"], "scenario")
    assert_refused(train.main, ["--scenario", str(p), "--out", str(tmp_path / "o")], "scenario")


def test_a_200_robot_scenario_is_refused_before_allocating(tmp_path):
    g = np.stack(np.meshgrid(np.arange(20.0), np.arange(10.0)), -1).reshape(-1, 2)
    p = tmp_path / "big.json"
    p.write_text(json.dumps({"initial_positions": g.tolist(), "offsets": (g * 1.5).tolist()}))
    err = assert_refused(train.main, ["--scenario", str(p), "--out", str(tmp_path / "o")], "GiB")
    assert "bound" in err and not (tmp_path / "o").exists()


# ---- --set --------------------------------------------------------------------------------------
def _kinds():
    out = []
    for cls, prefix in ((TrainConfig, ""), (EnvConfig, "env.")):
        for f in fields(cls):
            kind = f.type if isinstance(f.type, str) else f.type.__name__
            if kind in ("bool", "int", "float", "tuple", "str"):
                out.append((prefix + f.name, kind))
    return out


def _is_choice_field(key):
    try:
        preset("smoke").replace(**({"env": {key[4:]: "zz_not_a_choice"}} if key.startswith("env.")
                                   else {key: "zz_not_a_choice"}))
    except (TypeError, ValueError):
        return True
    return False


FIELDS = [(k, t) for k, t in _kinds() if t != "str" or _is_choice_field(k)]
ACCEPTED_BOOLS = {"true", "false", "1", "0", "yes", "no", "on", "off"}


def _not_number(t):
    try:
        return not math.isfinite(float(t))
    except ValueError:
        return True


def _is_plus_inf(t):
    try:
        return float(t) == math.inf
    except ValueError:
        return False


@st.composite
def bad_set_values(draw):
    key, kind = draw(st.sampled_from(FIELDS))
    text = st.text(max_size=12)
    if kind == "bool":
        v = draw(st.one_of(st.sampled_from(["False ", "F", "tru", "2", "-1", "0.0", "none", "null", "[]", ""]),
                           text)).strip()
        v = v if v.lower() not in ACCEPTED_BOOLS else "maybe"
    elif kind == "int":
        v = draw(st.one_of(st.sampled_from(["1.5", "2.0", "true", "1e3", "0x10", "nan", "", "[1]", "1 2"]),
                           st.floats(allow_nan=True).map(repr).filter(lambda t: "." in t or "e" in t or "n" in t))),
    elif kind == "float":
        v = draw(st.one_of(st.sampled_from(["nan", "-nan", "1e400", "-1e400", "abc", "", "[1.0]", "1,5"]),
                           text.filter(_not_number)))
    elif kind == "tuple":
        v = draw(st.sampled_from(["12x", "[1.5]", "[true]", "[[1]]", "abc", "(1,,x)", "[1e3]", "{}", "[null]"]))
    else:
        v = "zz_" + draw(text)
    v = v[0] if isinstance(v, tuple) else v
    if key == "grad_clip" and _is_plus_inf(v):
        v = "nan"                       # grad_clip = +inf is meaningful (no clipping)
    return key, v


@FIXTURE_OK
@given(kv=bad_set_values())
def test_set_values_that_do_not_fit_the_declared_type_are_refused(tmp_path, kv):
    key, value = kv
    err = assert_refused(train.main, ["--preset", "smoke", "--set", f"{key}={value}", "--out", str(tmp_path / "o")])
    assert key.split(".")[-1] in err


@pytest.mark.parametrize("item,want", [("policy_estimation=False", False), ("policy_estimation=TRUE", True),
                                       ("env.random_headings=0", False), ("absorbing_collision=off", False),
                                       ("hidden=[32, 16]", (32, 16)), ("env.leaders=()", ()),
                                       ("env.leaders=0,2", (0, 2)), ("batch_size=64", 64), ("gamma=0.5", 0.5),
                                       ("env.robot=point", "point"), ("env.robot=\"point\"", "point")])
def test_set_values_that_fit_mean_what_they_say(item, want):
    key, value = train.parse_override(item)
    assert value == want and type(value) is type(want)


@pytest.mark.parametrize("item", ["warmup=-1", "noise_decay=-5", "action_reg=-0.1", "grad_clip=0",
                                  "env.dt=1e-9", "env.dt=inf", "env.a_max=inf", "env.off_axle=1e999",
                                  "batch_size=20000", "hidden=[100000,100000]", "env.leaders=[-1]",
                                  "eval_random_starts=100000000", "n_envs=0", "entropy_weight=-1",
                                  "env.dt=1e300", "env.random_half_width=1e300", "env.substeps=1000000000"])
def test_settings_out_of_range_or_beyond_the_bounds_are_refused(tmp_path, item):
    assert_refused(train.main, ["--preset", "smoke", "--set", item, "--out", str(tmp_path / "o")],
                   item.split("=")[0].split(".")[-1] if "hidden" not in item else "bound")


# ---- damaged checkpoints -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def good_checkpoint(tmp_path_factory):
    cfg = preset("smoke").replace(hidden=(8, 8))
    ag = MADDPG(4, 16, 2, cfg, np.random.default_rng(0))
    return checkpoint.save(tmp_path_factory.mktemp("ck") / "good.npz", ag.arrays(), cfg,
                           {"n_agents": 4, "obs_dim": 16})


@st.composite
def damage(draw, size):
    kind = draw(st.sampled_from(["truncate", "flip", "array", "meta", "config"]))
    if kind == "truncate":
        return kind, draw(st.integers(0, size - 1))
    if kind == "flip":
        return kind, draw(st.lists(st.tuples(st.integers(0, size - 1), st.integers(1, 255)), min_size=1, max_size=8))
    if kind == "array":
        return kind, draw(st.sampled_from(["nan", "inf", "int", "bool", "complex", "float16", "shape", "scalar"]))
    if kind == "meta":
        return kind, draw(st.sampled_from([{"n_agents": "4", "obs_dim": 16}, {"n_agents": 4.5, "obs_dim": 16},
                                           {"n_agents": 10 ** 6, "obs_dim": 16}, {"n_agents": 4, "obs_dim": None},
                                           {"n_agents": 4}, [], "x", {"n_agents": False, "obs_dim": 16}]))
    return kind, draw(st.sampled_from([{"gamma": "x"}, {"gamma": 2.0}, {"hidden": [8.5, 8]}, {"hidden": []},
                                       {"batch_size": True}, {"env": None}, {"bogus": 1}, {"dtype": "float16"}]))


def damaged_copy(src, dst, kind, arg):
    data = src.read_bytes()
    if kind == "truncate":
        dst.write_bytes(data[:arg])
        return
    if kind == "flip":
        b = bytearray(data)
        for pos, x in arg:
            b[pos] ^= x
        dst.write_bytes(bytes(b))
        return
    arrays = dict(np.load(src, allow_pickle=False))
    if kind == "array":
        a = arrays["actors.params"]
        arrays["actors.params"] = {"nan": a * np.nan, "inf": a + np.inf, "int": a.astype(int), "bool": a > 0,
                                   "complex": a.astype(complex), "float16": a.astype(np.float16),
                                   "shape": a[:, :5], "scalar": a[0, 0]}[arg]
    elif kind == "meta":
        arrays["meta_json"] = np.array(json.dumps(arg))
    else:
        cfg = json.loads(str(arrays["config_json"]))
        cfg.update(arg)
        arrays["config_json"] = np.array(json.dumps(cfg))
    np.savez(dst, **arrays)


@FIXTURE_OK
@given(data=st.data())
def test_damaged_checkpoints_are_refused_in_one_line_or_load(tmp_path, good_checkpoint, data):
    kind, arg = data.draw(damage(good_checkpoint.stat().st_size))
    bad = tmp_path / "bad.npz"
    damaged_copy(good_checkpoint, bad, kind, arg)
    argv = ["--checkpoint", str(bad), "--robot", "point", "--json"]
    if kind != "flip":
        assert_refused(evaluate.main, argv, "checkpoint")
        return
    rc, out, err = call(evaluate.main, argv)
    assert "Traceback" not in err
    if rc == 2:
        assert err.count("\n") == 1
    else:                                   # a harmless flip (e.g. a timestamp): it loads
        assert rc == 0 and json.loads(out)["episodes"] == 1 and "NaN" not in out


def test_resume_from_a_damaged_checkpoint_is_refused_in_one_line(tmp_path):
    out = tmp_path / "run"
    assert call(train.main, ["--preset", "smoke", "--transitions", "1000", "--out", str(out)])[0] == 0
    data = (out / "resume.npz").read_bytes()
    (out / "resume.npz").write_bytes(data[:len(data) // 2])
    assert_refused(train.main, ["--preset", "smoke", "--transitions", "2000", "--out", str(out), "--resume"],
                   "resume.npz")


# ---- arguments of every CLI ----------------------------------------------------------------------
def test_bad_arguments_of_every_cli_are_refused_in_one_line(tmp_path):
    afile = tmp_path / "file"
    afile.write_text("x")
    cases = [
        (train.main, ["--out", ""], "--out"), (train.main, ["--out", str(afile)], "--out"),
        (train.main, ["--out", str(afile / "below")], "--out"), (train.main, ["--transitions", "0"], "--transitions"),
        (train.main, ["--transitions", "1.5"], "--transitions"), (train.main, ["--seed", "-1"], "--seed"),
        (train.main, ["--preset", "nope"], "--preset"), (train.main, ["--blas-threads", "0"], "--blas-threads"),
        (evaluate.main, ["--episodes", "0"], "--episodes"), (evaluate.main, ["--episodes", "1000000"], "--episodes"),
        (evaluate.main, ["--steps", "100000000"], "--steps"), (evaluate.main, ["--steps", "-3"], "--steps"),
        (evaluate.main, ["--shift", "1e300", "0", "0"], "--shift"), (evaluate.main, ["--shift", "nan", "0", "0"], "--shift"),
        (evaluate.main, ["--checkpoint", str(afile)], "checkpoint"), (evaluate.main, ["--robot", "tank"], "--robot"),
        (ablation.main, ["--jobs", "0"], "--jobs"), (ablation.main, ["--seeds", "0"], "--seeds"),
        (ablation.main, ["--out", ""], "--out"), (ablation.main, ["--transitions", "x"], "--transitions"),
        (ablation.main, ["--preset", "nope"], "--preset"),
        (ablation.main, ["--out", str(tmp_path / "a"), "--figure", str(afile / "x.png")], "--figure"),
        (study.main, ["--jobs", "0"], "--jobs"), (study.main, ["--out", str(afile)], "--out"),
        (reproduce.main, ["--fig", "99"], "figure"), (reproduce.main, ["--fig", "1", "--out", ""], "--out"),
        (reproduce.main, ["--fig", "1", "--out", str(afile)], "--out"), (reproduce.main, ["--fig", "2", "--window", "0"], "--window"),
        (bench.main, ["--blas-threads", "0"], "--blas-threads"), (bench.main, ["--nope"], "--nope"),
    ]
    for main, argv, name in cases:
        assert_refused(main, argv, name)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert_refused(train.main, ["--preset", "smoke", "--out", str(ro / "x")], "--out")
        assert_refused(reproduce.main, ["--fig", "1", "--out", str(ro)], "--out")
    finally:
        ro.chmod(0o700)


def test_json_outputs_are_strict(tmp_path):
    from formation_np import cli
    s = cli.dumps({"a": float("nan"), "b": [float("inf"), -float("inf"), 1.5], "c": np.float64("nan")})
    assert json.loads(s) == {"a": None, "b": [None, None, 1.5], "c": None}
    rc, out, _ = call(evaluate.main, ["--json", "--scenario", "random", "--episodes", "2"])
    assert rc == 0 and "NaN" not in out and "Infinity" not in out
    json.loads(out)


class _Stop(Exception):
    pass


def test_reproduce_train_writes_under_its_out(tmp_path, monkeypatch):
    """--train writes its run below --out, never into ./runs of the working directory. (study
    --train is the same line of code, ``out / "study_train_runs"``, reached only after minutes
    of rollouts: not run here.)"""
    import formation_np.training.harness as tr
    seen = []

    def fake_train(cfg, seed=0, out_dir=None, **kw):
        seen.append(out_dir)
        raise _Stop

    monkeypatch.setattr(tr, "train", fake_train)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(_Stop):
        call(reproduce.main, ["--fig", "1", "--train", "--out", str(tmp_path / "figs")])
    assert len(seen) == 1 and str(seen[0]).startswith(str(tmp_path / "figs"))
    assert not (tmp_path / "runs").exists()
