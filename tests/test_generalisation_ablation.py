"""benchmarks/generalisation_ablation.py (figures/general.md, "Observation or distribution?"):
its table on two tiny untrained shared checkpoints. Its refusals of bad input are rows of
tests/test_cli_inputs.py; the measured table is a documented command (a minute)."""
import runpy
from pathlib import Path

import numpy as np

from formation_np.training import checkpoint
from formation_np.config import preset
from formation_np.world.env import FormationEnv
from formation_np.world.scenario import paper_scenario
from formation_np.learners.parameter_sharing import SharedMADDPG

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "generalisation_ablation.py"


def load():
    """The script's functions and constants, by name (it is not a module of the package)."""
    return runpy.run_path(str(SCRIPT))


def tiny(path, tasks, seed):
    cfg = preset("general").replace(hidden=(8, 8), tasks=tasks)
    O = FormationEnv(paper_scenario(), cfg.env).obs_dim            # the preset's local observation
    ag = SharedMADDPG(O, 2, 3, cfg, np.random.default_rng(seed))
    return checkpoint.save(path, ag.arrays(), cfg, {"obs_dim": O, "learner": "shared",
                                                    "eval": {"transitions": 1234}})


def test_the_table_has_a_row_per_formation_and_the_arms_metrics(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(SCRIPT.parents[1])
    ga = load()
    sq = tiny(tmp_path / "sq" / "best.npz", {"formation": "paper", "n_min": 4, "n_max": 4}, 0)
    dist = tiny(tmp_path / "dist.npz", {}, 1)
    names = ("square", "diamond", "plus5")
    # a run folder stands for its best.npz
    assert ga["main"](["--square", str(sq.parent), "--distribution", str(dist), "--episodes", "2",
                    "--formations", ",".join(names)]) == 0
    out = capsys.readouterr().out
    assert "selected at 1,234 robot-transitions; tasks.formation=paper, N 4-4" in out
    rows = [ln for ln in out.splitlines() if ln.startswith("| ") and not ln.startswith("| formation")]
    assert [r.split(" | ")[0][2:] for r in rows] == ["square", "diamond", "plus5", "square", "diamond"]
    # each arm's cells are evaluate_policy's on the same starts (two different untrained policies)
    for arm, path in enumerate((sq, dist)):
        from formation_np.evaluation.rollouts import evaluate_policy, load_policy
        pol, cfg, _ = load_policy(path)
        res = evaluate_policy(pol, "random", formation=ga["formation"]("plus5"), env=cfg.env, episodes=2, seed=0)
        cells = rows[2].strip("| ").split(" | ")[2 + 3 * arm: 5 + 3 * arm]
        assert cells == [f"{res['success_rate']:.0%}", f"{res['collision_rate']:.0%}",
                         f"{res['final_error_mean']:.3f}"]
    assert "the shipped `horizon` policy" in out


def test_the_formations_are_the_chapters_diamond_and_the_shipped_files():
    ga = load()
    assert ga["FORMATIONS"][:2] == ("square", "diamond")
    np.testing.assert_allclose(ga["formation"]("diamond").offsets, [[0, 2], [2, 0], [0, -2], [-2, 0]])
    assert {ga["formation"](n).n_agents for n in ga["FILES"]} == {3, 5, 6, 8}
