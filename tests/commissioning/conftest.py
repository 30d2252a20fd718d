"""A simulated station over a (perturbed) plant, driven in lock step, for the commissioning tests.

Fast timing for tests: 1 s input refresh (the contract's is 100 ms; nothing here depends on it),
the plant integrated every ten 2 s PWM cycles, supervision every 10 s.
"""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.commissioning.runner import CommissionSettings, ExplicitClock
from rtmd.daemon.config import safety_settings_for
from rtmd.drivers.codec import encode_temperatures
from rtmd.drivers.sim import SimStation, StationModel, StationTiming
from rtmd.model.rom import reference_rom
from rtmd.mold import reference_mold
from rtmd.plant.thermal import PlantSettings, ThermalPlant
from rtmd.safety.settings import SafetySettings

SUPERVISION_S = 10.0
REFRESH_S = 1.0
CYCLES_PER_STEP = 10
WATCHDOG_S = 60.0


class SwappedWiringModel(StationModel):
    """A station whose thermocouple inputs ``a`` and ``b`` (0-based) are wired to each other's sensor."""

    def __init__(self, plant: ThermalPlant, *, swap: tuple[int, int], **kw) -> None:
        self.swap = swap
        super().__init__(plant, **kw)

    def _temperature_counts(self):
        counts = super()._temperature_counts()
        a, b = self.swap
        counts[[a, b]] = counts[[b, a]]
        return counts


class SwappedOutputsModel(StationModel):
    """A station whose heater outputs ``a`` and ``b`` (0-based) are wired to each other's heater.

    The load currents are measured at the outputs (they stay where they are: both heaters have
    the same rating here); the plant gets the duties on the heaters they are wired to.
    """

    def __init__(self, plant: ThermalPlant, *, swap_outputs: tuple[int, int], **kw) -> None:
        a, b = swap_outputs
        perm = np.arange(plant.n_heaters)
        perm[[a, b]] = [b, a]
        step = plant.step
        plant.step = lambda u, dt: step(np.asarray(u)[perm], dt)  # type: ignore[method-assign]
        super().__init__(plant, **kw)


@pytest.fixture(scope="session")
def prior():
    return reference_rom()


@pytest.fixture(scope="session")
def mold():
    return reference_mold()


def make_station(settings: PlantSettings, *, swap: tuple[int, int] | None = None,
                 swap_outputs: tuple[int, int] | None = None, cycles_per_step: int = CYCLES_PER_STEP,
                 refresh_s: float = REFRESH_S):
    """(station, model, clock) over a plant of ``settings``."""
    plant = ThermalPlant(None, settings)
    timing = StationTiming(refresh_s=refresh_s, heartbeat_period_s=max(1.0, refresh_s))
    kw = dict(timing=timing, plant_cycles_per_step=cycles_per_step)
    if swap:
        model = SwappedWiringModel(plant, swap=swap, **kw)
    elif swap_outputs:
        model = SwappedOutputsModel(plant, swap_outputs=swap_outputs, **kw)
    else:
        model = StationModel(plant, **kw)
    return SimStation(model, watchdog_timeout_s=WATCHDOG_S), model, ExplicitClock(model)


def run_settings(budget_h: float, *, max_c: float = 185.0, supervision_s: float = SUPERVISION_S,
                 **kw) -> tuple[CommissionSettings, SafetySettings]:
    safety = safety_settings_for(SafetySettings(), supervision_s)
    return CommissionSettings(budget_s=budget_h * 3600.0, max_c=max_c, supervision_s=supervision_s,
                              current_window_s=safety.current_window_s, **kw), safety


class TruthWatch:
    """Tick listener: the hottest true temperature at any thermocouple and the duties/enable seen."""

    def __init__(self, model: StationModel) -> None:
        self.hottest_true_c = -np.inf
        model.tick_listeners.append(self)

    def __call__(self, model: StationModel) -> None:
        self.hottest_true_c = max(self.hottest_true_c, float(np.max(model.true_temperatures())))


def station_off(model: StationModel) -> bool:
    """Read back from the station model itself: enable off, every duty register 0, no current."""
    return (not model.enabled and not model.contactor_closed and not np.any(model.duty_counts)
            and not np.any(model.current_counts))


__all__ = ["make_station", "run_settings", "TruthWatch", "station_off", "encode_temperatures"]
