"""``--commissioned``: a ROM commissioned on a robustness plant, cached per plant (issue 16 item 7)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtmd.experiment.commissioned import CommissionBench, _folder, commissioned_rom_for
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
    # The plant's offsets name T1..T6; the fitted T7..T14 carry none (the rest are 0).
    plant_offsets = offsets + (0.0,) * (len(mold.sensor_ids) - len(offsets))
    for ch, want in zip(mold.sensor_ids, plant_offsets, strict=True):
        assert abs(found.get(ch, 0.0) - want) < 0.1, (ch, found.get(ch), want)
    assert abs(rom.extra["ambient_c"] - 19.0) < 0.5
    assert np.isfinite(rom.Ts_s) and rom.Ts_s > 0
    # the closed-loop runs of this plant see its cavity surface too: the ROM's own map lies beside it
    from rtmd.model.field import field_map_for

    fmap = field_map_for(rom, path)
    assert fmap is not None and fmap.extra["derived_from"]["rom_sha256"] != fmap.rom_sha256
    assert path.is_relative_to(tmp_path)
    # Another plant is another cache entry: it would be commissioned, never served this one's ROM.
    other = RobustnessCase("nominal", ())
    assert _folder(other, bench) != path.parent
