"""``--commissioned``: a ROM commissioned on a robustness plant, cached per plant (issue 16 item 7)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtmd.experiment.commissioned import CommissionBench, commissioned_rom_for
from rtmd.experiment.robustness import RobustnessCase
from rtmd.model.rom import load_rom
from rtmd.mold import reference_mold

pytestmark = pytest.mark.slow

#: The shortest budget the commissioning accepts with a little excitation at this max-c, plant h.
SHORT_BUDGET_H = 3.0
MAX_C = 150.0


def test_a_plant_is_commissioned_once_and_its_rom_loads_with_the_plants_offsets(tmp_path: Path) -> None:
    offsets = (0.4, 0.0, -0.35, 0.0, 0.3, 0.0)
    case = RobustnessCase("offsets", ("offsets=" + ",".join(f"{o:g}" for o in offsets), "ambient=19"))
    bench = CommissionBench(budget_h=SHORT_BUDGET_H, max_c=MAX_C, resolution="coarse", cache_dir=tmp_path)
    path = commissioned_rom_for(case, "S1", bench=bench)
    json_file = path.with_suffix(".json")
    stamp = json_file.stat().st_mtime_ns
    assert commissioned_rom_for(case, "S2", bench=bench) == path  # one commissioning serves both scenarios
    assert json_file.stat().st_mtime_ns == stamp
    mold = reference_mold()
    rom = load_rom(path, mold=mold)
    found = rom.extra["sensor_offsets_c"]
    for ch, want in zip(mold.sensor_ids, offsets, strict=True):
        assert abs(found[ch] - want) < 0.1, (ch, found[ch], want)
    assert abs(rom.extra["ambient_c"] - 19.0) < 0.5
    other = RobustnessCase("nominal", ())
    assert commissioned_rom_for.__module__ and not np.isnan(rom.Ts_s)
    assert str(path).startswith(str(tmp_path)) and path.parent != (tmp_path / "x")
    assert other.overrides.label() != case.overrides.label()
