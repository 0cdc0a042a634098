"""Check functions for the chapters' exercises: ``check("07.1", your_answer)``.

Each checker works the right answer out from the package itself, compares it with yours and
says what differs, so an exercise can be checked without reading its solution
(``chapters/solutions/``). ``check`` returns True or False and prints why; it raises
ValueError for an exercise it does not know or an answer of the wrong shape.

Exercises answered by a run rather than a number (04.1-04.3, 09.3, 10.1-10.3) are checked by
``tests/test_exercises.py``, which runs their solutions (and chapter 11's). The solutions of
chapters 02, 03 and 05 check themselves with asserts; ``tests/test_chapters.py`` runs them.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from formation_np.config import EnvConfig
from formation_np.world.consensus import Consensus, desired_positions
from formation_np.world.kinematics import clip_speed, linearising_map, off_axle_point, unicycle_step
from formation_np.world.scenario import load_scenario, paper_scenario

_CHECKERS = {}


def _exercise(name):
    def register(fn):
        _CHECKERS[name] = fn
        return fn
    return register


def check(exercise: str, answer, verbose: bool = True) -> bool:
    """Check ``answer`` to ``exercise`` ("00.1", "07.2", ...); print the verdict, return it."""
    if exercise not in _CHECKERS:
        raise ValueError(f"exercise must be one of {sorted(_CHECKERS)}, got {exercise!r}")
    ok, why = _CHECKERS[exercise](answer)
    if verbose:
        print(f"{exercise}: {'correct' if ok else 'not yet'} - {why}")
    return bool(ok)


def exercises() -> list:
    """The exercises that have a check function."""
    return sorted(_CHECKERS)


def _array(answer, shape, name="answer") -> np.ndarray:
    a = np.asarray(answer, float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def _close(got, want, tol, what):
    got, want = np.asarray(got, float), np.asarray(want, float)
    err = float(np.max(np.abs(got - want))) if got.size else 0.0
    return err <= tol, f"{what}: largest difference {err:.3g} (tolerance {tol:g})"


# ---- chapter 00 ------------------------------------------------------------------------------
def segment_distance(p1, p2, p3, p4) -> float:
    """Smallest distance between the segments p1-p2 and p3-p4 in the plane (m)."""
    def side(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    if side(p1, p2, p3) * side(p1, p2, p4) < 0 and side(p3, p4, p1) * side(p3, p4, p2) < 0:
        return 0.0                                              # a proper crossing

    def to_segment(x, a, b):
        t = np.clip(np.dot(x - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        return float(np.linalg.norm(x - (a + t * (b - a))))
    return min(to_segment(p1, p3, p4), to_segment(p2, p3, p4), to_segment(p3, p1, p2), to_segment(p4, p1, p2))


def crossing_pairs(starts: np.ndarray, targets: np.ndarray, tol: float = 0.05) -> set:
    """Robot pairs (1-based, i < j) whose straight start-to-target paths cross or touch (come
    within ``tol`` m of each other)."""
    n = len(starts)
    return {(i + 1, j + 1) for i in range(n) for j in range(i + 1, n)
            if segment_distance(starts[i], targets[i], starts[j], targets[j]) < tol}


def closest_miss(starts: np.ndarray, targets: np.ndarray, tol: float = 0.05) -> float:
    """The smallest distance (m) between two straight start-to-target paths that neither cross
    nor touch (come within ``tol`` m)."""
    n = len(starts)
    gaps = [segment_distance(starts[i], targets[i], starts[j], targets[j])
            for i in range(n) for j in range(i + 1, n)]
    return float(min(g for g in gaps if g >= tol))


@_exercise("00.1")
def _c00_1(answer):
    pairs, gap = answer
    sc = paper_scenario()
    want_pairs = crossing_pairs(sc.initial_positions, sc.offsets)
    want_gap = closest_miss(sc.initial_positions, sc.offsets)
    pairs = {tuple(sorted(int(k) for k in p)) for p in pairs}
    notes = []
    if pairs - want_pairs:
        notes.append(f"these paths neither cross nor come within 5 cm: {sorted(pairs - want_pairs)}")
    if want_pairs - pairs:
        notes.append(f"{len(want_pairs - pairs)} crossing or touching pair(s) missing")
    if pairs == want_pairs:
        notes.append("the crossing pairs are right")
    ok_gap = abs(float(gap) - want_gap) <= 5e-3
    notes.append(f"the closest miss {float(gap):.3f} m is {'right' if ok_gap else 'wrong'} (within 5 mm)")
    return pairs == want_pairs and ok_gap, "; ".join(notes) + (" (robots are numbered from 1; within 5 cm "
                                                               "counts as touching)")


@_exercise("00.2")
def _c00_2(answer):
    got = _array(answer, (4, 2), "targets")
    sc = paper_scenario().with_reference([0.0, 0.0, np.pi / 4])
    want = desired_positions(np.broadcast_to(sc.reference, (4, 3)), sc.offsets)
    return _close(got, want, 1e-3, "targets of the formation turned by 45 degrees (m)")


@_exercise("00.3")
def _c00_3(answer):
    sc = load_scenario(answer)
    if sc.n_agents != 5:
        return False, f"the scenario has {sc.n_agents} robots, a pentagon needs 5"
    f = sc.offsets - sc.offsets.mean(0)
    radius = np.linalg.norm(f, axis=1)
    ang = np.sort(np.arctan2(f[:, 1], f[:, 0]))
    gaps = np.diff(np.append(ang, ang[0] + 2 * np.pi))
    regular = np.allclose(radius, radius.mean(), atol=1e-3) and np.allclose(gaps, 2 * np.pi / 5, atol=1e-3)
    d = np.linalg.norm(sc.initial_positions[:, None] - sc.initial_positions[None], axis=-1) + 1e9 * np.eye(5)
    apart = d.min() >= sc.safe_distance
    return regular and apart, (f"offsets {'form' if regular else 'do not form'} a regular pentagon; "
                               f"closest starts {d.min():.2f} m apart (need >= {sc.safe_distance} m)")


# ---- chapter 01 ------------------------------------------------------------------------------
@_exercise("01.1")
def _c01_1(answer):
    dt = 0.2
    rng = np.random.default_rng(0)
    p, q = rng.standard_normal(2)
    e0 = 0.5 * (p * p + q * q)
    p, q = p + q * dt, q - p * dt                      # one explicit Euler step of a = -p
    return _close(float(answer), (0.5 * (p * p + q * q)) / e0, 1e-9, "energy factor of one explicit step at dt = 0.2 s")


def pd_alone(kp, kd, steps=200, dt=0.2, a_max=3.0, v_max=1.0):
    """Robot 4 alone under a = clip(kp e - kd q, +-a_max per axis), speed limit v_max.

    kp, kd : arrays of the same shape (...). Returns (settling time s, overshoot m), each (...):
    settling = first time after which |e| stays <= 0.1 m (inf if never); overshoot = the largest
    distance travelled past the target along the initial direction."""
    sc = paper_scenario()
    kp, kd = np.broadcast_arrays(np.asarray(kp, float), np.asarray(kd, float))
    p = np.broadcast_to(sc.initial_positions[3], kp.shape + (2,)).copy()
    goal = sc.offsets[3]
    u = (goal - p[..., :]) / np.linalg.norm(goal - p, axis=-1, keepdims=True)
    q = np.zeros_like(p)
    err, over = [], np.zeros(kp.shape)
    for _ in range(steps):
        a = np.clip(kp[..., None] * (goal - p) - kd[..., None] * q, -a_max, a_max)
        q = clip_speed(q + a * dt, v_max)
        p = p + q * dt
        e = goal - p
        over = np.maximum(over, -(e * u).sum(-1))
        err.append(np.linalg.norm(e, axis=-1))
    inside = np.array(err) <= 0.1                                        # (T, ...)
    stays = np.flip(np.logical_and.accumulate(np.flip(inside, 0), 0), 0)
    settle = np.where(stays.any(0), (stays.argmax(0) + 1) * dt, np.inf)
    return settle, over


@_exercise("01.2")
def _c01_2(answer):
    kp, kd = (float(x) for x in answer)
    settle, over = pd_alone(np.array(kp), np.array(kd))
    gk, gd = np.meshgrid(np.linspace(0.25, 6.0, 24), np.linspace(0.25, 6.0, 24))
    s, o = pd_alone(gk, gd)
    best = float(np.where(o < 0.02, s, np.inf).min())
    ok = float(over) < 0.02 and float(settle) <= 1.1 * best
    return ok, (f"kp = {kp}, kd = {kd}: overshoot {float(over):.3f} m (need < 0.02), settling {float(settle):.1f} s "
                f"(the best on a grid of gains: {best:.1f} s; need within 10 %)")


#: the three situations of exercise 01.3 and the constraint each needs, Eqs. (3)-(5)
FORMATION_CASES = {"flock": 5, "marked spots": 3, "compass convoy": 4}


@_exercise("01.3")
def _c01_3(answer):
    got = tuple(int(k) for k in answer)
    if len(got) != 3:
        raise ValueError(f"answer must be three equation numbers (flock, marked spots, compass convoy), got {answer!r}")
    wrong = [case for case, k in zip(FORMATION_CASES, got) if k != FORMATION_CASES[case]]
    why = {"flock": "drifts and turns as a whole", "marked spots": "must stand on given places of the map",
           "compass convoy": "may move anywhere but keeps its orientation"}
    if not wrong:
        return True, "each situation has the map invariant to exactly the motions it allows"
    return False, "; ".join(f"the {c} ({why[c]}): ({got[list(FORMATION_CASES).index(c)]}) is not the right map"
                            for c in wrong)


# ---- chapter 04 ------------------------------------------------------------------------------
#: exercise 04.4: agent 2's new policy a_2 ~ N(A2_MEAN, A2_STD^2), slope asked at a_1 = A1_AT
A2_MEAN, A2_STD, A1_AT = 0.3, 0.2, 0.5


@_exercise("04.4")
def _c04_4(answer):
    # E over a_2 ~ N(m, s^2) of -(a_1 + a_2 - 1)^2 is -(a_1 + m - 1)^2 - s^2: slope -2 (a_1 + m - 1)
    want = -2 * (A1_AT + A2_MEAN - 1)
    got = float(answer)
    ok, why = _close(got, want, 0.05, f"slope dQ/da_1 at a_1 = {A1_AT} of the refitted critic")
    stale = -2 * (A1_AT + 0.5 - 1)                                  # the chapter's old data, a_2 ~ 0.5
    if not ok and abs(got - stale) <= 0.05:
        why += "; that is the slope of the critic fitted on the chapter's old data (agent 2 near 0.5)"
    elif not ok and abs(got + want) <= 0.05:
        why += "; check the sign: which way should a_1 move?"
    return ok, why


# ---- chapter 06 ------------------------------------------------------------------------------
@_exercise("06.1")
def _c06_1(answer):
    if not callable(answer):
        raise TypeError("answer must be a function sv(theta, d) returning M's two singular values")
    wrong = []
    for theta in np.linspace(-3, 3, 7):
        for d in (0.05, 0.15, 0.5, 2.0):
            want = np.linalg.svd(linearising_map(np.array(theta), d), compute_uv=False)
            got = np.sort(np.asarray(answer(theta, d), float).ravel())[::-1]
            if got.shape != (2,) or not np.allclose(got, want, rtol=1e-9, atol=1e-12):
                wrong.append((round(float(theta), 2), d, np.round(got, 4).tolist(), np.round(want, 4).tolist()))
    if not wrong:
        return True, "singular values of M(theta, d) right on a grid of headings and d = 0.05, 0.15, 0.5, 2 m"
    theta, d, got, want = wrong[0]
    return False, (f"wrong at {len(wrong)} of 28 points, e.g. theta = {theta}, d = {d}: yours {got}, "
                   f"M's {want}")


def one_step_tracking_error(dt: float, substeps: int = 1, d: float = 0.15) -> float:
    """Distance between the off-axle point after one unlimited step and p + q dt (m)."""
    r, theta, q = np.zeros(2), np.array(0.3), np.array([0.2, 0.9])
    p0 = off_axle_point(r, theta, d)
    r1, th1, _ = unicycle_step(r, theta, q, dt, d, np.inf, np.inf, substeps)
    return float(np.linalg.norm(off_axle_point(r1, th1, d) - (p0 + q * dt)))


@_exercise("06.2")
def _c06_2(answer):
    k, C = (float(x) for x in answer)
    dts = np.array([0.2, 0.1, 0.05, 0.025])
    errs = np.array([one_step_tracking_error(h) for h in dts])
    order, log_c = np.polyfit(np.log(dts), np.log(errs), 1)
    ok_k, ok_c = abs(k - order) <= 0.15, abs(C / np.exp(log_c) - 1) <= 0.15
    return ok_k and ok_c, (f"order k = {k:g} is {'right' if ok_k else 'wrong'}; constant C = {C:.3g} is "
                           f"{'right' if ok_c else 'wrong'} (error in m = C dt^k, dt in s, fitted over "
                           f"dt = 0.2, 0.1, 0.05, 0.025 s; each within 15 %)")


def turn_time(phi: float, limits: bool = True, dt: float = 0.2, tol: float = 0.01, seconds: float = 30.0):
    """Seconds until a robot facing +x, commanded q = (cos phi, sin phi), heads within tol of phi."""
    r, theta = np.zeros(2), np.array(0.0)
    q = np.array([np.cos(phi), np.sin(phi)])
    vmax, wmax = (1.0, 1.0) if limits else (np.inf, np.inf)
    for k in range(int(round(seconds / dt))):
        r, theta, _ = unicycle_step(r, theta, q, dt, 0.15, vmax, wmax, 4)
        if abs((float(theta) - phi + np.pi) % (2 * np.pi) - np.pi) < tol:
            return (k + 1) * dt
    return np.inf


@_exercise("06.3")
def _c06_3(answer):
    phi = np.deg2rad(170.0)
    want = turn_time(phi)
    got = float(answer)
    # 0.12 s: accepts the simulation (3.2 s) and the two-phase estimate (3.22 s), rejects phi / w_max (2.97 s)
    ok, why = _close(got, want, 0.12, "seconds until the heading is within 0.01 rad of 170 degrees")
    if not ok and abs(got - phi / 1.0) < 0.05:
        why += ("; that is phi / w_max, a turn at the limit all the way: near the end |w| = "
                "|sin(phi - theta)| / d is below w_max, and the last part of the turn is slower")
    elif not ok and abs(got - turn_time(phi, limits=False)) < 0.05:
        why += "; that is the time without the limits (17), (18)"
    return ok, why


# ---- chapter 07 ------------------------------------------------------------------------------
def ring_with_leader() -> np.ndarray:
    """L + G of the 4-ring with robot 1 (index 0) pinned at gain 1."""
    cons = Consensus.build(4, "ring", leaders=[0])
    A = cons.A
    return np.diag(A.sum(1)) - A + np.diag(cons.gains)


@_exercise("07.1")
def _c07_1(answer):
    got = np.sort(_array(answer, (4,), "eigenvalues"))
    return _close(got, np.linalg.eigvalsh(ring_with_leader()), 1e-3, "eigenvalues of L + G")


def steady_lag(speed=0.2, dt=0.2, eps=0.25, steps=600) -> np.ndarray:
    """x estimate minus reference x of each robot after ``steps``: reference moving at ``speed``
    m/s along x, pinned ring consensus without feedforward (4,)."""
    cons = Consensus.build(4, "ring", leaders=[0], eps=eps, feedforward=False)
    est, ref = np.zeros((1, 4, 3)), np.zeros(3)
    vel = np.array([speed, 0.0, 0.0])
    for _ in range(steps):
        est = cons.step(est, ref, vel, dt)
        ref = ref + dt * vel
    return est[0, :, 0] - ref[0]


@_exercise("07.2")
def _c07_2(answer):
    return _close(_array(answer, (4,), "lags"), steady_lag(), 1e-3, "steady x lag of each robot (m)")


def switching_halves_error(steps=400) -> float:
    """Distance to the reference after ``steps`` steps on the 4-ring whose links alternate between
    {1-2, 3-4} and {2-3, 4-1} every step (robot 1 the leader)."""
    cons = Consensus.build(4, "ring", leaders=[0], eps=0.25)
    halves = []
    for pairs in ([(0, 1), (2, 3)], [(1, 2), (3, 0)]):
        m = np.zeros((1, 4, 4))
        for i, j in pairs:
            m[0, i, j] = m[0, j, i] = 1.0
        halves.append(m)
    est = np.random.default_rng(0).uniform(-1, 1, (1, 4, 3))
    for k in range(steps):
        est = cons.step(est, np.zeros(3), links=halves[k % 2])
    return float(np.abs(est).max())


def switching_period_factor() -> float:
    """Spectral radius of W_b W_a, the error map of one period (two steps) of the switching halves
    of :func:`switching_halves_error`, each step matrix read off ``Consensus.step`` column by
    column (the error map is linear with the reference at 0)."""
    cons = Consensus.build(4, "ring", leaders=[0], eps=0.25)
    product = np.eye(4)
    for pairs in ([(0, 1), (2, 3)], [(1, 2), (3, 0)]):
        m = np.zeros((4, 1, 4, 4))
        for i, j in pairs:
            m[:, 0, i, j] = m[:, 0, j, i] = 1.0
        est = np.zeros((4, 4, 3))
        est[np.arange(4), np.arange(4), 0] = 1.0                  # the 4 unit errors, x column
        W = np.stack([cons.step(est[k:k + 1], np.zeros(3), links=m[k])[0, :, 0] for k in range(4)], 1)
        product = W @ product
    return float(np.max(np.abs(np.linalg.eigvals(product))))


@_exercise("07.3")
def _c07_3(answer):
    converges, factor = answer
    want = switching_period_factor()
    really = want < 1.0 and switching_halves_error() < 1e-6
    ok_c = bool(converges) == really
    ok_f, why = _close(float(factor), want, 2e-3, "error factor of one period of two steps (spectral radius of W_b W_a)")
    verdict = f"it {'converges' if really else 'does not converge'}: your yes/no is {'right' if ok_c else 'wrong'}"
    return ok_c and ok_f, f"{verdict}; {why}"


# ---- chapter 08 ------------------------------------------------------------------------------
def paper_start_rewards() -> np.ndarray:
    """Rewards (16) after one zero-action step from the paper's start, point model (4,)."""
    from formation_np.world.env import FormationEnv
    env = FormationEnv(config=EnvConfig(robot="point", random_headings=False))
    env.reset(np.random.default_rng(0), random_prob=0.0)
    return env.step(np.zeros((1, 4, 2)))[1][0]


