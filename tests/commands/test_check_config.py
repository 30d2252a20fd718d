"""`rtmd check-config FILE`: what it refuses, with the key (and the file or channel) named; exit 2."""
from __future__ import annotations

from pathlib import Path

import pytest

from rtmd.cli import EXIT_USER_ERROR, main

EXAMPLE = Path(__file__).resolve().parents[2] / "rtmd" / "data" / "config" / "example.toml"


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rtmd.toml"
    path.write_text(text)
    return path


def _check(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["check-config", str(path)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_the_example_config_passes(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _check(EXAMPLE, capsys)
    assert code == 0 and f"{EXAMPLE}: ok" in out and err == ""


def test_an_unfitted_control_channel_is_refused_naming_the_key_and_the_channel(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _config(tmp_path, '[safety]\nunfitted_channels = ["T1", "T9"]\n')
    code, out, err = _check(path, capsys)
    assert code == EXIT_USER_ERROR and out == ""
    assert "safety.unfitted_channels: T1 is a control channel" in err


def test_more_healthy_control_sensors_than_the_mold_has_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _check(_config(tmp_path, "[safety]\nmin_healthy_control = 9\n"), capsys)
    assert code == EXIT_USER_ERROR
    assert "safety.min_healthy_control: 9 exceeds the 6 control sensors" in err


def test_a_typo_in_the_backend_options_is_refused_by_check_config(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _config(tmp_path, '[station]\nbackend = "modbus"\n[station.options]\nhots = "127.0.0.1"\n')
    code, out, err = _check(path, capsys)
    assert code == EXIT_USER_ERROR and out == ""
    assert f"invalid configuration {path}:" in err
    assert "station.options.hots: unknown option for backend modbus; known: host, port, " in err
