"""Limit stage: one place for clipping, the rate limit and the power limit."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.daemon.pipeline.limit import DutyLimits, limit_duties
from rtmd.daemon.pipeline.plan import DutySource

RATED = np.full(4, 500.0)


def test_the_controller_moves_at_most_the_rate_limit_from_the_duties_in_force() -> None:
    lim = DutyLimits(rate_limit=0.2, power_limit_w=2000.0, rated_w=RATED)
    u = limit_duties(np.array([1.0, 0.0, 0.45, -0.3]), DutySource.CONTROLLER, u_prev=np.array([0.5, 0.5, 0.5, 0.1]),
                     umax=np.ones(4), limits=lim)
    np.testing.assert_allclose(u, [0.7, 0.3, 0.45, 0.0])  # +0.2, -0.2, within, floor 0


def test_an_excluded_heater_gets_nothing_whatever_the_source() -> None:
    lim = DutyLimits(rate_limit=1.0, power_limit_w=2000.0, rated_w=RATED)
    umax = np.array([1.0, 0.0, 1.0, 1.0])
    for source in DutySource:
        u = limit_duties(np.full(4, 0.6), source, u_prev=np.full(4, 0.6), umax=umax, limits=lim)
        np.testing.assert_allclose(u, [0.6, 0.0, 0.6, 0.6])


def test_the_operator_and_the_bakeout_are_not_rate_limited_but_clipped_to_0_1() -> None:
    lim = DutyLimits(rate_limit=0.1, power_limit_w=100.0, rated_w=RATED)
    for source in (DutySource.MANUAL, DutySource.BAKEOUT, DutySource.HOLD):
        u = limit_duties(np.array([0.9, 1.4, 0.0, 0.3]), source, u_prev=np.zeros(4), umax=np.ones(4), limits=lim)
        np.testing.assert_allclose(u, [0.9, 1.0, 0.0, 0.3])  # no rate limit, no power scaling


def test_the_controller_is_scaled_down_to_the_power_limit() -> None:
    lim = DutyLimits(rate_limit=1.0, power_limit_w=300.0, rated_w=RATED)
    u = limit_duties(np.array([0.8, 0.4, 0.0, 0.0]), DutySource.CONTROLLER, u_prev=np.zeros(4), umax=np.ones(4),
                     limits=lim)
    assert float(RATED @ u) == pytest.approx(300.0)   # 300 W of the 600 W asked: every duty halved
    np.testing.assert_allclose(u, [0.4, 0.2, 0.0, 0.0])


def test_a_nan_passes_to_the_actuate_stage_that_refuses_it() -> None:
    lim = DutyLimits(rate_limit=0.5, power_limit_w=2000.0, rated_w=RATED)
    u = limit_duties(np.array([np.nan, 0.1, 0.1, 0.1]), DutySource.CONTROLLER, u_prev=np.zeros(4),
                     umax=np.ones(4), limits=lim)
    assert np.isnan(u[0])


def test_limits_refuse_nonsense() -> None:
    with pytest.raises(ValueError, match="rate_limit"):
        DutyLimits(rate_limit=0.0, power_limit_w=1.0, rated_w=RATED)
    with pytest.raises(ValueError, match="power_limit_w"):
        DutyLimits(rate_limit=1.0, power_limit_w=0.0, rated_w=RATED)