@_exercise("08.1")
def _c08_1(answer):
    got = _array(answer, (2,), "(r_2, r_3)")
    return _close(got, paper_start_rewards()[1:3], 1e-6, "rewards of robots 2 and 3 after one zero-action step")


def pd_episode_end(rule: str, kp=1.0, kd=1.6):
    """Step (1-based) at which the chapter-01 PD controller's paper-start episode ends under
    ``rule`` by a collision, or None if it survives all 60 steps (point model)."""
    from formation_np.world.env import FormationEnv
    env = FormationEnv(config=EnvConfig(robot="point", random_headings=False, collision_rule=rule))
    obs = env.reset(np.random.default_rng(0), random_prob=0.0)
    for k in range(env.config.episode_steps):
        a = np.clip((kp * obs[..., 2:4] - kd * obs[..., 0:2]) / env.config.a_max, -1, 1)
        obs, _, term, _, _ = env.step(a)
        if term.any():
            return k + 1
    return None


@_exercise("08.2")
def _c08_2(answer):
    want = {rule: pd_episode_end(rule) for rule in ("literal", "deepening", "radius")}
    got = {rule: answer.get(rule) for rule in want}
    return got == want, f"collision steps {got}" + ("" if got == want else f"; the environment says {want}")


@_exercise("08.3")
def _c08_3(answer):
    sc = load_scenario(answer)
    if sc.n_agents != 3:
        return False, f"the scenario has {sc.n_agents} robots, the exercise asks for 3"
    p, goal = sc.initial_positions, desired_positions(np.broadcast_to(sc.reference, (3, 3)), sc.offsets)
    line = abs(np.cross(p[1] - p[0], p[2] - p[0])) < 1e-9
    order = np.argsort(p[:, 0] if np.ptp(p[:, 0]) > 0 else p[:, 1])
    swapped = np.allclose(goal[order[0]], p[order[-1]]) and np.allclose(goal[order[-1]], p[order[0]])
    return line and swapped, (f"starts {'on' if line else 'not on'} a line; the two end robots "
                              f"{'swap' if swapped else 'do not swap'} places")


