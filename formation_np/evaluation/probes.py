"""What a learned policy commands in a scene built by hand: a robot, its target d m ahead, and
at most one neighbour, in the "nearest" observation.

A policy is a function of its observation, so its answer to a situation can be read off
without a rollout: build the observation the world would give and call the policy. The scenes
here ask one question of a velocity set-point policy (``EnvConfig.action = "velocity"``):
does it brake for a neighbour on its way, and does that depend on how far its target is?

    rows = target_field(policy, env_cfg)       # env_cfg: the policy's EnvConfig
    rows[-1]["standing 0.8 m ahead"]           # (forward, side) m/s with the target 12 m ahead

Measured on the shipped `swarm` weights as trained (``error_clip = 0``; ``python
benchmarks/far_targets.py --error-clip 0``): with its target 0.75 m ahead it slows from 0.91 to
0.53 m/s for a robot standing 0.8 m ahead; with its target 2 m or more ahead only to 0.74-0.81
m/s, and for a robot closing head-on it hardly slows (0.92-0.96 m/s). A far target drowns the
neighbours; ``EnvConfig.error_clip`` (the target seen at most that far; the shipped files carry
0.75 m, with which every far row repeats the row at 0.75 m) gives every robot the braking it
has near its target.
"""
from __future__ import annotations

import numpy as np

from formation_np.world.observation import capped, observation_slices

#: robots standing 2 m to the robot's left, right and behind, off its way: they fill the
#: neighbour slots that a scene's own neighbour leaves (in a crowd every slot holds a robot;
#: an empty slot is a team of fewer than four, which no crowd is)
BYSTANDERS = (((0.0, 2.0), (0.0, 0.0)), ((0.0, -2.0), (0.0, 0.0)), ((-2.0, 0.0), (0.0, 0.0)))
#: the scenes of :func:`scene`, each a list of neighbours ((x, y) m, (vx, vy) m/s) in the
#: direction of the target, nearest first: the way clear (only the bystanders); a robot standing
#: 0.8 m ahead on the way; one 1.2 m ahead driving at the robot at 1 m/s (5 cm to the side, so
#: that "ahead" is not a knife's edge), the bystanders behind them
SCENES = {"way clear": BYSTANDERS,
          "standing 0.8 m ahead": (((0.8, 0.05), (0.0, 0.0)),) + BYSTANDERS,
          "closing from 1.2 m at 1 m/s": (((1.2, 0.05), (-1.0, 0.0)),) + BYSTANDERS}
#: target distances of :func:`target_field`, m
DISTANCES = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 8.0, 12.0)


def scene(env_cfg, d: float, neighbours=(), directions: int = 16) -> np.ndarray:
    """Observations (directions, 1, O) of a robot at rest, its reference still, its target d m
    away, the whole scene (and the robot's heading) turned to ``directions`` directions of the
    robot's frame — the learned network is not exactly invariant to turning, so one direction
    alone could mislead: the "nearest" observation of ``env_cfg`` with the error (capped at
    ``env_cfg.error_clip`` if set, as the world observes it) and the ``neighbours``, a sequence
    of ((x, y) m, (vx, vy) m/s) in the target's direction, nearest first, in the first slots
    (the first ``k_nearest`` of them; slots left over are empty: zeros, mask 0, as the world
    pads them). No crowd map (``crowd_sectors`` must be 0)."""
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
    for m, ((px, py), (vx, vy)) in enumerate(tuple(neighbours)[:env_cfg.k_nearest]):
        obs[:, 0, sl["rel_pos"].start + 2 * m:sl["rel_pos"].start + 2 * m + 2] = turn(px, py)
        obs[:, 0, sl["rel_vel"].start + 2 * m:sl["rel_vel"].start + 2 * m + 2] = turn(vx, vy)
        obs[:, 0, sl["mask"].start + m] = 1.0
    if "heading" in sl:                                          # facing the target, turned with the scene
        obs[:, 0, sl["heading"]] = turn(1.0, 0.0)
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
        for name, nbs in scenes.items():
            obs = scene(env_cfg, d, nbs)
            ang = 2 * np.pi * np.arange(obs.shape[0]) / obs.shape[0]
            v = policy(obs)[:, 0]
            v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1.0)
            fwd = v[:, 0] * np.cos(ang) + v[:, 1] * np.sin(ang)
            side = -v[:, 0] * np.sin(ang) + v[:, 1] * np.cos(ang)
            row[name] = (float(fwd.mean()), float(np.abs(side).mean()))
        rows.append(row)
    return rows
