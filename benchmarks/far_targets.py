"""What a learned policy commands when its target is far: measured against the training starts.

    python benchmarks/far_targets.py [--checkpoint PATH | --policy swarm] [--error-clip M] [--json OUT]

A robot alone (every neighbour slot empty) with its target d m away, in 16 directions of its
own frame, d from 0.1 to 12 m: the policy's velocity set-point v (``EnvConfig.action =
"velocity"``), its speed |v| (m/s, capped at v_max) and the angle between v and the direction
to the target (degrees; 0: straight at it). Beside it, how far the training starts put a robot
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
from formation_np.evaluation.rollouts import load_policy, random_starts, shipped_checkpoint
from formation_np.world.observation import capped, observation_slices
from formation_np.world.scenario import Scenario, load_scenario
from formation_np.world.tasks import random_offsets

DISTANCES = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 8.0, 12.0)
DIRECTIONS = 16
SWARM48 = "formation_np/scenarios/swarm/grid_turned48.json"


#: the scenes of :func:`scene`: no neighbour; one standing 0.8 m ahead on the way to the target;
#: one 1.2 m ahead driving at the robot at 1 m/s (positions m, velocities m/s, in the direction
#: of the target; 5 cm to the side, so that "ahead" is not a knife's edge)
SCENES = {"alone": None, "standing 0.8 m ahead": ((0.8, 0.05), (0.0, 0.0)),
          "closing from 1.2 m at 1 m/s": ((1.2, 0.05), (-1.0, 0.0))}


def scene(env_cfg, d: float, neighbour, directions: int = DIRECTIONS) -> np.ndarray:
    """Observations (directions, 1, O) of a robot at rest, its reference still, its target d m
    away, the whole scene turned to ``directions`` directions of the robot's frame: the "nearest"
    observation with the error (capped at ``env_cfg.error_clip`` if set, as the world observes
    it) and, if ``neighbour`` = (position, velocity) in the target's direction is given, that
    neighbour in the first slot (the others empty: zeros, mask 0, as the world pads them)."""
    ang = 2 * np.pi * np.arange(directions) / directions
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    turn = lambda x, y: np.concatenate([c * x - s * y, s * x + c * y], 1)   # noqa: E731  (directions, 2)
    sl = observation_slices(2, env_cfg.observation, env_cfg.robot, env_cfg.k_nearest,
                            env_cfg.own_state, env_cfg.crowd_sectors)
    obs = np.zeros((directions, 1, max(t.stop for t in sl.values())))
    obs[:, 0, sl["error"]] = capped(turn(d, 0.0), env_cfg.error_clip)
    if neighbour is not None:
        (px, py), (vx, vy) = neighbour
        obs[:, 0, sl["rel_pos"].start:sl["rel_pos"].start + 2] = turn(px, py)
        obs[:, 0, sl["rel_vel"].start:sl["rel_vel"].start + 2] = turn(vx, vy)
        obs[:, 0, sl["mask"].start] = 1.0
    if "heading" in sl:                                              # facing along its frame
        obs[:, 0, sl["heading"]] = [1.0, 0.0]
    return obs


def field(policy, env_cfg, distances=DISTANCES) -> list:
    """Rows {distance, scene: (forward, side)}: the velocity set-point of every :data:`SCENES`
    scene, turned back into the direction of the target and averaged over the directions, m/s
    (forward: towards the target; side: |across|), for a velocity set-point of v_max = 1 m/s."""
    rows = []
    for d in distances:
        row = {"distance": d}
        for name, nb in SCENES.items():
            obs = scene(env_cfg, d, nb)
            ang = 2 * np.pi * np.arange(obs.shape[0]) / obs.shape[0]
            v = policy(obs)[:, 0]
            v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1.0)   # |v| capped at v_max
            fwd = v[:, 0] * np.cos(ang) + v[:, 1] * np.sin(ang)
            side = -v[:, 0] * np.sin(ang) + v[:, 1] * np.cos(ang)
            row[name] = (float(fwd.mean()), float(np.abs(side).mean()))
        rows.append(row)
    return rows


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
    ap.add_argument("--policy", default="swarm", help="a shipped policy (default: swarm)")
    ap.add_argument("--error-clip", type=cli.finite_float, default=None, metavar="M",
                    help="the target seen at most M m away (default: the checkpoint's setting)")
    ap.add_argument("--json", type=cli.nonempty, default=None, help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    out = None if args.json is None else cli.output_file(args.json, "--json")
    policy, cfg, _ = load_policy(args.checkpoint or shipped_checkpoint(args.policy))
    if cfg.env.observation != "nearest" or cfg.env.action != "velocity":
        raise ValueError("the policy must observe 'nearest' and command a velocity set-point (the "
                         f"general and swarm presets), got {cfg.env.observation!r} / {cfg.env.action!r}")
    exact = cfg.env.replace(error_clip=0.0)
    worlds = {"as trained": exact}
    clip = cfg.env.error_clip if args.error_clip is None else args.error_clip
    if clip:
        worlds[f"error_clip {clip:g} m"] = exact.replace(error_clip=clip)
    result = {"start_distances": start_distances(cfg), "fields": {}}
    for name, q in result["start_distances"].items():
        print(f"|p^d - p| at t = 0, {name}: 50 % {q[0]:.2f} m, 95 % {q[1]:.2f} m, 99 % {q[2]:.2f} m")
    for name, env_cfg in worlds.items():
        rows = field(policy, env_cfg)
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
