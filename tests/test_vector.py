"""The Gymnasium vector environment (formation_np.vector): the engine's physics, NEXT_STEP
autoreset exactly as Gymnasium's SyncVectorEnv does it, terminations apart from truncations,
seeding and independent copies, world presets by name, Gymnasium's wrappers, and a
validation table of bad arguments."""
import copy
import importlib
import pickle
import sys

import numpy as np
import pytest

from formation_np.config import PRESETS
from formation_np.world.env import FormationEnv, nearest_distances
from formation_np.world.scenario import paper_scenario


@pytest.fixture(scope="module")
def vec():
    """formation_np.vector, or a skip when gymnasium is not installed."""
    pytest.importorskip("gymnasium")
    return importlib.import_module("formation_np.adapters.vector")


def zeros(env):
    return np.zeros((env.num_envs, 2), np.float32)


def test_spaces_shapes_and_dtypes(vec):
    env = vec.vector_env(3, preset="horizon")
    assert env.num_worlds == 3 and env.n_agents == 4 and env.num_envs == 12
    O = env.world.obs_dim
    assert env.single_observation_space.shape == (O,) and env.observation_space.shape == (12, O)
    assert env.action_space.shape == (12, 2) and env.single_action_space.dtype == np.float32
    assert env.metadata["autoreset_mode"].name == "NEXT_STEP"
    obs, infos = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    obs, rew, term, trunc, infos = env.step(env.action_space.sample())
    assert obs.shape == (12, O) and rew.shape == term.shape == trunc.shape == (12,)
    assert rew.dtype == np.float32 and term.dtype == trunc.dtype == bool
    assert env.observation_space.contains(obs)
    assert infos["state"].shape == (12, 4 * O) and env.single_state_space.contains(infos["state"][0])
    for key in ("nearest", "error", "collided", "state"):
        assert infos["_" + key].all() and len(infos[key]) == 12


def test_the_vector_env_steps_the_engine_exactly(vec):
    """Same seed, same actions: the vector env and a bare FormationEnv of the same world agree
    to float32 rounding, every step, autoresets included (the engine reset by a mask the step
    after an episode ends)."""
    W, T = 5, 7
    env = vec.vector_env(W, preset="unicycle", max_steps=T)
    obs, infos = env.reset(seed=11)
    world = FormationEnv(paper_scenario(), PRESETS["unicycle"].env.replace(episode_steps=T), W)
    rng = np.random.default_rng(11)
    ref = world.reset(rng)
    assert np.array_equal(obs, ref.astype(np.float32).reshape(W * 4, -1))
    act = np.random.default_rng(1).uniform(-1.2, 1.2, (3 * T, W * 4, 2))
    pending = np.zeros(W, bool)
    for k in range(3 * T):
        obs, rew, term, trunc, infos = env.step(act[k])
        r_obs, r_rew, r_term, r_ended, r_info = world.step(act[k].reshape(W, 4, 2))
        if pending.any():
            r_obs = world.reset(rng, mask=pending)
            r_rew[pending] = 0.0
            r_term[pending] = False
            r_ended[pending] = False
        assert np.array_equal(obs, r_obs.astype(np.float32).reshape(W * 4, -1)), k
        assert np.array_equal(rew, r_rew.astype(np.float32).reshape(-1)), k
        assert np.array_equal(term, r_term.reshape(-1))
        assert np.array_equal(trunc, (r_ended[:, None] & ~r_term).reshape(-1))
        err = np.linalg.norm(world.desired() - world.p, axis=-1).reshape(-1)
        assert np.allclose(infos["error"], err, atol=1e-12)
        assert np.allclose(infos["nearest"], nearest_distances(world.p).reshape(-1), atol=1e-12)
        pending = r_ended.copy()


