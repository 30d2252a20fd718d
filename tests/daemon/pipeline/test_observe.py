"""Observe stage: the observer gets the fitted, usable readings of its channels and every period's duties."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rtmd.daemon.pipeline.observe import observe, observer_readings


class _Recorder:
    def __init__(self) -> None:
        self.propagated: list[np.ndarray] = []
        self.updated: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def propagate(self, u_periods: np.ndarray) -> None:
        self.propagated.append(np.array(u_periods))

    def update(self, z: np.ndarray, u: np.ndarray, valid: np.ndarray) -> Any:
        self.updated.append((np.array(z), np.array(u), np.array(valid)))
        return "estimate"


def test_observer_readings_are_its_measured_fitted_usable_channels() -> None:
    readings = np.array([30.0, 31.0, 32.0, 33.0])
    usable = np.array([True, False, True, True])
    fitted = np.array([True, True, True, False])
    z, ok = observer_readings(readings, usable, fitted, np.array([0, 1, 3]))
    assert list(ok) == [True, False, False]
    assert z[0] == 30.0 and np.isnan(z[1]) and np.isnan(z[2])


def test_missed_periods_are_propagated_with_their_duties_then_one_update() -> None:
    obs = _Recorder()
    u = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])  # two missed periods, then this one
    o = observe(obs, 600.0, np.array([30.0, 31.0]), np.array([True, True]), u_periods=u,  # type: ignore[arg-type]
                fitted=np.array([True, True]), measured=np.array([0, 1]))
    assert o.periods == 3 and o.estimate == "estimate" and o.t_s == 600.0
    np.testing.assert_array_equal(obs.propagated[0], u[:2])
    np.testing.assert_array_equal(obs.updated[0][1], u[2])
    one = _Recorder()
    observe(one, 200.0, np.array([30.0]), np.array([False]), u_periods=u[:1],  # type: ignore[arg-type]
            fitted=np.array([True]), measured=np.array([0]))
    assert one.propagated == [] and list(one.updated[0][2]) == [False] and np.isnan(one.updated[0][0][0])
    with pytest.raises(ValueError, match="u_periods"):
        observe(one, 0.0, np.zeros(1), np.ones(1, bool), u_periods=np.zeros((0, 2)),  # type: ignore[arg-type]
                fitted=np.ones(1, bool), measured=np.array([0]))
