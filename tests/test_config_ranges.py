"""Every numeric field of EnvConfig and TrainConfig has a range a physical robot or a learner
could have (formation_np.config.ENV_RANGES, TRAIN_RANGES), checked at construction: an absurd
finite value is a ValueError naming the field and the range, never an overflow, an -inf in the
logs or a silently frozen robot."""
from dataclasses import fields

import pytest

from formation_np.training import harness as train_mod
from formation_np.config import (ENV_RANGES, PRESETS, TASK_RANGES, TRAIN_RANGES, EnvConfig,
                                 TaskConfig, TrainConfig)


def _numeric(cls):
    return [f.name for f in fields(cls) if f.type in ("int", "float", int, float)]


TABLES = [(EnvConfig, ENV_RANGES), (TrainConfig, TRAIN_RANGES), (TaskConfig, TASK_RANGES)]


@pytest.mark.parametrize("cls, table", TABLES)
def test_every_numeric_field_has_a_range(cls, table):
    assert sorted(set(_numeric(cls)) - set(table)) == []


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_lies_in_the_ranges(name):
    cfg = PRESETS[name]
    for field_name, (low, high) in TRAIN_RANGES.items():
        assert low <= getattr(cfg, field_name) <= high, field_name
    for field_name, (low, high) in ENV_RANGES.items():
        assert low <= getattr(cfg.env, field_name) <= high, field_name
    for field_name, (low, high) in TASK_RANGES.items():
        assert low <= getattr(cfg.tasks, field_name) <= high, field_name


ABSURD = [("env", "dt", 1e-310), ("env", "dt", 11.0), ("env", "a_max", 1e308),
          ("env", "collision_reward", -1e308), ("env", "collision_reward", 1e30),
          ("env", "w_max", 1e300), ("env", "off_axle", 1e9), ("env", "consensus_eps", 1e-300),
          ("env", "progress_weight", 1e300), ("env", "episode_steps", 10 ** 4000),
          ("env", "collision_radius", 1e200), ("env", "random_min_separation", 1e9),
          ("env", "link_seed", -1), ("env", "switch_every", 10 ** 30),
          ("train", "critic_lr", 1e10), ("train", "actor_lr", 1e-300), ("train", "approx_lr", 2.0),
          ("train", "reward_scale", 1e308), ("train", "reward_scale", 1e-300),
          ("train", "noise_start", 1e300), ("train", "action_reg", 1e300),
          ("train", "entropy_weight", 1e200), ("train", "eval_random_starts", -1),
          ("train", "eval_random_starts", 10 ** 9), ("train", "updates_per_step", 10 ** 9),
          ("train", "n_envs", 10 ** 9), ("train", "grad_clip", 1e-300),
          # TaskConfig: a switching period of 1e20 steps overflowed, 1e19 wrapped negative
          ("tasks", "switch_every", 10 ** 20), ("tasks", "switch_every", 10 ** 19),
          ("tasks", "switch_every", -1), ("tasks", "speed_max", 1e9), ("tasks", "turn_max", 1e300),
          ("tasks", "sense_noise_max", 2.0), ("tasks", "act_noise_max", -0.5),
          ("tasks", "moving_prob", 1.5), ("tasks", "n_max", 10 ** 6)]


@pytest.mark.parametrize("where, name, value", ABSURD)
def test_an_absurd_finite_value_is_refused_naming_the_field_and_range(where, name, value):
    with pytest.raises(ValueError, match=name):
        {"env": EnvConfig, "train": TrainConfig, "tasks": TaskConfig}[where](**{name: value})


