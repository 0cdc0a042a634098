"""Task randomisation (formation_np.world.tasks) and the shared learner's training (formation_np.train
with its parts of formation_np.learners.shared)."""
import csv

import numpy as np
import pytest

from formation_np.training import harness as train_mod
from formation_np.config import SHAPES, TaskConfig, preset
from formation_np.world.env import nearest_distances
from formation_np.world.tasks import (TaskWorld, draw_start, random_offsets, random_task,
                                      shape_points)
from formation_np.training.harness import train
from formation_np.learners.shared import evaluate_shared, validation_tasks


@pytest.mark.parametrize("kind", SHAPES)
@pytest.mark.parametrize("n", [3, 5, 8])
def test_random_formations_are_centred_and_spaced(kind, n):
    rng = np.random.default_rng(n)
    tasks = TaskConfig(shapes=kind)
    for _ in range(5):
        f, got = random_offsets(rng, n, tasks)
        assert got == kind and f.shape == (n, 2)
        np.testing.assert_allclose(f.mean(0), 0.0, atol=1e-9)
        spacing = nearest_distances(f[None]).min()
        assert 0.9 - 1e-9 <= spacing <= 3.0 + 1e-9                    # TaskConfig.spacing, cm -> m


def test_shape_points_refuses_an_unknown_kind():
    with pytest.raises(ValueError, match="unknown formation kind"):
        shape_points("star", 4, np.random.default_rng(0))


def test_task_config_validates_its_fields():
    for bad in ({"n_min": 1}, {"n_min": 5, "n_max": 4}, {"shapes": "square"}, {"spacing": (50, 100)},
                {"moving_prob": 1.5}, {"link_dropout": 1.0}, {"speed_max": -0.1}):
        with pytest.raises((ValueError, TypeError)):
            TaskConfig(**bad)


def test_random_tasks_and_starts_are_valid_and_repeat_by_seed():
    tasks = TaskConfig(moving_prob=1.0)
    env_cfg = preset("general").env
    draws = []
    for _ in range(2):
        rng = np.random.default_rng(7)
        sc = random_task(rng, 6, tasks)
        p, th = draw_start(rng, sc, env_cfg, tasks.replace(hard_start_prob=0.5))
        draws.append((sc.offsets, sc.reference_velocity, p, th))
    for a, b in zip(*draws):
        np.testing.assert_array_equal(a, b)
    sc = random_task(np.random.default_rng(1), 6, tasks)
    assert np.hypot(*sc.reference_velocity[:2]) <= tasks.speed_max + 1e-12
    assert abs(sc.reference_velocity[2]) <= tasks.turn_max + 1e-12
    rng = np.random.default_rng(3)
    for _ in range(20):
        p, _ = draw_start(rng, sc, env_cfg, tasks.replace(hard_start_prob=1.0))
        assert nearest_distances(p[None]).min() >= 0.45 - 1e-9          # a start, not a collision


def test_task_world_steps_every_n_and_stores_robot_rows():
    cfg = preset("general")
    world = TaskWorld(cfg.env, cfg.tasks, 12)
    assert sorted({g.env.N for g in world.groups}) == [3, 4, 5, 6, 7, 8]
    rng = np.random.default_rng(0)
    obs = world.reset(rng)
    assert obs.shape == (world.n_robots, world.obs_dim) and world.n_robots == 2 * sum(range(3, 9))
    o2, r, term, ended, info = world.step(np.zeros((world.n_robots, 2)), rng)
    assert o2.shape == obs.shape and r.shape == (world.n_robots,) and ended.shape == (world.n_envs,)
    assert len(info["transitions"]) == len(world.groups)
    with pytest.raises(ValueError, match="actions must have shape"):
        world.step(np.zeros((world.n_robots + 1, 2)), rng)


