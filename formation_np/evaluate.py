"""Deterministic rollouts of a policy, their metrics, and the evaluation CLI.

``python -m formation_np.evaluate [--checkpoint PATH] [--scenario paper|random|FILE]
[--robot unicycle|point] [--episodes K] [--seed S] [--steps T] [--json]``

A rollout runs the noise-free policy for T steps (default 40 s of simulated time) and does not
stop at a collision, so the metrics see the whole path. Success of a rollout: every robot within
``SUCCESS_TOL`` (0.1 m) of its desired position at the end, and no pair ever below
``MIN_PAIR`` (0.4 m).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation_np.config import EnvConfig
from formation_np.env import FormationEnv, pair_distances
from formation_np.scenario import Scenario, load_scenario, paper_scenario, random_positions

SUCCESS_TOL = 0.1
MIN_PAIR = 0.4
EVAL_SECONDS = 40.0


@dataclass
class Rollout:
    """What happened in B rollouts of T steps. Arrays are indexed [t, b, robot, ...]:
    p (T+1, B, N, 2) m, theta (T+1, B, N) rad, vel (T+1, B, N, 2) m/s (actual, of the off-axle
    point), desired (T+1, B, N, 2) m, action (T, B, N, 2) policy outputs, reward (T, B, N),
    collided (T, B, N) bool; dt in s."""
    p: np.ndarray
    theta: np.ndarray
    vel: np.ndarray
    desired: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    collided: np.ndarray
    dt: float


def rollout(policy, scenario: Scenario, config: EnvConfig, steps: int, starts=None,
            headings=None) -> Rollout:
    """Run ``policy(obs (B, N, O)) -> actions (B, N, 2)`` from ``starts`` (B, N, 2) (default: the
    scenario's start) with ``headings`` (B, N) (default: the scenario's) for ``steps`` steps."""
    starts = scenario.initial_positions[None] if starts is None else np.asarray(starts, float)
    B = starts.shape[0]
    headings = (np.broadcast_to(scenario.initial_headings, (B, scenario.n_agents))
                if headings is None else np.asarray(headings, float))
    env = FormationEnv(scenario, config.replace(episode_steps=max(int(steps), 1)), B)
    env.set_state(np.arange(B), starts, headings)
    rec = {k: [] for k in ("p", "theta", "vel", "desired", "action", "reward", "collided")}

    def snap():
        rec["p"].append(env.p.copy())
        rec["theta"].append(env.theta.copy())
        rec["vel"].append(env.vel.copy())
        rec["desired"].append(env.desired())

    obs = env.observe()
    snap()
    for _ in range(int(steps)):
        a = policy(obs)
        obs, r, collided, _, _ = env.step(a)
        rec["action"].append(a)
        rec["reward"].append(r)
        rec["collided"].append(collided)
        snap()
    return Rollout(**{k: np.array(v) for k, v in rec.items()}, dt=config.dt)


def metrics(ro: Rollout, success_tol: float = SUCCESS_TOL, min_pair: float = MIN_PAIR) -> dict:
    """The evaluation metrics of the rollouts in ``ro`` (units: m, s)."""
    err = np.linalg.norm(ro.p - ro.desired, axis=-1)                     # (T+1, B, N)
    final = err[-1]                                                      # (B, N)
    pair_min = pair_distances(ro.p).min(axis=(2, 3))                     # (T+1, B)
    min_pair_per = pair_min.min(0)                                       # (B,)
    success = (final.max(1) <= success_tol) & (min_pair_per >= min_pair)
    inside = err.max(2) <= success_tol                                   # (T+1, B) all robots in
    # settling: first time after which every robot stays within the tolerance (inf if never)
    stays = np.flip(np.logical_and.accumulate(np.flip(inside, 0), 0), 0)
    settle = np.where(stays.any(0), stays.argmax(0) * ro.dt, np.inf)
    path = np.linalg.norm(np.diff(ro.p, axis=0), axis=-1).sum(0)         # (B, N)
    effort = (ro.action ** 2).sum(-1).sum(0) * ro.dt                     # (B, N)
    finite = settle[np.isfinite(settle)]
    return {
        "episodes": int(final.shape[0]),
        "success_rate": float(success.mean()),
        "collision_rate": float((min_pair_per < min_pair).mean()),
        "final_error_mean": float(final.mean()),
        "final_error_max": float(final.max()),
        "settling_time_mean": float(finite.mean()) if finite.size else None,
        "settled_rate": float(np.isfinite(settle).mean()),
        "min_pair_distance": float(min_pair_per.min()),
        "path_length_mean": float(path.mean()),
        "control_effort_mean": float(effort.mean()),
    }


def random_starts(rng: np.random.Generator, k: int, scenario: Scenario, config: EnvConfig):
    """k random starts (positions (k, N, 2), headings (k, N)) drawn like the training resets."""
    p = random_positions(rng, k, scenario.n_agents, config.random_half_width, config.random_min_separation)
    th = rng.uniform(-np.pi, np.pi, (k, scenario.n_agents)) if config.random_headings \
        else np.broadcast_to(scenario.initial_headings, (k, scenario.n_agents)).copy()
    return p, th


# ---- CLI --------------------------------------------------------------------------------------
def print_report(d: dict, as_json: bool) -> None:
    """One JSON object, or one 'key: value' line per entry (the CLIs' two output forms)."""
    if as_json:
        print(json.dumps(d))
    else:
        width = max(map(len, d)) + 2
        for key, v in d.items():
            print(f"{key:>{width}}: {v}")


def shipped_checkpoint(robot: str) -> Path:
    """The policy shipped in the package for ``robot``."""
    return Path(__file__).parent / "weights" / f"{robot}.npz"


def load_policy(path):
    """A deterministic policy function and its TrainConfig from a checkpoint file."""
    from formation_np import checkpoint
    from formation_np.maddpg import MADDPG
    arrays, cfg, meta = checkpoint.load(path)
    if "n_agents" not in meta or "obs_dim" not in meta:
        raise ValueError(f"checkpoint {path} does not say its n_agents and obs_dim")
    agent = MADDPG(meta["n_agents"], meta["obs_dim"], 2, cfg, np.random.default_rng(0))
    agent.load_arrays(arrays, policy_only=True)
    return agent.policy, cfg, meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m formation_np.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", help="checkpoint .npz (default: the weights shipped for --robot)")
    ap.add_argument("--scenario", default="paper", help="paper | random | path to a scenario JSON file")
    ap.add_argument("--robot", default="unicycle", choices=["unicycle", "point"])
    ap.add_argument("--episodes", type=int, default=None,
                    help="rollouts (default: 1 for the paper start, 100 for random starts)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    ap.add_argument("--steps", type=int, default=None, help="steps a rollout (default: 40 s)")
    ap.add_argument("--shift", type=float, nargs=3, metavar=("X", "Y", "THETA"), default=None,
                    help="move and turn the formation's reference to [x_c, y_c, theta_c]")
    ap.add_argument("--controller", default="learned", choices=["learned", "pd_potential", "orca"],
                    help="the learned policy (default) or a classical baseline (formation_np.baselines)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    try:
        path = args.checkpoint or shipped_checkpoint(args.robot)
        policy, cfg, meta = load_policy(path)
        env_cfg = cfg.env.replace(robot=args.robot)
        if args.scenario in ("paper", "random"):
            scenario = paper_scenario()
        else:
            scenario = load_scenario(args.scenario)
        if scenario.n_agents != meta["n_agents"]:
            raise ValueError(f"the scenario has {scenario.n_agents} robots, the policy was trained for {meta['n_agents']}")
        steps = args.steps if args.steps is not None else int(round(EVAL_SECONDS / env_cfg.dt))
        if steps < 1:
            raise ValueError("--steps must be >= 1")
        env_probe = FormationEnv(scenario, env_cfg)
        if env_probe.obs_dim != meta["obs_dim"]:
            raise ValueError(f"the policy observes {meta['obs_dim']} numbers, the {args.robot} "
                             f"world gives {env_probe.obs_dim}: use the checkpoint trained for it")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    if args.scenario == "random":
        k = args.episodes or 100
        starts, headings = random_starts(rng, k, scenario, env_cfg)
    else:
        k = args.episodes or 1
        starts = np.broadcast_to(scenario.initial_positions, (k, scenario.n_agents, 2))
        headings = np.broadcast_to(scenario.initial_headings, (k, scenario.n_agents))
    if args.shift is not None:
        x, y, th = args.shift
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        scenario = scenario.with_reference(np.array([x, y, th]) + scenario.reference)
        starts = starts @ R.T + [x, y]
        headings = headings + th
    if args.controller != "learned":
        from formation_np.baselines import CONTROLLERS
        policy = CONTROLLERS[args.controller](env_cfg)
    m = metrics(rollout(policy, scenario, env_cfg, steps, starts, headings))
    m.update(controller=args.controller, checkpoint=str(path) if args.controller == "learned" else None,
             robot=args.robot, scenario=args.scenario, steps=steps)
    print_report(m, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
