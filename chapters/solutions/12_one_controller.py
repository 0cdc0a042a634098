"""Solutions of chapter 12's exercises (run: python chapters/solutions/12_one_controller.py);
each answer goes through ``formation_np.book.exercises.check``."""
import numpy as np

from formation_np import blas_threads as runtime
from formation_np.training.bench import time_learner
from formation_np.config import EnvConfig, TrainConfig
from formation_np.world.env import FormationEnv
from formation_np.book.exercises import check, random_step_replay
from formation_np.world.scenario import Scenario
from formation_np.learners.parameter_sharing import SharedMADDPG

runtime.cli_default(None)        # one BLAS thread, as the CLIs and the chapters use


def exercise_1(steps=10):
    """k = 1: robot 1 sees only its nearest neighbour, whichever robot that is. Robot 2 starts
    1 m away (the nearest), robot 3 2 m above; robot 2 drives off along x and robot 3 comes down,
    so after a few steps robot 3 is nearest and the one slot holds it.
    Returns (positions (T, 4, 2), observations (T, 4, O)) of the T = steps + 1 scenes."""
    sc = Scenario(initial_positions=[[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [-3.0, 0.0]],
                  offsets=[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    env = FormationEnv(sc, EnvConfig(observation="nearest", robot="point", k_nearest=1, random_headings=False))
    env.set_state([0], sc.initial_positions[None], np.zeros((1, 4)))
    positions, observations = [env.p[0].copy()], [env.observe()[0]]
    for _ in range(steps):
        a = np.zeros((1, 4, 2))
        a[0, 1] = [1.0, 0.0]
        a[0, 2] = [0.0, -0.6]
        observations.append(env.step(a)[0][0])
        positions.append(env.p[0].copy())
    return np.array(positions), np.array(observations)


def gap(agent, batch) -> float:
    """Exercise 2's measure: RMS(y_est - y_true) / std(y_true) over the batch, where y_est
    uses the target approximator's means for the neighbours' next actions (13) and y_true the
    shared target policy itself. 0: the approximator stands in perfectly; its scale is the
    spread of the targets the critic regresses on."""
    on = agent.critic_target(batch)
    agent.config, saved = agent.config.replace(policy_estimation=False), agent.config
    try:
        off = agent.critic_target(batch)
    finally:
        agent.config = saved
    return float(np.sqrt(np.mean((on - off) ** 2)) / np.std(off))


def exercise_2(updates=300):
    """The gap of a learner before and after ``updates`` updates on random actions. Before, it
    is near 0 for a reason that has nothing to do with estimation: the actor's and the
    approximator's output layers start near zero, so both give actions near 0. After, the actor
    has learned something and the approximator has fitted the *replayed* actions, which are
    uniform random here: its mean is near 0, the policy's is not, and the gap shows it.
    Returns (before, after, RMS action gap after (units of the full scale))."""
    rng = np.random.default_rng(0)
    world = FormationEnv(Scenario(), EnvConfig(observation="nearest"), 16)
    buf = random_step_replay(world, 60, rng)        # 60 steps of random actions in 16 worlds
    agent = SharedMADDPG(world.obs_dim, 2, 3, TrainConfig(dtype="float64", gamma=0.9, hidden=(32, 32)), rng)
    batch = buf.sample(512, rng)
    before = gap(agent, batch)
    for _ in range(updates):
        agent.update(buf.sample(256, rng))
    after = gap(agent, batch)
    xj = batch.next_nbr_obs.reshape(-1, world.obs_dim)
    est = np.tanh(agent.targets["approx"](xj)[:, :2])
    true = np.tanh(agent.targets["actors"](xj))
    return before, after, float(np.sqrt(np.mean((est - true) ** 2)))


def exercise_3(ns=(2, 4, 6, 8), steps=10):
    """Growth of the shared update with N at a fixed work per robot (256 robot-rows each):
    fit log ms against log N; the power is near 1 (one actor, one critic, one approximator,
    each on 256 N rows), not 2 as for the per-agent learner's N critics of N (O + A) inputs.
    Returns (Ns, ms per update, verdict)."""
    ms = [time_learner("shared", int(n), steps, warmup=3)["update_ms_median"] for n in ns]
    power = np.polyfit(np.log(ns), np.log(ms), 1)[0]
    return list(ns), ms, "linear" if abs(power - 1) < abs(power - 2) else "quadratic"


if __name__ == "__main__":
    positions, observations = exercise_1()
    check("12.1", (positions, observations))
    check("12.2", gap)
    before, after, action_gap = exercise_2()
    print(f"gap of y: {before:.4f} before, {after:.4f} after 300 updates; RMS action gap {action_gap:.3f}")
    ns, ms, verdict = exercise_3()
    print(f"shared update at N = {ns}: {np.round(ms, 1).tolist()} ms")
    # (a loaded machine can stretch any timing; benchmarks/README.md has the measured table)
    check("12.3", (ns, ms, verdict))
