"""Does the shared critic overestimate? Its Q beside the returns the policy really collects.

    python benchmarks/overestimation.py --checkpoint DIR/best.npz [--steps 600] [--seed 0]

A training checkpoint of the shared learner (a run's ``best.npz`` or ``final.npz``: it holds
the critic) is rolled out noise-free, with its live actor, in its own training world
(``TrainConfig.tasks``: random formations of every size, hard starts, moving references,
noise), and every robot-transition is stored as the learner stores it
(:class:`formation_np.ml.replay.NeighbourhoodReplay`). For the first ``FIRST`` steps of every
60-step episode it then compares

    Q(o_i, mu(o_i), {o_j, mu(o_j)}, m)        the critic on the policy's own actions, with
    G_t = sum_{h < H} gamma^h c r_{t+h}        the discounted return of the same robot (c the
                                               reward scale, H = episode_steps - FIRST steps;
                                               the tail beyond H weighs gamma^H < 2 % at 0.9)

TD3 (Fujimoto et al. 2018) traced DDPG's instabilities to Q > G growing through the actor's
maximisation; a bias small beside the spread of G says that this is not what moves the robots.
Prints one line per quantity (means over robot-transitions) and their difference.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from formation_np import blas_threads as runtime, cli, learners
from formation_np.training import checkpoint
from formation_np.world.scenario import paper_scenario

#: the steps of each episode whose return is compared (the rest only completes their returns)
FIRST = 20


def measure(path, steps: int, seed: int) -> dict:
    """Q and G of the checkpoint ``path`` over ``steps`` vector steps (see the module docstring)."""
    arrays, cfg, _ = checkpoint.load(path)
    if cfg.learner != "shared" or not any(k.startswith("critics.") for k in arrays):
        raise ValueError(f"{path}: need a training checkpoint of the shared learner (a run's "
                         "best.npz or final.npz; shipped policies hold no critic)")
    cfg = cfg.replace(processes=1)               # the same numbers, no worker process
    spec = learners.get(cfg.learner)
    rng = np.random.default_rng(seed)
    T = cfg.env.episode_steps
    if not FIRST < T:
        raise ValueError(f"episode_steps {T} leaves no tail after the first {FIRST} steps")
    steps = -(-steps // T) * T                        # whole episodes
    world = spec.world(cfg, paper_scenario(), seed)
    agent = spec.learner(world, cfg, rng)
    agent.load_arrays(arrays)
    buf = spec.replay(world, cfg.replace(buffer_size=steps * world.rows_per_step))
    obs = world.reset(rng)
    for _ in range(steps):
        a = agent.act(obs, 0.0, rng)
        obs2, _, _, ended, info = world.step(a, rng)
        buf.store(obs, a, None, obs2, None, info)
        obs = world.reset(rng, mask=ended) if ended.any() else obs2
    R = world.rows_per_step
    b = buf.batch(np.arange(len(buf)))              # every row, in the order stored
    rew = b.rew.reshape(steps, R).astype(float)
    q = agent.critic_forward(agent.prepare(b))[0][0, :, 0].reshape(steps, R).astype(float)
    H, g = T - FIRST, cfg.gamma
    disc = g ** np.arange(H)
    G, Q = [], []
    for e in range(steps // T):
        for t in range(e * T, e * T + FIRST):
            G.append(cfg.reward_scale * (disc[:, None] * rew[t:t + H]).sum(0))
            Q.append(q[t])
    G, Q = np.concatenate(G), np.concatenate(Q)
    return {"robot_transitions": int(G.size), "Q_mean": float(Q.mean()), "G_mean": float(G.mean()),
            "bias": float((Q - G).mean()), "G_std": float(G.std()),
            "abs_error": float(np.abs(Q - G).mean()), "corr": float(np.corrcoef(Q, G)[0, 1])}


def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python benchmarks/overestimation.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, type=cli.nonempty,
                    help="a shared learner's training checkpoint (a run's best.npz or final.npz)")
    ap.add_argument("--steps", type=cli.int_in(60, 100_000), default=600,
                    help="vector steps rolled out (rounded up to whole episodes; default 600)")
    ap.add_argument("--seed", type=cli.seed, default=0)
    args = ap.parse_args(argv)

    def run(args):
        runtime.set_threads(1)
        m = measure(args.checkpoint, args.steps, args.seed)
        print(f"{m['robot_transitions']} robot-transitions: mean Q {m['Q_mean']:+.3f}, mean return "
              f"{m['G_mean']:+.3f} (std {m['G_std']:.3f}); Q - G {m['bias']:+.3f}, "
              f"|Q - G| {m['abs_error']:.3f}, correlation {m['corr']:.2f}")
        return 0
    return cli.guard("python benchmarks/overestimation.py", run, args)


if __name__ == "__main__":
    sys.exit(main())
