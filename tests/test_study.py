"""The study command: its tables and figures (quick mode, evaluation only), each controller in
its own world, and closing notes that follow the numbers."""
import numpy as np
import pytest

from formation_np.evaluation import study
from formation_np.evaluation.conditions import Condition, with_noise
from formation_np.evaluation.study import main


@pytest.fixture
def horizon_shipped(tmp_path, monkeypatch):
    """A stand-in for the shipped horizon policy (untrained weights, the horizon preset's
    configuration), so the study's horizon rows are exercised before the real file exists."""
    from formation_np.training import checkpoint
    from formation_np.config import preset
    from formation_np.world.env import FormationEnv
    from formation_np.learners.maddpg import MADDPG
    cfg = preset("horizon")
    obs_dim = FormationEnv(config=cfg.env).obs_dim
    agent = MADDPG(4, obs_dim, 2, cfg, np.random.default_rng(0))
    path = checkpoint.save(tmp_path / "horizon.npz", agent.arrays(), cfg, {"n_agents": 4, "obs_dim": obs_dim})
    real = study.learned_checkpoints
    monkeypatch.setattr(study, "learned_checkpoints",
                        lambda robot: {**real(robot), **({"horizon": path} if robot == "unicycle" else {})})
    return path


def test_study_quick_writes_tables(tmp_path, monkeypatch):
    real_hard = study.section_hard
    monkeypatch.setattr(study, "section_hard", lambda sc: real_hard(sc, k=2))    # seconds, not 20
    monkeypatch.setattr(study, "learned_checkpoints",                            # as before horizon ships
                        lambda robot: {"unicycle": study.shipped_checkpoint("unicycle"),
                                       "horizon": tmp_path / "absent.npz"} if robot == "unicycle"
                        else {"point": study.shipped_checkpoint("point")})
    (tmp_path / "none").mkdir()                                                  # no runs in it
    assert main(["--quick", "--out", str(tmp_path), "--runs", str(tmp_path / "none")]) == 0
    md = (tmp_path / "study.md").read_text()
    for section in ("## a, b.", "## c.", "## d.", "## e.", "## f.", "## Hard starts", "## The discount question",
                    "## Where a classical controller wins"):
        assert section in md
    assert "not trained" in md          # no runs in the empty folder: said, not faked
    assert "learned horizon γ=0.9 (not shipped) | — |" in md
    for col in ("steady_speed_rms", "action_sign_flip_rate", "path_length_ratio", "antipodal", "permuted_targets"):
        assert col in md
    assert "orca (no feed-forward)" in md
    assert (tmp_path / "study_noise.png").stat().st_size > 5000


def test_controllers_run_in_their_own_worlds(horizon_shipped):
    from formation_np.world.scenario import Scenario
    ctrl = study.controllers("unicycle")
    assert set(ctrl) == {"learned γ=0.001", "learned horizon γ=0.9", "learned general γ=0.9",
                         "pd_potential", "orca"}
    actions = {name: cfg.action for name, (_, cfg) in ctrl.items()}
    assert actions == {"learned γ=0.001": "acceleration", "learned horizon γ=0.9": "velocity",
                       "learned general γ=0.9": "velocity", "pd_potential": "acceleration",
                       "orca": "acceleration"}
    assert ctrl["learned general γ=0.9"][1].observation == "nearest"    # the shared policy's own world
    assert ctrl["learned horizon γ=0.9"][1].reward == "progress"      # the checkpoint's own world
    assert list(study.controllers("point")) == ["learned γ=0.001", "pd_potential", "orca"]
    # a condition changes every world alike
    lossy = Condition(own_estimates=True, link_dropout=0.3)
    worlds = {name: lossy.world(cfg) for name, (_, cfg) in ctrl.items()}
    assert {(w.link_dropout, w.initial_estimate) for w in worlds.values()} == {(0.3, "own")}
    assert {n: w.action for n, w in worlds.items()} == actions         # and nothing else
    # a moving reference: the baselines get the desired point's velocity fed forward
    from formation_np.world.observation import observation_slices
    obs = np.zeros((1, 4, 20))                                         # every robot on target, at rest,
    obs[..., observation_slices(4)["rel_pos"]] = 5.0                   # the others far away
    moving, still = Scenario(reference_velocity=(0.1, 0.0, 0.0)), Scenario()
    for name in ("orca", "pd_potential"):
        cfg = ctrl[name][1]
        np.testing.assert_allclose(Condition().policy(name, still, cfg)(obs), 0.0)
        a = Condition().policy(name, moving, cfg)(obs)
        assert np.all(a[..., 0] > 0) and np.allclose(a[..., 1], 0.0), (name, a)
        lag = Condition(feedforward=False).policy(name, moving, cfg)(obs)
        np.testing.assert_allclose(lag, 0.0)                           # without it: the error alone


