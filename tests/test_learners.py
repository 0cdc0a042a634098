"""formation_np.learners: a learner written outside the package, registered by name, trains
through the package's one loop and harness (evaluations, logs, best checkpoint, resume) and
loads back through the evaluation, with no file of the package changed; the registry's
refusals; the built-in learners meet the contract."""
import csv

import numpy as np
import pytest

from formation_np import learners
from formation_np.config import TrainConfig, preset
from formation_np.world.env import FormationEnv
from formation_np.evaluation.rollouts import load_policy
from formation_np.learners import Evaluation, Learner, LearnerSpec, Replay, World
from formation_np.ml.replay import ReplayBuffer
from formation_np.training.harness import train


class RewardWeightedLinear:
    """A toy learner: one linear policy a = tanh(W [o, 1]) for every robot, fitted by
    reward-weighted regression (each replayed action pulled toward in proportion to
    exp((r - mean r) / std r) of its robot's reward). Its weights live in one (1, P) block
    named "actors.params", the layout of an MLP stack of one (O -> A), so the package's
    checkpoints read it."""

    def __init__(self, obs_dim, act_dim, cfg, rng):
        self.O, self.A, self.config, self.updates = obs_dim, act_dim, cfg, 0
        self.params = 0.01 * rng.standard_normal((1, obs_dim * act_dim + act_dim))
        self.lr = cfg.actor_lr

    def _w(self):
        W = self.params[0, :self.O * self.A].reshape(self.O, self.A)
        return W, self.params[0, self.O * self.A:]

    def policy(self, obs):
        W, b = self._w()
        return np.tanh(obs @ W + b)

    def act(self, obs, noise, rng):
        a = self.policy(obs)
        return np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0)

    def set_progress(self, fraction):
        self.lr = self.config.actor_lr * (1.0 - 0.5 * min(1.0, fraction))

    def update(self, batch):
        o, a, r = batch.obs.reshape(-1, self.O), batch.act.reshape(-1, self.A), batch.rew.reshape(-1)
        w = np.exp(np.clip((r - r.mean()) / (r.std() + 1e-8), -5, 5))[:, None]
        pred = self.policy(o)
        g = w * (pred - a) * (1 - pred ** 2) / len(o)
        self.params[0, :self.O * self.A] -= self.lr * (o.T @ g).reshape(-1)
        self.params[0, self.O * self.A:] -= self.lr * g.sum(0)
        self.updates += 1
        return {"critic": float((w * (pred - a) ** 2).mean())}

    def arrays(self):
        return {"actors.params": self.params, "updates": np.array(self.updates)}

    def load_arrays(self, arrays, policy_only=False):
        self.params[...] = arrays["actors.params"]
        if not policy_only:
            self.updates = int(arrays["updates"])


def _evaluate(agent, scenario, cfg):
    """The mean reward of one 20-step noise-free rollout from the scenario's start."""
    env = FormationEnv(scenario, cfg.env, 1)
    obs, total = env.reset(np.random.default_rng(0), random_prob=0.0), 0.0
    for _ in range(20):
        obs, r, *_ = env.step(agent.policy(obs))
        total += float(r.mean())
    return {"return": total, "paper_strict": 0.0}


TOY = LearnerSpec(
    name="toy", unit="transitions",
    world=lambda cfg, scenario, seed: FormationEnv(scenario, cfg.env, cfg.n_envs),
    learner=lambda env, cfg, rng: RewardWeightedLinear(env.obs_dim, env.act_dim, cfg, rng),
    replay=lambda env, cfg: ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim),
    check_bounds=lambda cfg, scenario: None,
    evaluation=lambda cfg, scenario: Evaluation(
        columns=["return", "paper_strict"], run=lambda agent: _evaluate(agent, scenario, cfg),
        score=lambda ev: (ev["return"],), success=lambda ev: False,
        describe=lambda ev: f"return {ev['return']:.2f}"),
    meta=lambda env, extra: {"n_agents": env.N, "obs_dim": env.obs_dim, **extra},
    size_keys=("n_agents", "obs_dim"),
    network_sizes=lambda cfg, meta, act_dim: {"actors": ((meta["obs_dim"], act_dim), 1)},
    from_meta=lambda cfg, meta, rng: RewardWeightedLinear(meta["obs_dim"], 2, cfg, rng))


