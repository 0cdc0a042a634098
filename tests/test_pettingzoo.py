"""The PettingZoo adapter (formation_np.pettingzoo): PettingZoo's own API and seed tests, the
same physics as evaluate.rollout, termination / truncation as the training loop, rendering,
bad arguments, and the optional import."""
import importlib
import os
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest

from formation_np.evaluation.rollouts import EVAL_SECONDS, load_policy, rollout, shipped_checkpoint
from formation_np.world.scenario import paper_scenario


@pytest.fixture(scope="module")
def pz():
    """formation_np.pettingzoo, or a skip when pettingzoo / gymnasium are not installed."""
    pytest.importorskip("pettingzoo")
    pytest.importorskip("gymnasium")
    return importlib.import_module("formation_np.adapters.pettingzoo")


def test_pettingzoo_parallel_api_test_passes(pz):
    from pettingzoo.test import parallel_api_test
    for robot in ("unicycle", "point"):
        parallel_api_test(pz.parallel_env(robot=robot, max_steps=30), num_cycles=40)
    # an episode that ends by a collision as well as by the time limit
    parallel_api_test(pz.parallel_env(collision_rule="literal", max_steps=30), num_cycles=40)


def test_pettingzoo_parallel_seed_test_passes(pz):
    from pettingzoo.test import parallel_seed_test
    parallel_seed_test(lambda: pz.parallel_env(max_steps=40), num_cycles=40)


def test_seeded_reset_repeats_the_start_and_different_seeds_differ(pz):
    env = pz.parallel_env(random_start_prob=1.0)
    first = env.reset(seed=3)[0]
    again = env.reset(seed=3)[0]
    other = env.reset(seed=4)[0]
    assert all(np.array_equal(first[a], again[a]) for a in env.possible_agents)
    assert not all(np.array_equal(first[a], other[a]) for a in env.possible_agents)


def test_spaces_and_observations_agree(pz):
    env = pz.parallel_env(max_steps=20)
    assert env.possible_agents == [f"robot_{i}" for i in range(4)]
    obs, infos = env.reset(seed=0)
    for a in env.agents:
        act, ob = env.action_space(a), env.observation_space(a)
        assert act.shape == (2,) and act.dtype == np.float32
        assert np.all(act.low == -1) and np.all(act.high == 1)
        assert ob.shape == (env.world.obs_dim,) and ob.dtype == np.float32
        assert np.isfinite(ob.low).all() and np.isfinite(ob.high).all()  # tests/test_adapter_bounds.py
    rng = np.random.default_rng(0)
    while env.agents:
        for a in env.agents:
            assert obs[a].dtype == np.float32 and env.observation_space(a).contains(obs[a]), a
        obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})


@pytest.mark.parametrize("kw", [dict(preset="general", k_nearest=k) for k in (1, 5, 8)]
                         + [dict(preset="general", k_nearest=4, robot="point"), dict(preset="horizon")])
def test_declared_spaces_have_the_observations_width_for_any_k_nearest(pz, kw):
    """The spaces come from the world's own observation slices (they said 3 neighbours' width
    whatever k_nearest was)."""
    env = pz.parallel_env(**kw)
    obs, _ = env.reset(seed=0)
    O = env.world.obs_dim
    for agent in env.agents:
        assert env.observation_space(agent).shape == (O,) == obs[agent].shape
        assert env.observation_space(agent).contains(obs[agent])
    assert env.state_space.shape == env.state().shape == (env.world.N * O,)


def test_state_is_the_joint_observation(pz):
    from pettingzoo.test.state_test import test_parallel_env as parallel_state_test
    env = pz.parallel_env(max_steps=5)
    parallel_state_test(env)
    obs, _ = env.reset(seed=2)
    obs, *_ = env.step({a: np.full(2, 0.5) for a in env.agents})
    joint = np.concatenate([obs[a] for a in env.possible_agents])
    assert env.state().dtype == np.float32 and np.array_equal(env.state(), joint)
    assert env.state_space.contains(env.state())


