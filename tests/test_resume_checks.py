"""A resume continues one task (formation_np.training.resume_checks): another scenario or another seed is
refused, and every metadata key of resume.npz is checked at load, naming the key."""
import json
import zipfile

import numpy as np
import pytest

from formation_np.training import harness as train_mod
from formation_np.config import preset
from formation_np.training.resume_checks import task_fingerprint
from formation_np.world.scenario import Scenario, paper_scenario
from formation_np.training.harness import train

CFG = preset("smoke").replace(total_transitions=400, warmup=200, eval_every=400, hidden=(8, 8),
                              eval_random_starts=1, processes=1)


def quiet(s):
    pass


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    train(CFG, seed=3, out_dir=out, progress=quiet)
    return out


def _copy_with_meta(src, dst, change):
    """dst/resume.npz: src's resume.npz with its meta changed by ``change(meta)``."""
    dst.mkdir(parents=True, exist_ok=True)
    with np.load(src / "resume.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta_json"]))
    change(meta)
    arrays["meta_json"] = np.array(json.dumps(meta))
    np.savez(dst / "resume.npz", **arrays)
    return dst


def _other_offsets():
    sc = paper_scenario()
    return Scenario(initial_positions=sc.initial_positions, offsets=sc.offsets[::-1] * 1.1)


def test_every_checkpoint_of_a_run_records_its_task(run):
    with np.load(run / "resume.npz", allow_pickle=False) as z:
        meta = json.loads(str(z["meta_json"]))
    assert meta["task"] == task_fingerprint(paper_scenario()) and meta["seed"] == 3


def test_the_fingerprint_tells_tasks_apart():
    sc = paper_scenario()
    fp = task_fingerprint(sc)
    assert fp == task_fingerprint(paper_scenario())
    assert fp != task_fingerprint(_other_offsets())
    assert fp != task_fingerprint(sc.with_reference([0.5, 0.0, 0.0]))
    assert fp != task_fingerprint(Scenario(graph="complete"))


def test_resume_refuses_another_scenario(run, tmp_path):
    d = _copy_with_meta(run, tmp_path / "r", lambda m: None)
    with pytest.raises(ValueError, match="another scenario"):
        train(CFG.replace(total_transitions=800), _other_offsets(), seed=3, out_dir=d,
              resume=True, progress=quiet)


def test_resume_refuses_another_seed(run, tmp_path):
    d = _copy_with_meta(run, tmp_path / "r", lambda m: None)
    with pytest.raises(ValueError, match="--seed 3"):
        train(CFG.replace(total_transitions=800), seed=77, out_dir=d, resume=True, progress=quiet)


def test_the_cli_refuses_a_resume_with_another_seed_in_one_line(run, tmp_path, capsys):
    d = _copy_with_meta(run, tmp_path / "r", lambda m: None)
    rc = train_mod.main(["--preset", "smoke", "--out", str(d), "--resume", "--seed", "77",
                         "--transitions", "800", "--set", "warmup=200", "--set", "eval_every=400",
                         "--set", "hidden=[8,8]", "--set", "eval_random_starts=1",
                         "--set", "processes=1"])
    err = capsys.readouterr().err
    assert rc == 2 and "--seed 3" in err and "Traceback" not in err, err


def _set(key, value):
    def change(meta):
        meta[key] = value
    return change


def _set_in(key, sub, value):
    def change(meta):
        meta[key] = {**(meta.get(key) or {}), sub: value}
    return change


@pytest.mark.parametrize("change, key", [
    (_set("best", {}), "best"),
    (_set("best", "good"), "best"),
    (_set("first_success", "yes"), "first_success"),
    (_set_in("best", "paper_strict", "1"), "best"),
    (_set_in("best", "note", [1]), "best"),
    (_set("next_eval", "800"), "next_eval"),
    (_set("next_eval", 0), "next_eval"),
    (_set("transitions", "400"), "transitions"),
    (_set("n_envs", 0), "n_envs"),
    (_set("replay_saved", "yes"), "replay_saved"),
    (_set("replay_ptr", -1), "replay_ptr"),
    (_set("env_generators", [1, 2]), "env_generators"),
    (_set("env_generators", {"links": 3}), "env_generators"),
    (_set("last", {"critic": "big"}), "last"),
    (_set("last", [0.1]), "last"),
    (_set("task", "not a fingerprint"), "task"),
    (_set("rng_state", "x"), "rng_state"),
    # the counters against the configuration (resume_checks.check_progress)
    (_set("n_envs", 16), "n_envs"),
    (_set("transitions", 399), "transitions"),
    (_set("episodes", 10 ** 9), "episodes"),
    (_set("replay_size", 10 ** 6), "replay_size"),
    (_set("replay_ptr", 999_999), "replay_ptr"),
    (_set("next_eval", 1), "next_eval"),
    (_set("next_eval", 10 ** 9), "next_eval"),
    (_set("env_generators", {"x": {}}), "env_generators"),
])
def test_a_crafted_meta_key_is_refused_at_load_naming_it(run, tmp_path, change, key):
    d = _copy_with_meta(run, tmp_path / "r", change)
    with pytest.raises(ValueError, match=f"'{key}'"):
        train(CFG.replace(total_transitions=800), seed=3, out_dir=d, resume=True, progress=quiet)


def test_a_null_loss_in_last_resumes_and_reports(run, tmp_path):
    """A NaN loss is saved as null (strict JSON): it comes back as NaN, not as a None that
    breaks the progress line."""
    d = _copy_with_meta(run, tmp_path / "r", _set("last", {"critic": None, "approx_error": None}))
    lines = []
    res = train(CFG.replace(total_transitions=800), seed=3, out_dir=d, resume=True,
                progress=lines.append, progress_every=0.0)
    assert res.best is not None and any("approx err" in ln for ln in lines)


