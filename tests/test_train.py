"""Training and evaluation end to end, at smoke size (seconds)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.config import preset
from formation_np.world.env import FormationEnv
from formation_np.world.scenario import paper_scenario
from formation_np.training.harness import train

SMOKE = preset("smoke")


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=300, **kw)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    p = run("formation_np.train", "--preset", "smoke", "--out", str(out), "--seed", "1")
    assert p.returncode == 0, p.stderr
    return out, p.stdout


def test_cli_smoke_run_writes_everything(smoke_run):
    out, stdout = smoke_run
    for f in ("final.npz", "best.npz", "episodes.csv", "evals.csv"):
        assert (out / f).exists(), f
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["episodes"] > 0 and summary["best"] is not None
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[0] == "episode,transitions,reward,collided" and len(rows) > 1
    arrays, cfg, meta = checkpoint.load(out / "final.npz")
    assert cfg == SMOKE and meta["transitions"] >= SMOKE.total_transitions


def test_same_seed_same_weights():
    cfg = SMOKE.replace(total_transitions=800, warmup=300)
    a = train(cfg, seed=4, progress=lambda s: None).agent
    b = train(cfg, seed=4, progress=lambda s: None).agent
    c = train(cfg, seed=5, progress=lambda s: None).agent
    np.testing.assert_array_equal(a.actors.params, b.actors.params)
    np.testing.assert_array_equal(a.critics.params, b.critics.params)
    assert not np.array_equal(a.actors.params, c.actors.params)


def test_resume_continues(tmp_path):
    cfg = SMOKE.replace(total_transitions=800, warmup=300)
    train(cfg, seed=2, out_dir=tmp_path, progress=lambda s: None)
    _, _, meta = checkpoint.load(tmp_path / "final.npz")
    assert meta["transitions"] == 800
    with pytest.raises(ValueError, match="another configuration"):
        train(cfg.replace(gamma=0.5), seed=2, out_dir=tmp_path, resume=True)
    p = run("formation_np.train", "--preset", "smoke", "--out", str(tmp_path), "--resume",
            "--transitions", "1600")
    assert p.returncode == 2 and "another configuration" in p.stderr   # warmup differs from the preset's
    logs = []
    train(cfg.replace(total_transitions=1600), seed=2, out_dir=tmp_path, resume=True, progress=logs.append)
    assert any("resumed at 800" in line for line in logs)
    _, _, meta = checkpoint.load(tmp_path / "final.npz")
    assert meta["transitions"] == 1600
    rows = (tmp_path / "episodes.csv").read_text().splitlines()
    assert rows.count("episode,transitions,reward,collided") == 1 and int(rows[-1].split(",")[1]) > 800

def test_evaluate_cli_json(smoke_run):
    out, _ = smoke_run
    p = run("formation_np.evaluate", "--checkpoint", str(out / "best.npz"), "--robot", "point",
            "--scenario", "random", "--episodes", "3", "--json")
    assert p.returncode == 0, p.stderr
    m = json.loads(p.stdout)
    for key in ("episodes", "success_rate", "collision_rate", "final_error_mean", "final_error_max",
                "settling_time_mean", "min_pair_distance", "path_length_mean", "control_effort_mean"):
        assert key in m
    assert m["episodes"] == 3 and 0.0 <= m["success_rate"] <= 1.0


def test_evaluate_cli_bad_inputs(tmp_path, smoke_run):
    out, _ = smoke_run
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"junk")
    p = run("formation_np.evaluate", "--checkpoint", str(bad))
    assert p.returncode == 2 and "Traceback" not in p.stderr and p.stderr.count("\n") == 1
    sc = tmp_path / "s.json"
    sc.write_text('{"offsets": [[0, 0]]}')
    p = run("formation_np.evaluate", "--checkpoint", str(out / "best.npz"), "--robot", "point",
            "--scenario", str(sc))
    assert p.returncode == 2 and "missing key 'initial_positions'" in p.stderr and "Traceback" not in p.stderr
    p = run("formation_np.evaluate", "--checkpoint", str(out / "best.npz"), "--robot", "unicycle")
    assert p.returncode == 2 and "observes" in p.stderr


def test_ablation_cli_smoke(tmp_path):
    p = run("formation_np.ablation", "--preset", "smoke", "--seeds", "1", "--transitions", "1000",
            "--out", str(tmp_path / "runs"), "--figure", str(tmp_path / "a.png"), "--json", str(tmp_path / "a.json"))
    assert p.returncode == 0, p.stdout + p.stderr
    summary = json.loads((tmp_path / "a.json").read_text())
    assert set(summary["runs"]) == {"estimated", "true", "independent"}
    assert summary["runs"]["estimated"][0]["approx_error_last"] > 0
    assert summary["runs"]["true"][0]["approx_error_last"] is None
    for runs in summary["runs"].values():
        # the smoke preset's gamma = 0.001: almost none of the target is bootstrapped
        assert 0.0 <= runs[0]["bootstrap_share"] < 0.01
    assert summary["runs"]["true"][0]["estimation_shift"] == 0.0
    assert (tmp_path / "a.png").stat().st_size > 5000


def test_blas_threads_can_be_set_and_read():
    from formation_np import blas_threads as blas
    before = blas.get_threads()
    if before is None:
        pytest.skip("this numpy has no bundled OpenBLAS")
    assert blas.set_threads(1) and blas.get_threads() == 1
    blas.set_threads(before)
    with pytest.raises(ValueError, match="integer in"):
        blas.set_threads(0)


def test_bench_quick_json_reports_every_key():
    p = run("formation_np.bench", "--quick", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    for key in ("update_ms_median", "update_ms_p10", "update_ms_p90", "update_ms_median_shipped", "obs_dim",
                "floor_ms_median", "update_over_floor",
                "hidden", "batch", "dtype", "env_step_us_b1", "env_agent_steps_per_s_b256", "train_env_steps_per_s"):
        assert key in d, key
    assert 0 < d["update_ms_p10"] <= d["update_ms_median"] <= d["update_ms_p90"]
    # the shipped (unicycle) setting: O = q 2 + error 2 + relative positions and velocities of the
    # N - 1 others 2 (N - 1) each + own velocity 2 + heading 2 (the table in formation_np.world.observation)
    shipped = preset("unicycle")
    n = paper_scenario().n_agents
    assert d["obs_dim"] == 2 + 2 + 4 * (n - 1) + 2 + 2 == FormationEnv(config=shipped.env).obs_dim
    assert d["batch"] == shipped.batch_size and d["hidden"] == list(shipped.hidden)
    assert d["env_agent_steps_per_s_b256"] > 0


def test_keep_freed_memory_takes_on_glibc():
    import platform

    from formation_np import blas_threads as runtime
    ok = runtime.keep_freed_memory()
    assert ok == (platform.system() == "Linux" and platform.libc_ver()[0] == "glibc")


def test_bench_phases_cover_the_update_stage_by_stage():
    from formation_np.training.bench import time_phases
    ph = time_phases(12, 16, (8, 8), steps=3)
    assert list(ph) == ["sampling", "approximators", "adam_approximators", "critic_targets",
                        "critics", "adam_critics", "actors", "adam_actors", "soft_updates"]
    assert all(v > 0 for v in ph.values())


def reference_update_flops(N=4, O=12, A=2, H=64, S=130):
    """FLOPs of the matrix products of one update, from the layer widths (2 m k n a product).

    Per agent, with fwd(d) = 2 S sum_l d_l d_{l+1} (3 products; the weight gradients cost the
    same) and inp(d) = 2 S (d_3 d_2 + d_2 d_1) (the input gradients of layers 2 and 1):
    N - 1 approximators forward, weight and input gradients; the critic target: N - 1 target
    approximators, the target actor and the target critic forward; the critic forward, weight
    and input gradients; the actor path: actor forward, critic forward, the critic's input
    gradients down to its a_i rows only (2 S H A) and the actor's weight and input gradients."""
    approx, actor, critic = (O, H, H, 2 * A), (O, H, H, A), (N * (O + A), H, H, 1)
    fwd = lambda d: 2 * S * sum(a * b for a, b in zip(d[:-1], d[1:]))
    inp = lambda d: 2 * S * (d[3] * d[2] + d[2] * d[1])
    per_agent = ((N - 1) * (2 * fwd(approx) + inp(approx))
                 + (N - 1) * fwd(approx) + fwd(actor) + fwd(critic)
                 + 2 * fwd(critic) + inp(critic)
                 + fwd(actor) + fwd(critic) + inp(critic) + 2 * S * H * A + fwd(actor) + inp(actor))
    return N * per_agent


