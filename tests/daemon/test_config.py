"""Configuration: TOML + environment overrides; bad keys named with their path and reason."""
from __future__ import annotations

from pathlib import Path

import pytest

from rtmd.daemon.config import ConfigError, DaemonConfig, load_config, parse_config

EXAMPLE = Path(__file__).resolve().parents[2] / "rtmd" / "data" / "config" / "example.toml"


def test_defaults_are_the_paper_settings() -> None:
    cfg = DaemonConfig()
    assert cfg.model.Ts_s == 200.0
    assert cfg.metrics.address == "127.0.0.1"
    assert cfg.operator.mode == 0o660


def test_example_config_is_valid() -> None:
    cfg = load_config(EXAMPLE, env={})
    assert cfg.station.backend == "sim"
    # relative paths resolve against the config file's folder
    assert cfg.records.path == Path("rtmd-records.sqlite")  # relative to the state directory (cwd)


def test_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match=r"metrics\.prot: unknown key"):
        parse_config({"metrics": {"prot": 9000}})


def test_out_of_range_value_is_named_with_reason() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"metrics": {"port": 70000}, "safety": {"overtemp_limit_c": -5}})
    text = str(err.value)
    assert "metrics.port: Input should be less than or equal to 65535" in text
    assert "safety.overtemp_limit_c: Input should be greater than or equal to 50" in text


def test_cross_check_watchdog_against_supervision() -> None:
    with pytest.raises(ConfigError, match="station.watchdog_timeout_s"):
        parse_config({"station": {"watchdog_timeout_s": 1.5}, "service": {"supervision_period_s": 1.0}})


def test_env_overrides_parse_toml_values_and_strings() -> None:
    env = {"RTMD_METRICS__PORT": "9999", "RTMD_METRICS__ENABLED": "false", "RTMD_STATION__BACKEND": "modbus",
           "RTMD_STATION__OPTIONS__HOST": "10.0.0.5", "OTHER": "x"}
    cfg = parse_config({"station": {"options": {"port": 5020}}}, env=env)
    assert cfg.metrics.port == 9999 and cfg.metrics.enabled is False
    assert cfg.station.backend == "modbus"
    assert cfg.station.options == {"port": 5020, "host": "10.0.0.5"}


def test_env_override_of_unknown_key_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"service\.speed: unknown key"):
        parse_config({}, env={"RTMD_SERVICE__SPEED": "3"})


def test_parse_does_not_mutate_the_input() -> None:
    data = {"station": {"options": {"port": 5020}}}
    parse_config(data, env={"RTMD_STATION__OPTIONS__HOST": "h"})
    assert data == {"station": {"options": {"port": 5020}}}


def test_toml_syntax_error_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[metrics\nport = 1")
    with pytest.raises(ConfigError, match="TOML syntax"):
        load_config(bad, env={})
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "none.toml", env={})


def test_controller_settings_validated_with_their_path() -> None:
    with pytest.raises(ConfigError, match=r"controller.settings.horizon: Input should be greater"):
        parse_config({"controller": {"settings": {"horizon": 0}}})
    with pytest.raises(ConfigError, match=r"controller.settings.horizn: unknown key"):
        parse_config({"controller": {"settings": {"horizn": 6}}})


def test_duty_rate_limit_becomes_the_controller_rate_limit() -> None:
    cfg = parse_config({"controller": {"duty_rate_limit": 0.2}})
    assert cfg.controller.controller_settings().rate_limit == 0.2


def test_output_paths_resolve_against_the_state_directory(tmp_path: Path) -> None:
    cfg = parse_config({"service": {"state_directory": str(tmp_path)}, "mold": {"path": "m.toml"}},
                       base=Path("/etc/rtmd"))
    assert cfg.records.path == tmp_path / "rtmd-records.sqlite"
    assert cfg.operator.socket_path == tmp_path / "rtmd.sock"
    assert cfg.mold.path == Path("/etc/rtmd/m.toml")


def test_the_run_time_scale_reaches_the_safety_layer_unless_the_file_sets_it() -> None:
    """A bench at S = 100 allows 100x the wall-time latency in plant seconds (heater-current check)."""
    from rtmd.daemon.config import safety_settings_for
    from rtmd.safety.settings import SafetySettings

    derived = safety_settings_for(SafetySettings(), 5.0, time_scale=100.0)
    assert derived.time_scale == 100.0 and derived.tick_s == 5.0
    assert safety_settings_for(SafetySettings(), 5.0).time_scale == 1.0
    explicit = safety_settings_for(SafetySettings(time_scale=20.0), 5.0, time_scale=100.0)
    assert explicit.time_scale == 20.0
    # the wall-time allowance in plant seconds grows with the time scale
    assert derived.current_window_s > safety_settings_for(SafetySettings(), 5.0).current_window_s
