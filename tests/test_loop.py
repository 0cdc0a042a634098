"""formation_np.training.loop, Algorithm 1: a loop from public names reproduces train() bit for bit;
vector_step counts and restarts the ended episodes; what the loop stores in the replay buffer
(the observation before a reset, terminal only for a collision, clipped actions)."""
import numpy as np
import pytest

from formation_np.config import preset
from formation_np.world.env import FormationEnv
from formation_np.training.loop import LoopState, run, vector_step
from formation_np.learners.maddpg import MADDPG
from formation_np.ml.replay import Batch, ReplayBuffer
from formation_np.world.scenario import paper_scenario
from formation_np.training.harness import train


def _same_learner(a, b):
    arrays_a, arrays_b = a.arrays(), b.arrays()
    assert arrays_a.keys() == arrays_b.keys()
    for k in arrays_a:
        np.testing.assert_array_equal(arrays_a[k], arrays_b[k], err_msg=k)


def test_a_loop_from_public_names_is_train_bit_for_bit():
    """Algorithm 1 written here from public names only (agent.act/update, buf.add/sample,
    env.step/reset, cfg.noise) ends with every array of train()'s learner, bit for bit."""
    cfg = preset("smoke")
    res = train(cfg, seed=3, progress=lambda s: None)
    rng = np.random.default_rng(3)
    env = FormationEnv(paper_scenario(), cfg.env, cfg.n_envs)
    agent = MADDPG(env.N, env.obs_dim, env.act_dim, cfg, rng)
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    obs, steps, episodes = env.reset(rng), 0, 0
    while steps < cfg.total_transitions:
        learning = len(buf) >= max(cfg.warmup, cfg.batch_size)
        if steps < cfg.warmup:
            a = rng.uniform(-1.0, 1.0, (env.B, env.N, env.act_dim))
        else:
            a = agent.act(obs, cfg.noise(steps), rng)
        next_obs, r, term, ended, _ = env.step(a)
        buf.add(obs, a, r, next_obs, term)
        steps += env.B
        episodes += int(ended.sum())
        obs = env.reset(rng, mask=ended) if ended.any() else next_obs
        if learning:
            for _ in range(cfg.updates_per_step):
                agent.update(buf.sample(cfg.batch_size, rng))
    assert agent.updates == res.agent.updates > 0
    assert episodes == len(res.episodes) > 0
    _same_learner(agent, res.agent)


def test_run_is_train_bit_for_bit_and_counts_the_episodes():
    """loop.run, the module's own loop, gives train()'s learner and episode list."""
    cfg = preset("smoke").replace(total_transitions=1_200)
    res = train(cfg, seed=1, progress=lambda s: None)
    rng = np.random.default_rng(1)
    env = FormationEnv(paper_scenario(), cfg.env, cfg.n_envs)
    agent = MADDPG(env.N, env.obs_dim, env.act_dim, cfg, rng)
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    loop = run(agent, env, buf, rng, cfg)
    assert loop.transitions == 1_200 == len(buf)
    assert loop.episodes == len(res.episodes)
    _same_learner(agent, res.agent)


def test_vector_step_returns_the_ended_episodes_and_restarts_them():
    """An environment whose episode ends is counted once, its return reset to zero, and its
    observation restarted; the others carry on from next_obs."""
    cfg = preset("smoke").replace(env={"episode_steps": 2, "random_start_prob": 0.0,
                                      "collision_ends_episode": False})
    rng = np.random.default_rng(0)
    env = FormationEnv(paper_scenario(), cfg.env, cfg.n_envs)
    agent = MADDPG(env.N, env.obs_dim, env.act_dim, cfg, rng)
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    loop = LoopState.start(env, rng)
    start = loop.obs.copy()
    assert vector_step(agent, env, buf, rng, cfg, loop) == []
    assert np.all(loop.ep_ret != 0) and not np.allclose(loop.obs, start)
    rows = vector_step(agent, env, buf, rng, cfg, loop)
    assert [r["episode"] for r in rows] == list(range(1, env.B + 1))
    assert all(r["transitions"] == 2 * env.B for r in rows)     # (collided: test_logged_collisions_*)
    assert np.all(loop.ep_ret == 0) and loop.episodes == env.B and len(loop.recent) == env.B
    np.testing.assert_array_equal(loop.obs, start)       # the scenario's start, no random starts
    assert np.all(env.t == 0)