def test_floor_plan_counts_the_reference_gemms():
    """61 products per agent: approximators 3 x (3 + 3 + 2), targets 3 x 3 + 3 + 3, critic 3 + 5,
    actor path 3 + 3 + 3 + 5; the FLOPs derived from the layer widths (122 470 400 at the reference
    size: N = 4, O = 12, A = 2, hidden 64, batch 130)."""
    from formation_np.training.bench import REFERENCE, floor_plan, time_vs_floor
    ops, flops = floor_plan()
    assert len(ops) == 4 * (3 * (3 + 3 + 2) + 3 * 3 + 3 + 3 + (3 + 5) + (3 + 3 + 3 + 5)) == 244
    assert REFERENCE["obs_dim"] == 12 and REFERENCE["batch"] == 130 and REFERENCE["hidden"] == (64, 64)
    assert flops == reference_update_flops() == sum(2 * a.shape[0] * a.shape[1] * b.shape[1] for a, b, _ in ops)
    assert all(a.shape[1] == b.shape[0] and c.shape == (a.shape[0], b.shape[1]) for a, b, c in ops)
    small = floor_plan(n_agents=3, obs=5, act=2, hidden=8, batch=7)[1]    # the formula, not one number
    assert small == reference_update_flops(N=3, O=5, A=2, H=8, S=7)
    r = time_vs_floor(4, block=2)
    assert r["update_ms"] > 0 and r["floor_ms"] > 0 and r["ratio"] == r["update_ms"] / r["floor_ms"]


