"""formation_np.evaluate: the quality metrics (rest, chatter, detours) on hand-made rollouts, and
the evaluation CLI's options (bad input in one line, the hard-start suite, another formation)."""
import numpy as np
import pytest

from formation_np.evaluation import rollouts as ev
from formation_np.world.hard_starts import FAMILIES


def _rollout(p, action, desired=None, dt=0.2):
    """A hand-made Rollout from positions p (T+1, B, N, 2) and actions (T, B, N, 2)."""
    T1, B, N, _ = p.shape
    vel = np.zeros_like(p)
    vel[1:] = np.diff(p, axis=0) / dt
    desired = p[-1:].repeat(T1, 0) if desired is None else desired
    return ev.Rollout(p=p, theta=np.zeros((T1, B, N)), vel=vel, desired=desired, action=action,
                      reward=np.zeros((T1 - 1, B, N)), collided=np.zeros((T1 - 1, B, N), bool), dt=dt)


def test_a_robot_at_rest_scores_no_speed_and_no_chatter():
    p = np.broadcast_to(np.array([[[0.0, 0.0], [1.0, 0.0]]]), (41, 1, 2, 2)).copy()
    ro = _rollout(p, np.zeros((40, 1, 2, 2)))
    assert ev.steady_speed_rms(ro) == 0.0
    assert ev.action_sign_flip_rate(ro) == 0.0


def test_bang_bang_dither_flips_every_step_and_has_its_rms_speed():
    T = 40
    a = np.where(np.arange(T) % 2 == 0, 1.0, -1.0)[:, None, None, None] * np.ones((T, 1, 1, 2))
    x = np.concatenate([[0.0], np.where(np.arange(T) % 2 == 0, 0.1, 0.0)])     # 0, .1, 0, .1, ...
    p = np.stack([x, np.zeros(T + 1)], -1)[:, None, None]
    ro = _rollout(p, a)
    assert ev.action_sign_flip_rate(ro) == 1.0
    assert ev.steady_speed_rms(ro) == pytest.approx(0.1 / 0.2)              # 0.5 m/s every step
    # one component flipping is enough; values inside the deadband are no sign at all
    a2 = a.copy()
    a2[..., 1] = 0.0
    assert ev.action_sign_flip_rate(_rollout(p, a2)) == 1.0
    assert ev.action_sign_flip_rate(_rollout(p, 1e-4 * a)) == 0.0


def test_straight_path_scores_ratio_one_and_a_detour_more():
    t = np.linspace(0.0, 1.0, 21)
    straight = np.stack([2.0 * t, np.zeros_like(t)], -1)[:, None, None]         # 2 m along x
    ro = _rollout(straight, np.zeros((20, 1, 1, 2)))
    assert ev.path_length_ratio(ro) == pytest.approx(1.0)
    # out 1 m along y and back, then 2 m along x: 4 m for 2 m
    up = np.stack([np.zeros(11), np.linspace(0, 1, 11)], -1)
    detour = np.concatenate([up, up[::-1][1:], straight[1:, 0, 0]])[:, None, None]
    ro = _rollout(detour, np.zeros((len(detour) - 1, 1, 1, 2)))
    assert ev.path_length_ratio(ro) == pytest.approx(2.0)
    # a robot that starts on its target: distance floored at 0.3 m
    wiggle = np.array([[0.0, 0.0], [0.03, 0.0], [0.0, 0.0]])[:, None, None]
    assert ev.path_length_ratio(_rollout(wiggle, np.zeros((2, 1, 1, 2)))) == pytest.approx(0.06 / 0.3)


