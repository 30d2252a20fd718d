"""``[model] rom``: the daemon runs on either shipped ROM, with the surface map that belongs to it."""
from __future__ import annotations

from pathlib import Path

import pytest

from rtmd.daemon.service import build_components
from rtmd.model.field import rom_digest
from rtmd.model.rom import BUILTIN_ROMS, builtin_rom_path, load_rom
from tests.daemon.conftest import make_config


def test_the_linearised_rom_runs_with_its_own_surface_map_and_field_cost(tmp_path: Path) -> None:
    cfg = make_config(tmp_path, model={"rom": "linearised"},
                      controller={"settings": {"field_cost": True}})
    comps = build_components(cfg)
    assert comps.rom.extra["convection"] == "linearised"
    assert comps.field_map is not None and comps.field_map.rom_sha256 == rom_digest(comps.rom)
    ctl = comps.build_controller()  # its field cost found the map beside the ROM, not the paper ROM's
    assert ctl.settings.field_map_path is not None and "linearised" in ctl.settings.field_map_path
    paper = build_components(make_config(tmp_path / "p", model={"rom": "paper"}))
    assert rom_digest(paper.rom) != rom_digest(comps.rom)
    assert paper.rom.extra.get("convection", "nominal") == "nominal"


def test_every_builtin_loads_and_an_unknown_name_is_refused(tmp_path: Path) -> None:
    for name in BUILTIN_ROMS:
        assert load_rom(builtin_rom_path(name)).Ts_s == 200.0
    with pytest.raises(ValueError, match="unknown built-in ROM"):
        builtin_rom_path("vague")
    with pytest.raises(ValueError, match="model.rom"):
        make_config(tmp_path, model={"rom": "vague"})


def test_the_configured_rom_file_is_rom_path_else_the_named_builtin(tmp_path: Path) -> None:
    # the default is the linearised ROM (docs/rom.md); "paper" is reference_rom, no file
    assert make_config(tmp_path).model.rom_artifact_path() == builtin_rom_path("linearised")
    assert make_config(tmp_path, model={"rom": "paper"}).model.rom_artifact_path() is None
    assert make_config(tmp_path, model={"rom": "linearised"}).model.rom_artifact_path() == \
        builtin_rom_path("linearised")
    own = tmp_path / "commissioned_rom"
    assert make_config(tmp_path, model={"rom": "linearised", "rom_path": str(own)}).model.rom_artifact_path() == own