# ---- chapter 09 ------------------------------------------------------------------------------
def shipped_evals(robot: str = "unicycle") -> list:
    """The rows of the shipped training log ``formation_np/weights/<robot>_evals.csv`` (dicts of strings)."""
    import csv
    path = Path(__file__).parents[1] / "weights" / f"{robot}_evals.csv"
    with open(path) as f:
        return list(csv.DictReader(f))


def first_pass_and_later_share(rows: list) -> tuple:
    """(transitions of the first evaluation whose paper start passed the strict criterion, share of
    the evaluations after it that passed too)."""
    t = np.array([int(e["transitions"]) for e in rows])
    strict = np.array([float(e["paper_strict"]) for e in rows])
    first = int(t[np.argmax(strict > 0)])
    return first, float(strict[t > first].mean())


@_exercise("09.1")
def _c09_1(answer):
    first, frac = first_pass_and_later_share(shipped_evals("horizon"))
    got_first, got_frac = answer
    ok_t, ok_f = int(got_first) == first, abs(float(got_frac) - frac) < 0.01
    hint = ""
    if not ok_t and int(got_first) == first_pass_and_later_share(shipped_evals("unicycle"))[0]:
        hint = "; that is the unicycle run's first pass, the exercise asks about horizon_evals.csv"
    return ok_t and ok_f, (f"first strict pass after {got_first} transitions ({'right' if ok_t else 'wrong'}), "
                           f"later evaluations passing {float(got_frac):.2f} ({'right' if ok_f else 'wrong'}; "
                           f"'later' means after the first pass, within 0.01){hint}")