@pytest.mark.parametrize("cls, table", TABLES)
def test_the_ends_of_each_range_are_accepted(cls, table):
    # (n_min, n_max: ordered, checked together below; gamma and average_from: [0, 1))
    special = {"link_dropout", "gamma", "average_from", "buffer_size", "batch_size", "noise_end", "noise_start",
               "n_min", "n_max"}
    if cls is TaskConfig:
        TaskConfig(n_min=2, n_max=2)
        TaskConfig(n_min=64, n_max=64)
    for name, (low, high) in table.items():
        if name in special:
            continue
        kind = next(f.type for f in fields(cls) if f.name == name)
        for v in (low, high):
            if v == float("inf"):
                continue
            # lr_end is read (and accepted below 1) by the shared learner only; prior_gain is a
            # prior of the velocity action only; the crowd map and the error cap are options of
            # the "nearest" observation, the map of an even number of sectors >= 4
            base = (PRESETS["general"] if name in ("lr_end", "actor_error_clip") else
                    cls(action="velocity") if name == "prior_gain" else
                    cls(observation="nearest") if name in ("error_clip", "crowd_radius", "crowd_sectors") else cls())
            if name == "crowd_sectors":
                v = max(v, 4)
            base.replace(**{name: int(v) if kind in ("int", int) else float(v)})


@pytest.mark.parametrize("item", ["env.dt=1e-310", "env.a_max=1e308", "env.collision_reward=-1e308",
                                  "env.collision_reward=1e30", "critic_lr=1e10",
                                  "reward_scale=1e308", "eval_random_starts=-1"])
def test_the_train_cli_refuses_them_before_any_step_in_one_line(tmp_path, capsys, item):
    rc = train_mod.main(["--preset", "smoke", "--out", str(tmp_path / "r"), "--set", item])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and item.split("=")[0].split(".")[-1] in lines[0], err
    assert not (tmp_path / "r" / "episodes.csv").exists(), "trained before refusing"


@pytest.mark.breaks
@pytest.mark.parametrize("start, end, decay", [(0.5, 0.05, 300_000), (0.3, 0.1, 1_000), (0.1, 0.4, 10)])
def test_exploration_noise_decays_linearly_from_noise_start_to_noise_end(start, end, decay):
    """TrainConfig.noise(t): noise_start at t = 0, then linear, noise_end at t = noise_decay and
    after it: sigma(t) = start + min(1, t / decay) (end - start), monotone between the two.
    Catches: the schedule running backwards (from noise_end to noise_start), or not held at
    noise_end after the decay."""
    import numpy as np
    cfg = TrainConfig(noise_start=start, noise_end=end, noise_decay=decay)
    assert cfg.noise(0) == pytest.approx(start, abs=1e-15)
    assert cfg.noise(decay) == pytest.approx(end, abs=1e-15)
    assert cfg.noise(3 * decay) == pytest.approx(end, abs=1e-15)
    assert cfg.noise(decay // 2) == pytest.approx(start + (decay // 2) / decay * (end - start), rel=1e-12)
    ts = np.linspace(0, 2 * decay, 41).astype(int)
    sig = np.array([cfg.noise(int(t)) for t in ts])
    steps = np.diff(sig) * np.sign(end - start)                    # >= 0 along the way to end
    assert np.all(steps >= -1e-15) and sig[0] == pytest.approx(start) and sig[-1] == pytest.approx(end)


def test_lr_end_is_refused_for_the_learner_that_does_not_read_it():
    """Only the shared learner decays its learning rates: lr_end on the per-agent one is refused
    (it was silently ignored), and accepted where it is read."""
    from formation_np.config import preset
    with pytest.raises(ValueError, match="lr_end.*shared"):
        preset("smoke").replace(lr_end=0.5)
    assert preset("general").replace(lr_end=0.5).lr_end == 0.5


def test_the_shared_learner_needs_a_validation_set():
    """eval_random_starts = 0 leaves the shared learner no validation set to select on: refused
    naming the field (it failed with a bare unpacking error in train_shared)."""
    from formation_np.config import preset
    with pytest.raises(ValueError, match="eval_random_starts >= 1"):
        preset("general").replace(eval_random_starts=0)
    assert preset("smoke").replace(eval_random_starts=0).eval_random_starts == 0
