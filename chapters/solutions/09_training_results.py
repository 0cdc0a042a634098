"""Solutions of chapter 09's exercises (run: python chapters/solutions/09_training_results.py)."""
import numpy as np

from formation_np.evaluation.rollouts import (EVAL_SECONDS, load_policy, metrics, random_starts,
                                              rollout, shipped_checkpoint)
from formation_np.book.exercises import check, shipped_evals
from formation_np.world.scenario import paper_scenario


def exercise_1():
    """From formation_np/weights/horizon_evals.csv: the first evaluation whose paper start
    passes the strict criterion (after 220,000 transitions), and the share of the later
    evaluations that still pass (0.91; the unicycle run of the chapter: 120,000 and 0.88).
    Even a policy that has learned fails one evaluation in ten: the quality swings from one
    evaluation to the next, which is why training keeps the best evaluation's weights. (Training the `paper` preset, Table I's learning rates, was measured
    here: its reward curve rises from about -290 to -110 over 12,700 episodes, much like the
    paper's Fig. 2, but learns far more slowly than the 1e-3 rates; see figures/README.md.)"""
    ev = shipped_evals("horizon")
    t = np.array([int(e["transitions"]) for e in ev])
    strict = np.array([float(e["paper_strict"]) for e in ev])
    first = int(t[np.argmax(strict > 0)])
    return first, float(strict[t > first].mean())


def exercise_2(gamma_values=(0.001, 0.9, 0.95), weight=0.01):
    """A reward k steps ahead enters the return with weight gamma^k. The first k with
    gamma^k < 1 %: k > ln(0.01) / ln(gamma), i.e. 1 at gamma = 0.001 (already the next step
    weighs 0.1 %), 44 at 0.9 and 90 at 0.95, longer than a 60-step episode. (Training at
    gamma = 0.95, measured here: with (16) and the episode ending on collision, 80-92 % of the
    training episodes end in collision, because ending early is cheaper than going on paying a
    negative reward each step; with the absorbing collision the robots cross but stop short,
    random-start success 8 %. See chapters/paper.md, open decision 3.)"""
    steps = []
    for gamma in gamma_values:
        k = 1
        while gamma ** k >= weight:
            k += 1
        steps.append(k)
    return np.array(steps)


def exercise_3(k=300, seed=0):
    """The shipped policy on k random starts: how do the failures fail? Returns the metrics and
    the counts of failures by kind: "collision" (a pair below 0.4 m at some time) and
    "stopped short" (no collision, but a robot more than 0.1 m off at the end). Measured here,
    most failures are a robot stopping or dithering more than 0.1 m off its target after a
    close encounter; collisions are the minority."""
    policy, cfg, _ = load_policy(shipped_checkpoint("unicycle"))
    sc = paper_scenario()
    p, th = random_starts(np.random.default_rng(seed), k, sc, cfg.env)
    ro = rollout(policy, sc, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)), p, th)
    from formation_np.world.env import pair_distances
    pair_min = pair_distances(ro.p).min(axis=(2, 3)).min(0)                  # (k,)
    final = np.linalg.norm(ro.p[-1] - ro.desired[-1], axis=-1).max(1)        # (k,)
    collision = pair_min < 0.4
    short = ~collision & (final > 0.1)
    return metrics(ro), {"collision": int(collision.sum()), "stopped short": int(short.sum())}


if __name__ == "__main__":
    check("09.1", exercise_1())
    check("09.2", exercise_2())
    m, kinds = exercise_3()
    print(f"09.3: success {m['success_rate']:.0%}, failures by kind {kinds}")