def test_shipped_policy_through_the_adapter_matches_evaluate_rollout(pz):
    policy, cfg, _ = load_policy(shipped_checkpoint("unicycle"))
    sc = paper_scenario()
    steps = int(round(EVAL_SECONDS / cfg.env.dt))
    assert steps == 200
    ro = rollout(policy, sc, cfg.env, steps)
    settings = {k: v for k, v in asdict(cfg.env).items() if k != "episode_steps"}
    env = pz.parallel_env(sc, max_steps=steps, **settings)
    obs, _ = env.reset(seed=0, options={"starts": sc.initial_positions,
                                        "headings": sc.initial_headings})
    n = 0
    while env.agents:
        o = np.stack([obs[a] for a in env.agents])[None]
        act = policy(o)[0]
        obs, rewards, term, trunc, infos = env.step({a: act[i] for i, a in enumerate(env.agents)})
        n += 1
    assert n == steps and all(trunc.values()) and not any(term.values())
    assert np.max(np.abs(env.world.p[0] - ro.p[-1, 0])) < 1e-9
    err = np.linalg.norm(ro.p[-1, 0] - ro.desired[-1, 0], axis=-1)
    assert np.allclose([infos[a]["error"] for a in env.possible_agents], err, atol=1e-9)
    assert np.allclose([rewards[a] for a in env.possible_agents], ro.reward[-1, 0], atol=1e-9)


def test_a_collision_terminates_the_collider_and_truncates_the_others(pz):
    # the paper's start has robots 2 and 4 (robot_1, robot_3) 0.49 m apart: under the literal
    # rule of Eq. (16) both collide at the first step, whatever they do
    sc = paper_scenario()
    env = pz.parallel_env(collision_rule="literal", max_steps=50)
    env.reset(options={"starts": sc.initial_positions})
    _, rewards, term, trunc, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert term == {"robot_0": False, "robot_1": True, "robot_2": False, "robot_3": True}
    assert trunc == {a: not term[a] for a in term}
    assert rewards["robot_1"] == -10.0 and infos["robot_1"]["collided"]
    assert infos["robot_1"]["nearest"] < sc.safe_distance
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    # collision_ends_episode=False: the collision is rewarded -10 but nothing terminates
    env = pz.parallel_env(collision_rule="literal", collision_ends_episode=False, max_steps=3)
    env.reset(options={"starts": sc.initial_positions})
    _, rewards, term, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert rewards["robot_1"] == -10.0 and not any(term.values()) and not any(trunc.values())
    assert len(env.agents) == 4


def test_time_limit_truncates_everyone_at_max_steps(pz):
    env = pz.parallel_env(max_steps=5, robot="point")
    env.reset(seed=1)
    for k in range(5):
        _, _, term, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (k == 4)
    assert env.agents == []


def test_render_returns_a_nonempty_rgb_frame(pz):
    env = pz.parallel_env(render_mode="rgb_array", max_steps=10)
    env.reset(seed=0)
    first = env.render()
    env.step({a: np.ones(2) for a in env.agents})
    frame = env.render()
    for f in (first, frame):
        assert f.ndim == 3 and f.shape[2] == 3 and f.dtype == np.uint8 and f.shape[0] > 100
        assert f.std() > 1                                  # not a blank canvas
    assert not np.array_equal(first, frame)                 # the robots moved
    assert pz.parallel_env().render() is None               # no render_mode: nothing drawn


@pytest.mark.parametrize("kwargs, name", [
    ({"robot": "tank"}, "robot"),
    ({"max_steps": 0}, "max_steps"),
    ({"max_steps": 2.5}, "max_steps"),
    ({"render_mode": "human"}, "render_mode"),
    ({"not_a_setting": 1}, "not_a_setting"),
    ({"dt": -0.1}, "dt"),
    ({"max_steps": 10, "episode_steps": 20}, "max_steps"),
])
def test_bad_arguments_raise_valueerror_naming_the_parameter(pz, kwargs, name):
    with pytest.raises(ValueError, match=name):
        pz.parallel_env(**kwargs)


# ---- bad arguments: one table (call, expected exception, message fragment); extend it ---------
def _reset(**kw):
    def call(pz):
        env = pz.parallel_env()
        return env.reset(**kw)
    return call


def _step(bad_action, robot=None):
    """A step in which every robot (or only ``robot``; the others a valid one) gives ``bad_action``."""
    def call(pz):
        env = pz.parallel_env()
        env.reset(seed=0)
        return env.step({a: bad_action if robot in (None, a) else np.zeros(2) for a in env.agents})
    return call


