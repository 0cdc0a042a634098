"""Exact resume of the shared learner: a run stopped (SIGTERM) and resumed ends with every array
bit-identical to the straight run, and with the same episode log. What must come back: the
networks, targets and Adam moments, the learning-rate schedule's position, the replay of
robot-transitions with their neighbourhoods, the generator, and the task world's state
(every group's environments, their tasks and links, this episode's noise levels and the noisy
observations the robots were handed: TaskWorld.state)."""
import os
import signal

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.config import preset
from formation_np.world.tasks import TaskWorld
from formation_np.training.harness import TrainingStopped, train

# 6 environments of 3..8 robots (R = 33 a vector step), 10-step episodes (tasks redrawn every
# 10 steps), every randomisation on (noise, lossy links, moving references), lr_end = 0.1
CFG = preset("general").replace(
    total_transitions=3300, warmup=660, batch_size=64, hidden=(8, 8), eval_every=1320,
    eval_random_starts=1, n_envs=6, buffer_size=20_000, env={"dt": 1.0, "episode_steps": 10},
    tasks={"lossy_fraction": 0.5, "noise_prob": 0.5})


def quiet(s):
    pass


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    train(CFG, seed=2, out_dir=out, progress=quiet)
    return out


def _stop_at(line_number):
    calls = []

    def progress(line):
        calls.append(line)
        if len(calls) == line_number:
            os.kill(os.getpid(), signal.SIGTERM)
    return progress


def test_a_stopped_and_resumed_shared_run_is_the_straight_run_bit_for_bit(straight, tmp_path):
    with pytest.raises(TrainingStopped) as e:
        train(CFG, seed=2, out_dir=tmp_path, progress=_stop_at(50), progress_every=0.0)
    stopped = e.value.transitions
    assert e.value.saved == tmp_path / "resume.npz" and 0 < stopped < CFG.total_transitions
    assert stopped % CFG.eval_every and stopped > 2 * 330        # mid-interval, after restarts
    _, _, meta = checkpoint.load(tmp_path / "resume.npz")
    assert meta["replay_saved"] and meta["episodes"] > 0
    logs = []
    train(CFG, seed=2, out_dir=tmp_path, resume=True, progress=logs.append)
    assert any(f"resumed at {stopped}" in s and "not exact" not in s for s in logs)
    a, _, meta_a = checkpoint.load(straight / "final.npz")
    b, _, meta_b = checkpoint.load(tmp_path / "final.npz")
    assert sorted(a) == sorted(b) and int(a["updates"]) > 0
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert meta_a["rng_state"] == meta_b["rng_state"] and meta_a["episodes"] == meta_b["episodes"]
    assert (straight / "episodes.csv").read_text() == (tmp_path / "episodes.csv").read_text()


def test_the_task_world_state_round_trips_into_a_fresh_world():
    """TaskWorld.state() -> load_state() into a fresh world of the same configuration: the next
    steps (noise, restarts with new tasks) are the same, bit for bit; a state of another size
    is refused naming the entry."""
    cfg = CFG
    a = TaskWorld(cfg.env, cfg.tasks, cfg.n_envs, link_seed=2)
    rng = np.random.default_rng(0)
    a.reset(rng)
    for _ in range(13):                                      # past a restart (10-step episodes)
        o, r, term, ended, info = a.step(rng.uniform(-1, 1, a.action_shape), rng)
        if ended.any():
            a.reset(rng, ended)
    b = TaskWorld(cfg.env, cfg.tasks, cfg.n_envs, link_seed=2)
    b.load_state(a.state())
    rng_b = np.random.default_rng()
    rng_b.bit_generator.state = rng.bit_generator.state
    assert set(b.state_shapes()) >= set(a.state()) - {k for k, v in a.state().items()
                                                       if not isinstance(v, np.ndarray)}
    np.testing.assert_array_equal(a.observation(), b.observation())
    for _ in range(12):
        act = rng.uniform(-1, 1, a.action_shape)
        rng_b.uniform(-1, 1, b.action_shape)
        out_a, out_b = a.step(act, rng), b.step(act, rng_b)
        for x, y in zip(out_a[:4], out_b[:4]):
            np.testing.assert_array_equal(x, y)
        if out_a[3].any():
            np.testing.assert_array_equal(a.reset(rng, out_a[3]), b.reset(rng_b, out_b[3]))
    other = TaskWorld(cfg.env, cfg.tasks, cfg.n_envs + 6, link_seed=2)
    with pytest.raises(ValueError, match="g0"):
        other.load_state(a.state())
