"""Evaluation conditions as data: one Condition changes the world, the task, the policy and the
starts, and evaluate_policy (the CLI's recipe) is run_condition of its flags."""
import numpy as np
import pytest

from formation_np.evaluation.conditions import Condition, random_starts, shift_starts
from formation_np.config import preset
from formation_np.evaluation.rollouts import evaluate_policy, run_condition
from formation_np.world.scenario import paper_scenario

ENV = preset("unicycle").env
KEYS = ("success_rate", "final_error_mean", "min_pair_distance", "control_effort_mean")


def _same(a: dict, b: dict):
    for k in KEYS:
        assert a[k] == b[k], k


def test_evaluate_policy_is_run_condition_of_its_flags():
    """The flags map onto one Condition: link failures seeded by the seed, noise by [seed, 1]."""
    flags = dict(sense_noise=0.02, act_noise=0.05, reference_velocity=(0.1, 0.0, 0.02),
                 own_estimates=True, link_dropout=0.2, switch_every=3)
    m = evaluate_policy("pd_potential", "random", env=ENV, episodes=3, seed=3, steps=60, **flags)
    c = Condition(starts="random", episodes=3, seed=3, link_seed=3, **flags)
    _same(m, run_condition("pd_potential", paper_scenario(), ENV, c, steps=60))
    h = evaluate_policy("orca", "hard", env=ENV, episodes=2, seed=1, steps=40, act_noise=0.1)
    ch = run_condition("orca", paper_scenario(), ENV, Condition(starts="hard", episodes=2, seed=1,
                                                                 link_seed=1, link_dropout=0.0,
                                                                 switch_every=0, act_noise=0.1), steps=40)
    assert h["families"] == ch["families"]


def test_a_condition_changes_only_what_it_names():
    sc = paper_scenario()
    assert Condition().world(ENV) == ENV
    lossy = Condition(own_estimates=True, link_dropout=0.3).world(ENV)
    assert lossy == ENV.replace(initial_estimate="own", link_dropout=0.3)
    # the starts: drawn for the task, then moved with it by the shift
    shift = (1.0, -2.0, 0.5)
    moved, cfg, p, th = Condition(starts="random", episodes=4, seed=7, shift=shift,
                                  reference_velocity=(0.1, 0.0, 0.0)).apply(sc, ENV)
    p0, th0 = random_starts(np.random.default_rng(7), 4, sc, ENV)
    want_p, want_th = shift_starts(p0, th0, shift)
    np.testing.assert_array_equal(p, want_p)
    np.testing.assert_array_equal(th, want_th)
    np.testing.assert_allclose(moved.reference, [1.0, -2.0, 0.5], atol=1e-12)
    np.testing.assert_array_equal(moved.reference_velocity, [0.1, 0.0, 0.0])
    assert cfg == ENV
    # the scenario's own start, as many copies as episodes
    _, _, p, th = Condition(episodes=3).apply(sc, ENV)
    assert p.shape == (3, 4, 2) and np.all(p == sc.initial_positions)


def test_the_policy_wrapper_noise_and_feedforward_change_the_numbers():
    """Noise changes the metrics and repeats with its seed; a baseline without the feed-forward
    lags a moving reference (what the study's '(no feed-forward)' rows show)."""
    sc = paper_scenario()
    base = Condition(starts="random", episodes=3, seed=0)
    clean = run_condition("pd_potential", sc, ENV, base, steps=100)
    noisy = Condition(starts="random", episodes=3, seed=0, act_noise=0.3)
    a, b = (run_condition("pd_potential", sc, ENV, noisy, steps=100) for _ in range(2))
    _same(a, b)
    assert a["control_effort_mean"] != clean["control_effort_mean"]
    moving = Condition(starts="random", episodes=3, seed=0, reference_velocity=(0.2, 0.0, 0.0))
    with_ff = run_condition("orca", sc, ENV, moving)
    without = run_condition("orca", sc, ENV, Condition(starts="random", episodes=3, seed=0,
                                                       reference_velocity=(0.2, 0.0, 0.0),
                                                       feedforward=False))
    assert with_ff["final_error_mean"] < 0.5 * without["final_error_mean"]


@pytest.mark.parametrize("field, value, message", [
    ("sense_noise", -1.0, "sense_noise must be a standard deviation"),
    ("link_dropout", 1.0, "link_dropout must be a probability"),
    ("switch_every", 1.5, "switch_every must be an integer"),
    ("reference_velocity", (2.0, 0.0, 0.0), "reference_velocity must be a speed"),
    ("starts", "everywhere", "starts must be one of"),
    ("starts", [1, 2, 3], "starts must be one of"),
    ("episodes", 0, "episodes must be a positive integer"),
    ("seed", -1, "seed must be a non-negative integer"),
])
def test_a_bad_condition_is_refused_naming_its_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        Condition(**{field: value})