# ---- what the loop stores: the transitions train() hands to the replay buffer --------------
A = 2


def perturb(net, rng, scale=0.3):
    """Move every parameter of a (stacked) network by O(scale), in place."""
    net.params += scale * rng.standard_normal(net.params.shape)


@pytest.fixture(scope="module")
def recorded_training():
    """A 120-transition training run of 4 environments in which some episodes end by a collision
    of some of the robots and the others by the 3-step time limit; records every env.step of the
    training environment and every transition handed to the replay buffer."""
    mp = pytest.MonkeyPatch()
    steps, adds = [], []
    env_step, buf_add = FormationEnv.step, ReplayBuffer.add

    def step(self, action, rng=None):
        out = env_step(self, action, rng)
        if self.B == 4:                                  # the training environments (rollouts: B = 1)
            steps.append((np.array(action, copy=True),) + tuple(np.array(x, copy=True) for x in out[:4]))
        return out

    def add(self, *fields):
        adds.append(tuple(np.array(x, copy=True) for x in fields))
        return buf_add(self, *fields)

    mp.setattr(FormationEnv, "step", step)
    mp.setattr(ReplayBuffer, "add", add)
    # robots 2 and 4 of the paper's start are 0.49 m apart: under a 0.5 m contact radius they
    # collide at once while the other two do not; random starts keep >= 0.8 m and run to the limit
    cfg = preset("smoke").replace(
        total_transitions=120, warmup=40, n_envs=4, batch_size=8, hidden=(8, 8), eval_every=10**6,
        eval_random_starts=0, noise_start=2.0, noise_end=2.0, dtype="float64",
        env=dict(episode_steps=3, collision_rule="radius", collision_radius=0.5, random_start_prob=0.5))
    try:
        res = train(cfg, seed=3, progress=lambda s: None)
    finally:
        mp.undo()
    return cfg, res, steps, adds


@pytest.mark.breaks
def test_train_stores_what_the_env_returned(recorded_training):
    """Each stored transition is (obs, the action taken, r, s', terminal) of one env step, with
    s' the observation *before* a reset; the first step's obs is the reset's."""
    cfg, res, steps, adds = recorded_training
    assert len(adds) == len(steps) == cfg.total_transitions // cfg.n_envs
    for k, ((action, next_obs, r, term, ended), (o, a, rr, no, d)) in enumerate(zip(steps, adds)):
        np.testing.assert_array_equal(a, action)
        np.testing.assert_array_equal(rr, r)
        np.testing.assert_array_equal(no, next_obs)
        np.testing.assert_array_equal(d, term.astype(float))
        if k + 1 < len(adds):
            keep = ~ended                                 # environments that did not restart
            np.testing.assert_array_equal(adds[k + 1][0][keep], next_obs[keep])


@pytest.mark.breaks
def test_time_limit_is_not_terminal_and_collision_is(recorded_training):
    """Catches: the replay never stores done, the time limit stored as terminal, done for the
    whole team when one robot collides."""
    cfg, res, steps, adds = recorded_training
    done = np.concatenate([d for *_, d in adds])
    term = np.concatenate([s[3] for s in steps])
    ended = np.concatenate([s[4] for s in steps])
    rew = np.concatenate([s[2] for s in steps])
    time_limit = ended & ~term.any(1)
    some = term.any(1) & ~term.all(1)
    assert time_limit.sum() >= 5 and some.sum() >= 5            # both kinds of ending happened
    np.testing.assert_array_equal(done[time_limit], 0.0)
    np.testing.assert_array_equal(done[some], term[some])       # the colliding robots only
    np.testing.assert_array_equal(rew[term], cfg.env.collision_reward)
    assert {row["collided"] for row in res.episodes} == {True, False}


