"""Why a learned policy moves at its target: measured, not guessed.

    python benchmarks/at_rest.py [--checkpoint PATH | --policy general] [--episodes 100] [--formation FILE]

On random starts of a formation (the square by default; 40 s rollouts, seed 0) it prints the
quality metrics of the policy as it is and with one input taken away at a time, so that what
keeps it moving shows as the change it makes:

* the neighbours' relative velocities zeroed (their motion fed back through the observation);
* every neighbour slot emptied (the robot alone: its own controller);
* its own velocity inputs zeroed.

Then the policy's output at the rest state itself: every robot placed exactly on its target,
every velocity zero, the neighbours on theirs. With a velocity set-point action
(``EnvConfig.action = "velocity"``) that output *is* the speed at which the robot leaves the
target, so its mean is the floor of ``steady_speed_rms``; the slope of the output along the
robot's own error tells whether the target is a stable rest point. The share of the second
half's robot-steps with a neighbour inside the safe distance says whether the collision rule
can be at work there.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from formation_np import cli
from formation_np.world.env import FormationEnv, nearest_distances
from formation_np.evaluation.rollouts import (EVAL_SECONDS, load_policy, metrics, random_starts,
                                              rollout, shipped_checkpoint)
from formation_np.world.scenario import load_scenario, paper_scenario


def masked(policy, sl: dict, names: tuple):
    """``policy`` with the observation entries ``names`` set to zero."""
    def pol(o):
        o = o.copy()
        for n in names:
            o[..., sl[n]] = 0.0
        return policy(o)
    return pol


def rest_state(scenario, env_cfg, theta: np.ndarray) -> np.ndarray:
    """Observations (B, N, O) of every robot on its target at rest, headings ``theta`` (B, N)."""
    B = theta.shape[0]
    env = FormationEnv(scenario, env_cfg, B)
    env.set_state(np.arange(B), np.broadcast_to(scenario.targets(), (B, scenario.n_agents, 2)), theta)
    return env.observe()


def output_slope(policy, obs: np.ndarray, sl: dict, h: float = 0.01) -> float:
    """Mean d a_x / d e_x and d a_y / d e_y at ``obs`` (1/m, central differences of step h m)."""
    out = []
    for ax in range(2):
        plus, minus = obs.copy(), obs.copy()
        plus[..., sl["error"].start + ax] += h
        minus[..., sl["error"].start + ax] -= h
        out.append((policy(plus)[..., ax] - policy(minus)[..., ax]) / (2 * h))
    return float(np.mean(out))


@cli.one_line_errors("python benchmarks/at_rest.py")
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python benchmarks/at_rest.py", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="a checkpoint .npz (default: --policy's)")
    ap.add_argument("--policy", default="general", help="a shipped policy (default: general)")
    ap.add_argument("--episodes", type=cli.positive_int, default=100)
    ap.add_argument("--formation", default=None, help="a scenario file (default: the paper's square)")
    args = ap.parse_args(argv)
    from formation_np.blas_threads import cli_default
    cli_default(None)
    policy, cfg, _ = load_policy(args.checkpoint or shipped_checkpoint(args.policy))
    env_cfg = cfg.env
    sc = paper_scenario() if args.formation is None else load_scenario(args.formation)
    sl = FormationEnv(sc, env_cfg).obs_slices()
    p, th = random_starts(np.random.default_rng(0), args.episodes, sc, env_cfg)
    steps = int(round(EVAL_SECONDS / env_cfg.dt))
    variants = [("as trained", ())]
    if "rel_vel" in sl:
        variants.append(("neighbours' velocities zeroed", ("rel_vel",)))
        variants.append(("no neighbours (slots empty)", ("rel_pos", "rel_vel") + (("mask",) if "mask" in sl else ())))
    variants.append(("own velocity inputs zeroed", tuple(n for n in ("q", "vel") if n in sl)))
    print(f"{'policy':32s} success  speed RMS   sign flips  path ratio  final err")
    final = None
    for name, drop in variants:
        ro = rollout(masked(policy, sl, drop), sc, env_cfg, steps, p, th)
        m = metrics(ro)
        final = ro if final is None else final
        print(f"{name:32s} {m['success_rate']:7.2f}  {100 * m['steady_speed_rms']:6.2f} cm/s  "
              f"{m['action_sign_flip_rate']:10.3f}  {m['path_length_ratio']:10.3f}  "
              f"{100 * m['final_error_mean']:6.2f} cm")
    half = final.p[final.p.shape[0] // 2:]
    inside = float((nearest_distances(half.reshape(-1, *half.shape[2:])) < sc.safe_distance).mean())
    obs = rest_state(sc, env_cfg, final.theta[-1])
    a = policy(obs)
    speed = np.linalg.norm(a, axis=-1)
    print(f"output at the rest state (every robot on its target, at rest): |a| mean {speed.mean():.4f}, "
          f"90th percentile {np.percentile(speed, 90):.4f} (units of the full scale)")
    if env_cfg.action == "velocity":
        v = speed if env_cfg.velocity_map == "linear" else speed ** 2
        print(f"  -> the set-point speed there ({env_cfg.velocity_map} map): {100 * v.mean():.2f} cm/s mean")
    print(f"slope of the output along the own error there: {output_slope(policy, obs, sl):.2f} per m")
    print(f"second half's robot-steps with a neighbour inside the safe distance: {100 * inside:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