def horizon_steps(gamma: float, weight: float = 0.01) -> int:
    """The first k >= 1 at which a reward k steps ahead weighs less than ``weight`` of this
    step's in the discounted return (gamma^k < weight)."""
    return int(np.floor(np.log(weight) / np.log(gamma))) + 1


@_exercise("09.2")
def _c09_2(answer):
    gammas = (0.001, 0.9, 0.95)
    got = _array(answer, (3,), "steps")
    want = np.array([horizon_steps(g) for g in gammas])
    wrong = [f"gamma = {g}: {int(k)} is wrong" for g, k, w in zip(gammas, got, want) if int(k) != w]
    if not wrong:
        return True, f"steps until gamma^k < 1 %: {want.tolist()} (an episode has 60)"
    return False, "; ".join(wrong) + " (the first k with gamma^k < 0.01)"


# ---- chapter 12 ------------------------------------------------------------------------------
def local_slot_of_robot_1(positions: np.ndarray) -> tuple:
    """What robot 1 (index 0) holds in its one neighbour slot with ``k_nearest = 1`` in a scene
    of robots at ``positions`` (N, 2) m at rest, the reference not turned: (the index of the
    robot in the slot, its relative position p_j - p_1 (2,) m), read off the package's world."""
    from formation_np.world.env import FormationEnv
    from formation_np.world.observation import observation_slices
    from formation_np.world.scenario import Scenario
    n = len(positions)
    spread = np.stack([np.arange(n) * 1.0, np.zeros(n)], 1)              # any valid task of N robots
    cfg = EnvConfig(observation="nearest", robot="point", k_nearest=1, random_headings=False)
    env = FormationEnv(Scenario(initial_positions=spread, offsets=spread), cfg)
    env.set_state([0], np.asarray(positions, float)[None], np.zeros((1, n)))
    o = env.observe()[0, 0]
    return int(env.neighbours[0, 0, 0]), o[observation_slices(n, "nearest", "point", 1)["rel_pos"]]