def test_task_world_draws_lossy_episodes_and_noise():
    cfg = preset("general")
    world = TaskWorld(cfg.env, cfg.tasks.replace(lossy_fraction=1.0, noise_prob=1.0), 6)
    world.reset(np.random.default_rng(0))
    for g in world.groups:
        assert g.env.own_estimates.all() and np.all(g.env.link_dropout == 0.3) and np.all(g.env.switch_every == 5)
        assert np.all(g.sense_std > 0) and np.all(g.act_std > 0)
    calm = TaskWorld(cfg.env, cfg.tasks.replace(lossy_fraction=0.0, noise_prob=0.0), 6)
    calm.reset(np.random.default_rng(0))
    assert not any(g.env.own_estimates.any() or g.sense_std.any() for g in calm.groups)


def test_validation_set_is_fixed_and_covers_every_n():
    cfg = preset("general")
    a, b = validation_tasks(cfg.tasks, cfg.env, 2), validation_tasks(cfg.tasks, cfg.env, 2)
    assert sorted({sc.n_agents for sc, *_ in a}) == list(range(3, 9))
    assert any(moving for *_, moving in a) and not all(moving for *_, moving in a)
    for (s1, p1, *_), (s2, p2, *_) in zip(a, b):
        np.testing.assert_array_equal(s1.offsets, s2.offsets)
        np.testing.assert_array_equal(p1, p2)
    ev = evaluate_shared(lambda o: np.zeros(o.shape[:-1] + (2,)), cfg.replace(env={"dt": 2.0}), a[:3])
    assert ev["val_success"] == 0.0 and 0.0 <= ev["paper_strict"] <= 1.0


