"""Observation or distribution? The "nearest" observation trained on the square alone against the
same learner trained on the task distribution, on formations neither was selected on.

    python benchmarks/generalisation_ablation.py --square RUN_OR_NPZ --distribution RUN_OR_NPZ
        [--episodes 100] [--seed 0] [--formations square,diamond,...] [--reference horizon|none]

Both arms are shared-learner (``general`` preset) checkpoints; a run folder stands for its
``best.npz`` (the checkpoint the training selected). The two training commands are in
``figures/general.md``, section "Observation or distribution?": the same preset, seed and
budget, the square arm with ``--set tasks.formation=paper --set tasks.n_min=4 --set
tasks.n_max=4`` (the paper's square, Table II, as the only formation:
:attr:`formation_np.config.TaskConfig.formation`).

Each policy drives every formation from the same ``--episodes`` random starts (drawn from
``--seed`` by :func:`formation_np.evaluation.rollouts.evaluate_policy`, as ``python -m
formation_np.evaluate --scenario random --formation FILE`` does; 40 s rollouts). The formations:
the paper's square (the square arm's only training formation), the diamond of chapter 12 (the
same four robots, the square turned by 45 degrees and 2.83 m a side) and the scenario files
shipped in ``formation_np/scenarios`` (3, 5, 6 and 8 robots). None of them is in either
arm's validation set; the distribution draws polygons, lines and wedges of every N at random
spacings and angles, never these formations as such. ``--reference`` adds a shipped per-agent
policy (default ``horizon``, trained on the square) on the square and the diamond.

Prints markdown tables: success (every robot within the success tolerance at the end, no pair
closer than 0.4 m), collisions (share of rollouts with a pair closer than 0.4 m) and the mean
final error, m.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_np import cli
from formation_np.evaluation.rollouts import (EVAL_SECONDS, SHIPPED, check_rollout_budget,
                                              evaluate_policy, load_policy, shipped_checkpoint)
from formation_np.world.scenario import Scenario, load_scenario, paper_scenario

PROG = "python benchmarks/generalisation_ablation.py"
#: the shipped scenario files measured (their names in ``formation_np/scenarios``)
FILES = ("triangle3", "line3", "plus5", "v5", "hexagon6", "octagon8")
#: every formation of the table, in its order
FORMATIONS = ("square", "diamond") + FILES
#: the formations a per-agent reference (trained on the four robots of the square) can drive
REFERENCE_FORMATIONS = ("square", "diamond")
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "formation_np" / "scenarios"


def formation(name: str) -> Scenario:
    """The formation ``name`` of :data:`FORMATIONS` as a Scenario."""
    if name == "square":
        return paper_scenario()
    if name == "diamond":              # chapter 12's: the same four robots, turned by 45 degrees
        return Scenario(offsets=[[0.0, 2.0], [2.0, 0.0], [0.0, -2.0], [-2.0, 0.0]])
    if name in FILES:
        return load_scenario(SCENARIO_DIR / f"{name}.json", start_required=False)
    raise ValueError(f"unknown formation {name!r}; choose from {', '.join(FORMATIONS)}")


def checkpoint_path(flag: str, text: str) -> Path:
    """A checkpoint file, or a run folder's ``best.npz``; ValueError naming ``flag`` if neither."""
    p = Path(text)
    if p.is_dir():
        p = p / "best.npz"
        if not p.is_file():
            raise ValueError(f"{flag}: the run folder {text} holds no best.npz (the checkpoint "
                             "its training selected)")
    elif not p.is_file():
        raise ValueError(f"{flag}: {text} is neither a checkpoint file (.npz) nor a run folder")
    return p


def load_arm(flag: str, text: str):
    """(policy, TrainConfig, meta, path) of one arm; ValueError naming ``flag`` unless it is a
    shared-learner checkpoint (one policy for any N)."""
    path = checkpoint_path(flag, text)
    try:
        policy, cfg, meta = load_policy(path)
    except (ValueError, TypeError, OSError) as e:
        raise ValueError(f"{flag}: {e}") from None
    if cfg.learner != "shared":
        raise ValueError(f"{flag}: {path} is a {cfg.learner!r}-learner checkpoint; the ablation "
                         "compares shared-learner policies (the general preset), which drive any N")
    return policy, cfg, meta, path


def parse_formations(text: str) -> tuple:
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [x for x in names if x not in FORMATIONS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"must be a comma-separated list of {', '.join(FORMATIONS)}, "
                                         f"got {text!r}")
    return names