@pytest.mark.parametrize("done", [800, 10 ** 15])
def test_a_budget_below_the_work_done_is_refused_naming_transitions(run, tmp_path, done):
    """--resume --transitions T with more than T transitions done (or a crafted count beyond any
    budget) is refused at load: it exited 0 having done nothing, and rewrote final.npz with the
    smaller budget."""
    d = _copy_with_meta(run, tmp_path / "r", _set("transitions", done))
    before = (d / "resume.npz").read_bytes()
    with pytest.raises(ValueError, match="--transitions above"):
        train(CFG.replace(total_transitions=600), seed=3, out_dir=d, resume=True, progress=quiet)
    assert not (d / "final.npz").exists() and (d / "resume.npz").read_bytes() == before


def test_a_real_resume_passes_every_progress_check(run, tmp_path):
    """The counters a run writes pass check_progress at the same and at a larger budget."""
    from formation_np.training.resume_checks import check_progress, check_resume_meta
    with np.load(run / "resume.npz", allow_pickle=False) as z:
        meta = check_resume_meta(json.loads(str(z["meta_json"])), "resume.npz")
    for budget in (400, 800, 10 ** 6):
        check_progress(meta, "resume.npz", CFG.replace(total_transitions=budget))


@pytest.mark.parametrize("n_envs, eval_every, total", [(8, 400, 400), (8, 1000, 800), (4, 3, 48),
                                                       (6, 50, 300), (5, 7, 60)])
def test_the_counters_of_real_runs_pass_the_progress_checks(tmp_path, n_envs, eval_every, total):
    """Whatever the period and the vector width (a period shorter than a vector step too), the
    counters a run saves pass check_progress, and the run resumes."""
    cfg = CFG.replace(n_envs=n_envs, eval_every=eval_every, total_transitions=total, warmup=40,
                      batch_size=16)
    train(cfg, seed=1, out_dir=tmp_path, progress=quiet)
    train(cfg.replace(total_transitions=total + 2 * n_envs), seed=1, out_dir=tmp_path, resume=True,
          progress=quiet)


@pytest.mark.parametrize("damage", [None, "deleted", "cut"])
def test_a_resume_says_when_episodes_csv_has_lost_rows(run, tmp_path, damage):
    """The learning curve is cut back to the checkpoint on resume; a log deleted or cut short by
    hand left a silent gap: now one note line says so (and nothing when the log is whole)."""
    import shutil
    d = tmp_path / "r"
    shutil.copytree(run, d)
    log = d / "episodes.csv"
    if damage == "deleted":
        log.unlink()
    elif damage == "cut":
        rows = log.read_text().splitlines()
        log.write_text("\n".join(rows[: len(rows) // 2]) + "\n")
    lines = []
    train(CFG.replace(total_transitions=480), seed=3, out_dir=d, resume=True, progress=lines.append)
    notes = [ln for ln in lines if ln.startswith("note: episodes.csv")]
    assert len(notes) == (damage is not None), lines


def test_contradicting_estimation_flags_are_refused(capsys):
    rc = train_mod.main(["--preset", "smoke", "--no-estimation", "--set", "policy_estimation=true"])
    err = capsys.readouterr().err
    assert rc == 2 and "contradict" in err and len(err.strip().splitlines()) == 1


# ---- each check at its boundary (issue 31: mutations accepting next_eval == transitions,
# skipping the seed comparison when a seed is 0, leaving the reference velocity out of the
# task fingerprint went unnoticed)
def _meta(**over):
    return {"transitions": 400, "episodes": 10, "rng_state": {}, "seed": 3, **over}


def test_next_eval_must_lie_after_the_transitions_within_two_periods():
    from formation_np.training.resume_checks import check_progress
    cfg = CFG.replace(total_transitions=10_000)               # eval_every 400 >= n_envs 8
    t, e = 400, cfg.eval_every
    for nxt in (t + 1, t + e, t + 2 * e):
        check_progress(_meta(next_eval=nxt), "r.npz", cfg)
    for nxt in (t, t - 1, t + 2 * e + 1):
        with pytest.raises(ValueError, match="'next_eval'"):
            check_progress(_meta(next_eval=nxt), "r.npz", cfg)


@pytest.mark.parametrize("saved, given", [(0, 7), (7, 0), (3, 4)])
def test_a_resume_compares_the_seed_whatever_its_value(saved, given):
    from formation_np.training.resume_checks import check_resume_meta
    with pytest.raises(ValueError, match=f"--seed {saved}"):
        check_resume_meta(_meta(seed=saved), "r.npz", seed=given)
    check_resume_meta(_meta(seed=saved), "r.npz", seed=saved)   # the same seed, 0 too


def test_the_fingerprint_holds_every_field_of_the_task():
    """A task that differs in one field only (the reference's velocity too) has another
    fingerprint, so a resume on it is refused."""
    from dataclasses import replace
    sc = paper_scenario()
    fp = task_fingerprint(sc)
    for change in (dict(reference_velocity=np.array([0.1, 0.0, 0.0])),
                   dict(reference_velocity=np.array([0.0, 0.0, 0.01])),
                   dict(initial_headings=np.full(4, 0.3)), dict(safe_distance=0.5), dict(v_max=0.9),
                   dict(graph="path"), dict(reference=np.array([0.0, 0.0, 0.2]))):
        assert task_fingerprint(replace(sc, **change)) != fp, change
