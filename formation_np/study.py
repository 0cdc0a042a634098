"""Beyond the paper: the learned policy against classical controllers, and how each holds up.

``python -m formation_np.study [--quick] [--out figures] [--train] [--jobs 2]``

Writes ``OUT/study.md`` (the tables) and ``OUT/study_*.png``. Controllers: the shipped learned
policy, :func:`~formation_np.baselines.pd_potential` and :func:`~formation_np.baselines.orca`,
all through the same environment and metrics (success: every robot within 0.1 m at 40 s, no
pair ever below 0.4 m). Conditions:

a. the paper's start;  b. random starts;  c. sensing noise on every position a robot observes
(sigma = 0, 0.02, 0.05 m) and actuation noise;  d. a moving reference (the formation travels
and turns);  e. consensus from each robot's own initial estimate over intermittent (link
dropout) and switching communication graphs;  f. other N and shapes from the scenario files in
``formation_np/scenarios`` (a learned policy trained for each with ``--train``);
and the discount question: learning curves and metrics for gamma = 0.001, 0.95, 0.99 on the
same seed (``--train`` runs them into ``OUT/study_train_runs``; otherwise the exported runs in
``--runs`` are used).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from formation_np import cli
from formation_np.baselines import CONTROLLERS
from formation_np.env import observation_slices
from formation_np.evaluate import (EVAL_SECONDS, load_policy, metrics, random_starts, rollout,
                                   shipped_checkpoint)
from formation_np.scenario import Scenario, load_scenario, paper_scenario

SCENARIO_DIR = Path(__file__).parent / "scenarios"
SHAPES = ("line3", "v5", "hexagon6")
GAMMAS = (0.001, 0.95, 0.99)
KEYS = ("success_rate", "collision_rate", "final_error_mean", "min_pair_distance", "settling_time_mean",
        "final_error_max", "path_length_mean", "control_effort_mean")


def with_noise(policy, n_agents: int, robot: str, rng: np.random.Generator, sense: float = 0.0,
               act: float = 0.0):
    """Wrap a policy with Gaussian sensing noise of std ``sense`` (m) on every observed position
    (the error to the target and the relative positions) and actuation noise of std ``act``
    (in units of a_max) on its output."""
    sl = observation_slices(n_agents, "neighbours", robot)

    def noisy(obs):
        obs = obs.copy()
        if sense:
            for name in ("error", "rel_pos"):
                obs[..., sl[name]] += sense * rng.standard_normal(obs[..., sl[name]].shape)
        a = policy(obs)
        if act:
            a = np.clip(a + act * rng.standard_normal(a.shape), -1.0, 1.0)
        return a

    return noisy


def controllers(env_cfg, learned=None) -> dict:
    out = {} if learned is None else {"learned": learned}
    out.update({name: make(env_cfg) for name, make in CONTROLLERS.items()})
    return out


def run(policy, scenario: Scenario, env_cfg, starts=None, headings=None) -> dict:
    m = metrics(rollout(policy, scenario, env_cfg, int(round(EVAL_SECONDS / env_cfg.dt)), starts, headings))
    return {k: m[k] for k in KEYS}


def table(rows: list[dict], cols: list[str]) -> str:
    """A Markdown table of ``rows`` (dicts) with columns ``cols``."""
    fmt = lambda v: "—" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def export_runs(full: Path, dst: Path) -> None:
    """Keep what the study reads of the training runs in ``full``: each run's deployed policy
    (``checkpoint.export_policy``) and, for the discount runs, the episode log."""
    import shutil

    from formation_np.checkpoint import export_policy
    for name in SHAPES:
        src = full / "shapes" / f"{name}_s0" / "best.npz"
        if src.exists():
            export_policy(src, dst / "shapes" / f"{name}.npz")
    for g in GAMMAS:
        d = full / "gamma" / f"gamma{g}_s0"
        if (d / "best.npz").exists():
            export_policy(d / "best.npz", dst / "gamma" / f"gamma{g}.npz")
            shutil.copyfile(d / "episodes.csv", dst / "gamma" / f"gamma{g}_episodes.csv")


@cli.one_line_errors("python -m formation_np.study")
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m formation_np.study", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="20 random starts instead of 100")
    ap.add_argument("--out", default="figures")
    ap.add_argument("--runs", default="figures/study_runs",
                    help="the study's exported policies and logs (committed; --train remakes them)")
    ap.add_argument("--train", action="store_true",
                    help="train the shape and discount runs missing in OUT/study_train_runs (about 40 min on 2 cores) "
                         "and export them into --runs")
    ap.add_argument("--jobs", type=cli.positive_int, default=2)
    args = ap.parse_args(argv)
    import matplotlib; matplotlib.use("Agg")  # a CLI draws to files only (not at import: notebooks)
    import matplotlib.pyplot as plt

    from formation_np import plots
    from formation_np.ablation import run_all
    from formation_np.train import episode_rewards

    out, runs = cli.output_dir(args.out), Path(args.runs)
    if args.train:
        cli.output_dir(runs, "--runs")
    out.mkdir(parents=True, exist_ok=True)
    k = 20 if args.quick else 100
    rng = lambda: np.random.default_rng(0)
    sc = paper_scenario()
    md = ["# Beyond the paper: learned vs classical controllers",
          "", f"Written by `python -m formation_np.study{' --quick' if args.quick else ''}` from the shipped "
          f"policies and the study's exported runs in `{runs}` (remade by `--train`). "
          f"Random starts: {k}, seed 0. Success: all robots within 0.1 m at 40 s, no pair below 0.4 m.", ""]
    summary = {}

    # a, b: paper start and random starts, both robot models
    rows = []
    for robot in ("unicycle", "point"):
        learned, cfg, _ = load_policy(shipped_checkpoint(robot))
        p, th = random_starts(rng(), k, sc, cfg.env)
        paper_cfg = cfg.env
        for name, pol in controllers(cfg.env, learned).items():
            a = run(pol, sc, paper_cfg)
            b = run(pol, sc, cfg.env, p, th)
            rows.append({"robot": robot, "controller": name, "paper: final error max": a["final_error_max"],
                         "paper: min pair": a["min_pair_distance"], **{f"random: {c}": b[c] for c in KEYS[:5]}})
            summary[(robot, name)] = b
    md += ["## a, b. The paper's start and random starts", "",
           table(rows, ["robot", "controller", "paper: final error max", "paper: min pair"]
                 + [f"random: {c}" for c in KEYS[:5]]), ""]

    # c: noise (unicycle)
    learned, cfg, _ = load_policy(shipped_checkpoint("unicycle"))
    env_cfg = cfg.env
    p, th = random_starts(rng(), k, sc, env_cfg)
    rows, curves = [], {}
    for sense, act in ((0.0, 0.0), (0.02, 0.0), (0.05, 0.0), (0.0, 0.1), (0.05, 0.1)):
        for name, pol in controllers(env_cfg, learned).items():
            m = run(with_noise(pol, 4, "unicycle", np.random.default_rng(1), sense, act), sc, env_cfg, p, th)
            rows.append({"sensing sigma (m)": sense, "actuation sigma": act, "controller": name, **m})
            if act == 0.0:
                curves.setdefault(name, []).append((sense, m["success_rate"]))
    md += ["## c. Sensing and actuation noise (unicycle, random starts)", "",
           table(rows, ["sensing sigma (m)", "actuation sigma", "controller", "success_rate", "collision_rate",
                        "final_error_mean", "min_pair_distance"]), ""]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, pts in curves.items():
        ax.plot(*zip(*pts), "o-", label=name)
    ax.set(xlabel="sensing noise sigma (m)", ylabel="success rate", title="Robustness to sensing noise")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "study_noise.png", dpi=100)
    plt.close(fig)

    # d: moving reference
    rows = []
    for vel in ((0.1, 0.0, 0.0), (0.1, 0.05, 0.02)):
        moving = Scenario(reference_velocity=vel)
        for name, pol in controllers(env_cfg, learned).items():
            rows.append({"reference velocity (m/s, m/s, rad/s)": str(vel), "controller": name,
                         **run(pol, moving, env_cfg, p, th)})
    md += ["## d. A moving reference (random starts)", "",
           table(rows, ["reference velocity (m/s, m/s, rad/s)", "controller", "success_rate",
                        "collision_rate", "final_error_mean", "min_pair_distance"]), ""]

    # e: consensus over intermittent and switching links
    rows = []
    for drop, switch in ((0.0, 0), (0.3, 0), (0.6, 0), (0.0, 5), (0.3, 5)):
        c = env_cfg.replace(initial_estimate="own", link_dropout=drop, switch_every=switch)
        for name, pol in controllers(c, learned).items():
            rows.append({"link dropout": drop, "switch every (steps)": switch, "controller": name,
                         **run(pol, sc, c, p, th)})
    md += ["## e. Consensus from the robots' own estimates over unreliable links (random starts)", "",
           "Each robot starts estimating the reference at its own position and heading; robot 1 sees "
           "the true reference.", "",
           table(rows, ["link dropout", "switch every (steps)", "controller", "success_rate", "collision_rate",
                        "final_error_mean", "min_pair_distance"]), ""]

    # f: other N and shapes, and the discount question: training runs
    shape_variants = {name: ["--scenario", str(SCENARIO_DIR / f"{name}.json")] for name in SHAPES}
    gamma_variants = {f"gamma{g}": ["--set", f"gamma={g}"] for g in GAMMAS}
    if args.train:
        full = out / "study_train_runs"          # under --out, like everything this command writes
        run_all("unicycle", [0], 600_000, args.jobs, full / "gamma", gamma_variants)
        run_all("unicycle", [0], 300_000, args.jobs, full / "shapes", shape_variants)
        export_runs(full, runs)
    rows = []
    fig, axes = plt.subplots(1, len(SHAPES), figsize=(5 * len(SHAPES), 5))
    for ax_i, name in enumerate(SHAPES):
        shape = load_scenario(SCENARIO_DIR / f"{name}.json")
        ckpt = runs / "shapes" / f"{name}.npz"
        learned_s = None
        if ckpt.exists():
            learned_s, cfg_s, _ = load_policy(ckpt)
        ps, ths = random_starts(rng(), k, shape, env_cfg)
        for cname, pol in controllers(env_cfg, learned_s).items():
            a = run(pol, shape, env_cfg)
            b = run(pol, shape, env_cfg, ps, ths)
            rows.append({"shape": f"{name} (N={shape.n_agents})", "controller": cname,
                         "own start: final error": a["final_error_max"], "own start: min pair": a["min_pair_distance"],
                         "random: success_rate": b["success_rate"], "random: collision_rate": b["collision_rate"]})
        if learned_s is None:
            rows.append({"shape": f"{name} (N={shape.n_agents})", "controller": "learned",
                         "own start: final error": None, "random: success_rate": None})
        pol = learned_s or CONTROLLERS["orca"](env_cfg)
        ro = rollout(pol, shape, env_cfg, int(round(EVAL_SECONDS / env_cfg.dt)))
        sub = plots.trajectories(ro, title=f"{name}: {'learned' if learned_s else 'orca'}")
        sub.savefig(out / f"study_shape_{name}.png", dpi=90)
        plt.close(sub)
    plt.close(fig)
    md += ["## f. Other N and shapes (scenario files in `formation_np/scenarios/`)", "",
           "A learned policy is trained per shape by `python -m formation_np.train --scenario FILE` "
           "(the study's `--train`); '—' marks a shape whose run is missing.", "",
           table(rows, ["shape", "controller", "own start: final error", "own start: min pair",
                        "random: success_rate", "random: collision_rate"]), ""]

    # the discount question
    rows, curves = [], {}
    for g in GAMMAS:
        ckpt, log = runs / "gamma" / f"gamma{g}.npz", runs / "gamma" / f"gamma{g}_episodes.csv"
        if not ckpt.exists():
            rows.append({"gamma": g, "note": "not trained (run with --train)"})
            continue
        pol, cfg_g, _ = load_policy(ckpt)
        m = run(pol, sc, env_cfg, p, th)
        a = run(pol, sc, env_cfg)
        curves[f"gamma = {g}"] = [episode_rewards(log)]
        rows.append({"gamma": g, "paper: final error max": a["final_error_max"], "paper: min pair": a["min_pair_distance"],
                     **{f"random: {c}": m[c] for c in ("success_rate", "collision_rate", "final_error_mean")}})
    if curves:
        f2 = plots.learning_curve(curves, window=200)
        f2.savefig(out / "study_gamma.png", dpi=100)
        plt.close(f2)
    md += ["## The discount question (unicycle preset, seed 0, 600k transitions each)", "",
           table(rows, ["gamma", "paper: final error max", "paper: min pair", "random: success_rate",
                        "random: collision_rate", "random: final_error_mean", "note"]), ""]

    # where a classical controller wins, in plain words
    lines = ["## Where a classical controller wins", ""]
    for robot in ("unicycle", "point"):
        s = {name: summary[(robot, name)]["success_rate"] for name in ("learned", "pd_potential", "orca")}
        best = max(s, key=s.get)
        lines.append(f"- {robot}, random starts: success learned {s['learned']:.0%}, PD + potentials "
                     f"{s['pd_potential']:.0%}, ORCA {s['orca']:.0%}; best: **{best}**.")
    lines += [
        "- **ORCA wins** from the paper's start and from random starts on both robot models, under "
        "sensing and actuation noise, over unreliable links and for every other shape, with no "
        "training at all. PD + potentials is the weakest: symmetric crossings stall or collide.",
        "- **The learned policy wins with a moving reference** (section d) — but only because these "
        "baselines steer with v_pref = k_p e and feed no reference velocity forward, so they lag by "
        "v / k_p = 0.1 m, exactly the success tolerance; a classical tracking law with feed-forward "
        "would remove that lag. The learned policy, trained on a static formation, keeps its "
        "error below 0.06 m on average.",
        "- The learned policy is the most sensitive to sensing noise it never saw in training "
        "(success falls to about half at sigma = 0.05 m, mostly by ending just outside 0.1 m), and "
        "the per-shape policies trained for 300k transitions learn the 3-robot line, only partly "
        "the 5-robot V, and not the 6-robot hexagon (every episode collides): more robots need "
        "longer training or a better recipe.",
    ]
    md += lines + [""]
    (out / "study.md").write_text("\n".join(md))
    print(out / "study.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