def test_next_step_autoreset_ignores_the_action_and_returns_the_new_start(vec):
    T = 3
    a, b = vec.vector_env(2, preset="horizon", max_steps=T), vec.vector_env(2, preset="horizon", max_steps=T)
    a.reset(seed=5)
    b.reset(seed=5)
    for k in range(T):
        obs_a, rew, term, trunc, _ = a.step(zeros(a) + 0.3)
        b.step(zeros(b) + 0.3)
        assert not term.any()
        assert trunc.all() == (k == T - 1) and (trunc.any() == trunc.all())
    last = obs_a.copy()
    # the step after the end: actions are ignored, reward 0, flags False, a new first observation
    out_a = a.step(zeros(a) + 1.0)
    out_b = b.step(zeros(b) - 1.0)
    for x, y in zip(out_a[:4], out_b[:4]):
        assert np.array_equal(x, y)
    obs, rew, term, trunc, infos = out_a
    assert np.all(rew == 0) and not term.any() and not trunc.any()
    assert not np.array_equal(obs, last)
    assert np.array_equal(a.world.t, np.zeros(2))                  # a new episode, no step taken yet
    assert np.all(obs[:, :2] == 0)                                  # robots start at rest: q = 0
    # the episode then runs its full length again
    for k in range(T):
        _, rew, _, trunc, _ = a.step(zeros(a))
        assert rew.any() and trunc.all() == (k == T - 1)


def test_a_collision_terminates_the_collider_and_truncates_its_world(vec):
    # the paper's start has robots 2 and 4 (indices 1, 3) 0.49 m apart: under the literal rule
    # of Eq. (16) both collide at the first step; world 1 starts elsewhere and runs on
    sc = paper_scenario()
    env = vec.vector_env(2, preset="unicycle", collision_rule="literal", max_steps=50)
    far = sc.initial_positions * 1.5
    env.reset(options={"starts": np.stack([sc.initial_positions, far])})
    _, rew, term, trunc, infos = env.step(zeros(env))
    assert term.tolist() == [False, True, False, True] + [False] * 4
    assert trunc.tolist() == [True, False, True, False] + [False] * 4
    assert rew[1] == rew[3] == -10.0 and infos["collided"][[1, 3]].all()
    # the horizon world: the collision costs -10, nothing ends
    env = vec.vector_env(1, preset="horizon", collision_rule="literal", max_steps=50)
    env.reset(options={"starts": sc.initial_positions[None]})
    _, rew, term, trunc, _ = env.step(zeros(env))
    assert rew[1] == -10.0 and not term.any() and not trunc.any()


def test_seeded_resets_repeat_and_unseeded_copies_draw_apart(vec):
    env = vec.vector_env(4, preset="horizon", random_start_prob=1.0)
    first = env.reset(seed=3)[0]
    assert np.array_equal(first, env.reset(seed=3)[0])
    assert not np.array_equal(first, env.reset(seed=4)[0])
    # copies made before the first reset: each draws its own starts
    fresh = vec.vector_env(4, preset="horizon", random_start_prob=1.0)
    copies = [copy.deepcopy(fresh), pickle.loads(pickle.dumps(fresh)), fresh]
    starts = [c.reset()[0] for c in copies]
    assert not np.array_equal(starts[0], starts[1]) and not np.array_equal(starts[1], starts[2])
    # ... and seeded they repeat
    seeded = [c.reset(seed=9)[0] for c in copies]
    assert all(np.array_equal(seeded[0], s) for s in seeded)
    # an unseeded reset continues the generator of the last seeded one
    other = vec.vector_env(4, preset="horizon", random_start_prob=1.0)
    other.reset(seed=3)
    env.reset(seed=3)
    assert np.array_equal(env.reset()[0], other.reset()[0])
    # a seeded episode repeats step for step, link failures included, in the same environment
    e = vec.vector_env(2, preset="unicycle", link_dropout=0.3, initial_estimate="own", max_steps=4)
    runs = []
    for _ in range(2):
        e.reset(seed=1)
        runs.append([e.step(zeros(e) + 0.5)[0] for _ in range(9)])
    assert all(np.array_equal(x, y) for x, y in zip(*runs))


def test_state_is_each_worlds_joint_observation(vec):
    env = vec.vector_env(2, preset="point")
    obs, infos = env.reset(seed=0)
    obs, *_, infos = env.step(zeros(env) + 0.5)
    state = env.state()
    O = obs.shape[1]
    for k in range(8):
        w = k // 4
        assert np.array_equal(state[k], obs[4 * w:4 * w + 4].reshape(-1))
    assert np.array_equal(infos["state"], state) and state.dtype == np.float32


