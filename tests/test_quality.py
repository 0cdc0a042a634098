"""The quality metrics of evaluate (rest, chatter, detours), the hard-start suite, the horizon
preset's world settings (velocity action, progress reward, non-terminal collisions), and the
evaluate CLI's new options."""
import numpy as np
import pytest

from formation_np import evaluate as ev
from formation_np.config import EnvConfig, preset
from formation_np.env import FormationEnv
from formation_np.hard_starts import FAMILIES, PAPER_SEPARATION, family, hard_suite, min_pair
from formation_np.scenario import paper_scenario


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


def test_hard_suite_is_deterministic_valid_and_large_enough():
    sc = paper_scenario()
    fams = hard_suite(sc, 20, seed=3)
    assert len(fams) >= 5 and [f.name for f in fams] == list(FAMILIES)
    again = hard_suite(sc, 20, seed=3)
    other = hard_suite(sc, 20, seed=4)
    for f, g, h in zip(fams, again, other):
        assert f.starts.shape == (20, 4, 2) and f.headings.shape == (20, 4) and f.references.shape == (20, 3)
        np.testing.assert_array_equal(f.starts, g.starts)
        np.testing.assert_array_equal(f.headings, g.headings)
        assert not np.array_equal(f.starts, h.starts) or not np.array_equal(f.references, h.references)
        assert min(min_pair(p) for p in f.starts) >= f.min_separation >= PAPER_SEPARATION
    # a family does not depend on which others are drawn
    np.testing.assert_array_equal(family("cluster", sc, 20, 3).starts, fams[FAMILIES.index("cluster")].starts)


def test_hard_families_mean_what_they_say():
    sc = paper_scenario()
    from formation_np.hard_starts import targets
    T = targets(sc)
    anti = family("antipodal", sc, 20, 0)
    # every robot starts on the far side of the centre from its own target
    assert np.all(np.einsum("knc,nc->kn", anti.starts, T) < 0)
    perm = family("permuted_targets", sc, 20, 0)
    d = np.linalg.norm(perm.starts[:, :, None] - T[None, None], axis=-1)     # (K, N, N)
    assert np.all(d.argmin(-1) != np.arange(4)) and np.all(d.min(-1) < 0.3)
    moved = family("reference_moved", sc, 20, 0)
    np.testing.assert_array_equal(moved.starts, np.broadcast_to(sc.initial_positions, (20, 4, 2)))
    assert len(np.unique(moved.references, axis=0)) == 20
    with pytest.raises(ValueError, match="unknown hard family"):
        family("nope", sc)


def test_velocity_action_steers_q_to_the_set_point_within_a_max():
    cfg = EnvConfig(robot="point", action="velocity", random_headings=False, a_max=3.0)
    env = FormationEnv(None, cfg, 1)
    env.set_state([0], paper_scenario().initial_positions[None], np.zeros((1, 4)))
    a = np.array([[[0.5, 0.0], [0.0, -0.2], [1.0, 1.0], [0.0, 0.0]]])
    env.step(a)
    # 0.5 m/s needs 2.5 m/s^2 for one 0.2 s step: reached; (1, 1) is capped at |q| = v_max = 1 and
    # its 3.5 m/s^2 a component clipped to a_max = 3 m/s^2 (0.6 m/s a step)
    np.testing.assert_allclose(env.q[0, 0], [0.5, 0.0])
    np.testing.assert_allclose(env.q[0, 1], [0.0, -0.2])
    np.testing.assert_allclose(env.q[0, 2], [0.6, 0.6])
    np.testing.assert_allclose(env.q[0, 3], [0.0, 0.0])
    env.step(a)
    np.testing.assert_allclose(env.q[0, 2], [2 ** -0.5, 2 ** -0.5])