def test_shared_smoke_training_writes_its_files(tmp_path):
    cfg = preset("general").replace(total_transitions=6000, warmup=1500, batch_size=64, hidden=(8, 8),
                                    eval_every=3000, eval_random_starts=1, n_envs=6, buffer_size=20_000)
    res = train(cfg, seed=0, out_dir=tmp_path, progress=lambda s: None)
    assert (tmp_path / "best.npz").is_file() and (tmp_path / "final.npz").is_file()
    with open(tmp_path / "evals.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(res.evals) == 2 and float(rows[-1]["transitions"]) >= 6000
    assert res.agent.updates > 0 and res.episodes
    again = train(cfg, seed=0, progress=lambda s: None)
    for k, v in res.agent.arrays().items():                              # the same seed, the same weights
        np.testing.assert_array_equal(v, again.agent.arrays()[k], err_msg=k)


def test_train_cli_refuses_a_scenario_for_the_shared_learner(tmp_path, capsys):
    """The shared learner draws its own tasks: --scenario is refused in one line, before any
    work (--resume applies to it as to the per-agent learner)."""
    rc = train_mod.main(["--preset", "general", "--out", str(tmp_path / "x"), "--scenario", "random"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "shared learner" in err
    assert not (tmp_path / "x" / "episodes.csv").exists()


# ---- the shared learner's loop: when it starts to learn, its learning-rate schedule ---------
@pytest.fixture(scope="module")
def recorded_shared_training():
    """A 120-robot-transition shared-learner run (2 environments of 3 robots: R = 6 a vector step,
    warm-up 30, lr_end 0.1) that records, for every vector step, the replay's length when the
    step begins, and for every update the replay's length and the three optimisers' rates."""
    from formation_np.ml.replay import NeighbourhoodReplay
    from formation_np.learners.parameter_sharing import SharedMADDPG
    mp = pytest.MonkeyPatch()
    steps, updates, bufs = [], [], []
    world_step, buf_init, update = TaskWorld.step, NeighbourhoodReplay.__init__, SharedMADDPG.update

    def init(self, *a, **kw):
        bufs.append(self)
        buf_init(self, *a, **kw)

    def step(self, actions, rng):
        steps.append((len(bufs[0]), self.n_robots))
        return world_step(self, actions, rng)

    def spy(self, batch):
        updates.append((len(steps), len(bufs[0]), {k: o.lr for k, o in self.opts.items()}))
        return update(self, batch)

    mp.setattr(NeighbourhoodReplay, "__init__", init)
    mp.setattr(TaskWorld, "step", step)
    mp.setattr(SharedMADDPG, "update", spy)
    cfg = preset("general").replace(
        processes=1,                        # the spied update is the one-process learner's
        total_transitions=120, warmup=30, batch_size=16, n_envs=2, updates_per_step=2, hidden=(8, 8),
        eval_every=10**6, eval_random_starts=1, buffer_size=10_000, lr_end=0.1,
        actor_lr=1e-3, critic_lr=2e-3, approx_lr=3e-3, tasks={"n_min": 3, "n_max": 3})
    try:
        res = train(cfg, seed=0, progress=lambda s: None)
    finally:
        mp.undo()
    return cfg, res, steps, updates, len(bufs[0])


@pytest.mark.breaks
def test_shared_training_updates_from_the_step_that_completes_the_warm_up(recorded_shared_training):
    """The shared learner's rule (``learns_after_store``): the ``updates_per_step`` updates of a vector step follow its store,
    and happen iff the replay then holds at least max(warmup, batch_size) robot-transitions;
    the first update is in the vector step whose transitions complete the warm-up (here step 5:
    5 x 6 = 30). Catches: the first update a vector step late (or early)."""
    cfg, res, steps, updates, final = recorded_shared_training
    assert {R for _, R in steps} == {6} and len(steps) == cfg.total_transitions // 6
    after = [held for held, _ in steps[1:]] + [final]                # the replay after each step
    assert after == [6 * k for k in range(1, len(steps) + 1)]
    threshold = max(cfg.warmup, cfg.batch_size)
    per_step = [sum(1 for k, *_ in updates if k == s) for s in range(1, len(steps) + 1)]
    assert per_step == [cfg.updates_per_step if n >= threshold else 0 for n in after]
    assert per_step.index(cfg.updates_per_step) + 1 == 5
    assert res.agent.updates == len(updates)


@pytest.mark.breaks
def test_shared_training_learning_rates_decay_linearly_to_lr_end(recorded_shared_training):
    """TrainConfig.lr_end: each update's learning rates are the configured ones times
    1 - (1 - lr_end) min(1, transitions / total_transitions), transitions counted when the
    update is taken: they fall monotonically and reach lr_end x the rates at the budget's last
    step. Catches: the schedule running backwards (rising to the full rates), stopping short,
    or one network's rate left undecayed."""
    cfg, res, steps, updates, final = recorded_shared_training
    base = {"actors": cfg.actor_lr, "critics": cfg.critic_lr, "approx": cfg.approx_lr}
    for _, held, lrs in updates:
        frac = 1.0 - (1.0 - cfg.lr_end) * min(1.0, held / cfg.total_transitions)
        for name, lr in base.items():
            assert lrs[name] == pytest.approx(lr * frac, rel=1e-12), (held, name)
    first, last = updates[0][2], updates[-1][2]
    assert updates[-1][1] == cfg.total_transitions
    for name, lr in base.items():
        assert last[name] == pytest.approx(cfg.lr_end * lr, rel=1e-12)
        assert first[name] > last[name]
        rates = [u[2][name] for u in updates]
        assert all(b <= a for a, b in zip(rates, rates[1:]))


@pytest.mark.breaks
def test_shared_training_acts_on_the_new_episodes_first_observation(monkeypatch):
    """The loop, training the shared learner, computes every action from the observation of the state its worlds
    are in (every group's ``env.observe()``; no sensing noise here, so the two are equal): after
    a restart, the new episode's first observation (t = 0), not the old episode's last one."""
    import formation_np.learners.shared as ts
    worlds, seen = [], []

    class RecordedWorld(ts.TaskWorld):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            worlds.append(self)

    act = ts.SharedMADDPG.act

    def recorded_act(self, obs, noise, rng):
        groups = worlds[-1].groups
        now = np.concatenate([g.env.observe().reshape(-1, obs.shape[-1]) for g in groups])
        t = np.concatenate([np.repeat(g.env.t, g.env.N) for g in groups])
        seen.append((np.array(obs, copy=True), now, t))
        return act(self, obs, noise, rng)

    monkeypatch.setattr(ts, "TaskWorld", RecordedWorld)
    monkeypatch.setattr(ts.SharedMADDPG, "act", recorded_act)
    # the end-of-run evaluation (2 s of rollouts) is not what this is about: a fixed report
    fixed = dict.fromkeys(ts.EVAL_COLUMNS, 0.0)
    monkeypatch.setattr(ts, "evaluate_shared", lambda policy, cfg, val: dict(fixed))
    cfg = preset("general").replace(total_transitions=330, warmup=0, batch_size=32, hidden=(8, 8),
                                    eval_every=10**9, eval_random_starts=1, n_envs=6, buffer_size=2000,
                                    env={"episode_steps": 3}, tasks={"noise_prob": 0.0})
    train(cfg, seed=0, progress=lambda s: None)
    assert worlds[-1].R == 33 and len(seen) == 10                 # 10 vector steps of 33 robots
    for k, (obs, now, t) in enumerate(seen):
        np.testing.assert_allclose(obs, now, rtol=0, atol=1e-12, err_msg=f"vector step {k}")
    assert sum((t == 0).all() for _, _, t in seen[1:]) == 3       # steps 3, 6, 9: restarted


@pytest.mark.breaks
def test_lossy_episodes_mix_their_estimates_over_failing_and_switching_links():
    """A lossy episode (``TaskConfig.lossy_fraction``: own initial estimates, link dropout 0.3,
    a graph switching every 5 steps) mixes its estimates over fewer links than G: its first
    consensus step, over the even-numbered edges only, is not the full graph's step from the same
    estimates. A calm episode's is exactly the full graph's."""
    cfg = preset("general")
    for lossy in (1.0, 0.0):
        world = TaskWorld(cfg.env, cfg.tasks.replace(lossy_fraction=lossy, noise_prob=0.0), 6)
        rng = np.random.default_rng(0)
        world.reset(rng)
        before = [(g.env.est.copy(), g.env.ref.copy()) for g in world.groups]
        world.step(np.zeros((world.n_robots, 2)), rng)
        for g, (est, ref) in zip(world.groups, before):
            env = g.env
            full = env.consensus.step(est, ref, env.ref_velocity, env.config.dt)
            gap = np.abs(env.est - full).max(axis=(1, 2))                        # (B,)
            if lossy:
                assert np.all(gap > 1e-3), (env.N, gap)
            else:
                np.testing.assert_array_equal(gap, 0.0)


# ---- the defining properties of the task sampler and the task world (issue 31: one-line
# mutations that nothing noticed: the spacing's upper bound ignored, moving references turning
# one way only, a task's targets stated rotated the wrong way, actuation noise applied twice,
# sensing noise written into padded slots, the stored neighbourhood aliased by the next step)
def test_the_spacing_range_is_drawn_to_both_ends():
    rng = np.random.default_rng(0)
    tasks = TaskConfig(spacing=(90, 300))
    got = np.array([nearest_distances(random_offsets(rng, 5, tasks)[0][None]).min() for _ in range(300)])
    assert got.min() >= 0.9 - 1e-9 and got.max() <= 3.0 + 1e-9
    assert got.min() < 1.0 and got.max() > 2.9                 # both ends of 0.9 .. 3.0 m reached
    narrow = TaskConfig(spacing=(200, 210))                    # above 1.5 safe distances: as drawn
    got = [nearest_distances(random_offsets(rng, 4, narrow)[0][None]).min() for _ in range(50)]
    assert 2.0 - 1e-9 <= min(got) and max(got) <= 2.1 + 1e-9 and max(got) > 2.09


def test_moving_references_turn_both_ways_up_to_turn_max():
    rng = np.random.default_rng(1)
    tasks = TaskConfig(turn_max=0.05, speed_max=0.2)
    v = np.array([random_task(rng, 4, tasks, moving=True).reference_velocity for _ in range(200)])
    w = v[:, 2]
    assert np.all(np.abs(w) <= 0.05 + 1e-12)
    assert w.min() < -0.045 and w.max() > 0.045               # both directions, to the bound
    speed = np.hypot(v[:, 0], v[:, 1])
    assert speed.max() <= 0.2 + 1e-12 and speed.max() > 0.19
    heading = np.arctan2(v[:, 1], v[:, 0])
    assert np.histogram(heading, bins=4, range=(-np.pi, np.pi))[0].min() > 20   # every direction


def test_a_tasks_targets_are_eq15_around_its_reference():
    from formation_np.world.consensus import desired_positions
    rng = np.random.default_rng(2)
    for _ in range(20):
        sc = random_task(rng, 5, TaskConfig())
        want = desired_positions(np.broadcast_to(sc.reference, (5, 3)), sc.offsets)   # Eq. (15)
        np.testing.assert_allclose(sc.initial_positions, want, atol=1e-12)
    assert abs(sc.reference[2]) > 0.1                          # (a turned reference was tried)


def _noisy_world(n_min, n_max, **tasks):
    cfg = preset("general")
    world = TaskWorld(cfg.env, cfg.tasks.replace(n_min=n_min, n_max=n_max, noise_prob=1.0,
                                                 **tasks), 3)
    return world, np.random.default_rng(0)


def test_the_stored_action_is_the_applied_one():
    """With actuation noise, TaskWorld.step returns (and the replay stores) the action the
    world applied: stepping a copy of the world with the stored action gives the same state."""
    import copy
    world, rng = _noisy_world(3, 4, act_noise_max=0.5)
    world.reset(rng)
    assert all(g.act_std.min() > 0 for g in world.groups)
    a = rng.uniform(-0.5, 0.5, (world.n_robots, 2))
    before = [copy.deepcopy(g.env) for g in world.groups]
    _, _, _, _, info = world.step(a, rng)
    rows = np.cumsum([0] + [g.env.B * g.env.N for g in world.groups])
    for g, env, tr, r0, r1 in zip(world.groups, before, info["transitions"], rows[:-1], rows[1:]):
        applied = tr[1]
        assert np.abs(applied - a[r0:r1].reshape(env.B, env.N, 2)).max() > 0   # noise was added
        env.step(applied)                                   # the copy, with the stored action
        np.testing.assert_array_equal(env.p, g.env.p)
        np.testing.assert_array_equal(env.q, g.env.q)


def test_sensing_noise_leaves_padded_slots_empty():
    """Two robots see one neighbour: the k - 1 padded slots of the local observation stay zero
    with mask 0 under sensing noise; the present slot and the error are perturbed."""
    world, rng = _noisy_world(2, 2, sense_noise_max=0.5)
    obs = world.reset(rng)
    env = world.groups[0].env
    sl, k = env.obs_slices(), env.config.k_nearest
    assert k == 3 and world.groups[0].sense_std.min() > 0
    for o in (obs, world.step(np.zeros((world.n_robots, 2)), rng)[0]):
        o = o.reshape(env.B, env.N, -1)
        rel = o[..., sl["rel_pos"]].reshape(env.B, env.N, k, 2)
        assert np.all(rel[:, :, 1:] == 0.0) and np.all(o[..., sl["mask"]][..., 1:] == 0.0)
        assert np.all(o[..., sl["mask"]][..., 0] == 1.0)
    clean = env.observe()
    noisy = world.observation().reshape(env.B, env.N, -1)
    assert np.abs(noisy[..., sl["error"]] - clean[..., sl["error"]]).min() > 0
    assert np.abs(noisy[..., sl["rel_pos"]][..., :2] - clean[..., sl["rel_pos"]][..., :2]).min() > 0


def test_the_stored_neighbourhood_is_the_one_the_robot_observed():
    """The transition's neighbours (nbr, before the step) are the robots of obs_t's slots, nearest
    first; next_nbr are those of next_obs. An alias of the world's array (overwritten by the next
    observation) would store the next step's order with this step's observation."""
    from formation_np.world.env import pair_distances
    world, rng = _noisy_world(5, 5, sense_noise_max=0.0, act_noise_max=0.0)
    world.reset(rng)
    env = world.groups[0].env
    m = min(env.config.k_nearest, env.N - 1)
    for _ in range(8):
        p_before = env.p.copy()
        _, _, _, _, info = world.step(rng.uniform(-1, 1, (world.n_robots, 2)), rng)
        obs_t, _, _, o2, _, nbr, mask, next_nbr, next_mask = info["transitions"][0]
        want = np.argsort(pair_distances(p_before), axis=-1, kind="stable")[..., :m]
        np.testing.assert_array_equal(nbr[..., :m], want)
        want2 = np.argsort(pair_distances(env.p), axis=-1, kind="stable")[..., :m]
        np.testing.assert_array_equal(next_nbr[..., :m], want2)
        if np.any(want != want2):
            break
    assert np.any(want != want2)                               # the order changed during the test


def test_the_logged_episode_return_is_the_robots_mean(monkeypatch):
    """An episode's logged reward is the sum over its steps of the mean reward of its robots
    (the per-robot scale of every preset's log), not the sum over robots: rebuilt here from
    the rewards TaskWorld.step returned, for worlds of 3 and 4 robots."""
    rec, real = [], TaskWorld.step

    def step(self, actions, rng):
        out = real(self, actions, rng)
        rec.append((out[1].copy(), out[3].copy(), self.env_of.copy()))
        return out

    monkeypatch.setattr(TaskWorld, "step", step)
    cfg = preset("general").replace(
        total_transitions=700, warmup=10_000, batch_size=16, n_envs=2, hidden=(8, 8),
        eval_every=10 ** 6, eval_random_starts=1, buffer_size=10_000,
        env={"episode_steps": 20}, tasks={"n_min": 3, "n_max": 4})
    from formation_np.training.harness import train
    res = train(cfg, seed=0, progress=lambda s: None)
    ret, want = np.zeros(2), []
    for r, ended, env_of in rec:
        n = np.bincount(env_of, minlength=2)
        ret += np.bincount(env_of, weights=r, minlength=2) / n
        for b in np.flatnonzero(ended):
            want.append(ret[b])
        ret[ended] = 0.0
    got = [e["reward"] for e in res.episodes]
    assert len(got) == len(want) >= 4
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_the_paper_formation_trains_on_the_square_alone():
    """TaskConfig.formation="paper": every episode, validation task and world group holds the
    paper's square as given (Table II, not scaled or turned), while the reference still draws
    its centre, angle and motion; and evaluate names any other formation as outside it."""
    from formation_np.evaluation.rollouts import outside_training
    from formation_np.world.scenario import PAPER_OFFSETS, Scenario, paper_scenario
    cfg = preset("general")
    tasks = cfg.tasks.replace(formation="paper", n_min=4, n_max=4)
    world = TaskWorld(cfg.env, tasks, 8)
    rng = np.random.default_rng(0)
    refs = []
    for _ in range(3):
        world.reset(rng)
        env = world.groups[0].env
        np.testing.assert_array_equal(env.offsets, np.broadcast_to(PAPER_OFFSETS, env.offsets.shape))
        refs.append(env.reference0.copy())
    assert len(world.groups) == 1 and world.n_robots == 32
    assert np.ptp(np.concatenate(refs)[..., 2]) > 1.0              # the reference angle still drawn
    for sc, _, _, _ in validation_tasks(tasks, cfg.env):
        np.testing.assert_array_equal(sc.offsets, PAPER_OFFSETS)
    diamond = Scenario(offsets=[[0.0, 2.0], [2.0, 0.0], [0.0, -2.0], [-2.0, 0.0]])
    assert "other than the paper's square" in outside_training(tasks, diamond)
    assert outside_training(tasks, Scenario(offsets=np.array(PAPER_OFFSETS)[::-1])) is None
    assert outside_training(tasks, paper_scenario()) is None
    assert outside_training(cfg.tasks, diamond) is None             # the distribution holds it
    for bad in ({"formation": "paper"}, {"formation": "paper", "n_min": 4, "n_max": 4, "large_sizes": (9,)},
                {"formation": "square", "n_min": 4, "n_max": 4}):
        with pytest.raises(ValueError, match="formation"):
            cfg.tasks.replace(**bad)
