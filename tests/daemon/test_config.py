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
    data = {"station": {"backend": "modbus", "options": {"port": 5020}}}
    parse_config(data, env={"RTMD_STATION__OPTIONS__HOST": "h"})
    assert data == {"station": {"backend": "modbus", "options": {"port": 5020}}}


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


def test_a_second_rate_limit_in_the_controller_settings_is_refused_pointing_at_the_one() -> None:
    with pytest.raises(ConfigError, match=r"controller\.settings: rate_limit is not a controller setting any more: "
                                          r"the rate limit is set once, as controller\.duty_rate_limit"):
        parse_config({"controller": {"settings": {"rate_limit": 0.2}}})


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


def test_run_refuses_an_unfitted_control_channel_before_touching_the_station() -> None:
    # `rtmd run` builds a Daemon from the loaded config: the same check as check-config refuses it
    from rtmd.daemon.service import Daemon

    cfg = parse_config({"safety": {"unfitted_channels": ["T1"]}, "metrics": {"enabled": False}})
    with pytest.raises(ValueError, match=r"safety\.unfitted_channels: T1 is a control channel"):
        Daemon(cfg)


# ---------------------------------------------------------------- issue 14 item 9: gaps in the check
def test_a_mistyped_backend_option_is_named_with_the_backend_and_the_known_options(tmp_path: Path) -> None:
    path = tmp_path / "rtmd.toml"
    path.write_text('[station]\nbackend = "modbus"\n[station.options]\nhots = "10.0.0.5"\nport = "502"\n')
    with pytest.raises(ConfigError) as err:
        load_config(path, env={})
    lines = str(err.value).splitlines()
    assert lines[0] == f"invalid configuration {path}:"
    assert any(line.startswith("  station.options.hots: unknown option for backend modbus; known: host, port, "
                               "serial_port, ") for line in lines)
    assert "  station.options.port: Input should be a valid integer" in lines


def test_backend_options_are_checked_even_when_none_are_given() -> None:
    with pytest.raises(ConfigError, match=r"station\.options: the modbus backend needs exactly one of host"):
        parse_config({"station": {"backend": "modbus"}})
    with pytest.raises(ConfigError, match=r"station\.options\.port: unknown option for backend sim"):
        parse_config({"station": {"options": {"port": 5020}}})


def test_options_the_daemon_sets_itself_are_refused_with_the_key_that_sets_them() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"station": {"options": {"watchdog_timeout_s": 100.0, "time_scale": 2.0}}})
    text = str(err.value)
    assert "station.options.watchdog_timeout_s: set by station.watchdog_timeout_s" in text
    assert "station.options.time_scale: set by service.time_scale or --time-scale" in text


@pytest.mark.parametrize("weight", ["q_weight", "r_weight", "split_weight", "q_virtual_weight"])
def test_a_non_finite_weight_is_refused_naming_the_key(tmp_path: Path, weight: str) -> None:
    for value in ("inf", "-inf", "nan"):
        path = tmp_path / "rtmd.toml"
        path.write_text(f"[controller.settings]\n{weight} = {value}\n")
        with pytest.raises(ConfigError, match=rf"controller\.settings\.{weight}: Input should be a finite number"):
            load_config(path, env={})


def test_every_controller_settings_error_is_named_not_only_the_first() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"controller": {"settings": {"horizon": 0, "horizn": 6}}})
    text = str(err.value)
    assert "controller.settings.horizon: Input should be greater" in text
    assert "controller.settings.horizn: unknown key" in text


@pytest.mark.parametrize("address", ["", "every interface", "999.1.1.1", "http://0.0.0.0"])
def test_metrics_address_must_be_an_ip_address_or_a_host_name(address: str) -> None:
    with pytest.raises(ConfigError, match=r"metrics\.address: .* IP address"):
        parse_config({"metrics": {"address": address}})


@pytest.mark.parametrize("address", ["127.0.0.1", "::1", "0.0.0.0", "localhost", "metrics.plant.example"])
def test_metrics_address_accepts_addresses_and_host_names(address: str) -> None:
    assert parse_config({"metrics": {"address": address}}).metrics.address == address


def test_non_finite_numbers_are_refused_in_every_section() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"service": {"time_scale": float("inf")}, "records": {"sample_period_s": float("nan")}})
    text = str(err.value)
    assert "service.time_scale: Input should be a finite number" in text
    assert "records.sample_period_s: Input should be a finite number" in text


def test_the_backend_and_the_controller_are_those_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    """The choices come from the registries (issue 15): a backend added with register_backend is
    accepted from a config file, an unknown one or an unknown controller is refused naming the known ones."""
    from rtmd.control.base import CONTROLLER_NAMES
    from rtmd.drivers import station

    with pytest.raises(ConfigError, match=r"station.backend: unknown station backend 'bench'; expected one of "
                                          r"can, modbus, sim"):
        parse_config({"station": {"backend": "bench"}})
    monkeypatch.setitem(station.BACKENDS, "bench", "rtmd.drivers.sim:SimStation")
    cfg = parse_config({"station": {"backend": "bench", "options": {"scenario": "S1"}}})
    assert cfg.station.backend == "bench" and cfg.station.options == {"scenario": "S1"}
    for name in CONTROLLER_NAMES:
        assert parse_config({"controller": {"variant": name}}).controller.variant == name
    with pytest.raises(ConfigError, match=r"controller.variant: unknown controller 'mpc'; expected one of "
                                          + ", ".join(CONTROLLER_NAMES)):
        parse_config({"controller": {"variant": "mpc"}})