P = np.array(paper_scenario().initial_positions)
BAD = [
    (lambda pz: pz.parallel_env(scenario=42), TypeError, "scenario"),
    (lambda pz: pz.parallel_env(scenario=[[0, 0], [1, 1]]), TypeError, "scenario"),
    (lambda pz: pz.parallel_env(scenario="no/such/file.json"), ValueError, "scenario"),
    (lambda pz: pz.parallel_env(preset="fast"), ValueError, "preset"),
    (lambda pz: pz.parallel_env(preset=None), ValueError, "preset"),
    (lambda pz: pz.parallel_env(robot=["point"]), ValueError, "robot"),
    (lambda pz: pz.parallel_env(a_max="3"), TypeError, "a_max"),
    (lambda pz: pz.parallel_env(max_steps="5"), ValueError, "max_steps"),
    (lambda pz: pz.parallel_env(render_mode=["rgb_array"]), ValueError, "render_mode"),
    (_reset(seed=1.5), TypeError, "seed"),
    (_reset(seed="1"), TypeError, "seed"),
    (_reset(seed=True), TypeError, "seed"),
    (_reset(seed=-1), ValueError, "seed"),
    (_reset(options=[1]), TypeError, "options"),
    (_reset(options={"starts": np.zeros((4, 2))}), ValueError, r"options\['starts'\].*apart"),
    (_reset(options={"starts": P + 1e200}), ValueError, r"options\['starts'\].*within"),
    (_reset(options={"starts": P.astype(str)}), TypeError, r"options\['starts'\].*real"),
    (_reset(options={"starts": P + 1j}), TypeError, r"options\['starts'\].*real"),
    (_reset(options={"starts": P.astype(bool)}), TypeError, r"options\['starts'\].*real"),
    (_reset(options={"starts": [[0, 0], [1, 1], [2]]}), ValueError, r"options\['starts'\]"),
    (_reset(options={"starts": np.zeros((3, 2))}), ValueError, r"options\['starts'\].*shape"),
    (_reset(options={"starts": np.full((4, 2), np.inf)}), ValueError, r"options\['starts'\].*finite"),
    (_reset(options={"headings": ["0", "1", "2", "3"]}), TypeError, r"options\['headings'\]"),
    (_reset(options={"headings": np.full(4, 1e300)}), ValueError, r"options\['headings'\].*within"),
    (_reset(options={"headings": np.zeros(5)}), ValueError, r"options\['headings'\].*shape"),
    (lambda pz: pz.parallel_env(dt=1e-310), ValueError, "dt"),
    (lambda pz: pz.parallel_env(a_max=1e308), ValueError, "a_max"),
    (lambda pz: pz.parallel_env(collision_reward=-1e308), ValueError, "collision_reward"),
    (lambda pz: pz.parallel_env(dt=float("nan")), ValueError, "dt"),
    (lambda pz: pz.parallel_env(dt="0.2"), TypeError, "dt"),
    (lambda pz: pz.parallel_env(dt=0.2 + 0j), TypeError, "dt"),
    (lambda pz: pz.parallel_env(a_max=True), TypeError, "a_max"),
    (lambda pz: pz.parallel_env(substeps=4.0), TypeError, "substeps"),
    (lambda pz: pz.parallel_env(max_steps=True), ValueError, "max_steps"),
    (lambda pz: pz.parallel_env(random_start_prob=float("nan")), ValueError, "random_start_prob"),
    (lambda pz: pz.parallel_env(leaders="0"), TypeError, "leaders"),
    (lambda pz: pz.parallel_env(scenario=b"formation_np/scenarios/v5.json"), TypeError, "scenario"),
    (_reset(seed=float("nan")), TypeError, "seed"),
    (_reset(seed=[1, 2]), TypeError, "seed"),
    (_reset(options={"starts": None}), TypeError, r"options\['starts'\]"),
    (_reset(options={"starts": P[None]}), ValueError, r"options\['starts'\].*shape"),
    (_reset(options={"starts": np.array([[0, 0], [-0.0, -0.0], [3, 3], [-3, 3]])}), ValueError,
     r"options\['starts'\].*apart"),
    (_reset(options={"headings": 0.5}), ValueError, r"options\['headings'\].*shape"),
    (_reset(options={"headings": [1j] * 4}), TypeError, r"options\['headings'\]"),
    (_step(np.full(2, np.inf)), ValueError, r"actions\['robot_0'\]"),
    (_step(np.zeros((1, 2))), ValueError, r"actions\['robot_0'\]"),
    (_step(0.5), ValueError, r"actions\['robot_0'\]"),
    (lambda pz: pz.parallel_env().observation_space(0), ValueError, "agent"),
    (_step(np.array(["0.5", "0.5"])), TypeError, r"actions\['robot_0'\]"),
    (_step(np.array(["abc", "0.5"])), TypeError, r"actions\['robot_0'\]"),
    (_step(np.array([0.5 + 7j, 0.5])), TypeError, r"actions\['robot_0'\]"),
    (_step(np.array([True, False])), TypeError, r"actions\['robot_0'\]"),
    (lambda pz: pz.parallel_env().state(), RuntimeError, "reset"),
    (lambda pz: pz.parallel_env(max_steps=2 ** 70), ValueError, "max_steps"),
    (lambda pz: pz.parallel_env(max_steps=2 ** 70), ValueError, r"max_steps must be an integer in \[1, 100000\]"),
    (lambda pz: pz.parallel_env(episode_steps=0), ValueError, r"episode_steps must be an integer in \[1, 100000\]"),
    (_step(["0", "0"], "robot_1"), TypeError, r"actions\['robot_1'\] must hold real numbers, got dtype <U1"),
    (_step("abc", "robot_1"), ValueError, r"actions\['robot_1'\] must have shape \(2,\)"),
    (_step(["abc", "1"], "robot_1"), TypeError, r"actions\['robot_1'\] must hold real numbers"),
    (_step(np.array([0.5 + 1j, 0.0]), "robot_1"), TypeError, r"actions\['robot_1'\] must hold real numbers, got dtype complex"),
    (_step([True, False], "robot_1"), TypeError, r"actions\['robot_1'\] must hold real numbers, got dtype bool"),
    (_step([np.inf, 0.0], "robot_1"), ValueError, r"actions\['robot_1'\] must be finite"),
    (lambda pz: pz.parallel_env().state(), RuntimeError, r"call reset\(\) before state\(\)"),
]


