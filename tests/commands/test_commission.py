"""``rtmd commission``: bad input is refused with the reason, before the mold is touched."""
from __future__ import annotations

import pytest

from rtmd.cli import main

CONFIG = """
[station]
backend = "sim"
watchdog_timeout_s = 300
[station.options]
scenario = "S1"
resolution = "coarse"
[service]
supervision_period_s = 10.0
[metrics]
enabled = false
"""


@pytest.fixture
def cfg(tmp_path):
    p = tmp_path / "cfg.toml"
    p.write_text(CONFIG)
    return p


@pytest.mark.parametrize("extra, message", [
    (["--budget-h", "1"], "the check takes"),
    (["--budget-h", "0"], "--budget-h must be > 0"),
    (["--max-c", "230"], "overtemp_limit_c = 220"),
    (["--resume"], "no progress.json"),
    (["--time-scale", "1000"], "largest usable time scale"),
])
def test_refused_with_the_reason(cfg, tmp_path, capsys, extra, message):
    rc = main(["commission", "--config", str(cfg), "--out", str(tmp_path / "out"), *extra])
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "commissioned_rom.json").exists()


def test_bad_config_names_the_key(tmp_path, capsys):
    p = tmp_path / "cfg.toml"
    p.write_text(CONFIG.replace("watchdog_timeout_s = 300", "watchdog_timeout_s = -1"))
    assert main(["commission", "--config", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "station.watchdog_timeout_s" in capsys.readouterr().err