@_exercise("12.1")
def _c12_1(answer):
    positions, observations = answer
    p = np.asarray(positions, float)
    o = np.asarray(observations, float)
    if p.ndim != 3 or p.shape[2] != 2 or p.shape[1] < 3 or p.shape[0] < 2:
        raise ValueError(f"positions must have shape (T, N, 2) with T >= 2 scenes and N >= 3 robots, got {p.shape}")
    T, N, _ = p.shape
    if o.ndim != 3 or o.shape[:2] != (T, N):
        raise ValueError(f"observations must have shape (T, N, O) = ({T}, {N}, O), got {o.shape}")
    point, unicycle = 2 + 2 + 2 + 5, 2 + 2 + 2 + 5 + 4                   # k = 1: 2 + 2 + 2 + 5 k (+ 4)
    if o.shape[2] not in (point, unicycle):
        k = (o.shape[2] - 6) / 5 if (o.shape[2] - 6) % 5 == 0 else (o.shape[2] - 10) / 5
        return False, (f"an observation of {o.shape[2]} numbers is not k = 1's ({point} for a point robot, "
                       f"{unicycle} for a unicycle: 2 + 2 + 2 + 5k, + 4)"
                       + (f"; it looks like k = {k:g}'s" if k == int(k) and k > 1 else ""))
    held, notes = [], []
    for t in range(T):
        j, want = local_slot_of_robot_1(p[t])
        got = o[t, 0, 6:8]
        held.append(j)
        if np.allclose(got, -want, atol=1e-6) and np.abs(want).max() > 1e-6:
            notes.append(f"scene {t}: the slot holds p_1 - p_j; the observation holds p_j - p_i")
        elif not np.allclose(got, want, atol=1e-6):
            by_index = p[t, 1] - p[t, 0]
            extra = (f" (that is robot 2's, by index; robot {j + 1} is nearer)"
                     if j != 1 and np.allclose(got, by_index, atol=1e-6) else "")
            notes.append(f"scene {t}: the slot holds {np.round(got, 3).tolist()}, robot {j + 1}, the "
                         f"nearest, is at {np.round(want, 3).tolist()}{extra}")
        if o[t, 0, 10] != 1.0:
            notes.append(f"scene {t}: the slot's mask is {o[t, 0, 10]:g}, not 1 (a robot is there)")
    if notes:
        return False, "; ".join(notes[:3]) + ("" if len(notes) <= 3 else f"; and {len(notes) - 3} more")
    if len(set(held)) < 2:
        return False, (f"robot 1's nearest is robot {held[0] + 1} in every scene: move the robots so "
                       "that another one comes closest, and show the slot follows it")
    return True, (f"robot 1's one slot holds its nearest robot in all {T} scenes, robots "
                  f"{sorted({j + 1 for j in held})} in turn")


