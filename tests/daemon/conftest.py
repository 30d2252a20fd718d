"""Fixtures of the daemon tests: a config in a temporary state directory, and loops over a sim station."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from rtmd.daemon.config import DaemonConfig, parse_config
from rtmd.daemon.service import Components, ControlLoop, ExplicitClockDriver, build_components
from rtmd.drivers.sim import SimStation, build_station_model
from rtmd.recipe import Recipe

#: Supervision period of the explicit-clock tests, plant s (coarser than the 1 s default for speed).
TEST_SUPERVISION_S = 5.0
#: Duty rate limit of the tests, per cycle.
TEST_RATE_LIMIT = 0.3
#: PWM cycles per plant step of the test station (speed; the mean duty is exact).
TEST_PLANT_CYCLES = 10


# Short recipe: 23 -> 35 C at 2 C/min (360 s), hold 1000 s; indicators over the hold.
SHORT_TOML = """
name = "short"
[indicators]
fitted_sensors = ["T1", "T2", "T3", "T4", "T5", "T6"]
from_segment = "hold"
[[segments]]
kind = "ramp"
name = "ramp"
target_c = 35.0
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold"
duration_s = 1000.0
[[segments]]
kind = "end"
action = "heaters_off"
"""
#: The short recipe (hold 35 C) most loop tests run.
SHORT = Recipe.from_toml(SHORT_TOML, source="short")


def make_config(state: Path, **sections: Any) -> DaemonConfig:
    """A config with outputs in ``state`` and the test supervision/rate settings, plus ``sections``."""
    data: dict[str, Any] = {
        "service": {"state_directory": str(state), "supervision_period_s": TEST_SUPERVISION_S},
        "station": {"watchdog_timeout_s": 30.0},
        "controller": {"duty_rate_limit": TEST_RATE_LIMIT},
        "metrics": {"enabled": False},
    }
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return parse_config(data, base=state)


@pytest.fixture(scope="session")
def components() -> Components:
    """Mold, reference ROM and controller factories of the default config (built once)."""
    return build_components(DaemonConfig())


def warm_model(model: Any) -> Any:
    """Advance a fresh station model by one plant step (heaters off) so its plant factorizes now.

    The first plant step of a fresh model factorizes its conduction matrix (about 0.5 s of wall
    time, in the event loop when a ModelClock drives it); at a high time scale that stall would
    look like frozen readings and a stopped heartbeat to the supervision.
    """
    model.advance(model.plant_cycles_per_step * model.timing.pwm_cycle_s)
    model.reset_watchdog()  # its power-on watchdog (10 s, not kicked while warming) tripped meanwhile
    return model


def make_loop(cfg: DaemonConfig, components: Components, scenario: str = "S1",
              model: Any = None) -> tuple[ControlLoop, ExplicitClockDriver, Any]:
    """A ControlLoop over an in-process SimStation driven by an explicit clock."""
    model = model or build_station_model(scenario, resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES)
    loop = ControlLoop(cfg, SimStation(model, watchdog_timeout_s=cfg.station.watchdog_timeout_s), components)
    return loop, ExplicitClockDriver(loop, model), model


async def running_loop(cfg: DaemonConfig, components: Components, *, run_s: float = 400.0,
                       model: Any = None) -> tuple[ControlLoop, ExplicitClockDriver, Any]:
    """:func:`make_loop`, started, with the short recipe started and run for ``run_s`` plant s."""
    loop, drv, model = make_loop(cfg, components, model=model)
    await drv.start()
    loop.start_recipe(SHORT, drv.t_s)
    await drv.run_until(drv.t_s + run_s)
    return loop, drv, model


def timed_daemon_bench(tmp_path: Path, *, watchdog_s: float, time_scale: float,
                       **sections: Any) -> tuple[DaemonConfig, Any, SimStation]:
    """A config that autostarts the short recipe, and a warm sim station running at ``time_scale``.

    For tests of the whole :class:`~rtmd.daemon.service.Daemon` on its own clock: returns the
    config (state in ``tmp_path``; ``sections`` merged in), the station model (to look at what the
    heaters did) and the :class:`SimStation` over it (watchdog ``watchdog_s`` plant s).
    """
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "short.toml").write_text(SHORT_TOML)
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": watchdog_s},
                      service={"autostart_recipe": "short"}, recipes={"directory": str(recipes)}, **sections)
    model = warm_model(build_station_model("S1", resolution="test", plant_cycles_per_step=TEST_PLANT_CYCLES))
    return cfg, model, SimStation(model, watchdog_timeout_s=watchdog_s, time_scale=time_scale)
