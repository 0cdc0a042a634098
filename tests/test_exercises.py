"""The chapters' exercises: every solution in chapters/solutions/ runs and its answer passes the
check function the student calls (formation_np.book.exercises.check), and each check rejects a wrong
answer. Exercises answered by an experiment are checked on what the experiment must show."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from formation_np.book.exercises import check, exercises

SOLUTIONS = Path(__file__).resolve().parent.parent / "chapters" / "solutions"


def solution(chapter: str):
    """Import chapters/solutions/<chapter>_*.py (its name starts with a digit, so by path)."""
    (path,) = SOLUTIONS.glob(f"{chapter}_*.py")
    spec = importlib.util.spec_from_file_location(f"solution_{chapter}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_chapter_with_exercises_has_a_solution_file():
    chapters = sorted(p.name for p in (SOLUTIONS.parent).glob("[0-9][0-9]_*.py"))
    solved = {p.name[:2] for p in SOLUTIONS.glob("[0-9][0-9]_*.py")}
    ours = {"00", "01", "04", "06", "07", "08", "09", "10", "11", "12"}
    assert ours <= solved, f"missing solutions for {sorted(ours - solved)} of {chapters}"


# (exercise id, how to get the solution's answer, a wrong answer)
CASES = [
    ("00.1", lambda s, tmp: s["00"].exercise_1(), ({(1, 3), (1, 4), (2, 3), (3, 4)}, 0.273)),  # (2, 4) touch
    ("00.2", lambda s, tmp: s["00"].exercise_2()[0], np.array([[1.5, 1.5], [-1.5, 1.5], [1.5, -1.5], [-1.5, -1.5]])),
    ("00.3", lambda s, tmp: s["00"].exercise_3(tmp), None),
    ("01.1", lambda s, tmp: s["01"].exercise_1(), 1.2),
    ("01.2", lambda s, tmp: s["01"].exercise_2(), (1.0, 0.2)),      # underdamped: overshoots
    ("01.3", lambda s, tmp: s["01"].exercise_3(), (5, 4, 3)),       # convoy and marked spots swapped
    ("04.4", lambda s, tmp: s["04"].exercise_4(), 0.0),             # the stale slope of the old data
    ("06.1", lambda s, tmp: s["06"].exercise_1(), lambda theta, d: (1.0, d)),   # M^-1's, not M's
    ("06.2", lambda s, tmp: s["06"].exercise_2(), (2.0, 1.0)),      # the right order, a guessed constant
    ("06.3", lambda s, tmp: s["06"].exercise_3()[0], np.deg2rad(170.0)),   # phi / w_max, the naive answer
    ("07.1", lambda s, tmp: s["07"].exercise_1()[0], np.array([0.0, 2.0, 2.0, 4.0])),   # the ring alone
    ("07.2", lambda s, tmp: s["07"].exercise_2(), np.zeros(4)),
    ("07.3", lambda s, tmp: s["07"].exercise_3()[0], (True, 0.9534 ** 2)),  # the fixed ring's factor
    ("08.1", lambda s, tmp: s["08"].exercise_1(), np.array([-3.58, -10.0])),
    ("08.2", lambda s, tmp: s["08"].exercise_2(), {"literal": 1, "deepening": None, "radius": None}),
    ("08.3", lambda s, tmp: s["08"].exercise_3(tmp), None),
    ("09.1", lambda s, tmp: s["09"].exercise_1(), (120000, 0.875)),  # the unicycle run's numbers
    ("09.2", lambda s, tmp: s["09"].exercise_2(), (1, 10, 20)),      # 1 / (1 - gamma), not gamma^k < 1 %
    ("12.1", lambda s, tmp: s["12"].exercise_1(), None),             # wrong scenes: test_12_*
    ("12.2", lambda s, tmp: s["12"].gap, lambda agent, batch: 0.0),  # "about 0 before training"
    ("12.3", lambda s, tmp: s["12"].exercise_3(), ([2, 4, 6, 8], [2.0, 8.0, 18.0, 32.0], "quadratic")),
]


@pytest.fixture(scope="module")
def sols():
    return {k: solution(k) for k in ("00", "01", "04", "06", "07", "08", "09", "10", "12")}


def test_every_check_function_has_a_case():
    assert sorted(c[0] for c in CASES) == exercises()


@pytest.mark.parametrize("exercise, answer, wrong", CASES, ids=[c[0] for c in CASES])
def test_solution_passes_its_check_and_a_wrong_answer_fails(exercise, answer, wrong, sols, tmp_path):
    assert check(exercise, answer(sols, tmp_path), verbose=False)
    if wrong is not None:
        assert not check(exercise, wrong, verbose=False)


def test_scenario_checks_reject_a_wrong_file(tmp_path):
    square = tmp_path / "square.json"
    square.write_text('{"initial_positions": [[-2, -2], [2, -2], [2, 2], [-2, 2], [0, 0]],'
                      ' "offsets": [[1, 0], [0, 1], [-1, 0], [0, -1], [0.5, 0.5]]}')
    assert not check("00.3", square, verbose=False)
    line = tmp_path / "line.json"
    line.write_text('{"initial_positions": [[-2, 0], [0, 0], [2, 0]], "offsets": [[-2, 0], [0, 0], [2, 0]]}')
    assert not check("08.3", line, verbose=False)           # nobody swaps


def feedback(exercise, answer):
    """The check's verdict and the line it prints."""
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        ok = check(exercise, answer)
    return ok, out.getvalue()