def test_every_rollout_of_a_section_runs_under_its_condition(monkeypatch):
    """section_links: every controller's rollouts run with the robots' own estimates and the
    row's link dropout and switching, in the controller's own world."""
    from formation_np.evaluation import rollouts as evaluate
    seen, real = [], evaluate.rollout
    monkeypatch.setattr(evaluate, "rollout", lambda pol, sc, cfg, *a, **k: (seen.append(cfg), real(pol, sc, cfg, *a, **k))[1])
    monkeypatch.setattr(evaluate, "EVAL_SECONDS", 1.0)                 # a few steps, not 40 s
    _, rows = study.section_links(1, study.paper_scenario())
    n = len(study.controllers("unicycle"))
    assert len(seen) == len(rows) == n * len(study.LINKS)
    for k, (drop, switch) in enumerate(study.LINKS):
        got = seen[k * n:(k + 1) * n]
        assert {(c.initial_estimate, c.link_dropout, c.switch_every) for c in got} == {("own", drop, switch)}
        assert {c.action for c in got} == {"acceleration", "velocity"}


def test_rows_of_a_missing_policy_are_marked(tmp_path, monkeypatch):
    monkeypatch.setattr(study, "learned_checkpoints", lambda robot: {
        "unicycle": study.shipped_checkpoint("unicycle"), "horizon": tmp_path / "absent.npz"})
    ctrl = study.controllers("unicycle")
    assert ctrl["learned horizon γ=0.9"] == (None, None)
    _, rows = study.section_links(2, study.paper_scenario())
    missing = [r for r in rows if "not shipped" in r["controller"]]
    assert len(missing) == len(study.LINKS) and all("success_rate" not in r for r in missing)


def _row(section, cond, ctrl, success, **extra):
    return {"section": section, "condition": cond, "controller": ctrl, "success_rate": success, **extra}


def test_closing_notes_follow_the_numbers():
    quality = {"random: steady_speed_rms": 0.0931, "random: action_sign_flip_rate": 0.98,
               "random: path_length_ratio": 1.97}
    rows = [_row("random", "unicycle, random starts", "learned γ=0.001", 0.9, **quality),
            _row("random", "unicycle, random starts", "orca", 1.0),
            _row("random", "unicycle, random starts", "pd_potential", 0.7),
            _row("links", "link dropout 0.6", "learned γ=0.001", 1.0),
            _row("links", "link dropout 0.6", "orca", 0.8),
            _row("links", "link dropout 0.6", "pd_potential", 0.5),
            _row("shapes", "shape v5", "orca", 1.0),
            _row("shapes", "shape v5", "pd_potential", 0.6)]
    text = "\n".join(study.closing_notes(rows))
    assert "best: **orca**" in text
    assert "learned γ=0.001: speed RMS in the second half 0.093 m/s, action sign flips 98% of steps, " \
           "path / straight line 1.97." in text
    assert "**orca** (classical) has the highest success (ties included) in 2 of 3 conditions; " \
           "not in: link dropout 0.6." in text
    assert "learned γ=0.001 is best (ties included) in 1 of 3: link dropout 0.6." in text
    assert "**pd_potential** has the lowest success (ties included) in 3 of 3" in text
    # the numbers turn: so do the claims
    rows[1]["success_rate"] = 0.8                      # orca, random starts: now below learned
    text = "\n".join(study.closing_notes(rows))
    assert "**learned γ=0.001** (learned) has the highest success (ties included) in 2 of 3 " \
           "conditions; not in: shape v5." in text
    assert "best: **learned γ=0.001**." in text
    assert "orca is best (ties included) in 1 of 3: shape v5." in text


def test_closing_notes_on_feedforward_and_noise():
    cond = "reference velocity (0.1, 0.0, 0.0)"
    rows = [_row("moving", cond, "orca", 1.0, final_error_mean=0.001),
            _row("moving", cond, "orca (no feed-forward)", 0.0, final_error_mean=0.1),
            _row("moving", cond, "learned γ=0.001", 0.9, final_error_mean=0.05)]
    for sense, s_l, s_o in ((0.0, 0.95, 1.0), (0.05, 0.5, 0.9)):
        rows += [_row("noise", f"sensing {sense}", "learned γ=0.001", s_l, **{"sensing sigma (m)": sense,
                                                                              "actuation sigma": 0.0}),
                 _row("noise", f"sensing {sense}", "orca", s_o, **{"sensing sigma (m)": sense, "actuation sigma": 0.0})]
    text = "\n".join(study.closing_notes(rows))
    assert "orca 0% → 100% (mean final error 0.100 → 0.001 m)" in text
    assert "learned γ=0.001 95% → 50%, orca 100% → 90%; the most sensitive: **learned γ=0.001**" in text
    assert "orca (no feed-forward)" not in text.split("Moving reference")[0]   # not a controller of its own