def targets_with_and_without_estimation(agent, batch) -> tuple:
    """The critic targets y (13) of ``batch`` (S, 1) built from the approximator's means, and
    built from the shared (target) policy itself (``policy_estimation=False``)."""
    on = agent.critic_target(batch)
    config = agent.config
    agent.config = config.replace(policy_estimation=False)
    try:
        off = agent.critic_target(batch)
    finally:
        agent.config = config
    return on, off


def estimation_gap(agent, batch) -> float:
    """RMS over the batch of y(estimated) - y(true policy) divided by the std of y(true
    policy): how far the critic targets (13) built from the approximator's means lie from those
    built from the shared policy itself, in units of the targets' own spread."""
    on, off = targets_with_and_without_estimation(agent, batch)
    return float(np.sqrt(np.mean((on - off) ** 2)) / np.std(off))


def random_step_replay(world, steps: int, rng: np.random.Generator, capacity: int = 20_000):
    """A float64 :class:`formation_np.ml.replay.NeighbourhoodReplay` (k = 3) filled by ``steps``
    steps of uniformly random actions in ``world`` (a FormationEnv with the "nearest" observation),
    ended worlds restarted: the data of exercise 12.2."""
    from formation_np.ml.replay import NeighbourhoodReplay
    B, N = world.p.shape[:2]
    obs = world.reset(rng)
    buf = NeighbourhoodReplay(capacity, world.obs_dim, 2, world.config.k_nearest, np.float64)
    for _ in range(int(steps)):
        nbr, mask = world.neighbours.copy(), world.neighbour_mask.copy()
        act = rng.uniform(-1, 1, (B, N, 2))
        nxt, r, term, ended, _ = world.step(act)
        buf.add_world(obs, act, r, nxt, term, nbr, mask, world.neighbours, world.neighbour_mask)
        obs = world.reset(rng, mask=ended) if ended.any() else nxt
    return buf