def measure(policy, env_cfg, names, episodes: int, seed: int) -> dict:
    """name -> evaluate_policy's metrics on ``episodes`` random starts of each formation."""
    return {n: evaluate_policy(policy, "random", formation=formation(n), env=env_cfg,
                               episodes=episodes, seed=seed) for n in names}


def cells(res: dict | None) -> list:
    """The table cells of one policy on one formation: success, collisions, final error (m)."""
    if res is None:
        return ["—", "—", "—"]
    return [f"{res['success_rate']:.0%}", f"{res['collision_rate']:.0%}", f"{res['final_error_mean']:.3f}"]


def table(rows: list, arms: list) -> str:
    """A markdown table: one row per (formation, N, [metrics of every arm]), arms' labels."""
    head = ["formation", "N"] + [f"{a}: {m}" for a in arms for m in ("success", "collisions", "final error (m)")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, n, per_arm in rows:
        lines.append("| " + " | ".join([name, str(n)] + [c for r in per_arm for c in cells(r)]) + " |")
    return "\n".join(lines)


def selected_at(meta: dict) -> str:
    """Where in its run a checkpoint stands: a best.npz's evaluation, a final.npz's end."""
    t = (meta.get("eval") or {}).get("transitions")
    if isinstance(t, int):
        return f"selected at {t:,} robot-transitions"
    t = meta.get("transitions")
    return f"the run's end, {t:,} robot-transitions" if isinstance(t, int) else "its point in the run not recorded"


@cli.one_line_errors(PROG)
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog=PROG, description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--square", required=True, type=cli.nonempty,
                    help="the arm trained on the paper's square alone: a checkpoint .npz or its run folder (best.npz)")
    ap.add_argument("--distribution", required=True, type=cli.nonempty,
                    help="the arm trained on the task distribution: a checkpoint .npz or its run folder (best.npz)")
    ap.add_argument("--episodes", type=cli.positive_int, default=100, help="random starts per formation (default 100)")
    ap.add_argument("--seed", type=cli.seed, default=0, help="seed of the random starts (default 0)")
    ap.add_argument("--formations", type=parse_formations, default=FORMATIONS,
                    help=f"comma-separated, of {','.join(FORMATIONS)} (default: all)")
    ap.add_argument("--reference", default="horizon", choices=[*SHIPPED, "none"],
                    help="a shipped per-agent policy run on the square and the diamond (default horizon; none: skip)")
    args = ap.parse_args(argv)
    arms = [("square alone", *load_arm("--square", args.square)),
            ("distribution", *load_arm("--distribution", args.distribution))]
    reference = None
    if args.reference != "none":
        ref_policy, ref_cfg, _ = load_policy(shipped_checkpoint(args.reference))
        if ref_cfg.learner == "shared":
            raise ValueError(f"--reference: {args.reference!r} is a shared policy; the reference is a "
                             "per-agent one, trained on the square (e.g. horizon)")
        reference = (ref_policy, ref_cfg)
    names = args.formations
    # memory and work: the largest batch is --episodes starts of the largest formation, at the
    # smallest dt of the policies' worlds
    cfgs = [a[2].env for a in arms] + ([reference[1].env] if reference is not None else [])
    dt = min(c.dt for c in cfgs)
    check_rollout_budget(args.episodes, int(round(EVAL_SECONDS / dt)),
                             max(formation(n).n_agents for n in names), what="--episodes")
    from formation_np.blas_threads import cli_default
    cli_default(None)
    results = [measure(pol, cfg.env, names, args.episodes, args.seed) for _, pol, cfg, _, _ in arms]
    for label, _, cfg, meta, path in arms:
        print(f"- {label}: {path} ({selected_at(meta)}; tasks.formation={cfg.tasks.formation or 'drawn'}, "
              f"N {cfg.tasks.n_min}-{cfg.tasks.n_max})")
    print(f"- {args.episodes} random starts per formation, seed {args.seed}, 40 s rollouts\n")
    rows = [(n, formation(n).n_agents, [r[n] for r in results]) for n in names]
    print(table(rows, [a[0] for a in arms]))
    ref_names = [n for n in names if n in REFERENCE_FORMATIONS]
    if reference is not None and ref_names:
        got = measure(reference[0], reference[1].env, ref_names, args.episodes, args.seed)
        print(f"\nreference: the shipped `{args.reference}` policy (per-agent, trained on the square), "
              "the same starts\n")
        print(table([(n, 4, [got[n]]) for n in ref_names], [args.reference]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
