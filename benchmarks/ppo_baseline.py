"""What a user would pick instead: CleanRL's PPO with parameter sharing on ``vector_env(preset="horizon")``.

    nice -n 10 torch-venv/bin/python benchmarks/ppo_baseline.py [--robot-steps 6000000] [--seed 0] [--out benchmarks/ppo_baseline.json]

PyTorch runs only here, in its own virtual environment (like ``benchmarks/compare.py``); the
package never imports it. Make one outside the repository, with the CPU build of torch pinned
(the default index's Linux wheel pulls the CUDA libraries, several GB)::

    python3 -m venv torch-venv
    torch-venv/bin/pip install torch==2.13.0 --index-url <PyTorch's CPU wheel index>   # "CPU" in PyTorch's install selector
    torch-venv/bin/pip install numpy gymnasium==1.4.0
    torch-venv/bin/pip install -e .          # or run with PYTHONPATH set to the repository

The learner is CleanRL's single-file ``ppo_continuous_action.py`` (its ``Agent``, its update
and its defaults): two 64-unit tanh layers for the critic and for the actor's mean, orthogonal
initialisation (gain sqrt 2, critic head 1, actor head 0.01), a state-independent log-std
starting at 0; gamma 0.99, GAE lambda 0.95, 10 epochs of 32 minibatches, advantages normalised
per minibatch, clip 0.2 for the ratio and the value, entropy coefficient 0, value coefficient
0.5, gradient norm 0.5, Adam 3e-4 (eps 1e-5) annealed linearly to 0, no target KL. Its
environment wrappers are Gymnasium's, in CleanRL's order: ``RecordEpisodeStatistics``,
``ClipAction``, ``NormalizeObservation``, ``TransformObservation`` (clip to [-10, 10]),
``NormalizeReward(gamma)``, ``TransformReward`` (clip to [-10, 10]). One policy is shared by
every robot: the W N sub-environments of ``formation_np.vector.vector_env`` are its parallel
environments.

What differs from CleanRL, and why:

- **Batch.** CleanRL collects 2048 steps of 1 environment an iteration (32 minibatches of 64);
  here 32 worlds of 4 robots (128 sub-environments) for 125 steps (about two 60-step training
  episodes): 16,000 robot-steps an iteration, 32 minibatches of 500, each transition still seen
  in 10 epochs. Why: at 6M robot-steps CleanRL's batch would be 2,930 iterations of 320
  minibatches of 64, an update-bound hour on the shared two cores (the update is most of PPO's
  time here); 16,000 also puts the learning curve's 400k points on iteration boundaries.
- **Normalisation over all robots.** CleanRL wraps each environment (with its 1 environment
  that is one set of statistics); here the vector versions of the same wrappers
  (``gymnasium.wrappers.vector``) keep one running mean and variance over every robot, as a
  shared policy needs (the same maths, pooled). For evaluation the observation statistics are
  frozen at that moment (CleanRL's own evaluation starts new statistics).
- **NEXT_STEP autoreset.** CleanRL was written for Gymnasium's same-step autoreset; the vector
  environment follows Gymnasium 1.x's NEXT_STEP (``formation_np.vector``): the step after an
  episode's end is the autoreset step (last observation -> first observation, reward 0), which
  is dropped from the loss (the reward wrapper skips it too).
- **Truncation bootstraps.** CleanRL treats a truncation as a termination. In the ``horizon``
  world every episode ends by truncation at the 60-step time limit, which the observation does
  not show; a truncated robot here bootstraps from the value of the observation returned with
  its truncation (its real last state); terminations (none in this world) do not.
- **Seeds and budget.** Seed 0 (CleanRL's default is 1); the minibatch permutation is drawn from
  a ``numpy.random.Generator`` seeded with it (CleanRL shuffles with ``np.random``). 6M
  robot-steps (the ``general`` preset's budget; CleanRL's default is 1M). One torch thread
  (the machine is shared). No TensorBoard or W&B logging.

Evaluated with the project's own criterion through ``formation_np.evaluation.rollouts.evaluate_policy``
(the deterministic mean action, clipped to [-1, 1], on the normalised and clipped observation):
40 s rollouts from the 100 random starts of seed 0, the starts, conditions and metrics of
``python -m formation_np.evaluate --scenario random --policy horizon`` and of ORCA
(``--controller orca``). The learning curve evaluates the current policy every
``--curve-every`` robot-steps (at the first iteration at or past each multiple) on 50 other
random starts (seed 1; ``benchmarks/learning_curves.py``, the starts of ``general_curve.py``), so the reported test
starts never select anything: the final policy is the last one. Writes the results as JSON
(``--out``) and prints one JSON line.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from gymnasium.wrappers import vector as wrappers
from torch import nn
from torch.distributions.normal import Normal

from formation_np.evaluation.rollouts import evaluate_policy
from formation_np.vector import vector_env

sys.path.insert(0, str(Path(__file__).parent))
from learning_curves import CURVE_STARTS_TEXT, curve_point, git_commit, write_json  # noqa: E402

#: CleanRL's clip of the normalised observation and reward
CLIP = 10.0


def layer(n_in: int, n_out: int, std: float = np.sqrt(2)) -> nn.Linear:
    """CleanRL's orthogonal initialisation, biases 0."""
    lin = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.constant_(lin.bias, 0.0)
    return lin


