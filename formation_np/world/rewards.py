"""The rewards a robot can be paid, by name: the registry ``EnvConfig.reward`` reads.

A reward is a function ``reward(env, action, q_old, error) -> (B, N)`` that
:meth:`formation_np.world.env.FormationEnv.step` calls once the robots and the estimates have moved:

* ``env``: the :class:`~formation_np.world.env.FormationEnv` after the step (``env.q``, ``env.p``,
  ``env.desired()``, ``env.config``, ...; ``env.prev_err`` still holds ||e_i|| *before* it);
* ``action``: (B, N, 2), the policy's output clipped to [-1, 1];
* ``q_old``: (B, N, 2), the velocity state of Eq. (1) before the step, m/s;
* ``error``: (B, N), ||e_i|| = ||p^d_i - p_i|| after the step, m (l1, or l2 if
  ``EnvConfig.error_norm`` says so for a reward other than "paper").

Whatever it returns, a colliding robot is then paid ``collision_reward`` (Eq. 16). Adding a
reward is adding an entry, before the environment is built::

    def effort(env, action, q_old, error):          # Eq. (16) plus an effort cost
        return -error - 0.5 * (action * action).sum(-1)

    REWARDS["effort"] = effort
    cfg = EnvConfig(reward="effort")
"""
from __future__ import annotations

import numpy as np


def paper(env, action: np.ndarray, q_old: np.ndarray, error: np.ndarray) -> np.ndarray:
    """Eq. (16): r_i = -||e_i||_1."""
    return -error


def progress(env, action: np.ndarray, q_old: np.ndarray, error: np.ndarray) -> np.ndarray:
    """r_i = k_p (||e_i,t|| - ||e_i,t+1||) - k_e ||e_i,t+1|| - k_a ||a_i||^2
    - k_q ||dq_i / (a_max dt)||^2 + k_b exp(-(||e_i,t+1|| / sigma)^2): the distance closed this
    step, a small error term, an effort term on the policy output, an acceleration term and a
    precision bump at the target (``EnvConfig`` documents each weight)."""
    cfg = env.config
    reward = (cfg.progress_weight * (env.prev_err - error) - cfg.error_weight * error
              - cfg.effort_weight * (action * action).sum(-1))
    if cfg.accel_weight:
        dq = (env.q - q_old) / (cfg.a_max * cfg.dt)                       # applied acceleration / a_max
        reward -= cfg.accel_weight * (dq * dq).sum(-1)
    if cfg.precision_weight:
        reward += cfg.precision_weight * np.exp(-(error / cfg.precision_radius) ** 2)
    return reward


#: name -> reward function (see the module docstring)
REWARDS: dict = {"paper": paper, "progress": progress}
