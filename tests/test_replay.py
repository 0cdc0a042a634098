"""Replay buffer: ring order, wrap-around, uniform draws within the stored range, determinism."""
import numpy as np
import pytest

from formation_np.ml.replay import ReplayBuffer

pytestmark = pytest.mark.learner

N, O, A = 3, 2, 2


def batch(start, B):
    """B transitions whose every field encodes its index, start .. start + B - 1."""
    k = np.arange(start, start + B, dtype=float)
    return (np.broadcast_to(k[:, None, None], (B, N, O)), np.broadcast_to(k[:, None, None], (B, N, A)),
            np.broadcast_to(k[:, None], (B, N)), np.broadcast_to(k[:, None, None] + 0.5, (B, N, O)),
            np.zeros((B, N)))


def test_ring_order_and_wrap_around():
    buf = ReplayBuffer(5, N, O, A, np.float64)
    buf.add(*batch(0, 3))
    assert len(buf) == 3 and buf.ptr == 3
    buf.add(*batch(3, 4))     # 3, 4 fill the end; 5, 6 overwrite slots 0, 1
    assert len(buf) == 5 and buf.ptr == 2
    np.testing.assert_array_equal(buf.rew[:, 0], [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.next_obs[:, 0, 0], [5.5, 6.5, 2.5, 3.5, 4.5])


def test_every_stored_index_drawn_and_none_beyond():
    buf = ReplayBuffer(100, N, O, A, np.float64)
    buf.add(*batch(0, 7))
    b = buf.sample(5000, np.random.default_rng(0))
    assert set(np.unique(b.rew[:, 0])) == set(range(7))
    np.testing.assert_array_equal(b.obs[:, 1, 0], b.rew[:, 1])   # fields of one draw belong together


def test_same_seed_same_draws():
    buf = ReplayBuffer(50, N, O, A)
    buf.add(*batch(0, 50))
    a = buf.sample(32, np.random.default_rng(7))
    b = buf.sample(32, np.random.default_rng(7))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_bad_input():
    buf = ReplayBuffer(10, N, O, A)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4, np.random.default_rng(0))
    o, a, r, o2, d = batch(0, 2)
    with pytest.raises(ValueError, match=r"act must have shape \(B, 3, 2\)"):
        buf.add(o, a[:, :2], r, o2, d)
    with pytest.raises(ValueError, match="rew has 1 transitions"):
        buf.add(o, a, r[:1], o2, d)
    bad = np.array(r)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="rew contains NaN"):
        buf.add(o, a, bad, o2, d)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, N, O, A)
    with pytest.raises(ValueError, match="cannot add 11"):
        buf.add(*batch(0, 11))
    buf.add(o, a, r, o2, d)
    with pytest.raises(TypeError, match="rng"):
        buf.sample(2, 0)


def test_state_round_trip_before_and_after_the_ring_wraps():
    """state() keeps the filled part only; load_state() into a fresh buffer gives the same rows,
    pointer and draws (what an exact resume needs)."""
    for n_added in (3, 7, 12):
        buf = ReplayBuffer(5, N, O, A, np.float64)
        for start in range(0, n_added, 3):
            buf.add(*batch(start, min(3, n_added - start)))
        st = buf.state()
        assert len(st["rows"]) == min(n_added, 5) and st["ptr"] == n_added % 5
        other = ReplayBuffer(5, N, O, A, np.float64)
        other.load_state(st["rows"], st["ptr"])
        assert len(other) == len(buf) and other.ptr == buf.ptr
        np.testing.assert_array_equal(other.rows[:len(buf)], buf.rows[:len(buf)])
        for x, y in zip(buf.sample(9, np.random.default_rng(1)), other.sample(9, np.random.default_rng(1))):
            np.testing.assert_array_equal(x, y)
        other.add(*batch(100, 2))
        buf.add(*batch(100, 2))
        np.testing.assert_array_equal(other.rows, buf.rows)


def test_load_state_refuses_what_does_not_fit():
    buf = ReplayBuffer(5, N, O, A, np.float64)
    buf.add(*batch(0, 3))
    rows = buf.state()["rows"]
    with pytest.raises(ValueError, match="rows must have shape"):
        ReplayBuffer(5, N, O, A).load_state(rows[:, :-1], 3)
    with pytest.raises(ValueError, match="rows must have shape"):
        ReplayBuffer(2, N, O, A).load_state(rows, 1)
    with pytest.raises(ValueError, match="ptr"):
        ReplayBuffer(5, N, O, A).load_state(rows, 1)
    bad = rows.copy()
    bad[0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        ReplayBuffer(5, N, O, A).load_state(bad, 3)


@pytest.mark.breaks
def test_done_round_trips_through_the_replay():
    """done[k, i] = bit i of k for transition k: every sampled row brings back its own pattern.
    Catches: done never stored, stored for another agent or another transition."""
    N, O, A = 3, 4, 2
    buf = ReplayBuffer(64, N, O, A, np.float32)
    k = np.arange(40)
    bits = ((k[:, None] >> np.arange(N)) & 1).astype(float)      # all 2^N patterns, many times
    buf.add(np.zeros((40, N, O)) + k[:, None, None], np.zeros((40, N, A)),
            np.repeat(k[:, None], N, 1).astype(float), np.zeros((40, N, O)), bits)
    s = buf.sample(500, np.random.default_rng(0))
    idx = s.rew[:, 0].astype(int)
    assert len(np.unique(idx)) == 40
    np.testing.assert_array_equal(s.done, bits[idx])
    np.testing.assert_array_equal(s.obs[:, :, 0], np.repeat(idx[:, None], N, 1))