@pytest.fixture
def toy():
    learners.register("toy", TOY)
    try:
        yield preset("smoke").replace(learner="toy", total_transitions=480, warmup=96, n_envs=8,
                                      batch_size=32, eval_every=160, buffer_size=2000)
    finally:
        del learners.REGISTRY["toy"]


def test_a_learner_registered_from_outside_trains_through_the_loop(toy, tmp_path):
    cfg = toy
    res = train(cfg, seed=0, out_dir=tmp_path, progress=lambda s: None)
    # the loop's rule: updates from the first step that begins with max(warmup, batch) stored
    steps = cfg.total_transitions // cfg.n_envs
    assert res.agent.updates == (steps - cfg.warmup // cfg.n_envs) * cfg.updates_per_step
    assert res.episodes and len(res.evals) == 3
    with open(tmp_path / "evals.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:2] == ["return", "paper_strict"] and float(rows[-1]["transitions"]) == 480
    for name in ("best.npz", "final.npz", "resume.npz"):
        assert (tmp_path / name).is_file()
    policy, loaded_cfg, meta = load_policy(tmp_path / "final.npz")
    obs = np.random.default_rng(1).standard_normal((2, 4, meta["obs_dim"]))
    np.testing.assert_array_equal(policy(obs), res.agent.policy(obs))
    assert loaded_cfg.learner == "toy"
    # its schedule was driven by the loop: the rate fell to half at the budget's end
    assert res.agent.lr == pytest.approx(0.5 * cfg.actor_lr)
    # and it resumes as the built-in learners do: a larger budget continues from resume.npz
    more = train(cfg.replace(total_transitions=640), seed=0, out_dir=tmp_path, resume=True,
                 progress=lambda s: None)
    assert more.agent.updates == res.agent.updates + (640 - 480) // cfg.n_envs * cfg.updates_per_step


def test_the_registry_refuses_unknown_names_and_non_specs():
    with pytest.raises(ValueError, match="learner must be one of"):
        TrainConfig(learner="nope")
    with pytest.raises(ValueError, match="learner must be one of"):
        learners.get("nope")
    with pytest.raises(TypeError, match="LearnerSpec"):
        learners.register("bad", object())
    assert "bad" not in learners.REGISTRY


def test_a_learners_own_settings_are_checked_at_construction(toy):
    def needs_float64(cfg):
        if cfg.dtype != "float64":
            raise ValueError("learner 'toy' needs dtype = 'float64'")
    learners.register("toy", TOY, check_config=needs_float64)
    with pytest.raises(ValueError, match="float64"):
        toy.replace(learner="toy")
    assert toy.replace(dtype="float64").dtype == "float64"


@pytest.mark.parametrize("name", ["per_agent", "shared"])
def test_the_built_in_learners_meet_the_contract(name):
    """Each built-in spec's world, replay and learner are what formation_np.learners' protocols
    name, and the world's action shape and rows per step agree with one step of it."""
    cfg = preset("smoke") if name == "per_agent" else preset("general").replace(n_envs=6, hidden=(8, 8))
    spec = learners.get(name)
    rng = np.random.default_rng(0)
    from formation_np.world.scenario import paper_scenario
    world = spec.world(cfg.replace(processes=1), paper_scenario(), 0)
    agent = spec.learner(world, cfg.replace(processes=1), rng)
    buf = spec.replay(world, cfg.replace(buffer_size=2000, batch_size=32))
    assert isinstance(world, World) and isinstance(buf, Replay) and isinstance(agent, Learner)
    obs = world.reset(rng)
    a = agent.act(obs, 0.1, rng)
    assert a.shape == world.action_shape
    o2, r, d, ended, info = world.step(a, rng)
    assert info["collided"].shape == r.shape and ended.shape == (world.B,)
    buf.store(obs, a, r, o2, d, info)
    assert len(buf) == world.rows_per_step and world.robot_mean(r).shape == (world.B,)
