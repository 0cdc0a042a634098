"""Hard starts: families of initial conditions that break greedy controllers.

``python -m formation_np.evaluate --scenario hard [--json]`` rolls a controller out from every
family and reports success per family and overall. Random starts (uniform in a box) rarely put
robots in each other's way; these do, on purpose:

==================  ===========================================================================
family              the start
==================  ===========================================================================
antipodal           every robot on a circle around the centre, opposite its own target: all
                    must cross the centre at once (the classic test of ORCA, van den Berg et al.)
abreast             robots side by side on a line, 0.8-1.2 m apart, in a random order
paper_transformed   the paper's start mirrored and turned by multiples of 90 degrees (the seven
                    non-identity symmetries of the square), with 5 cm of jitter
reference_moved     the paper's start, the formation's reference moved by up to 1 m and turned
                    by any angle: the same robots, other targets
cluster             a tight regular polygon at the minimum separation (0.8 m), anywhere,
                    robots in a random order
permuted_targets    every robot starts on another robot's target (a random derangement)
==================  ===========================================================================

Every family is drawn from its own generator seeded by ``seed``, so a family is the same
whatever the others are. Separation: every pair starts at least ``MIN_SEPARATION`` (0.8 m)
apart, except the two families built on the paper's start, which keep its closest pair (robots
2 and 4 at 0.49 m) and are held at >= ``PAPER_SEPARATION`` (0.45 m), and ``permuted_targets``,
held at 0.9 of the closest targets' distance where that is below 0.8 m. Where the antipodal
directions coincide (a line formation, a target at the centre) the antipodal start is the
formation reflected through the centre. Every family can be drawn for any valid formation; a
start that cannot be drawn is a ValueError naming the family. Headings are uniform.
Positions in m, angles in rad; a family's starts are (K, N, 2), headings (K, N), references (K, 3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation_np.world.consensus import desired_positions
from formation_np.world.env import nearest_distances
from formation_np.world.scenario import Scenario

MIN_SEPARATION = 0.8
PAPER_SEPARATION = 0.45
FAMILIES = ("antipodal", "abreast", "paper_transformed", "reference_moved", "cluster",
            "permuted_targets")


@dataclass(frozen=True)
class Family:
    """K starts of one family: positions (K, N, 2) m, headings (K, N) rad and the reference
    [x_c, y_c, theta_c] of each (K, 3)."""
    name: str
    starts: np.ndarray
    headings: np.ndarray
    references: np.ndarray
    min_separation: float


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def targets(scenario: Scenario, reference=None) -> np.ndarray:
    """Desired positions (N, 2) of Eq. (15) around ``reference`` (default the scenario's)."""
    ref = scenario.reference if reference is None else np.asarray(reference, float)
    return desired_positions(np.broadcast_to(ref, (scenario.n_agents, 3)), scenario.offsets)


def min_pair(p: np.ndarray) -> float:
    """Smallest distance between two robots of one start p (N, 2), m."""
    return float(nearest_distances(p[None]).min())


def _own_start_separation(scenario: Scenario) -> float:
    """The separation of the families built on the scenario's own start: ``PAPER_SEPARATION``,
    or, if the start itself has a closer pair, 0.9 of that pair's distance (room for the 5 cm
    jitter)."""
    closest = min_pair(scenario.initial_positions)
    return PAPER_SEPARATION if closest >= PAPER_SEPARATION else 0.9 * closest


def _draw(rng, k, make, separation, max_tries=1000) -> np.ndarray:
    """k starts from ``make(rng, i) -> (N, 2)`` (i: the start's number), each redrawn until its
    pairs are ``separation`` apart."""
    out = []
    for i in range(k):
        for _ in range(max_tries):
            p = make(rng, i)
            if min_pair(p) >= separation:
                out.append(p)
                break
        else:
            raise ValueError(f"could not draw a start with every pair {separation} m apart")
    return np.array(out)


def family(name: str, scenario: Scenario, k: int = 20, seed: int = 0) -> Family:
    """The ``k`` starts of family ``name`` (see the module docstring) for ``scenario``."""
    if name not in FAMILIES:
        raise ValueError(f"unknown hard family {name!r}; choose one of {FAMILIES}")
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    rng = np.random.default_rng([seed, FAMILIES.index(name)])
    N = scenario.n_agents
    T = targets(scenario)
    centre = scenario.reference[:2]
    refs = np.broadcast_to(scenario.reference, (k, 3)).copy()
    sep = MIN_SEPARATION

    if name == "antipodal":
        d = T - centre
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        unit = np.where(norm > 1e-9, d / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
        if min_pair(centre - 1.8 * unit) < sep:
            # two targets in one direction from the centre (a line formation, a target at the
            # centre): reflect the formation through the centre instead, scaled so that its
            # widest target lies on the circle and its pairs keep the separation
            scale = max(1.0 / norm.max(), 1.05 * sep / min_pair(d)) if norm.max() > 1e-9 else 1.0
            unit = d * scale

        def make(r, i):
            radius = r.uniform(1.8, 2.4)
            return centre - radius * unit @ _rot(r.uniform(-0.3, 0.3)).T
    elif name == "abreast":
        def make(r, i):
            spacing = r.uniform(0.8, 1.2)
            along = (np.arange(N) - (N - 1) / 2) * spacing
            line = np.stack([along, np.zeros(N)], 1) @ _rot(r.uniform(-np.pi, np.pi)).T
            return centre + r.uniform(-1.0, 1.0, 2) + line[r.permutation(N)]
    elif name == "paper_transformed":
        # the 7 symmetries of the square other than the identity: 3 turns, 4 mirrors
        mats = [_rot(a * np.pi / 2) for a in (1, 2, 3)]
        mats += [np.diag([-1.0, 1.0]) @ _rot(a * np.pi / 2) for a in range(4)]
        sep = _own_start_separation(scenario)
        p0 = scenario.initial_positions - centre

        def make(r, i):
            m = mats[i % len(mats)]
            return centre + p0 @ m.T + 0.05 * r.standard_normal((N, 2))
    elif name == "reference_moved":
        sep = _own_start_separation(scenario)
        refs = np.concatenate([scenario.reference[:2] + rng.uniform(-1.0, 1.0, (k, 2)),
                               rng.uniform(-np.pi, np.pi, (k, 1))], 1)

        def make(r, i):
            return scenario.initial_positions.copy()
    elif name == "cluster":
        ang = 2 * np.pi * np.arange(N) / N
        # a regular N-gon whose sides are the minimum separation (a segment for N = 2)
        circum = MIN_SEPARATION / (2 * np.sin(np.pi / N))
        poly = circum * np.stack([np.cos(ang), np.sin(ang)], 1)

        def make(r, i):
            shape = (1.0 + r.uniform(0.0, 0.05)) * poly @ _rot(r.uniform(-np.pi, np.pi)).T
            return centre + r.uniform(-1.5, 1.5, 2) + shape[r.permutation(N)]
    else:  # permuted_targets: held at the targets' own separation if that is smaller
        sep = min(MIN_SEPARATION, 0.9 * min_pair(T))

        def make(r, i):
            while True:
                perm = r.permutation(N)
                if np.all(perm != np.arange(N)):
                    break
            return T[perm] + 0.05 * r.standard_normal((N, 2))
    try:
        starts = _draw(rng, k, make, sep)
    except ValueError as e:
        raise ValueError(f"hard family {name!r}: {e} for this formation "
                         f"({N} robots, closest targets {min_pair(T):.2f} m apart)") from None
    headings = rng.uniform(-np.pi, np.pi, (k, N))
    return Family(name, starts, headings, refs, sep)


def hard_suite(scenario: Scenario, k: int = 20, seed: int = 0) -> list[Family]:
    """Every family of the module docstring, ``k`` starts each."""
    return [family(name, scenario, k, seed) for name in FAMILIES]
