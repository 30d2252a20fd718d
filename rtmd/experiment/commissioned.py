"""A ROM commissioned on each plant of the robustness family (issue 16 item 7, ``--commissioned``).

For a :class:`~rtmd.experiment.robustness.RobustnessCase` the plant is built exactly as the
closed-loop run builds it (the same ``--plant`` overrides on the nominal settings), with an
empty cavity and all fourteen thermocouples fitted, as on a mold being commissioned. ``rtmd
commission``'s whole procedure (:func:`rtmd.commissioning.runner.commission`: heater and sensor
check, excitation, grey-box fit, validation) runs on it in process against a simulated station
in lock step, within the commissioning budget (default 12 plant hours) and below its max-c. The
ROM it writes is what the closed-loop runs of that plant (S1 and S2) are given as
``[model] rom_path``; nothing else is told about the plant.

The prior is the ROM a daemon's default configuration runs (``[model] rom``, the linearised one
since the default moved; ``CommissionBench.prior``), as ``rtmd commission`` takes the configured
ROM, and its surface map is handed on to the commissioned ROM.

Commissioning runs once per plant: the artifact is cached under ``cache_dir`` by the plant's
overrides label, the budget, the seed and the prior, and reused by the other scenario and controller.

The station timing is the commissioning bench's (``tests/commissioning/conftest.py``): inputs
refreshed every 1 s, the plant integrated every ten 2 s PWM cycles, supervision every 10 s; the
interlocks and the current checks run as on a mold.
"""
from __future__ import annotations

import asyncio
import hashlib
from dataclasses import dataclass
from pathlib import Path

from rtmd.daemon.config import ShippedRom
from rtmd.experiment.robustness import RobustnessCase

__all__ = ["CommissionBench", "commissioned_rom_for", "CommissionFailed"]

#: Station input refresh of the commissioning bench, s.
BENCH_REFRESH_S = 1.0
#: PWM cycles per plant step of the commissioning bench.
BENCH_CYCLES_PER_STEP = 10
#: Supervision period of the commissioning bench, s.
BENCH_SUPERVISION_S = 10.0
#: Station watchdog of the commissioning bench, s.
BENCH_WATCHDOG_S = 60.0


class CommissionFailed(RuntimeError):
    """Commissioning did not complete on a plant (a wiring fault, a trip, the budget)."""


@dataclass(frozen=True)
class CommissionBench:
    """How the family's plants are commissioned.

    budget_h : plant hours of the whole commissioning (check + excitation).
    max_c : no reading may exceed this, C.
    resolution : plant resolution (the closed-loop runs' own).
    seed : seed of the excitation's per-heater perturbation.
    cache_dir : where the commissioned ROMs are kept (one folder per plant).
    prior : the shipped ROM commissioning starts from (``[model] rom``: "paper" or "linearised";
        None: the daemon's default).
    """

    budget_h: float = 12.0
    max_c: float = 185.0
    resolution: str = "test"
    seed: int = 1
    cache_dir: Path = Path(".rtmd-commissioned")
    prior: ShippedRom | None = None

    def prior_name(self) -> ShippedRom:
        """The shipped ROM the prior is (the daemon's default ``[model] rom`` when ``prior`` is None)."""
        from rtmd.daemon.config import ModelConfig

        return self.prior if self.prior is not None else ModelConfig().rom


def _folder(case: RobustnessCase, bench: CommissionBench) -> Path:
    key = (f"{case.overrides.label()}|{bench.budget_h:g}|{bench.max_c:g}|{bench.resolution}|{bench.seed}"
           f"|prior={bench.prior_name()}")
    return Path(bench.cache_dir) / hashlib.sha256(key.encode()).hexdigest()[:16]


def commissioned_rom_for(case: RobustnessCase, scenario: str, *, bench: CommissionBench | None = None) -> Path:
    """The ROM commissioned on ``case``'s plant (commissioned now, or the cached one); ``scenario`` is
    not used: both scenarios of a plant run with the ROM of its empty-mold commissioning.

    Raises
    ------
    CommissionFailed
        Naming the plant and why commissioning stopped.
    """
    from rtmd.commissioning.pipeline import ROM_NAME
    from rtmd.commissioning.runner import CommissionSettings, ExplicitClock, commission
    from rtmd.daemon.config import ModelConfig, safety_settings_for
    from rtmd.drivers.sim import SimStation, StationModel, StationTiming
    from rtmd.model.rom import load_rom_or_reference
    from rtmd.mold import reference_mold
    from rtmd.plant.thermal import PlantSettings, ThermalPlant
    from rtmd.safety.settings import SafetySettings

    bench = bench or CommissionBench()
    out = _folder(case, bench)
    rom_path = out / ROM_NAME
    if rom_path.with_suffix(".json").is_file() and rom_path.with_suffix(".npz").is_file():
        return rom_path
    out.mkdir(parents=True, exist_ok=True)
    (out / "plant.txt").write_text(f"{case.name}: {case.overrides.label()}\n")
    mold = reference_mold()
    prior_path = ModelConfig(rom=bench.prior_name()).rom_artifact_path()
    prior = load_rom_or_reference(prior_path, mold=mold)
    settings = case.overrides.apply(PlantSettings(resolution=bench.resolution), mold)
    plant = ThermalPlant(mold, settings)
    model = StationModel(plant, timing=StationTiming(refresh_s=BENCH_REFRESH_S),
                         plant_cycles_per_step=BENCH_CYCLES_PER_STEP)
    station = SimStation(model, watchdog_timeout_s=BENCH_WATCHDOG_S)
    safety = safety_settings_for(SafetySettings(), BENCH_SUPERVISION_S)
    cs = CommissionSettings(budget_s=bench.budget_h * 3600.0, max_c=bench.max_c, supervision_s=BENCH_SUPERVISION_S,
                            current_window_s=safety.current_window_s, seed=bench.seed)
    outcome, result = asyncio.run(commission(station=station, mold=mold, prior=prior, safety=safety,
                                             settings=cs, out_dir=out, clock=ExplicitClock(model),
                                             prior_path=prior_path))
    if result is None:
        raise CommissionFailed(f"commissioning on plant {case.name!r} ({case.overrides.label()}) stopped: "
                               f"{outcome.status}: {outcome.reason}")
    return rom_path