def test_noise_wrapper_changes_only_positions():
    seen = []
    base = lambda obs: (seen.append(obs), np.zeros(obs.shape[:2] + (2,)))[1]
    obs = np.zeros((1, 4, 20))
    with_noise(base, 4, "unicycle", np.random.default_rng(0), sense=0.1)(obs)
    o = seen[0]
    assert np.all(o[..., 0:2] == 0) and np.any(o[..., 2:10] != 0) and np.all(o[..., 10:] == 0)
    a = with_noise(lambda ob: np.zeros(ob.shape[:2] + (2,)), 4, "unicycle", np.random.default_rng(0), act=0.5)(obs)
    assert np.any(a != 0) and np.all(np.abs(a) <= 1)


class _NoRollouts(Exception):
    pass


@pytest.fixture
def no_work(monkeypatch):
    """The study's first piece of work raises: a refusal must come before it."""
    def first_rollout(*a, **k):
        raise _NoRollouts
    monkeypatch.setattr(study, "section_random", first_rollout)
    monkeypatch.setattr("formation_np.evaluation.ablation.run_all", first_rollout)   # (main imports it)


@pytest.mark.parametrize("flag", ["--ppo", "--runs"])
@pytest.mark.parametrize("value", ["", "  "])
def test_an_empty_path_is_refused_naming_its_flag(tmp_path, refused, no_work, flag, value):
    line = refused(main, ["--quick", "--out", str(tmp_path / "so"), flag, value])
    assert flag in line and "empty" in line


def test_a_runs_folder_that_does_not_exist_is_refused(tmp_path, refused, no_work):
    line = refused(main, ["--quick", "--out", str(tmp_path / "so"), "--runs", str(tmp_path / "missing")])
    assert "--runs" in line and "missing" in line
    assert not (tmp_path / "so").exists()                        # not even --out made


def test_the_default_runs_folder_absent_is_one_note(tmp_path, capsys, monkeypatch, no_work):
    monkeypatch.chdir(tmp_path)                          # no figures/study_runs here
    with pytest.raises(_NoRollouts):                     # ... so the study goes on to its work
        main(["--quick", "--out", str(tmp_path / "so")])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("note:") and study.RUNS in lines[0]
    assert "left out" in lines[0]


@pytest.mark.parametrize("name", ["study.md", "study_noise.png", "study_shape_octagon8.png",
                                  "study_gamma.png"])
@pytest.mark.parametrize("what, needle", [("symlink", "symlink"), ("folder", "not a regular file")])
def test_every_output_target_is_checked_before_the_first_rollout(tmp_path, refused, no_work, name,
                                                                 what, needle):
    out, victim = tmp_path / "so", tmp_path / "victim"
    out.mkdir()
    victim.write_text("precious")
    if what == "symlink":
        (out / name).symlink_to(victim)
    else:
        (out / name).mkdir()
    line = refused(main, ["--quick", "--out", str(out), "--runs", str(tmp_path)])
    assert str(out / name) in line and needle in line
    assert victim.read_text() == "precious"


def test_with_train_the_export_targets_are_checked_before_any_training(tmp_path, refused, no_work):
    runs, victim = tmp_path / "runs", tmp_path / "victim"
    (runs / "gamma").mkdir(parents=True)
    victim.write_text("precious")
    (runs / "gamma" / "gamma0.99.npz").symlink_to(victim)
    line = refused(main, ["--quick", "--train", "--out", str(tmp_path / "so"), "--runs", str(runs)])
    assert "--runs" in line and "gamma0.99.npz" in line and "symlink" in line
    assert not (tmp_path / "so" / "study_train_runs").exists()


def test_with_train_both_batches_of_run_folders_are_checked_before_any_training(tmp_path, refused,
                                                                                no_work):
    out, victim = tmp_path / "so", tmp_path / "victim"
    victim.write_text("precious")
    arm = out / "study_train_runs" / "shapes" / "hexagon6_s0"    # in the second batch of runs
    arm.mkdir(parents=True)
    (arm / "train.log").symlink_to(victim)
    line = refused(main, ["--quick", "--train", "--out", str(out), "--runs", str(tmp_path / "runs")])
    assert str(arm / "train.log") in line and "symlink" in line
    assert not (out / "study_train_runs" / "gamma").exists() and victim.read_text() == "precious"