def test_checks_say_what_is_wrong():
    ok, why = feedback("00.1", ({(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)}, 0.273))
    assert not ok and "[(1, 2)]" in why and "5 cm" in why             # names the extra pair
    ok, why = feedback("00.1", ({(1, 3), (1, 4), (2, 3), (3, 4)}, 0.273))
    assert not ok and "1 crossing or touching pair(s) missing" in why
    ok, why = feedback("00.1", ({(1, 3), (1, 4), (2, 3), (2, 4), (3, 4)}, 0.0141))   # the (2, 4) touch
    assert not ok and "pairs are right" in why and "miss 0.014 m is wrong" in why
    ok, why = feedback("06.1", lambda theta, d: 1.0 / d)
    assert not ok and "wrong at 28 of 28 points" in why
    ok, why = feedback("06.3", np.deg2rad(170.0))
    assert not ok and "phi / w_max" in why
    ok, why = feedback("06.3", 1.2)
    assert not ok and "without the limits" in why
    ok, why = feedback("04.4", 0.0)
    assert not ok and "old data" in why
    ok, why = feedback("04.4", -0.4)
    assert not ok and "sign" in why
    ok, why = feedback("07.3", (False, 0.925))
    assert not ok and "yes/no is wrong" in why
    ok, why = feedback("09.1", (120000, 0.875))
    assert not ok and "unicycle run" in why
    ok, why = feedback("09.2", (1, 44, 89))
    assert not ok and "gamma = 0.95: 89 is wrong" in why and "0.9:" not in why
    ok, why = feedback("01.3", (5, 4, 3))
    assert not ok and "marked spots" in why and "compass convoy" in why and "flock" not in why


def test_no_guess_passes_the_choice_checks():
    # 01.3 and 07.3 ask for more than a choice among a few: every guess of the choice part fails
    import itertools
    passing = [g for g in itertools.product((3, 4, 5), repeat=3) if check("01.3", g, verbose=False)]
    assert passing == [(5, 3, 4)]
    assert not any(check("07.3", (c, f), verbose=False) for c in (True, False) for f in (0.5, 0.9, 0.95, 0.99))


def test_check_names_the_known_exercises():
    with pytest.raises(ValueError, match="exercise must be one of"):
        check("99.9", 0)
    with pytest.raises(ValueError, match="shape"):
        check("07.1", [1.0, 2.0])
    with pytest.raises(ValueError, match="three equation numbers"):
        check("01.3", (5,))


def test_04_noise_and_the_true_slope(sols):
    s = sols["04"]
    with_noise, without = s.exercise_1(updates=2000)
    assert with_noise < without                              # a noiseless critic's slope misleads
    true_critic, learned = s.exercise_2(updates=2000)
    assert true_critic < learned                             # no critic error floor
    m7, v7, m8, v8 = s.exercise_3()
    assert v7 > 5 * v8 and abs(m7 - m8) < 0.1                # same direction, far noisier


def test_09_failures_are_collisions_or_stops(sols):
    m, kinds = sols["09"].exercise_3(k=30)
    fails = kinds["collision"] + kinds["stopped short"]
    assert fails == round((1 - m["success_rate"]) * 30)


def test_10_keep_right_breaks_the_deadlock(sols):
    plain, biased = sols["10"].exercise_1()
    assert plain > 1.0 and biased < 0.1


