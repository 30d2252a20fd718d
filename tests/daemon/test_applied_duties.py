"""Duties applied over time: the observer's per-period inputs, by hand."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.daemon.applied_duties import AppliedDuties


def test_one_period_is_the_time_weighted_mean() -> None:
    a = AppliedDuties(0.0, [0.5, 0.0])
    a.set(50.0, [1.0, 0.2])     # manual write at 50 s
    a.set(150.0, [0.0, 0.0])    # trip at 150 s
    # over [0, 200]: 0.5 for 50 s, 1.0 for 100 s, 0 for 50 s -> 0.625; second: 0.2 for 100 s -> 0.1
    np.testing.assert_allclose(a.period_means(200.0, 1), [[0.625, 0.1]])


def test_a_downtime_is_split_into_its_periods() -> None:
    # kill at 0 with duties 0.6 held by the station until its watchdog (300 s), then off; 4 periods of 200 s
    a = AppliedDuties(0.0, [0.6])
    a.set(300.0, [0.0])
    np.testing.assert_allclose(a.period_means(800.0, 4)[:, 0], [0.6, 0.3, 0.0, 0.0])


def test_restart_keeps_the_duty_in_force_and_later_changes() -> None:
    a = AppliedDuties(0.0, [0.2])
    a.set(100.0, [0.4])
    a.set(250.0, [0.8])  # came in while the cycle at 200 s computed
    a.restart(200.0)
    assert a.start_s == 200.0
    # [200, 400]: 0.4 for 50 s, 0.8 for 150 s
    np.testing.assert_allclose(a.period_means(400.0, 1), [[0.7]])
    b = AppliedDuties.from_dict(a.to_dict())
    np.testing.assert_allclose(b.period_means(400.0, 2), a.period_means(400.0, 2))


def test_empty_window_and_out_of_order_times() -> None:
    a = AppliedDuties(10.0, [0.3])
    np.testing.assert_allclose(a.period_means(10.0, 2), [[0.3], [0.3]])
    a.set(20.0, [0.5])
    a.set(15.0, [0.9])  # before the last change: taken as at 20 s (replaces it)
    np.testing.assert_allclose(a.period_means(30.0, 1), [[0.6]])  # 0.3 for 10 s, 0.9 for 10 s


def test_bad_input_is_named() -> None:
    a = AppliedDuties(0.0, [0.1, 0.2])
    with pytest.raises(ValueError, match="2 duties expected"):
        a.set(1.0, [0.1])
    with pytest.raises(ValueError, match="n_periods"):
        a.period_means(1.0, 0)
    with pytest.raises(ValueError, match="applied duties"):
        AppliedDuties.from_dict({"start_s": 0.0, "t_s": [0.0, -1.0], "u": [[0.1], [0.2]]})
    with pytest.raises(ValueError, match="applied duties"):
        AppliedDuties.from_dict({"t_s": [0.0]})
