"""The supervisor's history ring (contiguous views) and its small-array median, against the plain forms."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.safety.interlocks import _median, _Ring, _since

#: Ring capacity of these tests (rows) and the rows pushed (more than twice round).
CAPACITY, PUSHED = 7, 23


@pytest.mark.parametrize("n", [1, 2, 3, 6, 14, 775, 776])
def test_median_is_numpys_to_the_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(50):
        a = rng.normal(100.0, 30.0, n)
        assert _median(a) == float(np.median(a))
    assert _median(np.full(n, 0.1)) == float(np.median(np.full(n, 0.1)))


def _filled(pushed: int) -> tuple[_Ring, list[tuple[float, np.ndarray]]]:
    ring = _Ring(CAPACITY, {"temp": 3, "on": 1})
    rows = []
    for k in range(pushed):
        temp = np.array([k, 10.0 * k, -k], dtype=float)
        ring.push(float(k), temp=temp, on=[k % 2])
        rows.append((float(k), temp))
    return ring, rows


@pytest.mark.parametrize("pushed", [0, 1, CAPACITY - 1, CAPACITY, CAPACITY + 1, PUSHED])
def test_ordered_rows_are_the_last_ones_pushed_oldest_first(pushed: int) -> None:
    ring, rows = _filled(pushed)
    view = ring.ordered()
    kept = rows[-CAPACITY:] if pushed else []
    assert view.t.tolist() == [t for t, _ in kept]
    np.testing.assert_array_equal(view["temp"], np.array([r for _, r in kept]).reshape(-1, 3))
    assert view["on"][:, 0].tolist() == [int(t) % 2 for t, _ in kept]


def test_since_keeps_the_rows_from_t0_and_a_view_cannot_change_the_history() -> None:
    ring, rows = _filled(PUSHED)
    t0 = rows[-3][0]
    got = _since(ring.ordered(), t0)
    assert got is not None
    t, view = got
    assert t.tolist() == [r[0] for r in rows[-3:]]
    np.testing.assert_array_equal(view["temp"], np.array([r for _, r in rows[-3:]]))
    assert _since(ring.ordered(), rows[-CAPACITY][0] - 1.0) is None   # does not reach back that far
    with pytest.raises(ValueError, match="read-only"):
        view["temp"][0, 0] = 1e9


def test_the_checkpoint_holds_the_ring_itself_and_restores_it() -> None:
    ring, rows = _filled(PUSHED)
    state = ring.get_state()
    assert state["t"].shape == (CAPACITY,) and state["cols"]["temp"].shape == (CAPACITY, 3)
    for t, temp in rows[-CAPACITY:]:   # row k sits at slot k mod capacity (the one-copy layout)
        slot = int(t) % CAPACITY
        assert state["t"][slot] == t
        np.testing.assert_array_equal(state["cols"]["temp"][slot], temp)
    back = _Ring(CAPACITY, {"temp": 3, "on": 1})
    back.set_state(state)
    np.testing.assert_array_equal(back.ordered()["temp"], ring.ordered()["temp"])
    back.push(99.0, temp=[1.0, 2.0, 3.0], on=[1])
    ring.push(99.0, temp=[1.0, 2.0, 3.0], on=[1])
    np.testing.assert_array_equal(back.ordered()["temp"], ring.ordered()["temp"])
    with pytest.raises(ValueError, match="another size or layout"):
        _Ring(CAPACITY + 1, {"temp": 3, "on": 1}).set_state(state)