#: updates of the learner that exercise 12.2's check measures (its critic must have learned to
#: depend on the actions, or no approximator, good or bad, would change y)
TRAINED_UPDATES = 200


def _shared_learners_and_batch():
    """Three copies of one shared learner trained ``TRAINED_UPDATES`` updates on random actions
    in the local-observation world (seeded), and one batch: one whose target approximator's
    mean *is* the target policy (gap 0), one as trained (it fits the replayed random actions, not
    the policy), one whose approximator is far off (its output layer 300x)."""
    from formation_np.config import preset
    from formation_np.world.env import FormationEnv
    from formation_np.world.scenario import Scenario
    from formation_np.learners.parameter_sharing import SharedMADDPG
    rng = np.random.default_rng(12)
    world = FormationEnv(Scenario(), EnvConfig(observation="nearest"), 8)
    buf = random_step_replay(world, 30, rng)
    cfg = preset("general").replace(dtype="float64", hidden=(32, 32))
    trained = SharedMADDPG(world.obs_dim, 2, 3, cfg, np.random.default_rng(0))
    for _ in range(TRAINED_UPDATES):                   # a critic whose Q' depends on the actions
        trained.update(buf.sample(128, rng))
    agents = {}
    for name in ("exact", "as trained", "far off"):
        agent = copy.deepcopy(trained)
        actor, approx = agent.targets["actors"], agent.targets["approx"]
        if name == "exact":                            # the hidden layers, and the mean's columns
            for mine, its in zip(approx.layers, actor.layers):
                mine[..., :its.shape[-1]] = its
        elif name == "far off":                        # means of +-1 wherever the policy acts
            approx.layers[-1][...] *= 300.0
        agents[name] = agent
    return agents, buf.sample(256, np.random.default_rng(1))


