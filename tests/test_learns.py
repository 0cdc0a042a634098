"""Something actually learns: a short, seeded training run (about 3 s) improves two measured
quantities far beyond their noise.

The run: the point robot of the ``smoke`` preset, 10 000 transitions of 16 environments,
(32, 32) networks, batch 64: 1 188 updates of every agent. Measured before (the untrained agent
that train() starts from: the same seed gives the same initial weights) and after:

* **the policy closes its error**: mean distance to the desired position after 1 s (5 steps) of
  the deterministic policy, divided by the mean distance at the start, over 100 fixed random
  starts. Untrained: 1.000 (tiny initial outputs: the robots stay put; uniformly random actions
  give 1.010); heading straight for the target at full acceleration gives 0.680. Trained, seeds
  0-11 (measured when this was written): 0.888, 0.803, 0.783, 0.856, 0.813, 0.810, 0.853, 0.840,
  0.848, 0.841, 0.836, 0.765 (mean 0.83, std 0.035). The test runs seed 0 (the worst of them)
  and asks for <= 0.93: 2.9 standard deviations above the seeds' mean, 0.07 below no learning.
* **the critic predicts the reward**: at gamma = 0.001, Q_i(s, a) is c r_i(s, a) (c =
  reward_scale) up to 0.1 %; the critics' loss (Eq. 11) against c r on 256 held-out transitions
  of random actions. Untrained 1.02-1.03; the best constant would score N var(c r) = 0.239;
  trained, seeds 0-3: 0.054, 0.047, 0.053, 0.033 (a 19-31x fall). Asked: a 5x fall, and below
  half of the constant's loss.

A break of the learner that stops learning (a wrong sign in the actor's gradient, a critic
target from the wrong networks or data, a loop that never updates) fails this test.
"""
import numpy as np
import pytest

from formation_np.config import preset
from formation_np.world.env import FormationEnv
from formation_np.evaluation.rollouts import random_starts, rollout
from formation_np.learners.maddpg import MADDPG
from formation_np.world.scenario import paper_scenario
from formation_np.training.harness import train

pytestmark = pytest.mark.breaks

T = 10_000
CFG = preset("smoke").replace(total_transitions=T, warmup=500, n_envs=16, batch_size=64,
                              hidden=(32, 32), noise_decay=T, eval_every=10**6, eval_random_starts=0)
SEED = 0


def closing_ratio(agent, scenario, starts, headings, steps=5):
    """Mean distance to the desired positions after ``steps`` steps over the mean at the start."""
    ro = rollout(agent.policy, scenario, CFG.env, steps, starts, headings)
    err = np.linalg.norm(ro.p - ro.desired, axis=-1)               # (T + 1, B, N)
    return err[-1].mean() / err[0].mean()


def test_a_short_seeded_run_learns_policy_and_critic():
    sc = paper_scenario()
    starts, headings = random_starts(np.random.default_rng(0), 100, sc, CFG.env)
    env = FormationEnv(sc, CFG.env, 256)
    rng = np.random.default_rng(99)
    obs = env.reset(rng)
    act = rng.uniform(-1.0, 1.0, (256, env.N, env.act_dim))
    _, rew, _, _, _ = env.step(act)
    y = (CFG.reward_scale * rew.T)[..., None]                       # (N, S, 1): Q at gamma ~ 0
    constant = env.N * y.var(axis=1).mean()                        # the best constant's loss
    held_out = obs.astype(CFG.dtype), act.astype(CFG.dtype)

    untrained = MADDPG(env.N, env.obs_dim, env.act_dim, CFG, np.random.default_rng(SEED))
    before = closing_ratio(untrained, sc, starts, headings)
    loss_before, _ = untrained.critic_loss(*held_out, y)
    res = train(CFG, sc, seed=SEED, progress=lambda s: None)
    after = closing_ratio(res.agent, sc, starts, headings)
    loss_after, _ = res.agent.critic_loss(*held_out, y)

    assert res.agent.updates >= 1000
    assert before > 0.99, before                 # no learning: the robots stay where they are
    assert after < 0.93, (before, after)
    assert loss_after < loss_before / 5, (loss_before, loss_after)
    assert loss_after < 0.5 * constant, (constant, loss_after)