@pytest.mark.parametrize("name", ["horizon", "unicycle", "paper", "point"])
def test_presets_build_exactly_their_training_world(vec, name):
    env = vec.vector_env(1, preset=name)
    assert env.config == PRESETS[name].env
    changed = vec.vector_env(1, preset=name, robot="point", a_max=2.0, max_steps=7)
    assert changed.config == PRESETS[name].env.replace(robot="point", a_max=2.0, episode_steps=7)


def test_the_default_world_is_horizon(vec):
    assert vec.vector_env(1).config == PRESETS["horizon"].env


def grid_scenario(n: int):
    """n robots on a square grid 1.5 m apart, their targets on one 1.2 m apart (a large formation)."""
    from formation_np.world.scenario import Scenario
    side = int(np.ceil(np.sqrt(n)))
    g = np.array([[i % side, i // side] for i in range(n)], float)
    g -= g.mean(0)
    return Scenario(initial_positions=1.5 * g + [0.3, -0.2], offsets=1.2 * g)


# the spaces are computed from the world's own observation slices: every observation kind and
# k_nearest, a declared width equal to the observations' (a wrong width crashed
# NormalizeObservation and misled a learner sizing its network from the space)
SPACES = [dict(preset="general", k_nearest=k) for k in (1, 3, 5, 8)] + [
    dict(preset="horizon"), dict(preset="general", k_nearest=5, robot="point"),
    dict(preset="horizon", observation="paper"), dict(preset="horizon", scenario=grid_scenario(9))]


@pytest.mark.parametrize("kw", SPACES)
def test_declared_spaces_have_the_observations_width(vec, kw):
    env = vec.vector_env(2, **kw)
    obs, infos = env.reset(seed=0)
    O = env.world.obs_dim
    assert env.single_observation_space.shape == (O,) == obs.shape[1:]
    assert env.observation_space.shape == obs.shape and env.observation_space.contains(obs)
    assert env.single_state_space.shape == infos["state"].shape[1:] == (env.n_agents * O,)
    obs, *_ = env.step(np.zeros((env.num_envs, 2), np.float32))
    assert env.observation_space.contains(obs)


def test_normalize_observation_accepts_other_k_nearest(vec):
    import gymnasium
    env = gymnasium.wrappers.vector.NormalizeObservation(vec.vector_env(2, preset="general", k_nearest=5))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros((env.num_envs, 2), np.float32))
    from formation_np.config import preset
    from formation_np.world.observation import observation_slices
    g = preset("general").env
    width = max(s.stop for s in observation_slices(4, "nearest", g.robot, 5, g.own_state).values())
    assert obs.shape == (env.num_envs, width) and width > 20    # five neighbours' slots, not three


def test_gymnasium_vector_wrappers_accept_it(vec):
    import gymnasium
    env = gymnasium.wrappers.vector.RecordEpisodeStatistics(vec.vector_env(2, max_steps=5))
    env = gymnasium.wrappers.vector.NormalizeObservation(env)       # refuses SAME_STEP envs
    env.reset(seed=0)
    for k in range(5):
        _, _, _, trunc, infos = env.step(np.zeros((8, 2), np.float32))
    assert trunc.all() and infos["_episode"].all()
    assert np.all(infos["episode"]["l"] == 5)


# ---- bad arguments: one table (call, expected exception, message fragment); extend it ---------
def _reset(**kw):
    def call(vec):
        env = vec.vector_env(2, preset="horizon")
        return env.reset(**kw)
    return call


def _step(actions):
    def call(vec):
        env = vec.vector_env(2, preset="horizon")
        env.reset(seed=0)
        return env.step(actions)
    return call


def _make(*args, **kw):
    return lambda vec: vec.vector_env(*args, **kw)


P = np.array(paper_scenario().initial_positions)
BAD = [
    (_make(0), ValueError, "num_envs"),
    (_make(2.5), ValueError, "num_envs"),
    (_make(True), ValueError, "num_envs"),
    (_make(10 ** 9), ValueError, "num_envs"),
    (_make(2, preset="fast"), ValueError, "preset"),
    (_make(2, preset=["horizon"]), ValueError, "preset"),
    (_make(2, robot="tank"), ValueError, "robot"),
    (_make(2, robot=["point"]), ValueError, "robot"),
    (_make(2, scenario=42), TypeError, "scenario"),
    (_make(2, scenario="no/such/file.json"), ValueError, "scenario"),
    (_make(2, max_steps=0), ValueError, "max_steps"),
    (_make(2, max_steps="5"), ValueError, "max_steps"),
    (_make(2, max_steps=5, episode_steps=6), ValueError, "max_steps"),
    (_make(2, a_max="3"), TypeError, "a_max"),
    (_make(2, dt=-0.1), ValueError, "dt"),
    (_make(2, not_a_setting=1), ValueError, "not_a_setting"),
    (_reset(seed=1.5), TypeError, "seed"),
    (_reset(seed="1"), TypeError, "seed"),
    (_reset(seed=True), TypeError, "seed"),
    (_reset(seed=-1), ValueError, "seed"),
    (_reset(options=[1]), TypeError, "options"),
    (_reset(options="starts"), TypeError, "options"),
    (_reset(options={"starts": P}), ValueError, r"options\['starts'\].*shape"),       # (N, 2) for W = 2
    (_reset(options={"starts": np.zeros((2, 4, 2))}), ValueError, r"options\['starts'\].*apart"),
    (_reset(options={"starts": np.stack([P, P + 1e200])}), ValueError, r"options\['starts'\].*within"),
    (_reset(options={"starts": np.stack([P, P + np.nan])}), ValueError, r"options\['starts'\].*finite"),
    (_reset(options={"starts": np.stack([P, P]).astype(str)}), TypeError, r"options\['starts'\]"),
    (_reset(options={"starts": np.stack([P, P]) + 1j}), TypeError, r"options\['starts'\]"),
    (_reset(options={"starts": [[[0, 0]], [[1, 1], [2, 2]]]}), ValueError, r"options\['starts'\]"),
    (_reset(options={"headings": np.zeros((2, 3))}), ValueError, r"options\['headings'\]"),
    (_reset(options={"headings": np.full((2, 4), 1e300)}), ValueError, r"options\['headings'\]"),
    (_step(np.zeros((7, 2))), ValueError, "actions"),
    (_step(np.full((8, 2), np.nan)), ValueError, "actions"),
    (_step(np.full((8, 2), "1")), TypeError, "actions"),
    (_make(-1), ValueError, "num_envs"),
    (_make("4"), ValueError, "num_envs"),
    (_make(None), ValueError, "num_envs"),
    (_make(2 ** 70), ValueError, "num_envs"),
    (_make(2, dt=1e-310), ValueError, "dt"),
    (_make(2, a_max=1e308), ValueError, "a_max"),
    (_make(2, collision_reward=float("-inf")), ValueError, "collision_reward"),
    (_make(2, max_steps=True), ValueError, "max_steps"),
    (_make(2, preset=None), ValueError, "preset"),
    (_make(2, render_mode="human"), ValueError, "render_mode"),
    (_reset(seed=[0]), TypeError, "seed"),
    (_reset(options={"starts": np.stack([P, P])[None]}), ValueError, r"options\['starts'\].*shape"),
    (_reset(options={"starts": np.stack([P, [[0, 0], [0, 0], [5, 5], [6, 6]]])}), ValueError,
     r"options\['starts'\].*world 1"),
    (_reset(options={"headings": np.zeros(8)}), ValueError, r"options\['headings'\].*shape"),
    (_reset(options={"headings": np.full((2, 4), np.nan)}), ValueError, r"options\['headings'\].*finite"),
    (_step(np.full((8, 2), np.inf)), ValueError, "actions"),
    (_step(np.zeros((2, 4, 2))), ValueError, "actions"),
    (_step(np.zeros(16)), ValueError, "actions"),
    (_step(np.zeros((8, 2)) + 1j), TypeError, "actions"),
    (_step(np.zeros((8, 2), bool)), TypeError, "actions"),
    (_step(None), ValueError, "actions"),
    # memory: infos["state"] is W N x N O numbers a step, refused at construction (it died in
    # reset with a MemoryError): 64 worlds of 256 robots, 5000 worlds of 64
    (_make(64, scenario=grid_scenario(256)), ValueError, r"num_envs: 64 worlds of 256 robots .* GiB a step.*bound"),
    (_make(5000, scenario=grid_scenario(64)), ValueError, r"num_envs: 5000 worlds of 64 robots .* GiB a step.*bound"),
]


@pytest.mark.parametrize("call, error, fragment", BAD)
def test_bad_arguments_raise_an_error_naming_the_parameter(vec, call, error, fragment):
    with pytest.raises(error, match=fragment):
        call(vec)


def test_step_before_reset_and_a_changed_scenario_are_refused(vec):
    env = vec.vector_env(1)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(zeros(env))
    sc = paper_scenario()
    sc.offsets[0] = np.nan                 # changed after construction
    with pytest.raises(ValueError, match="scenario: offsets"):
        vec.vector_env(1, scenario=sc)


def test_without_gymnasium_the_import_fails_with_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)
    monkeypatch.delitem(sys.modules, "formation_np.vector", raising=False)
    monkeypatch.delitem(sys.modules, "formation_np.adapters.vector", raising=False)
    with pytest.raises(ImportError) as e:
        importlib.import_module("formation_np.vector")
    assert "pip install -e '.[gymnasium]'" in str(e.value) and "\n" not in str(e.value)
    assert e.value.__cause__ is None and e.value.__suppress_context__


def _readme_block(needle: str) -> str:
    import re
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if needle in b]
    return block