@pytest.mark.breaks
def test_time_limit_bootstraps_and_collision_does_not(recorded_training):
    """Through the env and the train loop: on the transitions train() stored, the critic target
    of a time-limit ending depends on Q' (it bootstraps), a colliding robot's does not and is
    the absorbing value c r / (1 - gamma)."""
    cfg, res, steps, adds = recorded_training
    b = Batch(*(np.concatenate(f) for f in zip(*adds)))
    ended = np.concatenate([s[4] for s in steps])
    ag = MADDPG(b.done.shape[1], b.obs.shape[2], A, cfg.replace(gamma=0.9), np.random.default_rng(0))
    y = ag.critic_target(b.next_obs, b.rew, b.done)[..., 0].T       # (S, N)
    perturb(ag.targets["critics"], np.random.default_rng(1), 1.0)
    moved = np.abs(ag.critic_target(b.next_obs, b.rew, b.done)[..., 0].T - y)
    term = b.done == 1
    time_limit = ended & ~term.any(1)
    assert moved[time_limit].min() > 1e-6
    assert moved[term].max() == 0.0
    c = ag.config.reward_scale
    np.testing.assert_allclose(y[term], c * cfg.env.collision_reward / (1 - 0.9), rtol=1e-12)


@pytest.mark.breaks
def test_train_stores_clipped_actions(recorded_training):
    """Uniform warm-up actions and noisy (std 2) actor actions both lie in the action box, and
    the noisy ones reach its edges. Catches: exploration actions left unclipped, warm-up actions
    from a wider box."""
    cfg, res, steps, adds = recorded_training
    acts = np.stack([a for _, a, *_ in adds])                  # (steps, B, N, A)
    warm = cfg.warmup // cfg.n_envs
    assert np.abs(acts).max() <= 1.0
    assert np.abs(acts[:warm]).max() > 0.9 and np.mean(np.abs(acts[:warm]) == 1.0) == 0.0
    assert np.mean(np.abs(acts[warm:]) == 1.0) > 0.3


# ---- when the loop starts to learn ------------------------------------------------------------
class _CountingLearner:
    """A duck-typed learner (loop.py's act, update, set_progress): zero actions, and a count of the
    updates and of the acting calls of each vector step."""

    def __init__(self, act_dim):
        self.act_dim, self.updates, self.acts, self.batch_sizes = act_dim, 0, 0, set()

    def act(self, obs, noise, rng):
        self.acts += 1
        return np.zeros(obs.shape[:2] + (self.act_dim,))

    def update(self, batch):
        self.updates += 1
        self.batch_sizes.add(batch.obs.shape[0])
        return {}

    def set_progress(self, fraction):
        pass


class ObservationRecorder:
    """A learner that acts 0 and records, at every act(), the observation it was handed and the
    observation of the state the environments are in (``env.observe()``) at that moment."""

    def __init__(self, env):
        self.env, self.seen = env, []

    def act(self, obs, noise, rng):
        self.seen.append((np.array(obs, copy=True), self.env.observe(), self.env.t.copy()))
        return np.zeros((self.env.B, self.env.N, self.env.act_dim))

    def update(self, batch):
        return {}

    def set_progress(self, fraction):
        pass


