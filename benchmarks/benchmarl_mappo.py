"""BenchMARL's MAPPO, its default configuration, on the ``horizon`` world (``benchmarks/benchmarl_task.py``).

    nice -n 10 marl-venv/bin/python benchmarks/benchmarl_mappo.py [--robot-steps 624000] [--seed 0] [--out benchmarks/benchmarl_mappo.json]

The virtual environment and its pins are in ``benchmarl_task.py``. MAPPO, the MLP model, and
the experiment are BenchMARL's YAML defaults (``MappoConfig``, ``MlpConfig``,
``ExperimentConfig.get_from_yaml()``: 6,000 frames a batch from 10 serial environments, 45
minibatch passes of 400, lr 5e-5, gamma 0.99, two 256-unit tanh layers, a shared policy and a
centralised critic on the global state), with these changes, none in the learner:

- the budget, ``max_n_frames`` = robot-steps / N (a frame is one step of the 4-robot world);
- no loggers and no BenchMARL evaluation (its evaluation is not the project's criterion; the
  curve below replaces it), and the experiment's folder in a temporary directory;
- one torch thread (the machine is shared).

Evaluated with the project's own criterion through ``formation_np.evaluation.rollouts.evaluate_policy``
(the policy's deterministic action, clipped to [-1, 1]): the 100 random starts of seed 0 for
the row of ``figures/study.md``, and along the way, every ``--curve-every`` robot-steps (at the
first batch at or past each multiple), the 50 curve starts of seed 1
(``benchmarks/learning_curves.py``). Writes the JSON of ``benchmarks/ppo_baseline.py``'s
format (``robot_steps``, ``train_seconds``, ``evaluation``, ``curve``) to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from formation_np.evaluation.rollouts import evaluate_policy

sys.path.insert(0, str(Path(__file__).parent))
from benchmarl_task import FormationTask  # noqa: E402
from learning_curves import CURVE_STARTS_TEXT, curve_point, git_commit, write_json  # noqa: E402

GROUP = "robot"


def policy_fn(policy):
    """The deterministic policy obs (B, N, O) -> actions (B, N, 2) of BenchMARL's policy module
    (float32, as in training; the action clipped to [-1, 1])."""
    def act(obs):
        x = torch.as_tensor(np.asarray(obs, np.float32))
        td = TensorDict({GROUP: TensorDict({"observation": x}, batch_size=x.shape[:2])},
                        batch_size=x.shape[:1])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = policy(td)
        return np.clip(out[GROUP, "action"].numpy().astype(float), -1.0, 1.0)
    return act


class Curve(Callback):
    """Evaluates the policy on the curve starts after the training of every ``every``-th
    robot-steps' batch (BenchMARL calls ``on_train_end`` once a batch for the one group)."""

    def __init__(self, env_cfg, n_agents: int, every: int, t0: float):
        super().__init__()
        self.env_cfg, self.n, self.every, self.t0 = env_cfg, n_agents, every, t0
        self.next, self.points = every, []

    def on_train_end(self, training_td, group):
        steps = self.experiment.total_frames * self.n
        if steps < self.next:
            return
        while self.next <= steps:
            self.next += self.every
        point = curve_point(policy_fn(self.experiment.policy), self.env_cfg, steps,
                            seconds=time.perf_counter() - self.t0)
        self.points.append(point)
        print(json.dumps(point), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot-steps", type=int, default=624_000, help="training budget in robot-steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--curve-every", type=int, default=200_000, help="robot-steps between curve points")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="write the results JSON here")
    args = ap.parse_args(argv)
    for name in ("robot_steps", "curve_every", "threads"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be an integer >= 1, got {getattr(args, name)}")
    commit = git_commit()
    torch.set_num_threads(args.threads)
    task = FormationTask("horizon", {"preset": "horizon"})
    probe = task.make()
    env_cfg, n = probe._env.config, len(probe._env.possible_agents)
    config = ExperimentConfig.get_from_yaml()
    frames = config.on_policy_collected_frames_per_batch
    config.max_n_frames = max(frames, (args.robot_steps // n) // frames * frames)
    config.loggers, config.evaluation, config.render, config.create_json = [], False, False, False
    config.checkpoint_at_end, config.checkpoint_interval = False, 0
    t0 = time.perf_counter()
    curve = Curve(env_cfg, n, args.curve_every, t0)
    with tempfile.TemporaryDirectory() as folder:
        config.save_folder = folder
        experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                                model_config=MlpConfig.get_from_yaml(), seed=args.seed, config=config,
                                callbacks=[curve])
        experiment.run()
        train_seconds = time.perf_counter() - t0
        robot_steps = experiment.total_frames * n
        final = evaluate_policy(policy_fn(experiment.policy), "random", env=env_cfg, episodes=100, seed=0)
    out = {
        "what": "BenchMARL's MAPPO (default configuration), formation_np.pettingzoo.parallel_env(preset='horizon')",
        "command": "benchmarks/benchmarl_mappo.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "robot_steps": robot_steps, "train_seconds": train_seconds,
        "evaluation": {"starts": "formation_np.evaluation.rollouts.evaluate_policy, random, seed 0, 100 starts, 40 s", **final},
        "curve_starts": CURVE_STARTS_TEXT, "curve": curve.points,
        "versions": {m.__name__: m.__version__ for m in (torch, np)} | {
            "benchmarl": __import__("benchmarl").__version__, "torchrl": __import__("torchrl").__version__},
        "python": platform.python_version(), "commit": commit,
    }
    if args.out is not None:
        write_json(args.out, out)
    print(json.dumps({"robot_steps": robot_steps, "train_seconds": train_seconds} | {
        k: final[k] for k in ("success_rate", "collision_rate", "final_error_mean", "min_pair_distance")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