@pytest.mark.parametrize("call, error, fragment", BAD)
def test_bad_input_raises_an_error_naming_the_parameter(pz, call, error, fragment):
    with pytest.raises(error, match=fragment):
        call(pz)


def test_a_refused_reset_leaves_the_episode_as_it_was(pz):
    env = pz.parallel_env(max_steps=10)
    env.reset(seed=0)
    env.step({a: np.full(2, 0.5) for a in env.agents})
    before = env.world.p.copy()
    with pytest.raises(ValueError):
        env.reset(seed=3, options={"starts": np.zeros((4, 2))})
    assert np.array_equal(env.world.p, before) and len(env.agents) == 4


def test_bad_actions_and_options_raise_valueerror(pz):
    env = pz.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"robot_0": np.zeros(2)})
    with pytest.raises(ValueError, match=r"actions\['robot_2'\]"):
        env.step({a: np.zeros(3 if a == "robot_2" else 2) for a in env.agents})
    with pytest.raises(ValueError, match="robot_0"):
        env.step({a: np.full(2, np.nan) for a in env.agents})
    with pytest.raises(ValueError, match="starts"):
        env.reset(options={"starts": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="agent"):
        env.action_space("robot_9")
    with pytest.raises(TypeError, match="scenario"):
        pz.parallel_env(scenario=42)


@pytest.mark.parametrize("name", ["horizon", "unicycle", "paper", "point"])
def test_presets_build_exactly_their_training_world(pz, name):
    from formation_np.config import PRESETS
    assert pz.parallel_env(preset=name).config == PRESETS[name].env
    env = pz.parallel_env(preset=name, robot="point", max_steps=9, a_max=2.0)
    assert env.config == PRESETS[name].env.replace(robot="point", episode_steps=9, a_max=2.0)


def test_the_default_world_is_the_papers(pz):
    from formation_np.config import EnvConfig, PRESETS
    assert pz.parallel_env().config == PRESETS["unicycle"].env == PRESETS["paper"].env == EnvConfig()


def test_unseeded_copies_draw_different_starts_and_seeded_ones_repeat(pz):
    import copy
    import pickle
    fresh = pz.parallel_env(random_start_prob=1.0)
    copies = [copy.deepcopy(fresh), pickle.loads(pickle.dumps(fresh)), fresh]
    starts = [np.stack(list(c.reset()[0].values())) for c in copies]
    assert not np.array_equal(starts[0], starts[1]) and not np.array_equal(starts[1], starts[2])
    seeded = [np.stack(list(c.reset(seed=5)[0].values())) for c in copies]
    assert all(np.array_equal(seeded[0], x) for x in seeded)
    # an unseeded reset continues the seeded generator
    again = [np.stack(list(c.reset()[0].values())) for c in copies]
    assert all(np.array_equal(again[0], x) for x in again)


def test_a_scenario_changed_after_construction_cannot_reach_the_world(pz):
    sc = paper_scenario()
    env = pz.parallel_env(sc)
    sc.offsets[0] = np.nan                   # the caller's array, changed afterwards
    env.reset(seed=0)
    _, rewards, *_ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(np.isfinite(r) for r in rewards.values())
    with pytest.raises(ValueError, match="scenario: offsets"):
        pz.parallel_env(sc)                  # ... and checked again when it is passed in
    with pytest.raises(ValueError, match="read-only"):
        env.scenario.offsets[0] = 0.0        # the world's own copy cannot be changed in place


def test_supersuit_recipe_gives_independent_copies_and_visible_truncations(pz):
    """The client recipe of the README: SuperSuit's pettingzoo_env_to_vec_env_v1 +
    concat_vec_envs_v1 (cloudpickle clones of the adapter)."""
    ss = pytest.importorskip("supersuit")
    env = pz.parallel_env(preset="horizon", max_steps=4, random_start_prob=1.0)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 3, num_cpus=0,
                                base_class="gymnasium")
    assert vec.num_envs == 12
    obs, _ = vec.reset()                     # unseeded: each clone draws its own start
    worlds = obs.reshape(3, 4, -1)
    assert not np.array_equal(worlds[0], worlds[1]) and not np.array_equal(worlds[1], worlds[2])
    first = vec.reset(seed=0)[0]             # SuperSuit seeds clone i with seed + i
    assert np.array_equal(first, vec.reset(seed=0)[0])
    for k in range(4):
        obs, rew, term, trunc, infos = vec.step(np.zeros((12, 2), np.float32))
        assert not term.any() and trunc.all() == (k == 3)
    assert "terminal_observation" in infos[0]       # SuperSuit resets at once (same step)


