"""Every family of formation_np.world.hard_starts can be drawn for any valid formation (a line, a
target at the centre, close targets, close starts), and a start that cannot be drawn names its
family."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_np.world import hard_starts
from formation_np.world.hard_starts import FAMILIES, family, hard_suite, min_pair
from formation_np.world.scenario import Scenario, load_scenario, paper_scenario


def _check(sc):
    for fam in hard_suite(sc, k=4):
        assert fam.starts.shape == (4, sc.n_agents, 2)
        for p in fam.starts:
            assert min_pair(p) >= fam.min_separation - 1e-12, fam.name


@pytest.mark.parametrize("name", ["line3", "v5", "hexagon6"])
def test_the_shipped_formations_draw_every_family(name):
    _check(load_scenario(f"formation_np/scenarios/{name}.json"))


def test_the_paper_families_are_unchanged():
    fam = family("paper_transformed", paper_scenario(), 4)
    assert fam.min_separation == hard_starts.PAPER_SEPARATION
    assert family("antipodal", paper_scenario(), 4).min_separation == hard_starts.MIN_SEPARATION


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 7), st.integers(0, 2 ** 31), st.sampled_from(["line", "random", "centre"]))
def test_any_valid_formation_draws_every_family(n, seed, kind):
    rng = np.random.default_rng(seed)
    if kind == "line":                         # collinear targets, one side of the centre too
        f = np.stack([np.arange(n) * rng.uniform(0.6, 1.5), np.zeros(n)], 1)
    else:
        while True:
            f = rng.uniform(-3, 3, (n, 2))
            if kind == "centre":
                f[0] = 0.0
            if min_pair(f) >= 0.6:
                break
    while True:
        p = rng.uniform(-4, 4, (n, 2))
        if min_pair(p) >= 0.15:
            break
    _check(Scenario(initial_positions=p, offsets=f))


def test_an_undrawable_family_names_itself(monkeypatch):
    monkeypatch.setattr(hard_starts, "MIN_SEPARATION", 50.0)
    with pytest.raises(ValueError, match="hard family 'abreast'"):
        family("abreast", paper_scenario(), 2)
