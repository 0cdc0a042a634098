"""What a learned policy commands in a scene built by hand: a robot, its target d m ahead, and
at most one neighbour, in the "nearest" observation.

A policy is a function of its observation, so its answer to a situation can be read off
without a rollout: build the observation the world would give and call the policy. The scenes
here ask one question of a velocity set-point policy (``EnvConfig.action = "velocity"``):
does it brake for a neighbour on its way, and does that depend on how far its target is?

    rows = target_field(policy, env_cfg)       # env_cfg: the policy's EnvConfig
    rows[-1]["closing from 1.2 m at 1 m/s"]    # (forward, side) m/s with the target 12 m ahead

Measured on the shipped `swarm` policy (``benchmarks/far_targets.py``): with its target 2 m or
more ahead it keeps 0.86-0.92 m/s towards it whether the way is clear or a neighbour stands
0.8 m ahead; with the target 0.75 m ahead it slows to 0.49 m/s for that neighbour. A far target
drowns the neighbours; ``EnvConfig.error_clip`` (the target seen at most that far) gives every
robot the braking it has near its target.
"""
from __future__ import annotations

import numpy as np

from formation_np.world.observation import capped, observation_slices

#: the scenes of :func:`scene`: no neighbour; one standing 0.8 m ahead on the way to the target;
#: one 1.2 m ahead driving at the robot at 1 m/s (positions m, velocities m/s, in the direction
#: of the target; 5 cm to the side, so that "ahead" is not a knife's edge)
SCENES = {"alone": None, "standing 0.8 m ahead": ((0.8, 0.05), (0.0, 0.0)),
          "closing from 1.2 m at 1 m/s": ((1.2, 0.05), (-1.0, 0.0))}
#: target distances of :func:`target_field`, m
DISTANCES = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 8.0, 12.0)


def scene(env_cfg, d: float, neighbour=None, directions: int = 16) -> np.ndarray:
    """Observations (directions, 1, O) of a robot at rest, its reference still, its target d m
    away, the whole scene turned to ``directions`` directions of the robot's frame: the
    "nearest" observation of ``env_cfg`` with the error (capped at ``env_cfg.error_clip`` if
    set, as the world observes it) and, if ``neighbour`` = ((x, y) m, (vx, vy) m/s) in the
    target's direction is given, that neighbour in the first slot (the others empty: zeros,
    mask 0, as the world pads them). No crowd map (``crowd_sectors`` must be 0)."""
    if env_cfg.observation != "nearest" or env_cfg.crowd_sectors:
        raise ValueError("a scene is a 'nearest' observation without the crowd map, got "
                         f"observation={env_cfg.observation!r}, crowd_sectors={env_cfg.crowd_sectors}")
    ang = 2 * np.pi * np.arange(directions) / directions
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]

    def turn(x, y):                                              # (directions, 2)
        return np.concatenate([c * x - s * y, s * x + c * y], 1)

    sl = observation_slices(2, env_cfg.observation, env_cfg.robot, env_cfg.k_nearest, env_cfg.own_state)
    obs = np.zeros((directions, 1, max(t.stop for t in sl.values())))
    obs[:, 0, sl["error"]] = capped(turn(d, 0.0), env_cfg.error_clip)
    if neighbour is not None:
        (px, py), (vx, vy) = neighbour
        obs[:, 0, sl["rel_pos"].start:sl["rel_pos"].start + 2] = turn(px, py)
        obs[:, 0, sl["rel_vel"].start:sl["rel_vel"].start + 2] = turn(vx, vy)
        obs[:, 0, sl["mask"].start] = 1.0
    if "heading" in sl:                                          # facing along its frame
        obs[:, 0, sl["heading"]] = [1.0, 0.0]
    return obs


def target_field(policy, env_cfg, distances=DISTANCES, scenes=SCENES) -> list:
    """Rows {"distance": d, scene name: (forward, side)}: the velocity set-point of ``policy``
    in every scene of ``scenes`` (:func:`scene`), turned back into the direction of the target
    and averaged over the directions, in units of v_max (m/s at the shipped v_max = 1 m/s):
    forward towards the target, side the mean |component across|; the set-point's length
    capped at 1, as the world caps it."""
    rows = []
    for d in distances:
        row = {"distance": float(d)}
        for name, nb in scenes.items():
            obs = scene(env_cfg, d, nb)
            ang = 2 * np.pi * np.arange(obs.shape[0]) / obs.shape[0]
            v = policy(obs)[:, 0]
            v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1.0)
            fwd = v[:, 0] * np.cos(ang) + v[:, 1] * np.sin(ang)
            side = -v[:, 0] * np.sin(ang) + v[:, 1] * np.cos(ang)
            row[name] = (float(fwd.mean()), float(np.abs(side).mean()))
        rows.append(row)
    return rows