def test_scenario_file_is_accepted(pz, tmp_path):
    import json
    path = tmp_path / "line.json"
    path.write_text(json.dumps({"initial_positions": [[-2, 0], [0, 1], [2, 0]],
                                "offsets": [[-1, 0], [0, 0], [1, 0]]}))
    env = pz.parallel_env(str(path), robot="point")
    obs, _ = env.reset(seed=0)
    assert env.agents == ["robot_0", "robot_1", "robot_2"]
    assert obs["robot_0"].shape == env.observation_space("robot_0").shape == (4 + 4 * 2,)


def test_without_pettingzoo_the_import_fails_with_one_line_saying_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)      # None in sys.modules: ImportError
    monkeypatch.delitem(sys.modules, "formation_np.pettingzoo", raising=False)
    monkeypatch.delitem(sys.modules, "formation_np.adapters.pettingzoo", raising=False)
    with pytest.raises(ImportError) as e:
        importlib.import_module("formation_np.pettingzoo")
    msg = str(e.value)
    assert "pip install -e '.[pettingzoo]'" in msg and "\n" not in msg
    assert e.value.__cause__ is None and e.value.__suppress_context__


def test_importing_formation_np_never_imports_pettingzoo():
    # every module of every sub-package but the two optional adapters (formation_np.pettingzoo,
    # formation_np.vector and the code behind them, formation_np.adapters.*)
    code = ("import pkgutil, importlib, sys, formation_np\n"
            "names = [m.name for m in pkgutil.walk_packages(formation_np.__path__, 'formation_np.')]\n"
            "assert 'formation_np.world.env' in names and len(names) > 40, names\n"
            "for name in names:\n"
            "    if name.rpartition('.')[2] not in ('pettingzoo', 'vector', '__main__'):\n"
            "        importlib.import_module(name)\n"
            "bad = [k for k in ('pettingzoo', 'gymnasium') if k in sys.modules]\n"
            "assert not bad, bad\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "MPLBACKEND": "Agg"})
    assert p.returncode == 0, p.stderr[-2000:]