def test_progress_reward_on_a_hand_worked_step_and_non_terminal_collisions():
    cfg = EnvConfig(robot="point", action="velocity", reward="progress", collision_ends_episode=False,
                    random_headings=False, progress_weight=5.0, error_weight=0.1, effort_weight=0.05)
    env = FormationEnv(None, cfg, 1)
    start = np.array([[[1.5, 1.0], [-1.5, 1.5], [1.5, -1.5], [-1.5, -1.5]]])   # robot 1 0.5 m below
    env.set_state([0], start, np.zeros((1, 4)))
    a = np.array([[[0.0, 0.5], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])            # 0.5 m/s up, 0.2 s
    _, r, term, ended, _ = env.step(a)
    # ||e||_1: 0.5 -> 0.4; r = 5 (0.5 - 0.4) - 0.1 * 0.4 - 0.05 * 0.25
    assert r[0, 0] == pytest.approx(0.5 - 0.04 - 0.0125)
    np.testing.assert_allclose(r[0, 1:], 0.0)
    # two robots driven into each other: -10 each, but nothing is terminal and the episode goes on
    env.set_state([0], np.array([[[0.0, 0.0], [0.5, 0.0], [1.5, -1.5], [-1.5, -1.5]]]), np.zeros((1, 4)))
    _, r, term, ended, info = env.step(np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]]))
    assert info["collided"][0, :2].all() and np.all(r[0, :2] == -10.0)
    assert not term.any() and not ended.any()


def test_the_horizon_preset_is_what_its_name_says():
    cfg = preset("horizon")
    assert cfg.gamma >= 0.9 and cfg.policy_estimation and cfg.env.robot == "unicycle"
    assert cfg.env.w_max > 0 and preset("unicycle").gamma == 0.001 and preset("paper").gamma == 0.001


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


def test_close_pair_starts_put_one_pair_inside_the_safe_distance_and_no_closer():
    from formation_np.env import CLOSE_PAIR, close_pair, nearest_distances
    rng = np.random.default_rng(0)
    from formation_np.scenario import random_positions
    p = random_positions(rng, 50, 4, 2.5, 0.8)
    q = np.array([close_pair(rng, x, 2.5) for x in p])
    d = nearest_distances(q)
    assert np.all(d.min(1) >= CLOSE_PAIR[0]) and np.all(d.min(1) <= CLOSE_PAIR[1])
    assert np.all(np.abs(q) <= 2.5)
    assert (np.abs(q - p) > 0).any(-1).sum(1).max() == 1          # exactly one robot moved
    # in the env: only training resets, and only as often as asked
    env = FormationEnv(None, EnvConfig(random_start_prob=1.0, close_pair_prob=0.5), 400)
    env.reset(np.random.default_rng(1))
    frac = (nearest_distances(env.p).min(1) < 0.8).mean()
    assert 0.4 < frac < 0.6


def test_the_shipped_horizon_policy_meets_its_quality_targets():
    """The numbers figures/horizon.md reports for the shipped horizon policy (deterministic
    rollouts: exact to rounding, so the bounds below are the issue's targets, not loosened)."""
    pol, cfg, _ = ev.load_policy(ev.shipped_checkpoint("horizon"))
    assert cfg.gamma == 0.9 and cfg.policy_estimation and cfg.env.action == "velocity"
    sc = paper_scenario()
    paper = ev.metrics(ev.rollout(pol, sc, cfg.env, 200))
    assert paper["final_error_max"] <= 0.05 and paper["min_pair_distance"] >= 0.45
    p, th = ev.random_starts(np.random.default_rng(0), 100, sc, cfg.env)
    rnd = ev.metrics(ev.rollout(pol, sc, cfg.env, 200, p, th))
    assert rnd["success_rate"] >= 0.99
    assert rnd["steady_speed_rms"] <= 0.005 and rnd["action_sign_flip_rate"] <= 0.10
    assert rnd["path_length_ratio"] <= 1.2


def test_evaluate_formation_gives_random_starts_of_another_shape(capsys):
    import json
    from pathlib import Path
    v5 = str(Path(ev.__file__).parent / "scenarios" / "v5.json")
    # the shipped 4-robot policy cannot drive 5 robots: refused in one line, exit 2
    assert ev.main(["--scenario", "random", "--formation", v5, "--episodes", "2", "--steps", "3"]) == 2
    assert "5 robots" in capsys.readouterr().err
    assert ev.main(["--scenario", "random", "--formation", v5, "--episodes", "3", "--steps", "3",
                    "--controller", "orca", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 3
    assert ev.main(["--formation", v5]) == 2                      # only with random or hard
    assert "--formation" in capsys.readouterr().err
