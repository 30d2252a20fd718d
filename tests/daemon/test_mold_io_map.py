"""A mold must match the station's I/O map (20 heater outputs, 14 thermocouple channels): refused at start
and at check-config, with the numbers."""
from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import pytest

from rtmd.cli import EXIT_USER_ERROR, main
from rtmd.daemon.config import parse_config
from rtmd.daemon.service import Daemon, build_components, check_mold_fits_io_map
from rtmd.mold import load_mold


def _mold_with_heaters(tmp_path: Path, keep: int) -> Path:
    """The reference mold with only its first ``keep`` heaters (a mold of another size)."""
    text = resources.files("rtmd.data").joinpath("reference_mold.toml").read_text()
    starts = [m.start() for m in re.finditer(r"(?m)^\[\[heaters\]\]", text)]
    end_last = text.find("\n[", starts[-1] + 1) + 1
    path = tmp_path / "small.toml"
    path.write_text(text[:starts[keep]] + text[end_last:])
    return path


def test_the_reference_mold_fits_and_a_smaller_one_is_refused_with_the_numbers(tmp_path: Path) -> None:
    check_mold_fits_io_map(load_mold())
    small = load_mold(_mold_with_heaters(tmp_path, 16))
    assert (small.n_heaters, small.n_sensors) == (16, 14)
    with pytest.raises(ValueError, match=r"has 16 heaters and 14 thermocouple channels; the station's I/O map "
                                         r"has 20 heater outputs and 14 thermocouple channels"):
        check_mold_fits_io_map(small)


def test_refused_at_start(tmp_path: Path) -> None:
    cfg = parse_config({"mold": {"path": str(_mold_with_heaters(tmp_path, 16))},
                        "service": {"state_directory": str(tmp_path)}}, base=tmp_path)
    with pytest.raises(ValueError, match=r"^mold\.path: .*16 heaters"):
        build_components(cfg)
    with pytest.raises(ValueError, match=r"^mold\.path: .*16 heaters"):
        Daemon(cfg)  # what rtmd run builds


def test_refused_at_check_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mold = _mold_with_heaters(tmp_path, 16)
    cfg = tmp_path / "rtmd.toml"
    cfg.write_text(f'[mold]\npath = "{mold}"\n')
    code = main(["check-config", str(cfg)])
    err = capsys.readouterr().err
    assert code == EXIT_USER_ERROR and "16 heaters and 14 thermocouple channels" in err and "20 heater outputs" in err