@pytest.mark.breaks
@pytest.mark.parametrize("warmup, batch_size", [(48, 16), (44, 16), (0, 20), (16, 40)])
def test_the_first_update_is_in_the_first_step_that_starts_with_the_warm_up_stored(warmup, batch_size):
    """loop.vector_step's rule: a vector step takes its ``updates_per_step`` updates iff the
    replay held at least max(warmup, batch_size) transitions when the step began, so in a fresh
    run (B environments) the first update is in vector step ceil(max(warmup, batch_size) / B) + 1
    (with warmup >= batch_size: the first step that acts with the learner). Catches: the first
    update a vector step late (or early)."""
    cfg = preset("smoke").replace(warmup=warmup, batch_size=batch_size, n_envs=8, updates_per_step=3)
    rng = np.random.default_rng(0)
    env = FormationEnv(paper_scenario(), cfg.env, cfg.n_envs)
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    learner, loop = _CountingLearner(env.act_dim), LoopState.start(env, rng)
    threshold = max(warmup, batch_size)
    first = -(-threshold // env.B) + 1                                # 1-based vector step
    for k in range(1, first + 3):
        held, before, acts = len(buf), learner.updates, learner.acts
        vector_step(learner, env, buf, rng, cfg, loop)
        assert learner.updates - before == (cfg.updates_per_step if k >= first else 0), (k, held)
        assert (held >= threshold) == (k >= first)
        assert learner.acts - acts == (1 if (k - 1) * env.B >= warmup else 0)   # warm-up: uniform
    assert learner.batch_sizes == {batch_size}


@pytest.mark.breaks
def test_after_a_resume_without_the_replay_updates_wait_for_the_refill():
    """A resumed loop past its warm-up with an empty replay (a checkpoint saved without it) acts
    with the learner at once and updates from the first step that starts with max(warmup,
    batch_size) transitions stored."""
    cfg = preset("smoke").replace(warmup=24, batch_size=16, n_envs=8, updates_per_step=2)
    rng = np.random.default_rng(1)
    env = FormationEnv(paper_scenario(), cfg.env, cfg.n_envs)
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    learner, loop = _CountingLearner(env.act_dim), LoopState.start(env, rng)
    loop.transitions = 1_000
    counts = []
    for _ in range(5):
        before = learner.updates
        vector_step(learner, env, buf, rng, cfg, loop)
        counts.append(learner.updates - before)
    assert learner.acts == 5 and counts == [0, 0, 0, 2, 2]          # 0, 8, 16 stored: wait; 24: go


@pytest.mark.breaks
def test_after_a_restart_the_next_action_sees_the_new_episodes_first_observation():
    """Every action of the loop is computed from the observation of the state the environments
    are in: after a restart, the new episode's first observation (t = 0), not the old episode's
    last one. 3-step episodes, restarts at every third step, random and paper starts."""
    cfg = preset("smoke").replace(warmup=0, env={"episode_steps": 3, "random_start_prob": 0.5})
    rng = np.random.default_rng(0)
    env = FormationEnv(paper_scenario(), cfg.env, cfg.n_envs)
    agent = ObservationRecorder(env)
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    loop = LoopState.start(env, rng)
    for _ in range(10):
        vector_step(agent, env, buf, rng, cfg, loop)
    assert len(agent.seen) == 10 and loop.episodes >= 3 * env.B
    for k, (obs, now, t) in enumerate(agent.seen):
        np.testing.assert_allclose(obs, now, rtol=0, atol=1e-12, err_msg=f"vector step {k}")
    assert sum((t == 0).all() for _, _, t in agent.seen[1:]) == 3     # steps 3, 6, 9: restarted


# ---- what the logs say: every collision the world reported, whatever the preset does with it --
@pytest.mark.parametrize("ends", [False, True])
def test_logged_collisions_are_the_worlds_whether_or_not_they_end_the_episode(ends, monkeypatch):
    """An episode is logged as collided iff the world's info["collided"] flagged a robot of its
    environment at some step of it. With ``collision_ends_episode=False`` (the ``horizon``
    preset) the terminal flags stay zero: a log read from them said no episode ever collided.
    Robots 2 and 4 of the paper's start are 0.49 m apart: under a 0.5 m contact radius they
    collide at once; 5-step episodes from paper and random starts."""
    steps = []
    env_step = FormationEnv.step

    def step(self, action, rng=None):
        out = env_step(self, action, rng)
        if self.B == 4:                                  # the training environments (rollouts: B = 1)
            steps.append((out[4]["collided"].any(1).copy(), out[3].copy()))
        return out

    monkeypatch.setattr(FormationEnv, "step", step)
    cfg = preset("smoke").replace(
        total_transitions=200, warmup=200, n_envs=4, batch_size=8, hidden=(8, 8), eval_every=10**6,
        eval_random_starts=0, env=dict(episode_steps=5, collision_rule="radius", collision_radius=0.5,
                                       random_start_prob=0.5, collision_ends_episode=ends))
    res = train(cfg, seed=3, progress=lambda s: None)
    expected, running = [], np.zeros(4, bool)
    for collided, ended in steps:
        running |= collided
        expected += [bool(running[b]) for b in np.flatnonzero(ended)]
        running[ended] = False
    assert [row["collided"] for row in res.episodes] == expected
    assert 0 < sum(expected) < len(expected)             # both kinds of episode happened
    if not ends:       # the world flagged collisions before the episodes' last steps
        last = [bool(c[b]) for c, e in steps for b in np.flatnonzero(e)]
        assert sum(last) < sum(expected)
