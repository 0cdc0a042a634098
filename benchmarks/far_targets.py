"""What a learned policy commands when its target is far: measured against the training starts.

    python benchmarks/far_targets.py [--checkpoint PATH | --policy swarm] [--error-clip M] [--json OUT]

A robot with its target d m ahead (0.1 to 12 m), alone, with a neighbour standing 0.8 m
ahead, and with one closing in from 1.2 m at 1 m/s (the scenes of
:mod:`formation_np.evaluation.probes`, each turned to 16 directions of the robot's frame): the
policy's velocity set-point (``EnvConfig.action = "velocity"``) towards the target and across,
m/s. A policy that brakes for the neighbour near its target but not far from it lets a far
target drown its neighbours. Beside it, how far the training starts put a robot
from its target: the 50th, 95th and 99th percentiles of |p^d - p| at t = 0 over random starts
of formations of 3 to 8 robots drawn as training draws them (:mod:`formation_np.world.tasks`)
and of a 48-robot formation in its start box.

A policy answers only where training asked: beyond the starts' distances its set-point is
whatever the network extrapolates. With ``--error-clip M`` the robot sees its target at most M
m away in its direction (``EnvConfig.error_clip``): the far rows then repeat the row at M.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from formation_np import cli
from formation_np.evaluation.rollouts import load_policy, random_starts, shipped_checkpoint, with_error_clip
from formation_np.evaluation.probes import SCENES, target_field
from formation_np.world.scenario import Scenario, load_scenario
from formation_np.world.tasks import random_offsets

SWARM48 = "formation_np/scenarios/swarm/grid_turned48.json"


def start_distances(cfg, seed: int = 0, draws: int = 400) -> dict:
    """Percentiles (50, 95, 99) of |p^d - p| at t = 0, m: over ``draws`` random formations of
    the training distribution (one random start each) and over ``draws // 8`` random starts
    of a 48-robot formation."""
    rng = np.random.default_rng(seed)
    tasks, env_cfg = cfg.tasks, cfg.env
    small = []
    for _ in range(draws):
        n = int(rng.integers(tasks.n_min, tasks.n_max + 1))
        f, _ = random_offsets(rng, n, tasks)
        sc = Scenario(initial_positions=f + 10.0, offsets=f)        # the start is drawn below
        p, _ = random_starts(rng, 1, sc, env_cfg)
        small.append(np.linalg.norm(p[0] - sc.targets(), axis=-1))
    big = load_scenario(SWARM48)
    p, _ = random_starts(rng, max(draws // 8, 1), big, env_cfg)
    large = np.linalg.norm(p - big.targets()[None], axis=-1)
    pct = lambda x: [float(v) for v in np.percentile(np.concatenate([np.ravel(a) for a in x]), (50, 95, 99))]  # noqa: E731
    return {"training (3-8 robots)": pct(small), "48 robots": pct([large])}


@cli.one_line_errors("python benchmarks/far_targets.py")       # bad input: one line, exit 2
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python benchmarks/far_targets.py", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=cli.nonempty, default=None, help="a policy of the 'nearest' observation")
    ap.add_argument("--policy", default=None, help="a shipped policy (default: swarm; not with --checkpoint)")
    ap.add_argument("--error-clip", type=cli.finite_float, default=None, metavar="M",
                    help="the target seen at most M m away (default: the checkpoint's setting)")
    ap.add_argument("--json", type=cli.nonempty, default=None, help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    if args.checkpoint is not None and args.policy is not None:
        raise ValueError("--checkpoint and --policy both name a policy: give one")
    path = args.checkpoint or shipped_checkpoint(args.policy or "swarm")
    policy, cfg, _ = load_policy(path)
    if cfg.env.observation != "nearest" or cfg.env.action != "velocity":
        raise ValueError("the policy must observe 'nearest' and command a velocity set-point (the "
                         f"general and swarm presets), got {cfg.env.observation!r} / {cfg.env.action!r}")
    deployed = with_error_clip(cfg, args.error_clip)          # (refused here: a bad --error-clip)
    out = None if args.json is None else cli.output_file(args.json, "--json", {"--checkpoint": path})
    exact = cfg.env.replace(error_clip=0.0)
    # a policy trained with its actor's view capped (actor_error_clip) caps it itself, always
    own = f" (its actor caps the error at {cfg.actor_error_clip:g} m)" if cfg.actor_error_clip else ""
    worlds = {"as trained" + own: exact}
    if deployed.error_clip:
        worlds[f"error_clip {deployed.error_clip:g} m"] = deployed
    result = {"checkpoint": str(path), "error_clip": deployed.error_clip,
              "start_distances": start_distances(cfg), "fields": {}}
    for name, q in result["start_distances"].items():
        print(f"|p^d - p| at t = 0, {name}: 50 % {q[0]:.2f} m, 95 % {q[1]:.2f} m, 99 % {q[2]:.2f} m")
    for name, env_cfg in worlds.items():
        rows = target_field(policy, env_cfg)
        result["fields"][name] = rows
        print(f"\n{name}: the set-point (forward, side) m/s, its target d m ahead (16 directions)")
        print(f"{'d (m)':>7}" + "".join(f"{n:>30}" for n in SCENES))
        for r in rows:
            print(f"{r['distance']:7.2f}" + "".join(f"{'(%+.2f, %.2f)' % r[n]:>30}" for n in SCENES))
    if out is not None:
        cli.write_atomic(out, cli.dumps(result) + "\n", arg="--json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