@_exercise("12.2")
def _c12_2(answer):
    if not callable(answer):
        raise TypeError("answer must be a function gap(agent, batch) -> float (the relative difference of y)")
    agents, batch = _shared_learners_and_batch()
    notes, ok = [], True
    for name, agent in agents.items():
        want = estimation_gap(agent, batch)
        got = answer(agent, batch)
        if np.ndim(got) != 0:
            return False, (f"gap returned an array of shape {np.shape(got)}: one number for the batch "
                           "(an RMS over it, divided by the spread of y)")
        got = float(got)
        if abs(got - want) <= 1e-6 * max(1.0, abs(want)):
            notes.append(f"{name} approximator: {got:.3g} right")
            continue
        ok = False
        y = targets_with_and_without_estimation(agent, batch)[1]
        if got < 0:
            hint = "negative: a gap is a size (take the RMS of the difference, not its mean)"
        elif want > 0.05 and got < 0.1 * want:
            hint = "far too small: does a mean of signed differences cancel, or does a mean |y| scale hide it?"
        elif want > 0 and abs(got * np.abs(y).mean() / np.std(y) - want) < 0.05 * want:
            hint = "scaled by mean |y| rather than the spread of y: y's offset (the rewards' mean) hides the gap"
        else:
            hint = "not RMS(y_on - y_off) / std(y_off)"
        notes.append(f"{name} approximator: yours {got:.3g}, the package's {want:.3g} ({hint})")
    return ok, "; ".join(notes) + (" (a learner not yet trained scores near 0 only because its networks "
                                   "start with near-zero outputs: that says nothing about estimation)" if ok else "")


@_exercise("12.3")
def _c12_3(answer):
    ns, ms, verdict = answer
    ns, ms = np.asarray(ns, float), np.asarray(ms, float)
    if ns.ndim != 1 or ns.shape != ms.shape or len(set(ns.tolist())) < 3:
        raise ValueError("answer must be (Ns, ms per update, verdict): Ns and ms of one length with >= 3 "
                         f"different N, got shapes {ns.shape} and {ms.shape}")
    if verdict not in ("linear", "quadratic"):
        raise ValueError(f"verdict must be 'linear' or 'quadratic', got {verdict!r}")
    if not (np.all(np.isfinite(ms)) and np.all(ms > 0) and np.all(ns >= 2)):
        return False, "timings must be positive milliseconds, at N >= 2"
    power = float(np.polyfit(np.log(ns), np.log(ms), 1)[0])              # ms ~ N^power
    grows = f"your timings grow as N^{power:.2f}"
    if power > 1.6:
        return False, (f"{grows}: faster than the shared update grows at a fixed work per robot (256 "
                       "robot-rows each, one actor, one critic, one approximator): is it the per-agent "
                       "learner ('per_agent', N critics of N (O + A) inputs and N (N - 1) approximators)?")
    if power < 0.5:
        return False, (f"{grows}: hardly at all, as with a minibatch of fixed size; at a fixed work per robot "
                       "(time_learner's 256 N robot-rows) the rows grow with N")
    if verdict != "linear":
        return False, f"{grows}: closer to linear than to quadratic, so 'quadratic' is the wrong verdict"
    return True, f"{grows}: linear, as one actor, one critic and one approximator on 256 N robot-rows must be"
