"""formation_np.evaluation.rollouts.evaluate_policy: any callable evaluated from Python on the CLI's starts,
conditions and metrics; the CLI's seed in --json, its BLAS threads, and its one-line warning for
a formation outside a shared policy's training distribution."""
import json

import numpy as np
import pytest

from formation_np.evaluation import rollouts as ev
from formation_np.world.scenario import Scenario, load_scenario

FORMATIONS = ev.shipped_checkpoint("general").parent.parent / "scenarios"


def _cli(capsys, *argv):
    assert ev.main([*argv, "--json"]) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


@pytest.fixture(scope="module")
def general():
    policy, cfg, _ = ev.load_policy(ev.shipped_checkpoint("general"))
    return policy, cfg


@pytest.mark.parametrize("argv, kwargs", [
    (["--scenario", "random", "--episodes", "4", "--seed", "3", "--formation", str(FORMATIONS / "v5.json"),
      "--sense-noise", "0.05", "--act-noise", "0.1"],
     dict(scenario="random", episodes=4, seed=3, formation=FORMATIONS / "v5.json", sense_noise=0.05,
          act_noise=0.1)),
    (["--scenario", "hard", "--episodes", "1", "--steps", "30", "--reference-velocity", "0.1", "0", "0.02"],
     dict(scenario="hard", episodes=1, steps=30, reference_velocity=(0.1, 0.0, 0.02))),
])
def test_evaluate_policy_on_the_shipped_policy_equals_the_cli(general, capsys, argv, kwargs):
    policy, cfg = general
    cli, _ = _cli(capsys, "--policy", "general", *argv)
    py = ev.evaluate_policy(policy, env=cfg.env, **kwargs)
    assert cli.pop("controller") == "learned" and cli.pop("checkpoint").endswith("general.npz")
    cli.pop("scenario"), py.pop("scenario")
    assert json.loads(json.dumps(py)) == cli          # every metric and condition, the seed too


def test_the_json_carries_the_seed(capsys):
    out, _ = _cli(capsys, "--controller", "orca", "--scenario", "random", "--episodes", "2", "--steps", "3",
                  "--seed", "7")
    assert out["seed"] == 7


def test_a_float32_callable_and_a_flat_vector_policy_work(general):
    policy, cfg = general
    seen = []

    def float32_flat(obs):                      # what a vector_env learner has: (W N, O) float32
        seen.append(obs.dtype)
        flat = obs.reshape(-1, obs.shape[-1])
        return policy(flat[None].astype(np.float64))[0].astype(np.float32)

    def wrapped(obs):
        return float32_flat(obs).reshape(*obs.shape[:2], 2)

    want = ev.evaluate_policy(policy, "random", env=cfg.env, episodes=3, seed=1, steps=60)
    got = ev.evaluate_policy(wrapped, "random", env=cfg.env, episodes=3, seed=1, steps=60, obs_dtype=np.float32)
    assert set(seen) == {np.dtype(np.float32)}
    assert got["success_rate"] == want["success_rate"]
    assert got["final_error_max"] == pytest.approx(want["final_error_max"], abs=1e-3)


def test_a_tensor_like_result_is_taken_through_detach(general):
    policy, cfg = general

    class Tensor:                               # the part of a torch tensor as_actions uses
        def __init__(self, a, grad=True):
            self.a, self.grad = a, grad

        def detach(self):
            return Tensor(self.a, grad=False)

        def cpu(self):
            return self

        def numpy(self):                        # as torch: not of a tensor that requires grad
            if self.grad:
                raise RuntimeError("Can't call numpy() on Tensor that requires grad")
            return self.a

    want = ev.evaluate_policy(policy, "paper", env=cfg.env, steps=20)
    got = ev.evaluate_policy(lambda o: Tensor(policy(o).astype(np.float32)), "paper", env=cfg.env, steps=20)
    assert got["final_error_max"] == pytest.approx(want["final_error_max"], abs=1e-3)


def test_a_policy_of_the_wrong_shape_is_refused_naming_the_shapes():
    with pytest.raises(ValueError, match=r"shape \(1, 4, 3\).*expected \(B, N, 2\)"):
        ev.evaluate_policy(lambda o: np.zeros(o.shape[:2] + (3,)), "paper", steps=2)
    with pytest.raises(ValueError, match="sense_noise"):
        ev.evaluate_policy(lambda o: np.zeros(o.shape[:2] + (2,)), "paper", sense_noise=-1.0)
    with pytest.raises(ValueError, match="episodes"):
        ev.evaluate_policy(lambda o: np.zeros(o.shape[:2] + (2,)), "random", episodes=0)


