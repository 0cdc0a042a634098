"""The robot models, by name: the registry ``EnvConfig.robot`` reads.

Every model is driven the same way: the policy's action becomes an acceleration (m/s^2) of the
velocity state q of Eq. (1); the model says how the robot's point p moves under it and which
observation entries of its own it adds after the shared ones (:mod:`formation_np.world.observation`).
A model is an object with

* ``observation``: a tuple of :class:`Entry` (name, width, unit, meaning, how to read it off
  the world, its bound): what a robot of this model observes of itself beyond the shared
  entries. The unicycle adds :data:`OWN_VELOCITY` and :data:`HEADING`, the point robot
  nothing (its velocity is its velocity state q, which every robot observes);
* ``step(p, q, axle, theta, accel, config, v_max)``: the state after one control step, from the
  off-axle points p (B, N, 2) m, the velocity states q (B, N, 2) m/s, the axle centres
  (B, N, 2) m, the headings theta (B, N) rad and the accelerations accel (B, N, 2) m/s^2 (in
  the world frame); returns new arrays (p, q, vel, axle, theta, heading), ``heading`` the pair
  (cos theta, sin theta) or None if the model has no heading.

Adding a model is registering an object under a new name, before the environment is built::

    ROBOTS["slow"] = SlowPoint()        # e.g. a point robot at half the acceleration
    cfg = EnvConfig(robot="slow")

and a model that observes something more declares it as one more :class:`Entry`, e.g. its
speed: ``Entry("speed", 1, "m/s", "|v_i|", lambda world, idx, frame:
np.linalg.norm(world.vel[idx], axis=-1, keepdims=True))``; the observation's layout
(:func:`formation_np.world.observation.observation_slices`), the world's observation and the
adapters' observation spaces (:mod:`formation_np.vector`, :mod:`formation_np.pettingzoo`)
read it from there.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from formation_np.world.consensus import rotate
from formation_np.world.kinematics import clip_speed, double_integrator_step, unicycle_step


@dataclass(frozen=True)
class Entry:
    """One entry of a robot's observation that its robot model adds (after the shared entries
    of :mod:`formation_np.world.observation`).

    name : the entry's name in the layout (``observation_slices``); unique in the observation
    width : how many numbers it takes
    unit, meaning : for the reader (the tables of :mod:`formation_np.world.observation`)
    value : ``value(world, idx, frame) -> (B', N, width)``: the entry of every robot of the
        environments ``idx`` of ``world`` (a :class:`formation_np.world.env.FormationEnv`, read
        only), in the frame of the robot's reference estimate; ``frame`` is (cos theta_ci,
        sin theta_ci), (B', N) each, of those environments
    high : every component lies within +-high (``inf``: unbounded); the adapters' observation
        spaces read it

    Every entry of a robot model is its own motion: ``EnvConfig.own_state = False`` leaves
    them all out (with the velocity state q)."""
    name: str
    width: int
    unit: str
    meaning: str
    value: Callable
    high: float = np.inf


def _own_velocity(world, idx, frame):
    """v_i (B', N, 2) m/s, the actual velocity of the off-axle point over the last step,
    rotated by -theta_ci into the robot's frame."""
    c, s = frame
    return rotate(world.vel[idx], None, (c, -s))


def _heading(world, idx, frame):
    """(cos, sin) of theta_i - theta_ci, (B', N, 2): the own heading in the robot's frame."""
    ch, sh = world.heading(idx)                                   # cos, sin of theta_i
    c, s = frame
    out = np.empty(ch.shape + (2,))
    out[..., 0] = ch * c + sh * s                                 # cos(theta_i - theta_ci)
    out[..., 1] = sh * c - ch * s                                 # sin(theta_i - theta_ci)
    return out


#: v_i, the own actual velocity: for a model whose velocity differs from its velocity state q
OWN_VELOCITY = Entry("vel", 2, "m/s", "v_i, own actual off-axle velocity over the last step",
                     _own_velocity)
#: cos, sin of the own heading relative to the frame: for a model with a heading
HEADING = Entry("heading", 2, "1", "cos, sin of theta_i - theta_ci, own heading", _heading, high=1.0)


class PointRobot:
    """The double integrator of Eq. (1): p moves with q, q with the acceleration (|q| <= v_max)."""
    observation = ()

    def step(self, p, q, axle, theta, accel, config, v_max):
        p, q = double_integrator_step(p, q, accel, config.dt, v_max)
        return p, q, q, axle, theta, None

    def __repr__(self):
        return "PointRobot()"


class Unicycle:
    """Eq. (14) through the off-axle linearisation: q is the commanded planar velocity of the
    point p a distance ``config.off_axle`` ahead of the axle, (v, w) = M(theta) q clipped by the
    limits (17), (18), integrated in ``config.substeps`` sub-steps (:mod:`formation_np.world.kinematics`)."""
    observation = (OWN_VELOCITY, HEADING)

    def step(self, p, q, axle, theta, accel, config, v_max):
        q = clip_speed(q + accel * config.dt, v_max)
        axle, theta, _ = unicycle_step(axle, theta, q, config.dt, config.off_axle, v_max,
                                    config.w_max, config.substeps)
        # the off-axle point p = axle + d (cos, sin)(theta); the cos and sin serve the observation too
        heading = (np.cos(theta), np.sin(theta))
        p_new = axle + config.off_axle * np.stack(heading, -1)
        return p_new, q, (p_new - p) / config.dt, axle, theta, heading

    def __repr__(self):
        return "Unicycle()"


#: name -> robot model (see the module docstring)
ROBOTS: dict = {"point": PointRobot(), "unicycle": Unicycle()}


def observes(robot: str, entry: str) -> bool:
    """Whether robot model ``robot`` adds the observation entry named ``entry`` ("vel", "heading")."""
    return any(e.name == entry for e in ROBOTS[robot].observation)