def test_train_throughput_splits_the_loop_and_puts_the_methods_back(monkeypatch):
    """bench.train_throughput: the updates' and the environment's shares of the loop's time are
    fractions that leave room for the rest (acting, storing), and the timers it puts around
    MADDPG.update, ParallelMADDPG.update and FormationEnv.step/reset are gone afterwards.

    Deterministic: a fake clock that advances one tick per reading, so the shares follow from how
    often each part is timed, not from the machine's load (with the real clock the loop's time, a
    difference of two runs, let the update share exceed 1 on a busy or even an idle machine)."""
    import itertools
    import time as time_mod
    ticks = itertools.count()
    monkeypatch.setattr(time_mod, "perf_counter", lambda: next(ticks) * 1e-3)
    from formation_np.training.bench import train_throughput
    from formation_np.world.env import FormationEnv
    from formation_np.learners.maddpg import MADDPG
    from formation_np.learners.worker import ParallelMADDPG
    before = [MADDPG.update, ParallelMADDPG.update, FormationEnv.step, FormationEnv.reset]
    r = train_throughput(2_000, processes=2)
    assert r["per_s"] > 0
    assert 0 < r["update_share"] < 1 and 0 < r["env_share"] < 1
    # the loop's time is a difference of two runs' (with and without the warm-up), so the
    # shares carry that difference's noise: a few per cent on a short run
    assert r["update_share"] + r["env_share"] < 1.05
    assert [MADDPG.update, ParallelMADDPG.update, FormationEnv.step, FormationEnv.reset] == before


def test_a_trial_ablation_writes_its_figure_into_its_own_folder(tmp_path):
    """Not the documented run (another preset, seeds, budget): the figure and the JSON go into
    --out, not over figures/ablation.{png,json} (run from tmp_path, where figures/ would appear)."""
    p = run("formation_np.ablation", "--preset", "smoke", "--seeds", "1", "--transitions", "600",
            "--out", "runs", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (tmp_path / "runs" / "ablation.json").is_file() and (tmp_path / "runs" / "ablation.png").is_file()
    assert not (tmp_path / "figures").exists()
