"""The robustness family (issue 16 item 7): its plants; run_robustness plans, reuses, takes a ROM per plant."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import rtmd.experiment.robustness as rob
from rtmd.experiment.overrides import PlantOverrides
from rtmd.experiment.robustness import (
    FAMILY_CONTROLLERS,
    ROBUSTNESS_FAMILY,
    RobustnessCase,
    run_robustness,
    select_cases,
)
from rtmd.plant.thermal import PlantSettings

OFFSET_LIMIT_C = 0.5


def test_the_family_has_every_kind_of_plant_the_issue_asks(mold) -> None:
    perturbed = [c for c in ROBUSTNESS_FAMILY if not c.overrides.nominal]
    assert len(perturbed) >= 8
    o = [c.overrides for c in perturbed]
    assert {x.steel_conductivity_w_mk for x in o} >= {33.0, 35.5}
    assert {x.ambient_c for x in o} >= {15.0, 30.0}
    assert {round(x.convection_scale, 9) for x in o} >= {0.8, 1.2}
    offsets = [x.sensor_offsets_c for x in o if x.sensor_offsets_c]
    assert offsets and all(max(abs(v) for v in off) <= OFFSET_LIMIT_C for off in offsets)
    control = len(mold.control_indices)
    assert any(sum(v != 0 for v in off[:control]) >= 3 and min(off) < 0 < max(off) for off in offsets)
    kinds = {(mold.heaters[mold.heater_ids.index(h)].kind, round(f, 9)) for x in o for h, f in x.heater_power_factors}
    assert kinds == {("belt", 0.9), ("cartridge", 0.9)}
    combined = [c for c in perturbed if len(c.items) >= 3]
    assert len(combined) >= 3
    for c in ROBUSTNESS_FAMILY:  # every plant builds its settings against the mold
        c.overrides.apply(PlantSettings(), mold)
    assert set(FAMILY_CONTROLLERS) == {"symmetric", "extended", "pid"}


def test_run_robustness_plans_every_run_and_takes_a_rom_per_plant(monkeypatch, tmp_path: Path) -> None:
    calls: list[tuple[str, str, PlantOverrides, Any]] = []
    settings_seen: list[tuple[str, Any]] = []

    class Fake:
        def __init__(self, scenario: str, controller: str, overrides: PlantOverrides, rom: Any) -> None:
            self.scenario, self.controller, self.overrides = scenario, controller, overrides
            self.rom = "nominal" if rom is None else str(rom)
            self.controller_settings: dict[str, Any] = {}
            self.bench = rob.BenchSettings()

    def fake_run(scenario: str, controller: str, *, overrides: PlantOverrides, bench: Any, progress: Any,
                 rom_path: Any, controller_settings: Any = None) -> Fake:
        calls.append((scenario, controller, overrides, rom_path))
        settings_seen.append((controller, controller_settings))
        return Fake(scenario, controller, overrides, rom_path)

    monkeypatch.setattr(rob, "run_closed_loop", fake_run)
    cases = (RobustnessCase("nominal", ()), RobustnessCase("k 33", ("k=33",)))
    rom = tmp_path / "commissioned-k33"
    asked: list[tuple[str, str]] = []

    def rom_for_plant(case: RobustnessCase, scenario: str) -> Path | None:
        asked.append((case.name, scenario))
        return rom if case.name == "k 33" else None

    known = [Fake("S1", "pid", PlantOverrides(), None)]
    out = run_robustness(scenarios=("S1", "S2"), controllers=("symmetric", "pid"), cases=cases,
                         known=known, rom_for_plant=rom_for_plant)  # type: ignore[arg-type]
    assert [(n, r.scenario, r.controller) for n, r in out] == [
        (n, s, c) for n in ("nominal", "k 33") for s in ("S1", "S2") for c in ("symmetric", "pid")]
    assert out[1][1] is known[0]  # nominal S1 pid reused, not run again
    assert len(calls) == 7
    assert asked == [(n, s) for n in ("nominal", "k 33") for s in ("S1", "S2")]
    assert all((rom_path == str(rom)) == (ov.steel_conductivity_w_mk == 33.0) for _, _, ov, rom_path in calls)
    assert all(cs is None for _, cs in settings_seen)
    # MPC settings (the field cost) reach the MPC runs only, and no run is reused under them
    calls.clear()
    settings_seen.clear()
    run_robustness(scenarios=("S1",), controllers=("symmetric", "pid"), cases=cases[:1], known=known,
                   mpc_settings={"field_cost": True})  # type: ignore[arg-type]
    assert settings_seen == [("symmetric", {"field_cost": True}), ]  # the known pid run is reused as it is
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        run_robustness(cases=cases, jobs=0)


def test_select_cases_keeps_the_set_order_and_matches_any_pattern_case_insensitively() -> None:
    picked = select_cases(ROBUSTNESS_FAMILY, ["COMBINED", "offsets T1"])
    names = [c.name for c in picked]
    assert names == [c.name for c in ROBUSTNESS_FAMILY if c.name.startswith(("combined", "offsets T1"))]
    assert len(names) == 4
    assert select_cases(ROBUSTNESS_FAMILY, []) == ROBUSTNESS_FAMILY
    with pytest.raises(ValueError, match="'k = 99' matches no case"):
        select_cases(ROBUSTNESS_FAMILY, ["nominal", "k = 99"])