class Agent(nn.Module):
    """CleanRL's continuous-action PPO agent: critic V(o), Gaussian actor mean(o), log-std."""

    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.critic = nn.Sequential(layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(),
                                    layer(64, 1, 1.0))
        self.actor_mean = nn.Sequential(layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(),
                                        layer(64, act_dim, 0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def value(self, x):
        return self.critic(x).squeeze(-1)

    def act(self, x, action=None):
        mean = self.actor_mean(x)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(x)


def wrap(envs, gamma: float):
    """CleanRL's wrappers, in its order, as Gymnasium's vector versions (statistics pooled over
    every robot). Returns the wrapped environment and its ``NormalizeObservation``."""
    envs = wrappers.ClipAction(wrappers.RecordEpisodeStatistics(envs))
    obs_norm = wrappers.NormalizeObservation(envs)
    envs = wrappers.TransformObservation(obs_norm, lambda o: np.clip(o, -CLIP, CLIP))
    envs = wrappers.NormalizeReward(envs, gamma=gamma)
    envs = wrappers.TransformReward(envs, lambda r: np.clip(r, -CLIP, CLIP))
    return envs, obs_norm


def policy_fn(agent: Agent, mean: np.ndarray, var: np.ndarray, eps: float):
    """The deterministic policy obs (B, N, O) -> actions (B, N, 2) that evaluate.rollout drives:
    the observation normalised with the frozen statistics (mean, var of shape (O,)) and clipped
    as in training, the actor's mean clipped to the action box, in float32 as in training."""
    mean, scale = np.asarray(mean, np.float64), np.sqrt(np.asarray(var, np.float64) + eps)

    def policy(obs):
        x = np.clip((np.asarray(obs, np.float64) - mean) / scale, -CLIP, CLIP).astype(np.float32)
        with torch.no_grad():
            return np.clip(agent.actor_mean(torch.as_tensor(x)).numpy().astype(float), -1.0, 1.0)
    return policy


def frozen_policy(agent: Agent, obs_norm):
    """:func:`policy_fn` with the observation statistics of this moment."""
    rms = obs_norm.obs_rms
    return policy_fn(agent, rms.mean.copy(), rms.var.copy(), obs_norm.epsilon)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot-steps", type=int, default=6_000_000, help="training budget in robot-steps (sub-environment steps)")
    ap.add_argument("--worlds", type=int, default=32, help="formation worlds W (W N = 128 robots for N = 4)")
    ap.add_argument("--rollout", type=int, default=125, help="vector steps per PPO iteration (128 robots x 125 = 16,000 robot-steps)")
    ap.add_argument("--minibatches", type=int, default=32)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--gae-lambda", type=float, default=0.95)
    ap.add_argument("--clip", type=float, default=0.2)
    ap.add_argument("--ent-coef", type=float, default=0.0)
    ap.add_argument("--vf-coef", type=float, default=0.5)
    ap.add_argument("--max-grad-norm", type=float, default=0.5)
    ap.add_argument("--preset", default="horizon")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--curve-every", type=int, default=400_000,
                    help="robot-steps between learning-curve evaluations (benchmarks/learning_curves.py)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: the machine is shared)")
    ap.add_argument("--out", type=Path, default=None, help="write the results JSON here")
    args = ap.parse_args(argv)
    for name in ("robot_steps", "worlds", "rollout", "minibatches", "epochs", "curve_every", "threads"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be an integer >= 1, got {getattr(args, name)}")

    commit = git_commit()                           # the code that runs (before later commits)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)          # the minibatch permutations
    base = vector_env(args.worlds, preset=args.preset)
    envs, obs_norm = wrap(base, args.gamma)
    n, O = envs.num_envs, envs.single_observation_space.shape[0]
    A = envs.single_action_space.shape[0]
    T = args.rollout
    batch = n * T
    iterations = max(1, args.robot_steps // batch)
    agent = Agent(O, A)
    opt = torch.optim.Adam(agent.parameters(), lr=args.lr, eps=1e-5)

    obs_buf = torch.zeros((T, n, O))
    act_buf = torch.zeros((T, n, A))
    logp_buf, rew_buf, val_buf = (torch.zeros((T, n)) for _ in range(3))
    term_buf, done_buf, valid_buf = (torch.zeros((T, n)) for _ in range(3))

    obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(obs)
    pending = np.zeros(n, bool)             # the sub-environments whose next step is an autoreset
    finished = []                           # raw episode returns (RecordEpisodeStatistics)
    curve, next_curve = [], args.curve_every
    t_start = time.perf_counter()
    env_seconds = 0.0
    for it in range(1, iterations + 1):
        opt.param_groups[0]["lr"] = args.lr * (1.0 - (it - 1.0) / iterations)   # CleanRL's annealing
        for t in range(T):
            obs_buf[t] = next_obs
            valid_buf[t] = torch.as_tensor(~pending, dtype=torch.float32)
            with torch.no_grad():
                action, logp, _, value = agent.act(next_obs)
            act_buf[t], logp_buf[t], val_buf[t] = action, logp, value
            t0 = time.perf_counter()
            obs, rew, term, trunc, info = envs.step(action.numpy())     # ClipAction clips
            env_seconds += time.perf_counter() - t0
            rew_buf[t] = torch.as_tensor(rew, dtype=torch.float32)
            term_buf[t] = torch.as_tensor(term, dtype=torch.float32)
            done_buf[t] = torch.as_tensor(term | trunc, dtype=torch.float32)
            if "episode" in info:
                finished.extend(info["episode"]["r"][info["_episode"]].tolist())
            pending = term | trunc
            next_obs = torch.as_tensor(obs)
        # GAE: V(s_t+1) of step t is the value of the observation the step returned (for a
        # truncated robot its real last state); the autoreset steps get no advantage
        with torch.no_grad():
            next_value = agent.value(next_obs)
            values_next = torch.cat([val_buf[1:], next_value[None]])
            adv = torch.zeros((T, n))
            last = torch.zeros(n)
            for t in reversed(range(T)):
                delta = rew_buf[t] + args.gamma * values_next[t] * (1.0 - term_buf[t]) - val_buf[t]
                last = (delta + args.gamma * args.gae_lambda * (1.0 - done_buf[t]) * last) * valid_buf[t]
                adv[t] = last
            ret = adv + val_buf
        keep = valid_buf.reshape(-1) > 0
        b_obs, b_act = obs_buf.reshape(-1, O)[keep], act_buf.reshape(-1, A)[keep]
        b_logp, b_adv = logp_buf.reshape(-1)[keep], adv.reshape(-1)[keep]
        b_ret, b_val = ret.reshape(-1)[keep], val_buf.reshape(-1)[keep]
        m = len(b_obs)
        mb = -(-m // args.minibatches)     # 32 minibatches of the batch less its dropped steps
        for _ in range(args.epochs):
            perm = torch.as_tensor(rng.permutation(m))
            for s in range(0, m, mb):
                idx = perm[s:s + mb]
                _, logp, ent, v = agent.act(b_obs[idx], b_act[idx])
                ratio = (logp - b_logp[idx]).exp()
                a = b_adv[idx]
                a = (a - a.mean()) / (a.std() + 1e-8)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - args.clip, 1 + args.clip)).mean()
                v_clip = b_val[idx] + (v - b_val[idx]).clamp(-args.clip, args.clip)
                v_loss = 0.5 * torch.max((v - b_ret[idx]) ** 2, (v_clip - b_ret[idx]) ** 2).mean()
                loss = pg - args.ent_coef * ent.mean() + args.vf_coef * v_loss
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                opt.step()
        if it * batch >= next_curve or it == iterations:
            while next_curve <= it * batch:
                next_curve += args.curve_every
            recent = finished[-4 * n:]
            point = curve_point(frozen_policy(agent, obs_norm), base.config, it * batch,
                                seconds=time.perf_counter() - t_start,
                                train_return_per_robot=float(np.mean(recent)) if recent else None)
            curve.append(point)
            print(json.dumps(point), flush=True)
    train_seconds = time.perf_counter() - t_start
    final = evaluate_policy(frozen_policy(agent, obs_norm), "random", env=base.config, episodes=100, seed=0)
    out = {
        "what": "CleanRL's ppo_continuous_action, parameter sharing over the robots, vector_env(preset=%r)" % args.preset,
        "command": "benchmarks/ppo_baseline.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "iterations": iterations, "robot_steps": iterations * batch,
        "train_seconds": train_seconds, "env_seconds": env_seconds,
        "evaluation": {"starts": "formation_np.evaluation.rollouts.evaluate_policy, random, seed 0, 100 starts, 40 s",
                       **final},
        "curve_starts": CURVE_STARTS_TEXT,
        "curve": curve,
        "torch": torch.__version__, "numpy": np.__version__, "python": platform.python_version(),
        "commit": commit,
    }
    if args.out is not None:
        write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("robot_steps", "train_seconds")} | {
        k: final[k] for k in ("success_rate", "collision_rate", "final_error_mean", "min_pair_distance")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
