"""benchmarks/benchmarl_task.py, the BenchMARL task: run only where benchmarl and torchrl are
installed (the recipe's virtual environment); skipped elsewhere."""
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl")
torch = pytest.importorskip("torch")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from benchmarl_task import FormationTask  # noqa: E402


def test_each_environment_built_gets_its_own_seed_so_workers_draw_different_starts():
    task = FormationTask()
    build = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")
    starts = [build().reset()["robot", "observation"] for _ in range(3)]
    assert not torch.equal(starts[0], starts[1]) and not torch.equal(starts[1], starts[2])
    again = FormationTask().get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")
    assert torch.equal(again().reset()["robot", "observation"], starts[0])    # seeded: repeatable


def test_the_spec_samples_without_nan_and_holds_the_observations():
    env = FormationTask().make(seed=0)
    spec = env.observation_spec["robot", "observation"]
    assert torch.isfinite(spec.rand()).all()
    td = env.rollout(20)
    assert spec.is_in(td["robot", "observation"][0])
    assert np.isfinite(env.observation_spec["state"].rand().numpy()).all()