@pytest.mark.parametrize("argv, needle", [
    (["--policy", "nope"], "--policy"),
    (["--sense-noise", "-1"], "--sense-noise"),
    (["--sense-noise", "nan"], "--sense-noise"),
])
def test_evaluate_rejects_bad_policy_and_noise_in_one_line(argv, needle, capsys):
    try:
        code = ev.main(argv)
    except SystemExit as e:          # argparse's own checks exit from inside main
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_evaluate_hard_json_has_every_family(capsys):
    import json
    assert ev.main(["--scenario", "hard", "--episodes", "2", "--steps", "5", "--json",
                    "--controller", "orca"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["families"]) == set(FAMILIES)
    assert all(f["episodes"] == 2 for f in out["families"].values()) and out["episodes"] == 2 * len(FAMILIES)
    assert 0.0 <= out["success_rate"] <= 1.0


def test_evaluate_formation_gives_random_starts_of_another_shape(capsys):
    import json
    from pathlib import Path
    v5 = str(Path(ev.__file__).parents[1] / "scenarios" / "v5.json")
    # the shipped 4-robot policy cannot drive 5 robots: refused in one line, exit 2
    assert ev.main(["--scenario", "random", "--formation", v5, "--episodes", "2", "--steps", "3"]) == 2
    assert "5 robots" in capsys.readouterr().err
    assert ev.main(["--scenario", "random", "--formation", v5, "--episodes", "3", "--steps", "3",
                    "--controller", "orca", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 3
    assert ev.main(["--formation", v5]) == 2                      # only with random or hard
    assert "--formation" in capsys.readouterr().err


def test_rollouts_each_around_its_own_reference_equal_one_rollout_per_reference():
    """rollout(..., references) runs every start around its own reference in one batch; it gives
    what one rollout per reference gives (float64 PD: equal to round-off)."""
    from formation_np.evaluation.baselines import pd_potential
    from formation_np.config import EnvConfig
    from formation_np.world.scenario import paper_scenario
    sc = paper_scenario()
    cfg = EnvConfig(action="acceleration", observation="all")
    rng = np.random.default_rng(3)
    starts, headings = ev.random_starts(rng, 3, sc, cfg)
    refs = np.array([[0.0, 0.0, 0.0], [4.0, -2.0, 0.7], [-3.0, 5.0, -2.0]])
    together = ev.rollout(pd_potential(cfg), sc, cfg, 30, starts, headings, refs)
    for b in range(3):
        alone = ev.rollout(pd_potential(cfg), sc.with_reference(refs[b]), cfg, 30,
                           starts[b:b + 1], headings[b:b + 1])
        np.testing.assert_allclose(together.p[:, b], alone.p[:, 0], atol=1e-9)
        np.testing.assert_allclose(together.desired[:, b], alone.desired[:, 0], atol=1e-9)
    assert np.abs(together.desired[-1, 1] - together.desired[-1, 0]).max() > 1.0   # they differ


def test_the_hard_suite_runs_one_batch_a_family(monkeypatch):
    """The work bound counts 6 x k rollouts in batches: the suite must run them so (it ran the
    families with a reference per start one rollout at a time: --episodes 1000 took ~10x the
    time of 6000 random starts)."""
    calls = []
    real = ev.rollout

    def spy(policy, scenario, config, steps, starts=None, *args, **kw):
        calls.append(len(starts))
        return real(policy, scenario, config, steps, starts, *args, **kw)

    from formation_np.evaluation.baselines import orca
    from formation_np.config import EnvConfig
    from formation_np.world.scenario import paper_scenario
    monkeypatch.setattr(ev, "rollout", spy)
    cfg = EnvConfig(action="acceleration", observation="all")
    out = ev.evaluate_hard(orca(cfg), paper_scenario(), cfg, 3, seed=0, k=5)
    assert calls == [5] * len(FAMILIES) and out["episodes"] == 5 * len(FAMILIES)


@pytest.mark.parametrize("policy", ["general", "point", "unicycle"])
@pytest.mark.parametrize("controller", ["orca", "pd_potential"])
def test_a_shipped_policy_with_a_classical_controller_is_refused(refused, policy, controller):
    line = refused(ev.main, ["--policy", policy, "--controller", controller,
                                      "--steps", "3", "--json"])
    assert "--policy" in line and controller in line and "--robot" in line


@pytest.mark.parametrize("argv, flag", [
    (["--scenario", ""], "--scenario"),
    (["--scenario", " "], "--scenario"),
    (["--formation", "", "--scenario", "random"], "--formation"),
])
def test_an_empty_scenario_or_formation_is_refused_naming_the_flag(refused, argv, flag):
    line = refused(ev.main, argv + ["--steps", "3", "--json"])
    assert flag in line and "empty" in line and "scenario file ." not in line


def test_a_checkpoint_without_its_actors_is_refused_naming_the_file(tmp_path, refused):
    with np.load(ev.shipped_checkpoint("unicycle"), allow_pickle=False) as z:
        members = {k: z[k] for k in z.files if k != "actors.params"}
    path = tmp_path / "noactors.npz"
    np.savez(path, **members)
    line = refused(ev.main, ["--checkpoint", str(path), "--steps", "3", "--json"])
    assert str(path) in line and "actors.params" in line


# ---- issue 31: memory O(N) a step, the feed-forward in every family, W, noise on observed
# positions only
def test_the_closest_pair_recorded_is_the_one_of_the_positions():
    """metrics() reads the recorded closest pair (O(B) a step, not N^2): it equals the smallest
    robot-to-robot distance of p at every step, and a Rollout without it scores the same."""
    from formation_np.evaluation.baselines import orca
    from formation_np.config import EnvConfig
    from formation_np.world.env import pair_distances
    from formation_np.world.scenario import paper_scenario
    cfg = EnvConfig(action="acceleration", observation="all")
    sc = paper_scenario()
    starts, headings = ev.random_starts(np.random.default_rng(4), 5, sc, cfg)
    ro = ev.rollout(orca(cfg), sc, cfg, 40, starts, headings)
    assert ro.pair_min.shape == (41, 5)
    np.testing.assert_array_equal(ro.pair_min, pair_distances(ro.p).min(axis=(2, 3)))
    bare = ev.Rollout(**{**ro.__dict__, "pair_min": None})
    assert ev.metrics(bare) == ev.metrics(ro)


def test_the_hard_suite_overall_is_the_metrics_of_all_its_rollouts_together(monkeypatch):
    """evaluate_hard keeps per-episode terms, not the families' rollouts: its overall numbers
    equal metrics() of every family's rollouts side by side."""
    from formation_np.evaluation.baselines import orca
    from formation_np.config import EnvConfig
    from formation_np.world.scenario import paper_scenario
    kept, real = [], ev.rollout

    def spy(*a, **kw):
        kept.append(real(*a, **kw))
        return kept[-1]

    monkeypatch.setattr(ev, "rollout", spy)
    cfg = EnvConfig(action="acceleration", observation="all")
    out = ev.evaluate_hard(orca(cfg), paper_scenario(), cfg, 30, seed=1, k=3)
    whole = ev.metrics(ev.concat_rollouts(kept))
    assert {k: v for k, v in out.items() if k != "families"} == whole
    for name, ro in zip(FAMILIES, kept):
        assert out["families"][name] == ev.metrics(ro)


def test_rollout_memory_counts_what_is_kept_and_refuses_in_one_line(refused, tmp_path):
    """The estimate grows with rollouts x steps x robots (the records) and with N (N + O) a
    robot (one step's work); a 256-robot evaluation beyond the bound is refused before any
    rollout, naming the flags, the size and the bound."""
    small = ev.rollout_memory(10, 100, 4, 20)
    assert ev.rollout_memory(20, 100, 4, 20) > 1.9 * small
    assert ev.rollout_memory(10, 100, 4, 20, batch=5) < small           # batches: less at once
    rec = 10 * 101 * 256 * ev.ROLLOUT_BYTES_PER_ROBOT_STEP
    assert ev.rollout_memory(10, 100, 256, 25) > rec + 10 * 256 * 6 * 256 * 8
    sc = tmp_path / "g256.json"
    sc.write_text(grid_json(256))
    line = refused(ev.main, ["--scenario", "random", "--formation", str(sc), "--policy", "general",
                             "--episodes", "1000"])
    assert "--episodes x --steps" in line and "256 robots" in line and "GiB" in line and "bound" in line


def grid_json(n: int) -> str:
    """A scenario file of n robots on a grid 1.5 m apart, their targets 1.2 m apart."""
    import json
    side = int(np.ceil(np.sqrt(n)))
    g = np.array([[i % side, i // side] for i in range(n)], float)
    g -= g.mean(0)
    return json.dumps({"initial_positions": (1.5 * g + [0.3, -0.2]).tolist(),
                       "offsets": (1.2 * g).tolist(), "graph": "ring"})


@pytest.mark.parametrize("velocity", [("0.1", "0", "0"), ("0.1", "0.05", "0.02")])
def test_the_baselines_get_their_feed_forward_in_every_hard_family(capsys, velocity):
    """Under --scenario hard a moving reference is fed forward to ORCA with each start's own
    reference (it was dropped: 0.00 in every family, every final error exactly the lag)."""
    import json
    assert ev.main(["--controller", "orca", "--scenario", "hard", "--episodes", "2",
                    "--reference-velocity", *velocity, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for name, f in out["families"].items():
        assert f["success_rate"] == 1.0 and f["final_error_max"] < 0.01, name


def test_reference_velocity_w_turns_the_desired_points_by_omega_t(monkeypatch, capsys):
    """--reference-velocity VX VY W: after T steps the desired points are the offsets turned by
    W T dt about the centre moved by (VX, VY) T dt (Eq. (15) of the moving reference)."""
    from formation_np.world.consensus import desired_positions
    kept, real = [], ev.rollout

    def spy(*a, **kw):
        kept.append(real(*a, **kw))
        return kept[-1]

    monkeypatch.setattr(ev, "rollout", spy)
    assert ev.main(["--controller", "pd_potential", "--steps", "50", "--reference-velocity",
                    "0.1", "-0.05", "0.3", "--json"]) == 0
    capsys.readouterr()
    ro = kept[0]
    sc = ev.paper_scenario()
    t = 50 * ro.dt
    ref = sc.reference + np.array([0.1, -0.05, 0.3]) * t
    want = desired_positions(np.broadcast_to(ref, (4, 3)), sc.offsets)
    np.testing.assert_allclose(ro.desired[-1, 0], want, atol=1e-9)
    assert np.abs(ro.desired[-1, 0] - ro.desired[0, 0]).max() > 0.5   # they moved and turned


@pytest.mark.parametrize("n, k", [(4, 3), (4, 5), (8, 5), (3, 8)])
def test_sensing_noise_lands_on_the_observed_positions_only(n, k):
    """with_noise on the "nearest" observation perturbs the error and the relative positions of
    the slots that hold a robot, and nothing else (not q, the desired point's velocity, the
    relative velocities, the mask, the padded slots, the unicycle's own entries)."""
    from formation_np.config import EnvConfig
    from formation_np.world.env import FormationEnv
    from formation_np.world.scenario import Scenario
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(a), np.sin(a)], 1)
    sc = Scenario(initial_positions=3.0 * ring, offsets=1.5 * ring, reference_velocity=[0.1, 0, 0.05])
    cfg = EnvConfig(observation="nearest", k_nearest=k, action="velocity")
    env = FormationEnv(sc, cfg, 2)
    obs = env.reset(np.random.default_rng(0), random_prob=1.0)
    env.step(np.full((2, n, 2), 0.3))
    obs = env.observe()
    seen = []
    noisy = ev.with_noise(lambda o: seen.append(o) or np.zeros(o.shape[:-1] + (2,)), n, "unicycle",
                          np.random.default_rng(1), sense=0.2, observation="nearest", k_nearest=k)
    noisy(obs)
    diff = seen[0] - obs
    sl = env.obs_slices()
    m = min(k, n - 1)
    hit = np.zeros(obs.shape[-1], bool)
    hit[sl["error"]] = True
    hit[sl["rel_pos"].start:sl["rel_pos"].start + 2 * m] = True
    assert np.all(diff[..., hit] != 0.0)
    assert np.all(diff[..., ~hit] == 0.0)
