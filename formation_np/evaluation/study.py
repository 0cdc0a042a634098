"""Beyond the paper: the learned policy against classical controllers, and how each holds up.

``python -m formation_np.study [--quick] [--out figures] [--train] [--jobs 2] [--ppo FILE]
[--benchmarl FILE] [--general-curve FILE]``

Writes ``OUT/study.md`` (the tables) and ``OUT/study_*.png``. Controllers (:func:`controllers`):
the shipped learned policies (gamma = 0.001, the paper's recipe, for each robot model; the
``horizon`` preset's for the unicycle, its rows marked "not shipped" while
``formation_np/weights/horizon.npz`` is missing), :func:`~formation_np.evaluation.baselines.pd_potential`
and :func:`~formation_np.evaluation.baselines.orca`, all through the same environment and metrics
(success: every robot within 0.1 m at 40 s, no pair ever below 0.4 m). Each runs in its own
world: a learned policy in its checkpoint's ``EnvConfig`` (``horizon`` outputs a velocity
set-point, the others an acceleration), the baselines with ``action="acceleration"``; a
condition changes every world alike, and every controller starts from the same random starts.
Conditions:

a. the paper's start;  b. random starts, with the quality metrics (steady_speed_rms,
action_sign_flip_rate, path_length_ratio);  c. sensing noise on every position a robot observes
(sigma = 0, 0.02, 0.05 m) and actuation noise;  d. a moving reference (the formation travels
and turns);  e. consensus from each robot's own initial estimate over intermittent (link
dropout) and switching communication graphs;  f. other N and shapes from the scenario files in
``formation_np/scenarios`` (a learned policy trained for each with ``--train``);  the hard
starts of :mod:`formation_np.world.hard_starts` (``evaluate_hard``, 20 starts a family, seed 0);
and the discount question: learning curves and metrics for gamma = 0.001, 0.95, 0.99 on the
same seed (``--train`` runs them into ``OUT/study_train_runs``; otherwise the exported runs in
``--runs`` are used).

With a moving reference (d) the baselines get the desired point's velocity as feed-forward
(:class:`~formation_np.evaluation.baselines.ReferenceFeedForward`), and rows without it show the lag it
removes. The closing notes ("Where a classical controller wins") are computed from the rows
(:func:`closing_notes`), not written by hand.

Off-the-shelf learners, from the JSON files their ``benchmarks/`` scripts write (read and
checked before any work, :func:`learner_file`): ``--ppo`` (``ppo_baseline.py``, CleanRL's PPO)
and ``--benchmarl`` (``benchmarl_mappo.py``, BenchMARL's MAPPO) each add a row to the
random-starts table (their own evaluation on its 100 starts, seed 0); with any of them or
``--general-curve`` (``general_curve.py``, a run of the ``general`` preset) the learning curves
on one shared set of starts get their section (:func:`section_curves`, ``OUT/study_curves.png``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from formation_np import cli
from formation_np.evaluation.baselines import CONTROLLERS, baseline_world
from formation_np.evaluation.conditions import Condition
from formation_np.evaluation.rollouts import (EVAL_SECONDS, POLICY_WORK, check_rollout_budget,
                                              load_policy, random_starts, rollout, run_condition,
                                              shipped_checkpoint)
from formation_np.world.scenario import Scenario, load_scenario, paper_scenario

SCENARIO_DIR = Path(__file__).parents[1] / "scenarios"
SHAPES = ("line3", "v5", "hexagon6")
#: formations no learned policy was trained on specifically: the general policy's test shapes
NEW_SHAPES = ("triangle3", "plus5", "octagon8")
GAMMAS = (0.001, 0.95, 0.99)
#: the default --runs: the exported runs committed with the package's repository
RUNS = "figures/study_runs"
KEYS = ("success_rate", "collision_rate", "final_error_mean", "min_pair_distance", "settling_time_mean",
        "final_error_max", "path_length_mean", "control_effort_mean")


def table(rows: list[dict], cols: list[str]) -> str:
    """A Markdown table of ``rows`` (dicts) with columns ``cols``."""
    fmt = lambda v: "—" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def export_runs(full: Path, dst: Path) -> None:
    """Keep what the study reads of the training runs in ``full``: each run's deployed policy
    (``checkpoint.export_policy``) and, for the discount runs, the episode log."""
    from formation_np.training.checkpoint import export_policy
    for name in SHAPES:
        src = full / "shapes" / f"{name}_s0" / "best.npz"
        if src.exists():
            export_policy(src, dst / "shapes" / f"{name}.npz")
    for g in GAMMAS:
        d = full / "gamma" / f"gamma{g}_s0"
        if (d / "best.npz").exists():
            export_policy(d / "best.npz", dst / "gamma" / f"gamma{g}.npz")
            cli.write_atomic(dst / "gamma" / f"gamma{g}_episodes.csv", (d / "episodes.csv").read_bytes())


# ---- the controllers, each in its own world -------------------------------------------------
#: baseline names (formation_np.evaluation.baselines.CONTROLLERS); every other controller is learned
BASELINES = tuple(CONTROLLERS)
QUALITY = ("steady_speed_rms", "action_sign_flip_rate", "path_length_ratio")
#: what a controller's row says when its policy file is missing
NOT_SHIPPED = "not shipped"


def learned_checkpoints(robot: str) -> dict:
    """The shipped learned policies that drive ``robot``: {shipped name: checkpoint path}.
    The unicycle has the paper-recipe policy (gamma = 0.001) and the ``horizon`` preset's; the
    point robot only its paper-recipe policy. A path may not exist yet (see :func:`controllers`)."""
    names = ("unicycle", "horizon", "general") if robot == "unicycle" else ("point",)
    return {name: shipped_checkpoint(name) for name in names}


def learned_label(name: str, gamma: float) -> str:
    """The study's name of a learned controller: its discount, and the preset if not the paper's
    recipe ("learned γ=0.001", "learned horizon γ=0.9")."""
    return f"learned γ={gamma:g}" if name in ("unicycle", "point") else f"learned {name} γ={gamma:g}"


def _learned(robot: str) -> dict:
    """{label: (policy, its checkpoint's EnvConfig)}, or (None, None) for a missing file."""
    from formation_np.config import preset
    out = {}
    for name, path in learned_checkpoints(robot).items():
        if Path(path).exists():
            pol, cfg, _ = load_policy(path)
            out[learned_label(name, cfg.gamma)] = (pol, cfg.env)
        else:
            out[learned_label(name, preset(name).gamma)] = (None, None)
    return out


def baselines(env_cfg) -> dict:
    """{name: (name, world)} for the classical controllers in the world ``env_cfg`` as they
    drive it (:func:`~formation_np.evaluation.baselines.baseline_world`: the acceleration action, the
    "all" observation). A controller is built by name for each evaluation
    (:meth:`Condition.policy`: with a moving reference, its feed-forward)."""
    return {name: (name, baseline_world(env_cfg)) for name in CONTROLLERS}


def reference_env(robot: str):
    """The world the random starts of ``robot`` are drawn in (the gamma = 0.001 policy's), so
    every controller starts from the same positions and headings."""
    path = next(iter(learned_checkpoints(robot).values()))     # the paper-recipe policy comes first
    if not Path(path).exists():
        raise ValueError(f"the shipped {robot} policy {path} is missing")
    return load_policy(path)[1].env


def controllers(robot: str = "unicycle") -> dict:
    """Every controller of ``robot`` in its own world: {name: (policy, EnvConfig)}.

    The learned policies run in the world of their checkpoint (the gamma = 0.001 policies with
    the acceleration action, ``horizon`` with the velocity action); the baselines (by name,
    :func:`baselines`) in the gamma = 0.001 policy's world with the acceleration action. A
    condition (:class:`formation_np.evaluation.conditions.Condition`, :func:`run`) changes every world
    alike. A learned policy that is not shipped yet is (None, None)."""
    out = dict(_learned(robot))
    out.update(baselines(reference_env(robot)))
    return out


def run(policy, scenario: Scenario, env_cfg, starts=None, headings=None,
        condition: Condition = Condition()) -> dict:
    """The study's metrics (KEYS and QUALITY) of one batch of 40 s rollouts of ``policy`` (a
    callable, or a baseline's name) under ``condition``, from ``starts`` (K, N, 2) and
    ``headings`` (K, N) if given, else from the scenario's start
    (:func:`formation_np.evaluation.rollouts.run_condition`)."""
    if starts is not None:
        condition = replace(condition, starts=(starts, headings))
    m = run_condition(policy, scenario, env_cfg, condition)
    return {k: m[k] for k in KEYS + QUALITY}


def _missing(name: str) -> str:
    return f"{name} ({NOT_SHIPPED})"


def _measure_all(ctrl: dict, row: dict, measure) -> list:
    """One row per controller of ``ctrl`` ({name: (policy, env_cfg)}): ``row``, the controller's
    name and the cells ``measure(policy, env_cfg)`` returns; a controller without a policy gets
    only its name, marked not shipped."""
    return [{**row, "controller": _missing(name)} if pol is None
            else {**row, "controller": name, **measure(pol, cfg)}
            for name, (pol, cfg) in ctrl.items()]


# ---- the sections: each returns its Markdown lines and its rows -----------------------------
# A row is a dict of table cells plus "section" and "condition" (what was varied), which the
# closing notes group by; metrics of a controller that is not shipped are absent ("—").
#: the bounds of every number a ``--ppo`` file may hold: (low, high), or None for "required"
#: keys of its "evaluation" (rates in [0, 1], distances in m, times in s, speeds in m/s)
PPO_EVALUATION = {"success_rate": (0.0, 1.0), "collision_rate": (0.0, 1.0),
                  "final_error_mean": (0.0, 1e5), "min_pair_distance": (0.0, 1e5),
                  "settling_time_mean": (0.0, 1e6), "steady_speed_rms": (0.0, 1e3),
                  "action_sign_flip_rate": (0.0, 1.0), "path_length_ratio": (0.0, 1e6)}
PPO_MAX_BYTES = 1 << 20
#: robot-steps (at most 10^13) and seconds (at most a year) of the PPO run
PPO_RUN = {"robot_steps": (1, 10 ** 13), "train_seconds": (0.0, 3.2e7)}


def _bounded(value, low, high, where: str):
    """``value`` if it is a finite number (not a bool) in [low, high], else ValueError naming ``where``."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or not low <= value <= high:
        raise ValueError(f"{where} must be a number in [{low:g}, {high:g}], got {json.dumps(value)[:60]}")
    return value


def learner_file(path, flag: str, evaluation: bool = True) -> dict:
    """The JSON a ``benchmarks/`` learner writes (``ppo_baseline.py``, ``benchmarl_mappo.py``,
    ``general_curve.py``), read and checked: a regular file of at most ``PPO_MAX_BYTES``; with
    ``evaluation``, its 100-start evaluation (every number within ``PPO_EVALUATION``) and its
    run (``PPO_RUN``); its ``curve``, if any, a list of points whose ``robot_steps`` is an
    integer in ``PPO_RUN``'s range and whose rates lie in [0, 1]. ValueError naming ``flag``,
    the file and the key otherwise. Returns the parsed object."""
    where = f"{flag} {path}"
    text = cli.read_regular_file(path, flag, PPO_MAX_BYTES)
    try:
        data = json.loads(text)
    except ValueError as e:                     # (also an integer beyond Python's digit limit)
        raise ValueError(f"{where} is not valid JSON ({e})") from None
    except RecursionError:
        raise ValueError(f"{where} is nested too deeply") from None
    if not isinstance(data, dict):
        raise ValueError(f"{where}: not a benchmarks/ learner's result (it needs a JSON object)")
    if evaluation:
        if not isinstance(data.get("evaluation"), dict):
            raise ValueError(f"{where}: not a benchmarks/ learner's result (it needs an object "
                             "with an 'evaluation' object)")
        ev = data["evaluation"]
        if "success_rate" not in ev:
            raise ValueError(f"{where}: 'evaluation' has no 'success_rate'")
        for key in KEYS[:5] + QUALITY:
            if ev.get(key) is not None or key == "success_rate":
                _bounded(ev.get(key), *PPO_EVALUATION[key], f"{where}: evaluation.{key}")
        for key, (low, high) in PPO_RUN.items():
            if key not in data:
                raise ValueError(f"{where}: no {key!r} (not a benchmarks/ learner's result)")
            _bounded(data[key], low, high, f"{where}: {key}")
        if not isinstance(data["robot_steps"], int):
            raise ValueError(f"{where}: robot_steps must be an integer, got {data['robot_steps']!r}")
    curve = data.get("curve", [])
    if not isinstance(curve, list) or not all(isinstance(c, dict) for c in curve):
        raise ValueError(f"{where}: 'curve' must be a list of objects")
    if not evaluation and not curve:
        raise ValueError(f"{where}: no 'curve' points (not a benchmarks/general_curve.py result)")
    for i, c in enumerate(curve):
        steps = c.get("robot_steps")
        if not isinstance(steps, int) or isinstance(steps, bool):
            raise ValueError(f"{where}: curve[{i}].robot_steps must be an integer, got {json.dumps(steps)[:60]}")
        _bounded(steps, *PPO_RUN["robot_steps"], f"{where}: curve[{i}].robot_steps")
        for key in ("success_rate", "collision_rate"):
            if key in c or key == "success_rate":
                _bounded(c.get(key), 0.0, 1.0, f"{where}: curve[{i}].{key}")
    return data


def learner_row(data: dict, label: str) -> dict:
    """The random-starts row of a checked :func:`learner_file` (its evaluation: 100 random
    starts, seed 0), named ``label`` with its budget."""
    ev = data["evaluation"]
    row = {f"random: {key}": float(ev[key]) for key in KEYS[:5] + QUALITY
           if ev.get(key) is not None or key == "success_rate"}
    row["success_rate"] = row["random: success_rate"]
    steps, secs = data["robot_steps"], float(data["train_seconds"])
    return {"section": "random", "condition": "unicycle, random starts", "robot": "unicycle",
            "controller": f"{label} ({steps:,} robot-steps, {secs:.0f} s; {LEARNERS[label]})", **row}


#: the off-the-shelf learners of ``benchmarks/``: {label: the script that writes its file}
LEARNERS = {"PPO, parameter sharing": "benchmarks/ppo_baseline.py",
            "MAPPO, BenchMARL": "benchmarks/benchmarl_mappo.py"}


def ppo_row(path) -> dict:
    """The random-starts row of an off-the-shelf PPO run, read from the JSON that
    ``benchmarks/ppo_baseline.py`` writes (its evaluation: 100 random starts, seed 0).

    The file must be a regular file of at most ``PPO_MAX_BYTES``; every number the row shows is
    checked against its bound (``PPO_EVALUATION``, ``PPO_RUN``); ValueError naming ``--ppo``,
    the file and the key otherwise."""
    return learner_row(learner_file(path, "--ppo"), "PPO, parameter sharing")


#: points of two learners' curves within this fraction of each other's robot-steps share a row
CURVE_MATCH = 0.10


def curve_rows(curves: dict) -> list:
    """{learner: [points]} -> rows of one table: the points of every learner sorted by
    robot-steps, one column pair (success, collisions) per learner, every point in a row of
    its own learner's: a point joins the last row if it lies within ``CURVE_MATCH`` of that
    row's first point (whose robot-steps label the row) and its learner has no point there
    yet, else it starts a row. A learner with no point in a row leaves its cells empty."""
    points = sorted((c["robot_steps"], name, c) for name, cs in curves.items() for c in cs)
    rows = []
    for steps, name, c in points:
        if (not rows or steps > rows[-1]["robot-steps"] * (1 + CURVE_MATCH)
                or f"{name}: success" in rows[-1]):
            rows.append({"robot-steps": steps})
        rows[-1][f"{name}: success"] = c["success_rate"]
        rows[-1][f"{name}: collisions"] = c.get("collision_rate")
    for row in rows:
        row["robot-steps"] = f"{row['robot-steps']:,}"
    return rows


def section_curves(curves: dict, starts: str, out: Path) -> tuple[list, list]:
    """The learning curves of ``general`` and the off-the-shelf learners on the same starts
    ({label: [points]}, each point's policy on the curve starts ``starts``); draws
    OUT/study_curves.png."""
    import matplotlib.pyplot as plt

    from formation_np.evaluation import plots
    fig = plots.success_curves({name: ([c["robot_steps"] for c in cs], [c["success_rate"] for c in cs])
                                for name, cs in curves.items()})
    cli.save_figure(fig, out / "study_curves.png", dpi=100)
    plt.close(fig)
    cols = ["robot-steps"] + [f"{name}: {what}" for name in curves for what in ("success", "collisions")]
    md = ["## Learning curves on the same starts: `general` and off-the-shelf learners", "",
          f"Each learner's policy of the moment, all on the same starts ({starts}; not the 100 "
          "starts of the tables above; success as there). A robot-step is one robot's control step (a transition "
          "of the shared learner, a sub-environment step of PPO; a frame of the 4-robot "
          "BenchMARL task is 4). `general`: a new run of the preset (`benchmarks/general_curve.py`: "
          "its policy at every periodic evaluation, not the shipped file); PPO and MAPPO: "
          "the scripts of the rows above. A row joins the points within "
          f"{CURVE_MATCH:.0%} of its robot-steps; — : no point there. Last points: "
          + ", ".join(f"{name} {max(c['robot_steps'] for c in cs):,}" for name, cs in curves.items())
          + " robot-steps. Plot: `study_curves.png`.", "",
          table(curve_rows(curves), cols), ""]
    return md, []


def section_random(k: int, sc: Scenario, learners=()) -> tuple[list, list]:
    """a, b: the paper's start and k random starts (seed 0), both robot models, with the quality
    metrics of the random starts; ``learners``: the off-the-shelf learners' rows
    (:func:`learner_row`), after the unicycle's controllers."""
    rows = []
    for robot in ("unicycle", "point"):
        p, th = random_starts(np.random.default_rng(0), k, sc, reference_env(robot))

        def measure(pol, cfg):
            a, b = run(pol, sc, cfg), run(pol, sc, cfg, p, th)
            return {"paper: final error max": a["final_error_max"], "paper: min pair": a["min_pair_distance"],
                    "success_rate": b["success_rate"], **{f"random: {c}": b[c] for c in KEYS[:5] + QUALITY}}
        rows += _measure_all(controllers(robot), {"section": "random", "condition": f"{robot}, random starts",
                                                  "robot": robot}, measure)
        if robot == "unicycle":
            rows += list(learners)
    cols = (["robot", "controller", "paper: final error max", "paper: min pair"]
            + [f"random: {c}" for c in KEYS[:5] + QUALITY])
    md = ["## a, b. The paper's start and random starts", "",
          "Quality over the second half of each random-start rollout (`formation_np.evaluate`): "
          "`steady_speed_rms` (m/s, 0 at rest), `action_sign_flip_rate` (fraction of steps where an "
          "action component changes sign: near 1 for a bang-bang controller), "
          "`path_length_ratio` (median path over the straight line). The velocity-action policy's "
          "action is a velocity set-point, the others' an acceleration.", "",
          table(rows, cols), ""]
    return md, rows


NOISE = ((0.0, 0.0), (0.02, 0.0), (0.05, 0.0), (0.0, 0.1), (0.05, 0.1))


def section_noise(k: int, sc: Scenario, out: Path) -> tuple[list, list]:
    """c: sensing noise on every observed position and actuation noise on the output (unicycle,
    random starts); draws OUT/study_noise.png."""
    import matplotlib.pyplot as plt
    rows, curves = [], {}
    ctrl = controllers("unicycle")
    p, th = random_starts(np.random.default_rng(0), k, sc, reference_env("unicycle"))
    for sense, act in NOISE:
        noisy = Condition(sense_noise=sense, act_noise=act, noise_seed=1)   # one stream a controller
        rows += _measure_all(ctrl, {"section": "noise", "condition": f"sensing {sense} m, actuation {act}",
                                    "sensing sigma (m)": sense, "actuation sigma": act},
                             lambda pol, cfg: run(pol, sc, cfg, p, th, noisy))
    for r in rows:
        if r["actuation sigma"] == 0.0 and "success_rate" in r:
            curves.setdefault(r["controller"], []).append((r["sensing sigma (m)"], r["success_rate"]))
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, pts in curves.items():
        ax.plot(*zip(*pts), "o-", label=name)
    ax.set(xlabel="sensing noise sigma (m)", ylabel="success rate", title="Robustness to sensing noise")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    cli.save_figure(fig, out / "study_noise.png", dpi=100)
    plt.close(fig)
    md = ["## c. Sensing and actuation noise (unicycle, random starts)", "",
          "Actuation noise is added to the policy's output (units of its full scale: a_max for an "
          "acceleration, v_max for a velocity set-point).", "",
          table(rows, ["sensing sigma (m)", "actuation sigma", "controller", "success_rate",
                       "collision_rate", "final_error_mean", "min_pair_distance"]), ""]
    return md, rows


MOVING = ((0.1, 0.0, 0.0), (0.1, 0.05, 0.02), (0.2, 0.0, 0.0), (0.0, -0.15, -0.03), (0.05, 0.05, 0.05))
NO_FF = " (no feed-forward)"


def section_moving(k: int) -> tuple[list, list]:
    """d: a reference moving at constant velocity (unicycle, random starts). The baselines get
    the desired point's velocity fed forward; their rows without it show the lag it removes."""
    rows = []
    sc = paper_scenario()
    p, th = random_starts(np.random.default_rng(0), k, sc, reference_env("unicycle"))
    ctrl = controllers("unicycle")
    no_ff = {name + NO_FF: entry for name, entry in baselines(reference_env("unicycle")).items()}
    for vel in MOVING:
        moving = Condition(reference_velocity=vel)
        row = {"section": "moving", "condition": f"reference velocity {vel}",
               "reference velocity (m/s, m/s, rad/s)": str(vel)}
        rows += _measure_all(ctrl, row, lambda pol, cfg: run(pol, sc, cfg, p, th, moving))
        rows += _measure_all(no_ff, row, lambda pol, cfg: run(pol, sc, cfg, p, th,
                                                            replace(moving, feedforward=False)))
    md = ["## d. A moving reference (random starts)", "",
          "The reference moves at (v_x, v_y, ω). PD and ORCA get the desired point's velocity "
          "v_d = R(-θ_c) v_xy + ω J f_i as feed-forward (`baselines.ReferenceFeedForward`; ORCA "
          "prefers k_p e + v_d, PD applies k_p e + k_d (v_d - q)); the rows marked "
          f"'{NO_FF.strip()}' steer on the error alone and lag by |v_d| / k_p (ORCA) or "
          "k_d |v_d| / k_p (PD). The per-agent learned policies get no feed-forward: they were trained "
          "on a static formation and see only the error. The general policy observes its desired "
          "point's velocity (the \"local\" observation) and was trained with moving references.", "",
          table(rows, ["reference velocity (m/s, m/s, rad/s)", "controller", "success_rate",
                       "collision_rate", "final_error_mean", "min_pair_distance"]), ""]
    return md, rows


LINKS = ((0.0, 0), (0.3, 0), (0.6, 0), (0.0, 5), (0.3, 5))


def section_links(k: int, sc: Scenario) -> tuple[list, list]:
    """e: consensus from the robots' own initial estimates over intermittent and switching links."""
    rows = []
    p, th = random_starts(np.random.default_rng(0), k, sc, reference_env("unicycle"))
    ctrl = controllers("unicycle")
    for drop, switch in LINKS:
        lossy = Condition(own_estimates=True, link_dropout=drop, switch_every=switch)
        rows += _measure_all(ctrl, {"section": "links", "condition": f"link dropout {drop}, switch every {switch}",
                                    "link dropout": drop, "switch every (steps)": switch},
                             lambda pol, cfg: run(pol, sc, cfg, p, th, lossy))
    md = ["## e. Consensus from the robots' own estimates over unreliable links (random starts)", "",
          "Each robot starts estimating the reference at its own position and heading; robot 1 sees "
          "the true reference.", "",
          table(rows, ["link dropout", "switch every (steps)", "controller", "success_rate", "collision_rate",
                       "final_error_mean", "min_pair_distance"]), ""]
    return md, rows


def section_hard(sc: Scenario, k: int = 20, seed: int = 0) -> tuple[list, list]:
    """The hard suite (:mod:`formation_np.world.hard_starts`, k starts a family, seed ``seed``): success
    per family and overall, for every controller of both robot models."""
    from formation_np.world.hard_starts import FAMILIES
    rows = []
    def measure(pol, cfg):
        h = run_condition(pol, sc, cfg, Condition(starts="hard", episodes=k, seed=seed))
        fam = {f: h["families"][f]["success_rate"] for f in FAMILIES}
        return {**fam, "worst family": min(FAMILIES, key=fam.get), "success_rate": h["success_rate"],
                "collision_rate": h["collision_rate"], "min_pair_distance": h["min_pair_distance"]}
    for robot in ("unicycle", "point"):
        rows += _measure_all(controllers(robot), {"section": "hard", "condition": f"{robot}, hard starts",
                                                  "robot": robot}, measure)
    md = ["## Hard starts (`python -m formation_np.evaluate --scenario hard`)", "",
          f"Success per family of `formation_np.world.hard_starts` ({k} starts a family, seed {seed}) and "
          "overall.", "",
          table(rows, ["robot", "controller", *FAMILIES, "success_rate", "collision_rate",
                       "min_pair_distance"]), ""]
    return md, rows


def section_shapes(k: int, runs: Path, out: Path) -> tuple[list, list]:
    """f: other N and shapes; the learned policy trained on each (if its run exists) in its own
    world, the baselines in the unicycle acceleration world. Draws OUT/study_shape_*.png."""
    import matplotlib.pyplot as plt

    from formation_np.evaluation import plots
    base_env = reference_env("unicycle")
    general = {name: entry for name, entry in _learned("unicycle").items() if "general" in name}
    rows = []
    for name in SHAPES + NEW_SHAPES:
        shape = load_scenario(SCENARIO_DIR / f"{name}.json")
        ps, ths = random_starts(np.random.default_rng(0), k, shape, base_env)
        ckpt = runs / "shapes" / f"{name}.npz"
        ctrl = {}
        if ckpt.exists():
            pol_s, cfg_s, _ = load_policy(ckpt)
            ctrl["learned"] = (pol_s, cfg_s.env)
        # the general policy: one set of weights for every shape and N
        ctrl.update({f"{g} (one policy, all shapes)": entry for g, entry in general.items() if entry[0] is not None})
        ctrl.update(baselines(base_env))
        for cname, (pol, cfg) in ctrl.items():
            a, b = run(pol, shape, cfg), run(pol, shape, cfg, ps, ths)
            rows.append({"section": "shapes", "condition": f"shape {name}",
                         "shape": f"{name} (N={shape.n_agents})", "controller": cname,
                         "own start: final error": a["final_error_max"], "own start: min pair": a["min_pair_distance"],
                         "success_rate": b["success_rate"],
                         "random: success_rate": b["success_rate"], "random: collision_rate": b["collision_rate"]})
        if "learned" not in ctrl and name in SHAPES:
            rows.append({"section": "shapes", "condition": f"shape {name}",
                         "shape": f"{name} (N={shape.n_agents})", "controller": "learned (not trained)"})
        shown = next((c for c in ctrl if "general" in c), "learned" if "learned" in ctrl else "orca")
        pol, cfg = ctrl[shown]
        if isinstance(pol, str):                      # a baseline by name, in its own world
            pol, cfg = Condition().policy(pol, shape, cfg), baseline_world(cfg)
        ro = rollout(pol, shape, cfg, int(round(EVAL_SECONDS / cfg.dt)))
        sub = plots.trajectories(ro, title=f"{name}: {shown}")
        cli.save_figure(sub, out / f"study_shape_{name}.png", dpi=90)
        plt.close(sub)
    md = ["## f. Other N and shapes (scenario files in `formation_np/scenarios/`)", "",
          "A learned policy is trained per shape by `python -m formation_np.train --scenario FILE` "
          "(the study's `--train`, γ = 0.001 unicycle preset); '—' marks a shape whose run is missing. "
          "The general policy (`--policy general`) is one set of weights for every shape and N, "
          f"trained on random formations (random point sets, polygons, lines, grids, wedges of 3-8 robots); "
          f"{', '.join(NEW_SHAPES)} are files of this project that no policy was trained on specifically.", "",
          table(rows, ["shape", "controller", "own start: final error", "own start: min pair",
                       "random: success_rate", "random: collision_rate"]), ""]
    return md, rows


def section_gamma(k: int, sc: Scenario, runs: Path, out: Path) -> tuple[list, list]:
    """The discount question: the exported gamma runs on the paper start and k random starts."""
    import matplotlib.pyplot as plt

    from formation_np.evaluation import plots
    from formation_np.training.harness import episode_rewards
    rows, curves = [], {}
    for g in GAMMAS:
        ckpt, log = runs / "gamma" / f"gamma{g}.npz", runs / "gamma" / f"gamma{g}_episodes.csv"
        if not ckpt.exists():
            rows.append({"gamma": g, "note": "not trained (run with --train)"})
            continue
        pol, cfg_g, _ = load_policy(ckpt)
        p, th = random_starts(np.random.default_rng(0), k, sc, reference_env("unicycle"))
        m = run(pol, sc, cfg_g.env, p, th)
        a = run(pol, sc, cfg_g.env)
        curves[f"gamma = {g}"] = [episode_rewards(log)]
        rows.append({"gamma": g, "paper: final error max": a["final_error_max"], "paper: min pair": a["min_pair_distance"],
                     **{f"random: {c}": m[c] for c in ("success_rate", "collision_rate", "final_error_mean")}})
    if curves:
        f2 = plots.learning_curve(curves, window=200)
        cli.save_figure(f2, out / "study_gamma.png", dpi=100)
        plt.close(f2)
    md = ["## The discount question (unicycle preset, seed 0, 600k transitions each)", "",
          table(rows, ["gamma", "paper: final error max", "paper: min pair", "random: success_rate",
                       "random: collision_rate", "random: final_error_mean", "note"]), ""]
    return md, rows


# ---- the closing notes, computed from the rows ------------------------------------------------
def _pct(x: float) -> str:
    return f"{x:.0%}"


def _by_condition(rows: list) -> dict:
    """{condition: {controller: row}} of the rows that carry a success rate, in row order."""
    out = {}
    for r in rows:
        if r.get("success_rate") is not None and "condition" in r:
            out.setdefault(r["condition"], {})[r["controller"]] = r
    return out


def _best(group: dict) -> list:
    """The controllers of one condition with the highest success (several on a tie)."""
    top = max(r["success_rate"] for r in group.values())
    return [c for c, r in group.items() if r["success_rate"] == top]


def closing_notes(rows: list) -> list:
    """The "where a classical controller wins" bullets, every claim computed from ``rows`` (the
    rows of all sections): Markdown lines."""
    lines = []
    groups = {c: {n: r for n, r in g.items() if not n.endswith(NO_FF)}
              for c, g in _by_condition(rows).items()}
    # 1. each robot's random starts and hard starts
    for sec in ("random", "hard"):
        for cond, g in groups.items():
            if next(iter(g.values()))["section"] != sec:
                continue
            rates = ", ".join(f"{n} {_pct(r['success_rate'])}" for n, r in g.items())
            lines.append(f"- {cond}: success {rates}; best: **{' = '.join(_best(g))}**.")
    hard = [r for r in rows if r.get("section") == "hard" and r.get("success_rate") is not None]
    for r in hard:
        if r["success_rate"] < 1.0:
            lines.append(f"- Hard starts, {r['robot']}, {r['controller']}: its worst family is "
                         f"`{r['worst family']}` ({_pct(r[r['worst family']])}).")
    for r in rows:
        if r.get("section") == "random" and r.get("random: steady_speed_rms") is not None:
            lines.append(f"- Quality, {r['condition']}, {r['controller']}: speed RMS in the second half "
                         f"{r['random: steady_speed_rms']:.3f} m/s, action sign flips "
                         f"{_pct(r['random: action_sign_flip_rate'])} of steps, path / straight line "
                         f"{r['random: path_length_ratio']:.2f}.")
    # 2. who is best how often
    if groups:
        wins = {}
        for cond, g in groups.items():
            for c in _best(g):
                wins.setdefault(c, []).append(cond)
        names = list(dict.fromkeys(n for g in groups.values() for n in g))   # in table order
        top = max(names, key=lambda n: len(wins.get(n, [])))                 # a tie: the first
        lost = [cond for cond in groups if cond not in wins.get(top, [])]
        kind = "classical" if top in BASELINES else "learned"
        claim = (f"- **{top}** ({kind}) has the highest success (ties included) in "
                 f"{len(wins.get(top, []))} of {len(groups)} conditions")
        lines.append(claim + (f"; not in: {'; '.join(lost)}." if lost else ": every condition measured."))
        for n in names:
            if n != top and wins.get(n):
                lines.append(f"- {n} is best (ties included) in {len(wins[n])} of {len(groups)}: "
                             f"{'; '.join(wins[n])}.")
        losses = {}
        for cond, g in groups.items():
            low = min(r["success_rate"] for r in g.values())
            for c, r in g.items():
                if r["success_rate"] == low and len(g) > 1:
                    losses.setdefault(c, []).append(cond)
        if losses:
            worst = max(losses, key=lambda n: len(losses[n]))
            lines.append(f"- **{worst}** has the lowest success (ties included) in "
                         f"{len(losses[worst])} of {len(groups)} conditions.")
    # 3. the moving reference: what the feed-forward buys, and the lag without it
    for cond, g in _by_condition([r for r in rows if r.get("section") == "moving"]).items():
        parts = []
        for b in BASELINES:
            if b in g and b + NO_FF in g:
                w, wo = g[b], g[b + NO_FF]
                parts.append(f"{b} {_pct(wo['success_rate'])} → {_pct(w['success_rate'])} (mean final "
                             f"error {wo['final_error_mean']:.3f} → {w['final_error_mean']:.3f} m)")
        learned = [f"{n} {_pct(r['success_rate'])} ({r['final_error_mean']:.3f} m)" for n, r in g.items()
                   if n not in BASELINES and not n.endswith(NO_FF)]
        if parts:
            lines.append(f"- Moving reference, {cond}: velocity feed-forward takes "
                         + "; ".join(parts) + ". Learned (no feed-forward given; the general policy observes its desired point's velocity): " + ", ".join(learned) + ".")
    # 4. sensing noise: each controller's success without noise and at the largest sensing noise
    noise = [r for r in rows if r.get("section") == "noise" and r.get("success_rate") is not None
             and r["actuation sigma"] == 0.0]
    if noise:
        hi = max(r["sensing sigma (m)"] for r in noise)
        base = {r["controller"]: r["success_rate"] for r in noise if r["sensing sigma (m)"] == 0.0}
        noisy = {r["controller"]: r["success_rate"] for r in noise if r["sensing sigma (m)"] == hi}
        drop = {n: base[n] - noisy[n] for n in base if n in noisy}
        most = max(drop, key=drop.get)
        lines.append(f"- Sensing noise σ = {hi} m: success " + ", ".join(
            f"{n} {_pct(base[n])} → {_pct(noisy[n])}" for n in drop) + f"; the most sensitive: **{most}**.")
    # 5. shapes: the per-shape learned policy against the best baseline
    for cond, g in _by_condition([r for r in rows if r.get("section") == "shapes"]).items():
        b = max((n for n in g if n in BASELINES), key=lambda n: g[n]["success_rate"], default=None)
        if "learned" in g and b is not None:
            lines.append(f"- {cond.capitalize()}: the policy trained on it {_pct(g['learned']['success_rate'])}"
                         f" (collisions {_pct(g['learned']['random: collision_rate'])}), {b} "
                         f"{_pct(g[b]['success_rate'])}.")
    return lines


def output_files(out: Path, curves: bool = False) -> list:
    """Every file the study writes into ``out`` (study.md, its figures; with ``curves`` the
    learning curves' plot)."""
    return [out / "study.md", out / "study_noise.png", out / "study_gamma.png",
            *(out / f"study_shape_{name}.png" for name in SHAPES + NEW_SHAPES),
            *([out / "study_curves.png"] if curves else [])]


def export_files(runs: Path) -> list:
    """Every file :func:`export_runs` writes into ``runs``."""
    return [*(runs / "shapes" / f"{name}.npz" for name in SHAPES),
            *(runs / "gamma" / f"gamma{g}{end}" for g in GAMMAS for end in (".npz", "_episodes.csv"))]


@cli.one_line_errors("python -m formation_np.study")
def main(argv=None) -> int:
    ap = cli.ArgumentParser(prog="python -m formation_np.study", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="20 random starts instead of 100")
    ap.add_argument("--out", default="figures")
    ap.add_argument("--runs", type=cli.nonempty, default=RUNS,
                    help="the study's exported policies and logs (committed; --train remakes them); "
                         "a folder that does not exist is refused (the default: its rows are left out, "
                         "with a note)")
    ap.add_argument("--train", action="store_true",
                    help="train the shape and discount runs missing in OUT/study_train_runs (about 40 min on 2 cores) "
                         "and export them into --runs")
    ap.add_argument("--jobs", type=cli.int_in(1, 64), default=2, help="trainings at once with --train (1 .. 64)")
    ap.add_argument("--ppo", type=cli.nonempty, default=None, metavar="FILE",
                    help="the JSON of benchmarks/ppo_baseline.py: an off-the-shelf PPO row in the "
                         "random-starts table (its own 100 starts are this study's, seed 0) and its "
                         "learning curve")
    ap.add_argument("--benchmarl", type=cli.nonempty, default=None, metavar="FILE",
                    help="the JSON of benchmarks/benchmarl_mappo.py: BenchMARL's MAPPO row and curve")
    ap.add_argument("--general-curve", type=cli.nonempty, default=None, metavar="FILE",
                    help="the JSON of benchmarks/general_curve.py: the general preset's learning "
                         "curve on the same starts as the learners' curves")
    args = ap.parse_args(argv)
    cli.file_backend()   # files only, chosen here and not at import (notebooks keep inline)

    from formation_np.evaluation.ablation import check_runs, run_all

    runs = Path(args.runs)
    if not args.train and not runs.is_dir() and args.runs != RUNS:      # (before making --out)
        raise ValueError(f"--runs {runs} is not a folder (give the folder of the exported runs, "
                         "or --train to make them)")
    out = cli.output_dir(args.out)
    if args.train:
        cli.output_dir(runs, "--runs")
        for f in export_files(runs):
            cli.check_writable_target(f, "--runs")
    elif not runs.is_dir():                      # the default, absent: said in one line
        what = "is not a folder" if runs.exists() else "does not exist"
        print(f"note: {runs} {what}: the learned rows of the shape and discount tables are left "
              "out (--train makes them)", file=sys.stderr)
    # the learners' files, read first: a bad file fails before the work
    files = {"general": (args.general_curve, "--general-curve", None),
             "PPO": (args.ppo, "--ppo", "PPO, parameter sharing"),
             "MAPPO": (args.benchmarl, "--benchmarl", "MAPPO, BenchMARL")}
    learned = {name: learner_file(path, flag, evaluation=label is not None)
               for name, (path, flag, label) in files.items() if path is not None}
    extra_rows = [learner_row(learned[name], files[name][2]) for name in ("PPO", "MAPPO") if name in learned]
    curves = {name: data["curve"] for name, data in learned.items() if data.get("curve")}
    starts = {data.get("curve_starts") for data in learned.values() if data.get("curve")}
    if len(starts) > 1:
        raise ValueError(f"the learning curves were measured on different starts: {sorted(map(str, starts))}"[:400])
    for f in output_files(out, bool(curves)):    # refused now, not after minutes of rollouts
        cli.check_writable_target(f, "--out")
    k = 20 if args.quick else 100
    # memory: the largest batch the study runs is k starts of its largest formation, 40 s at
    # the smallest dt of its worlds (one estimate, formation_np.evaluation.rollouts.rollout_memory)
    n_max = max(load_scenario(SCENARIO_DIR / f"{name}.json").n_agents for name in SHAPES + NEW_SHAPES)
    dt = min((load_policy(path)[1].env.dt for robot in ("unicycle", "point")
              for path in learned_checkpoints(robot).values() if Path(path).exists()), default=0.1)
    check_rollout_budget(k, int(round(EVAL_SECONDS / dt)), n_max,
                             what=f"the study's rollouts ({k} starts{' with --quick' if args.quick else ''})",
                             policy_work=POLICY_WORK["orca"])
    sc = paper_scenario()
    md = ["# Beyond the paper: learned vs classical controllers",
          "", f"Written by `python -m formation_np.study{' --quick' if args.quick else ''}` from the shipped "
          f"policies and the study's exported runs in `{runs}` (remade by `--train`). "
          f"Random starts: {k}, seed 0, the same for every controller. Success: all robots within "
          "0.1 m at 40 s, no pair below 0.4 m. Every controller runs in its own world: a learned "
          "policy in its checkpoint's (the γ = 0.001 policies: acceleration action; `horizon`: "
          "velocity action), PD and ORCA with the acceleration action; each condition changes "
          f"every world alike. A policy marked '{NOT_SHIPPED}' has no file in "
          "`formation_np/weights` yet.", ""]
    rows = []
    # f: other N and shapes, and the discount question: training runs (first: their run folders
    # are checked before any training, and a refusal comes before the rollouts)
    shape_variants = {name: ["--scenario", str(SCENARIO_DIR / f"{name}.json")] for name in SHAPES}
    gamma_variants = {f"gamma{g}": ["--set", f"gamma={g}"] for g in GAMMAS}
    if args.train:
        full = out / "study_train_runs"          # under --out, like everything this command writes
        batches = [(600_000, full / "gamma", gamma_variants), (300_000, full / "shapes", shape_variants)]
        for transitions, folder, variants in batches:       # both checked before the first starts
            check_runs("unicycle", [0], transitions, folder, variants)
        for transitions, folder, variants in batches:
            run_all("unicycle", [0], transitions, args.jobs, folder, variants)
        export_runs(full, runs)
    for section in (lambda: section_random(k, sc, extra_rows), lambda: section_noise(k, sc, out),
                    lambda: section_moving(k), lambda: section_links(k, sc)):
        lines, r = section()
        md += lines
        rows += r
    for section in (lambda: section_shapes(k, runs, out), lambda: section_hard(sc),
                    lambda: section_gamma(k, sc, runs, out),
                    *([lambda: section_curves(curves, next(iter(starts)), out)] if curves else [])):
        lines, r = section()
        md += lines
        rows += r

    md += ["## Where a classical controller wins", "",
           "Computed from the tables above (success rates; 'best' counts ties).", ""]
    md += closing_notes(rows) + [""]
    cli.write_atomic(out / "study.md", "\n".join(md))
    print(out / "study.md")
    return 0