def test_the_readme_training_loop_runs_and_drops_the_autoreset_steps(vec, capsys):
    """The skeleton of README's "Plug in another learner" runs as printed; its `valid` mask is
    False exactly on the autoreset steps (every 61st step of a 60-step episode)."""
    scope = {}
    exec(compile(_readme_block("vector_env(32"), "README.md", "exec"), scope)
    assert capsys.readouterr().out.count("mean error") == 3
    valid = np.array([b[5] for b in scope["batch"]])                 # (128, n) of the last iteration
    steps = 2 * 128 + np.arange(128)                                 # the loop's global step index
    assert np.array_equal(valid.all(1), steps % 61 != 60) and np.array_equal(valid.any(1), valid.all(1))
    assert not any(b[2][~b[5]].any() for b in scope["batch"])       # reward 0 on the autoreset steps


def test_the_readme_random_agent_runs(capsys):
    pytest.importorskip("pettingzoo")
    exec(compile(_readme_block("parallel_env(preset=\"horizon\")              #"), "README.md", "exec"), {})
    assert capsys.readouterr().out.count("episode ") == 3


@pytest.mark.breaks
def test_every_observation_returned_is_the_state_the_worlds_are_in(vec):
    """What reset() and step() return, and what the caller's next action is computed from, is
    the observation of the state each world is in (``world.observe()``): on the NEXT_STEP
    autoreset step, the new episode's first observation (t = 0), not the discarded step's. Worlds
    end at different steps: world 0 starts with a pair inside the safe distance (collides at
    once under the literal rule), the others run to the 4-step limit."""
    sc = paper_scenario()
    env = vec.vector_env(3, preset="unicycle", collision_rule="literal", max_steps=4)
    starts = np.stack([sc.initial_positions] + 2 * [1.5 * sc.initial_positions])
    obs, _ = env.reset(seed=1, options={"starts": starts})
    W, N = env.num_worlds, env.n_agents
    now = lambda: env.world.observe().astype(np.float32).reshape(W * N, -1)
    np.testing.assert_allclose(obs, now(), rtol=0, atol=1e-6)
    rng, restarts, restarting = np.random.default_rng(0), [], np.zeros(W, bool)
    for k in range(12):
        obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, (W * N, 2)).astype(np.float32))
        np.testing.assert_allclose(obs, now(), rtol=0, atol=1e-6, err_msg=f"step {k}")
        assert np.all(env.world.t[restarting] == 0)
        restarts.append(restarting)
        restarting = (term | trunc).reshape(W, N).any(1)          # these start anew at the next step
    restarts = np.array(restarts)
    assert restarts.any(0).all() and (restarts.any(1) & ~restarts.all(1)).any()   # staggered ends
