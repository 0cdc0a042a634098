"""The learned controller at swarm scale, measured beside ORCA on the same starts.

    python benchmarks/swarm_targets.py [--checkpoint PATH] [--episodes 100] [--sizes 12,16,24,32,48,64]
                                       [--json OUT.json] [--write-files]

Every row is one formation file of ``formation_np/scenarios/swarm/`` (12 to 64 robots, each with a
crossing start of its own: a circle swap, a reversed grid, two lines abreast swapping, a permuted
random set, a turned grid) driven by the `general` policy and by ORCA (with the desired points'
velocity fed forward, as everywhere in the study): once from the file's own start, and from
``--episodes`` random starts drawn by the start-box rule (``formation_np.world.scenario.start_box``:
the box holds the targets and grows with N at 0.32 robots per m^2). Success as everywhere:
every robot within 0.1 m of its target at 40 s and no pair ever below 0.4 m.

``--write-files`` writes the files again from :func:`swarm_files` (deterministic); they are
committed, so a user can run any of them with ``python -m formation_np.evaluate --policy general
--scenario FILE``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from formation_np import cli
from formation_np.evaluation.baselines import baseline_world
from formation_np.evaluation.conditions import Condition
from formation_np.evaluation.rollouts import (EVAL_SECONDS, POLICY_WORK, check_rollout_budget,
                                              random_starts, run_condition, shared_policy,
                                              shipped_checkpoint, with_error_clip)
from formation_np.world.observation import observation_width
from formation_np.world.scenario import Scenario, load_scenario

SWARM = Path(__file__).resolve().parents[1] / "formation_np" / "scenarios" / "swarm"
SPACING = 1.2            # m between neighbouring targets (the training spacing is 0.9-3 m)
KEYS = ("success_rate", "final_error_max", "min_pair_distance", "settling_time_mean",
        "steady_speed_rms", "action_sign_flip_rate", "path_length_ratio")


def ring(n: int, chord: float = SPACING) -> np.ndarray:
    """n points on a circle whose neighbours are ``chord`` m apart, (n, 2)."""
    r = chord / (2 * np.sin(np.pi / n))
    a = 2 * np.pi * np.arange(n) / n
    return r * np.stack([np.cos(a), np.sin(a)], 1)


def grid(rows: int, cols: int, d: float = SPACING) -> np.ndarray:
    k = np.arange(rows * cols)
    p = np.stack([k % cols, k // cols], 1) * d
    return p - p.mean(0)


def scatter(n: int, rng: np.random.Generator, d: float = SPACING) -> np.ndarray:
    """n points at least d apart in a disc of about twice the area they need (dart throwing)."""
    radius = d * np.sqrt(n) * 0.75
    p = np.zeros((0, 2))
    while len(p) < n:
        x = radius * np.sqrt(rng.random()) * np.array([np.cos(a := rng.uniform(-np.pi, np.pi)), np.sin(a)])
        if len(p) == 0 or np.hypot(*(p - x).T).min() >= d:
            p = np.vstack([p, x])
    return p - p.mean(0)


def swarm_files() -> dict:
    """name -> (offsets (N, 2), start (N, 2), what the start is): the six crossing files."""
    rng = np.random.default_rng(28)
    out = {}
    f = ring(12)
    out["circle_swap12"] = (f, -f, "every robot starts at the antipode of its target on a 2.3 m ring")
    f = grid(4, 4)
    out["grid_reversed16"] = (f, f[::-1], "a 4 x 4 grid, robot i starts at the target of robot 15 - i")
    line = (np.arange(12) - 5.5) * SPACING
    top = np.stack([line, np.full(12, 2.0)], 1)
    f = np.concatenate([top, top * [1, -1]])
    out["abreast24"] = (f, f[np.r_[12:24, 0:12]], "two lines of 12 abreast, 4 m apart, swap through each other")
    f = scatter(32, rng)
    perm = rng.permutation(32)
    while np.any(perm == np.arange(32)):
        perm = rng.permutation(32)
    out["permuted32"] = (f, f[perm], "a random set of 32 targets, every robot starting at another's")
    f = grid(6, 8)
    c, s = 0.0, 1.0
    out["grid_turned48"] = (f, f @ np.array([[c, s], [-s, c]]), "a 6 x 8 grid, started turned by 90 degrees")
    f = ring(64, 0.9)
    out["circle_swap64"] = (f, -f, "64 robots swap to the antipodes of a 9.2 m ring")
    return out


def write_files(folder: Path = SWARM) -> list:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    lines = ["# Swarm-scale crossing files", "",
             "Written by `python benchmarks/swarm_targets.py --write-files` (deterministic); "
             "each file's own start is a crossing:", ""]
    for name, (f, start, what) in swarm_files().items():
        lines.append(f"- `{name}.json` ({len(f)} robots): {what}.")
        sc = Scenario(initial_positions=start, offsets=f)       # checked as a file would be
        path = folder / f"{name}.json"
        text = json.dumps({"initial_positions": np.round(sc.initial_positions, 4).tolist(),
                           "offsets": np.round(sc.offsets, 4).tolist()})
        cli.write_atomic(path, text + "\n")
        paths.append(path)
    cli.write_atomic(folder / "README.md", "\n".join(lines) + "\n")
    return paths


def controllers(general_path, error_clip=None):
    """{name: (policy, EnvConfig)}: the learned policy in its checkpoint's world, ORCA by name in
    that world as it drives it (the acceleration action, the "all" observation; with a
    moving reference, its feed-forward: formation_np.evaluation.conditions.Condition.policy)."""
    pol, cfg, _ = shared_policy(general_path)
    env = with_error_clip(cfg, error_clip)
    return {"general": (pol, env), "orca": ("orca", baseline_world(env))}


def measure(ctrl, sc, starts, headings) -> dict:
    out = {}
    for name, (pol, cfg) in ctrl.items():
        m = run_condition(pol, sc, cfg, Condition(starts=(starts, headings)))
        out[name] = {k: m[k] for k in KEYS}
    return out


def symmetry(ctrl, names=("abreast24", "grid_reversed16", "circle_swap12"), jitters=(0.01, 0.05),
             draws: int = 5) -> list:
    """ORCA from each file's exact start and from ``draws`` starts jittered by Gaussian noise of
    each std in ``jitters`` (m, seeded): a deadlock that the jitter lifts is one of symmetry."""
    from dataclasses import replace
    rows = []
    for name in names:
        sc = load_scenario(SWARM / f"{name}.json")
        row = {"file": name, "exact": measure({"orca": ctrl["orca"]}, sc, sc.initial_positions[None],
                                              sc.initial_headings[None])["orca"]["success_rate"]}
        for eps in jitters:
            rng = np.random.default_rng(0)
            ok = []
            for _ in range(draws):
                moved = replace(sc, initial_positions=sc.initial_positions
                                + eps * rng.standard_normal(sc.initial_positions.shape))
                ok.append(measure({"orca": ctrl["orca"]}, moved, moved.initial_positions[None],
                                  moved.initial_headings[None])["orca"]["success_rate"])
            row[f"jitter {eps:g} m"] = float(np.mean(ok))
        rows.append(row)
        print("ORCA " + "  ".join(f"{k} {v}" if k == "file" else f"{k} {v:.1f}" for k, v in row.items()), flush=True)
    return rows


@cli.one_line_errors("python benchmarks/swarm_targets.py")      # bad input: one line, exit 2
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python benchmarks/swarm_targets.py", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=cli.nonempty, default=None,
                    help="a policy for any formation (default: the shipped general one)")
    ap.add_argument("--episodes", type=cli.positive_int, default=100, help="random starts a file")
    ap.add_argument("--sizes", default=None, help="only the files of these team sizes, e.g. 12,16")
    ap.add_argument("--seed", type=cli.seed, default=0, help="seed of the random starts (default 0)")
    ap.add_argument("--json", type=cli.nonempty, default=None, help="also write the rows to this JSON file")
    ap.add_argument("--error-clip", type=cli.finite_float, default=None, metavar="M",
                    help="the learned policy sees its target at most M m away (EnvConfig.error_clip; "
                         "default: the checkpoint's; 0: the exact error)")
    ap.add_argument("--write-files", action="store_true", help="write the swarm files again, then measure")
    ap.add_argument("--symmetry", action="store_true",
                    help="only ORCA from the exact and from jittered own starts (its deadlocks of symmetry)")
    args = ap.parse_args(argv)
    # everything that can be refused is refused before the work, not after it
    path_ck = args.checkpoint or shipped_checkpoint("general")
    if args.json:
        cli.output_file(args.json, "--json", {"--checkpoint": path_ck})
    ctrl = controllers(path_ck, args.error_clip)
    files = sorted(SWARM.glob("*.json"), key=lambda p: load_scenario(p).n_agents)
    sizes = {load_scenario(p).n_agents for p in files}
    if args.sizes is not None:
        try:
            want = {int(x) for x in args.sizes.split(",")}
        except ValueError:
            want = set()
        if not want or not want <= sizes:
            raise ValueError(f"--sizes must be team sizes of the swarm files, comma-separated "
                             f"({','.join(map(str, sorted(sizes)))}), got {args.sizes!r}")
        files = [p for p in files if load_scenario(p).n_agents in want]
    n_max = max(load_scenario(p).n_agents for p in files)
    check_rollout_budget(args.episodes, int(round(EVAL_SECONDS / ctrl["general"][1].dt)), n_max,
                         what="--episodes", obs_dim=observation_width(n_max, "all", ctrl["orca"][1].robot),
                         policy_work=POLICY_WORK["orca"])
    from formation_np.blas_threads import cli_default
    cli_default(None)
    if args.write_files:
        write_files()
    if args.symmetry:
        rows = symmetry(ctrl)
        if args.json:
            cli.write_atomic(args.json, cli.dumps(rows) + "\n", arg="--json")
        return 0
    rows = []
    for path in files:
        sc = load_scenario(path)
        p, th = random_starts(np.random.default_rng(args.seed), args.episodes, sc, ctrl["general"][1])
        for cond, (s, h) in (("own start", (sc.initial_positions[None], sc.initial_headings[None])),
                             ("random starts", (p, th))):
            res = measure(ctrl, sc, s, h)
            rows.append({"file": path.stem, "n": sc.n_agents, "condition": cond, "seed": args.seed,
                         "checkpoint": str(path_ck), "error_clip": ctrl["general"][1].error_clip, **res})
            cells = "  ".join(f"{n} {r['success_rate']:.2f} (pair {r['min_pair_distance']:.2f}, "
                              f"speed {100 * r['steady_speed_rms']:.1f} cm/s)" for n, r in res.items())
            print(f"{path.stem:16s} N={sc.n_agents:2d} {cond:13s} {cells}", flush=True)
    if args.json:
        cli.write_atomic(args.json, cli.dumps(rows) + "\n", arg="--json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