def test_10_selfish_robot_and_actuation_noise(sols):
    out = sols["10"].exercise_2(k=10)
    for name, r in out.items():
        assert all(0.0 <= x <= 1.0 for x in r["selfish"] + r["cooperative"])
        assert r["selfish"][0] <= r["cooperative"][0] + 1e-9, name   # a selfish robot never helps
    noise = sols["10"].exercise_3(sigmas=(0.0, 0.3), k=10)
    coop = {name: r["cooperative"][0] for name, r in out.items()}
    for name, (clean, noisy) in noise.items():
        assert clean == coop[name]                           # sigma = 0 is the plain controller
        assert noisy <= clean + 1e-9


def test_chapter_11_stacked_critics_and_the_early_wait():
    s = solution("11")
    assert s.exercise_2() < 1e-12
    same, ratio, ms = s.exercise_3(updates=5)
    assert same and ratio > 0 and np.isfinite(ms)


def test_12_1_rejects_the_wrong_slot_and_a_scene_where_nothing_changes(sols):
    positions, obs = sols["12"].exercise_1()
    ok, why = feedback("12.1", (positions[:1].repeat(3, 0), obs[:1].repeat(3, 0)))   # nobody moves
    assert not ok and "robot 2 in every scene" in why
    flipped = obs.copy()
    flipped[..., 6:8] *= -1
    ok, why = feedback("12.1", (positions, flipped))
    assert not ok and "p_j - p_i" in why
    by_index = obs.copy()                                    # slot = robot 2 always, not the nearest
    by_index[:, 0, 6:8] = positions[:, 1] - positions[:, 0]
    ok, why = feedback("12.1", (positions, by_index))
    assert not ok and "by index; robot 3 is nearer" in why
    ok, why = feedback("12.1", (positions, np.zeros(obs.shape[:2] + (21,))))      # k = 3's width
    assert not ok and "k = 3's" in why
    # a correct scene of one's own passes: robots 3 and 4 take turns in a five-robot world
    from formation_np.book.exercises import local_slot_of_robot_1
    scenes = np.array([[[0, 0], [3, 0], [0, 1.0], [0, -2.0], [5, 5]],
                       [[0, 0], [3, 0], [0, 2.5], [0, -1.5], [5, 5]]], float)
    mine = np.zeros((2, 5, 11))
    for t in range(2):
        mine[t, 0, 6:8] = local_slot_of_robot_1(scenes[t])[1]
        mine[t, 0, 10] = 1.0
    assert check("12.1", (scenes, mine), verbose=False)
    assert not check("12.1", (scenes, np.where(np.arange(11) == 10, 0.0, mine)), verbose=False)   # mask 0


def test_12_2_names_what_is_wrong_with_a_gap():
    from formation_np.book.exercises import targets_with_and_without_estimation as both

    def signed(agent, batch):                                # cancels: a mean of signed differences
        on, off = both(agent, batch)
        return float((on - off).mean() / np.std(off))

    def by_mean(agent, batch):                               # scaled by mean |y|, not its spread
        on, off = both(agent, batch)
        return float(np.sqrt(np.mean((on - off) ** 2)) / np.abs(off).mean())

    ok, why = feedback("12.2", signed)
    assert not ok and "negative" in why
    ok, why = feedback("12.2", lambda a, b: -signed(a, b) if signed(a, b) < 0 else signed(a, b))
    assert not ok and "far off approximator: yours" in why
    ok, why = feedback("12.2", by_mean)
    assert not ok and "mean |y|" in why
    ok, why = feedback("12.2", lambda agent, batch: np.zeros(3))
    assert not ok and "one number" in why


def test_12_3_decides_from_the_growth_of_the_timings():
    ns = [2, 4, 6, 8]
    ok, why = feedback("12.3", (ns, [0.5 * n * n for n in ns], "linear"))    # the per-agent learner's growth
    assert not ok and "N^2.00" in why and "per-agent" in why
    ok, why = feedback("12.3", (ns, [5.0, 5.1, 5.0, 5.2], "linear"))          # a fixed minibatch
    assert not ok and "fixed size" in why
    ok, why = feedback("12.3", (ns, [1.0, 2.1, 2.9, 4.2], "quadratic"))       # data linear, verdict not
    assert not ok and "wrong verdict" in why
    assert check("12.3", (ns, [1.0, 2.1, 2.9, 4.2], "linear"), verbose=False)
    with pytest.raises(ValueError, match="verdict"):
        check("12.3", (ns, [1.0, 2.0, 3.0, 4.0], "cubic"))
