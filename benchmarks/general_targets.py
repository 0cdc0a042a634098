"""The targets of one learned controller for any formation, measured: the `general` policy beside
ORCA and `horizon` on the same starts.

    python benchmarks/general_targets.py [--checkpoint PATH] [--episodes 100] [--json OUT.json]

Every row is one condition; every controller of a row starts from the same positions and
headings (seed 0). `horizon` drives only the paper's four robots (its networks are N-specific):
its cells are empty elsewhere. ORCA gets the desired points' velocity fed forward when the
reference moves (as in figures/study.md). Success: every robot within 0.1 m at 40 s and no pair
ever below 0.4 m (formation_np.evaluation.rollouts.metrics).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from formation_np import cli
from formation_np.evaluation.baselines import baseline_world
from formation_np.evaluation.conditions import Condition
from formation_np.evaluation.rollouts import (EVAL_SECONDS, POLICY_WORK, check_rollout_budget,
                                              load_policy, random_starts, run_condition,
                                              shared_policy, shipped_checkpoint, with_error_clip)
from formation_np.world.hard_starts import FAMILIES
from formation_np.world.observation import observation_width
from formation_np.world.scenario import load_scenario, paper_scenario

SCEN = Path(__file__).resolve().parents[1] / "formation_np" / "scenarios"
SHAPES = ("square", "line3", "v5", "hexagon6", "triangle3", "plus5", "octagon8")
MOVING = ((0.1, 0.0, 0.0), (0.1, 0.05, 0.02), (0.2, 0.0, 0.0), (0.0, -0.15, -0.03), (0.05, 0.05, 0.05))


def shape(name):
    return paper_scenario() if name == "square" else load_scenario(SCEN / f"{name}.json")


def controllers(general_path, error_clip=None):
    """{name: (policy, EnvConfig)}: the learned ones in their checkpoints' worlds, ORCA by name
    in the horizon world as it drives it (the acceleration action, the "all" observation;
    with a moving reference, its feed-forward: formation_np.evaluation.conditions.Condition.policy)."""
    pol, cfg, _ = shared_policy(general_path)
    hp, hcfg, _ = load_policy(shipped_checkpoint("horizon"))
    return {"general": (pol, with_error_clip(cfg, error_clip)), "horizon": (hp, hcfg.env),
            "orca": ("orca", baseline_world(hcfg.env))}


def measure(ctrl, sc, starts, headings, condition: Condition = Condition()) -> dict:
    """Every controller of ``ctrl`` under ``condition`` from the same starts (the noise, if any,
    drawn from one seeded stream a controller)."""
    out = {}
    for name, (pol, cfg) in ctrl.items():
        if name == "horizon" and sc.n_agents != 4:
            continue
        m = run_condition(pol, sc, cfg, replace(condition, starts=(starts, headings), noise_seed=1))
        out[name] = {k: m[k] for k in ("success_rate", "final_error_max", "min_pair_distance",
                                       "steady_speed_rms", "action_sign_flip_rate", "path_length_ratio")}
    return out


PROG = "python benchmarks/general_targets.py"


@cli.one_line_errors(PROG)          # bad input: one line naming the flag or file, exit 2
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog=PROG, description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=cli.nonempty, default=None,
                    help="the general policy: a shared-learner checkpoint (default: the shipped one)")
    ap.add_argument("--episodes", type=cli.positive_int, default=100, help="random starts a condition")
    ap.add_argument("--json", type=cli.nonempty, default=None, help="also write the rows to this JSON file")
    ap.add_argument("--error-clip", type=cli.finite_float, default=None, metavar="M",
                    help="the learned policy sees its target at most M m away (EnvConfig.error_clip; "
                         "default: the checkpoint's; 0: the exact error)")
    args = ap.parse_args(argv)
    # everything that can be refused is refused before the first rollout
    path = args.checkpoint or shipped_checkpoint("general")
    out = None if args.json is None else cli.output_file(args.json, "--json", {"--checkpoint": path})
    from formation_np.blas_threads import cli_default
    cli_default(None)
    ctrl = controllers(path, args.error_clip)      # (a missing, damaged, NaN or per-agent file: one line)
    k, rows = args.episodes, []
    env0 = ctrl["horizon"][1]
    # memory and work: the largest batch is k starts of the largest formation, at the smallest dt
    n_max = max(shape(name).n_agents for name in SHAPES)
    dt = min(cfg.dt for _, cfg in ctrl.values())
    width = observation_width(n_max, "all", env0.robot)
    check_rollout_budget(k, int(round(EVAL_SECONDS / dt)), n_max, what="--episodes",
                             obs_dim=width, policy_work=POLICY_WORK["orca"])

    def add(cond, res):
        rows.append({"condition": cond, "checkpoint": str(path), "error_clip": ctrl["general"][1].error_clip, **res})
        cells = "  ".join(f"{n} {r['success_rate']:.2f}" for n, r in res.items())
        print(f"{cond:55s} {cells}", flush=True)

    for name in SHAPES:
        sc = shape(name)
        p, th = random_starts(np.random.default_rng(0), k, sc, env0)
        add(f"{name} (N={sc.n_agents}): random starts", measure(ctrl, sc, p, th))
        add(f"{name} (N={sc.n_agents}): own start", measure(ctrl, sc, sc.initial_positions[None], sc.initial_headings[None]))
    sq = paper_scenario()
    p, th = random_starts(np.random.default_rng(0), k, sq, env0)
    for vel in MOVING:
        add(f"square: moving reference {vel}", measure(ctrl, sq, p, th, Condition(reference_velocity=vel)))
    add("square: actuation noise 0.1", measure(ctrl, sq, p, th, Condition(act_noise=0.1)))
    add("square: sensing noise 0.05 m", measure(ctrl, sq, p, th, Condition(sense_noise=0.05)))
    add("square: own estimates, dropout 0.3, switch every 5",
        measure(ctrl, sq, p, th, Condition(own_estimates=True, link_dropout=0.3, switch_every=5)))
    for name, (pol, cfg) in ctrl.items():
        h = run_condition(pol, sq, cfg, Condition(starts="hard", episodes=20, seed=0))
        fams = {f: h["families"][f]["success_rate"] for f in FAMILIES}
        rows.append({"condition": "square: hard suite", "controller": name, **fams})
        print(f"hard suite {name:8s} " + "  ".join(f"{f} {v:.2f}" for f, v in fams.items()), flush=True)
    if out is not None:
        cli.write_atomic(out, cli.dumps(rows) + "\n", "--json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