def test_a_controller_by_name_runs_like_the_cli(capsys):
    cli, _ = _cli(capsys, "--controller", "orca", "--scenario", "random", "--episodes", "3", "--steps", "40",
                  "--reference-velocity", "0.1", "0.05", "0")
    _, cfg, _ = ev.load_policy(ev.shipped_checkpoint("unicycle"))
    py = ev.evaluate_policy("orca", "random", env=cfg.env, episodes=3, steps=40, reference_velocity=(0.1, 0.05, 0.0))
    assert py["success_rate"] == cli["success_rate"] and py["final_error_max"] == cli["final_error_max"]


def _polygon(tmp_path, n, side=1.2):
    """A regular n-gon of the given side (m), written as a formation file without a start."""
    ang = 2 * np.pi * np.arange(n) / n
    r = side / (2 * np.sin(np.pi / n))
    path = tmp_path / f"polygon{n}.json"
    path.write_text(json.dumps({"offsets": np.round(np.stack([r * np.cos(ang), r * np.sin(ang)], 1), 4).tolist()}))
    return path


@pytest.mark.parametrize("n, warned", [(2, True), (12, True), (5, False)])
def test_out_of_distribution_formations_are_warned_in_one_line(capsys, tmp_path, n, warned):
    _, err = _cli(capsys, "--policy", "general", "--scenario", "random", "--formation", str(_polygon(tmp_path, n)),
                  "--episodes", "1", "--steps", "2")
    lines = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(lines) == (1 if warned else 0), err
    if warned:
        assert f"{n} robots (trained on 3-8)" in lines[0]


def test_the_square_is_not_warned_and_a_tight_spacing_is(capsys, tmp_path):
    _, err = _cli(capsys, "--policy", "general", "--steps", "2")               # the paper's square
    assert "warning" not in err
    _, err = _cli(capsys, "--policy", "general", "--scenario", "random", "--formation",
                  str(_polygon(tmp_path, 4, side=0.7)), "--episodes", "1", "--steps", "2")
    assert "closest targets 0.70 m apart (trained on 0.9-3 m)" in err
    _, err = _cli(capsys, "--policy", "horizon", "--steps", "2")               # not a shared policy
    assert "warning" not in err


def test_outside_training_reads_the_checkpoints_task_distribution(general):
    _, cfg = general
    square = load_scenario(FORMATIONS / "hexagon6.json")
    assert ev.outside_training(cfg.tasks, square) is None
    assert "6 robots (trained on 3-4)" in ev.outside_training(cfg.tasks.replace(n_max=4), square)


def test_a_formation_file_may_leave_the_start_out_only_for_random_or_hard_starts(capsys, tmp_path):
    path = _polygon(tmp_path, 5)
    out, _ = _cli(capsys, "--controller", "orca", "--scenario", "hard", "--formation", str(path),
                  "--episodes", "1", "--steps", "3")
    assert out["episodes"] == 6
    assert ev.main(["--controller", "orca", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "missing key 'initial_positions'" in err and "--formation" in err and len(err.strip().splitlines()) == 1


def test_evaluate_sets_blas_threads_as_the_other_clis(monkeypatch, capsys):
    from formation_np import blas_threads as runtime
    asked = []
    monkeypatch.setattr(runtime, "cli_default", asked.append)
    _cli(capsys, "--controller", "orca", "--steps", "2", "--blas-threads", "2")
    _cli(capsys, "--controller", "orca", "--steps", "2")
    assert asked == [2, None]


def test_outside_training_counts_the_large_teams_and_their_spacing():
    from formation_np.config import preset
    tasks = preset("swarm").tasks                    # 3-8, then 12, 16, 24 at 0.9-1.5 m
    ring = load_scenario(FORMATIONS / "swarm" / "circle_swap12.json")
    assert ev.outside_training(tasks, ring) is None
    assert "12 robots (trained on 3-8)" in ev.outside_training(preset("general").tasks, ring)
    wide = Scenario(initial_positions=ring.initial_positions * 3.0, offsets=ring.offsets * 3.0)   # 3.6 m apart
    assert "trained on 0.9-1.5 m" in ev.outside_training(tasks, wide)
    p32 = load_scenario(FORMATIONS / "swarm" / "permuted32.json")
    assert "32 robots (trained on 3-8, 12, 16, 24)" in ev.outside_training(tasks, p32)
