"""Parts that plug in: a reward, a robot model and a controller added by name, exactly as the
README and chapter 10 show, reach the world, its configuration and the evaluation."""
import numpy as np
import pytest

from formation_np.evaluation.baselines import CONTROLLERS
from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv, observation_slices
from formation_np.evaluation.rollouts import metrics, rollout
from formation_np.world.rewards import REWARDS
from formation_np.world.robots import ROBOTS, PointRobot
from formation_np.world.scenario import paper_scenario


@pytest.fixture
def registries():
    saved = {id(t): dict(t) for t in (REWARDS, ROBOTS, CONTROLLERS)}
    yield
    for t in (REWARDS, ROBOTS, CONTROLLERS):
        t.clear()
        t.update(saved[id(t)])


def test_a_reward_added_by_name_is_what_step_pays(registries):
    """The README's reward: Eq. (16) plus an effort cost; collisions still pay collision_reward."""
    def effort(env, action, q_old, error):          # Eq. (16) plus an effort cost
        return -error - 0.5 * (action * action).sum(-1)

    REWARDS["effort"] = effort
    cfg = EnvConfig(robot="point", reward="effort", random_headings=False)
    env = FormationEnv(config=cfg, n_envs=2)
    env.reset(np.random.default_rng(0), random_prob=0.0)
    a = np.full((2, 4, 2), 0.5)
    _, r, _, _, info = env.step(a)
    e = np.abs(env.desired() - env.p).sum(-1)
    want = np.where(info["collided"], cfg.collision_reward, -e - 0.5 * 0.5)
    np.testing.assert_allclose(r, want, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="reward must be one of"):
        EnvConfig(reward="no_such_reward")


def test_a_robot_model_added_by_name_drives_the_world(registries):
    """A point robot at half the acceleration: its own observation (no vel, no heading) and
    its own motion, through the same step()."""
    class SlowPoint(PointRobot):
        def step(self, p, q, axle, theta, accel, config, v_max):
            return super().step(p, q, axle, theta, 0.5 * accel, config, v_max)

    ROBOTS["slow"] = SlowPoint()
    slow, fast = (FormationEnv(config=EnvConfig(robot=name, random_headings=False))
                  for name in ("slow", "point"))
    assert slow.obs_dim == fast.obs_dim == max(s.stop for s in observation_slices(4, "all", "slow").values())
    for env in (slow, fast):
        env.reset(np.random.default_rng(0), random_prob=0.0)
        env.step(np.full((1, 4, 2), 0.4))
    np.testing.assert_allclose(slow.q, 0.5 * fast.q, rtol=1e-12)


def test_a_robot_model_declares_its_own_observation_entry(registries):
    """A point robot that also observes its speed |v_i|, declared as one robots.Entry: the
    layout, the world's observation (neighbours and local) and the vector adapter's space all
    read it from the declaration, nothing else is edited."""
    from formation_np.world.robots import Entry

    class SpeedPoint(PointRobot):
        observation = (Entry("speed", 1, "m/s", "|v_i|", lambda world, idx, frame:
                             np.linalg.norm(world.vel[idx], axis=-1, keepdims=True), high=3.0),)

    ROBOTS["speedy"] = SpeedPoint()
    for kind in ("all", "nearest"):
        cfg = EnvConfig(robot="speedy", observation=kind, random_headings=False)
        env = FormationEnv(config=cfg, n_envs=2)
        plain = FormationEnv(config=cfg.replace(robot="point"), n_envs=2)
        sl = env.obs_slices()
        assert sl["speed"] == slice(plain.obs_dim, plain.obs_dim + 1) == slice(env.obs_dim - 1, env.obs_dim)
        assert sl == observation_slices(4, kind, "speedy")
        rng = np.random.default_rng(0)
        for e in (env, plain):
            e.reset(np.random.default_rng(1), random_prob=1.0)
        a = rng.uniform(-1, 1, (2, 4, 2))
        obs, *_ = env.step(a)
        obs_plain, *_ = plain.step(a)
        np.testing.assert_array_equal(obs[..., sl["speed"]][..., 0], np.linalg.norm(env.vel, axis=-1))
        assert np.all(obs[..., sl["speed"]] > 0)                       # the robots move
        np.testing.assert_array_equal(obs[..., :plain.obs_dim], obs_plain)   # the rest as before
    pytest.importorskip("gymnasium")
    from formation_np.vector import vector_env
    envs = vector_env(2, preset="horizon", robot="speedy")
    assert envs.single_observation_space.high[-1] == 3.0
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (8, envs.world.obs_dim)


def test_a_controller_added_by_name_runs_through_the_evaluation(registries):
    """Chapter 10's controller: the PD law alone (no repulsion), registered, built by name and
    rolled out; it reaches the formation from the paper's start with the point robot."""
    def pd_only(config, kp=1.0, kd=1.6):             # a_i = kp e_i - kd q_i, in units of a_max
        def policy(obs):
            sl = observation_slices(obs.shape[1], "all", config.robot)
            a = kp * obs[..., sl["error"]] - kd * obs[..., sl["q"]]
            return np.clip(a / config.a_max, -1.0, 1.0)
        return policy

    CONTROLLERS["pd_only"] = pd_only
    cfg = EnvConfig(robot="point", random_headings=False, collision_ends_episode=False)
    m = metrics(rollout(CONTROLLERS["pd_only"](cfg), paper_scenario(), cfg, 200))
    assert m["final_error_max"] < 0.05
    assert "pd_only" in CONTROLLERS and "orca" in CONTROLLERS


def test_the_readme_block_runs_as_written(registries):
    """The README's plug-in block, executed as it stands: its reward and its controller are
    then in the registries and work together (the point robot reaches the formation)."""
    from pathlib import Path
    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    section = text.split("## Plug in a reward, a robot model or a controller", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) <= 20
    exec(compile(code, "README.md", "exec"), {})
    cfg = EnvConfig(robot="point", reward="effort", random_headings=False, collision_ends_episode=False)
    ro = rollout(CONTROLLERS["pd_only"](cfg), paper_scenario(), cfg, 200)
    assert metrics(ro)["final_error_max"] < 0.05
    np.testing.assert_allclose(ro.reward[-1], -np.abs(ro.desired[-1] - ro.p[-1]).sum(-1)
                               - 0.5 * (ro.action[-1] ** 2).sum(-1), atol=1e-12)
