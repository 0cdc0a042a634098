"""formation_np.world.hard_starts: the seeded families of starts that break greedy controllers."""
import numpy as np
import pytest

from formation_np.world.hard_starts import FAMILIES, PAPER_SEPARATION, family, hard_suite, min_pair
from formation_np.world.scenario import paper_scenario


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
    from formation_np.world.hard_starts import targets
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
