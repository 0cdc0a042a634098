"""benchmarks/general_curve.py: the snapshots of a run evaluated on the learning curves' starts.
Its full run (the general preset to 6M robot-steps) is a documented command, not a test."""
import json
import subprocess
import sys
from pathlib import Path

from formation_np.config import preset
from formation_np.evaluation.rollouts import evaluate_policy, load_policy
from formation_np.training.harness import train

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "general_curve.py"


def run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300)


def test_evaluate_only_without_snapshots_is_one_line_refusal(tmp_path):
    p = run("--snapshots", str(tmp_path), "--evaluate-only")
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "--snapshots" in lines[0] and "snapshot_" in lines[0]


def test_every_snapshot_is_evaluated_on_the_curve_starts(tmp_path):
    cfg = preset("smoke").replace(total_transitions=1_200, warmup=300, eval_every=600)
    train(cfg, seed=0, snapshots=tmp_path, progress=lambda s: None)
    p = run("--snapshots", str(tmp_path), "--evaluate-only", "--out", str(tmp_path / "c.json"))
    assert p.returncode == 0, p.stderr
    data = json.loads((tmp_path / "c.json").read_text())
    steps = sorted(int(f.stem.split("_")[1]) for f in tmp_path.glob("snapshot_*.npz"))
    assert [c["robot_steps"] for c in data["curve"]] == steps and len(steps) == 2
    policy, c, _ = load_policy(tmp_path / f"snapshot_{steps[-1]}.npz")
    e = evaluate_policy(policy, "random", env=c.env, episodes=50, seed=1)   # the curve's own starts
    assert data["curve"][-1]["final_error_mean"] == e["final_error_mean"]
    assert data["curve_starts"].endswith("seed 1, 50 starts, 40 s")
