"""What the learning curves of ``benchmarks/`` share (no torch here): their starts, one curve
point, and the run's record (commit, atomic JSON).

Every learner's curve (``ppo_baseline.py``, ``general_curve.py``, ``benchmarl_mappo.py``) evaluates
its policy of the moment with :func:`curve_point`: ``formation_np.evaluation.rollouts.evaluate_policy`` on
the ``CURVE_STARTS`` random starts of seed ``CURVE_SEED`` (40 s rollouts of the paper's square;
success: every robot within 0.1 m at 40 s, no pair ever below 0.4 m). These are not the 100
starts of seed 0 that the final rows of ``figures/study.md`` use, so the reported test starts
never select anything.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from formation_np.evaluation.rollouts import evaluate_policy

#: the learning curves' starts: this many random starts of this seed
CURVE_SEED, CURVE_STARTS = 1, 50
CURVE_STARTS_TEXT = (f"formation_np.evaluation.rollouts.evaluate_policy, random, seed {CURVE_SEED}, "
                     f"{CURVE_STARTS} starts, 40 s")


def curve_point(policy, env, robot_steps: int, **extra) -> dict:
    """The curve point of ``policy`` (obs (B, N, O) -> actions (B, N, 2)) acting in ``env`` (an
    EnvConfig or a preset's name) after ``robot_steps`` robot-steps of training."""
    e = evaluate_policy(policy, "random", env=env, episodes=CURVE_STARTS, seed=CURVE_SEED)
    return {"robot_steps": int(robot_steps), **extra, "success_rate": e["success_rate"],
            "final_error_mean": e["final_error_mean"], "collision_rate": e["collision_rate"]}


def git_commit() -> str | None:
    """The commit of this checkout (None outside git)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def write_json(path: Path, data: dict) -> None:
    """``data`` as indented JSON at ``path``, written atomically (a temporary file, then renamed)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)
