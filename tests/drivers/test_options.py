"""Backend options: each backend's OPTIONS model mirrors its keyword arguments and names every bad key."""
from __future__ import annotations

import inspect

import pytest
from pydantic import ValidationError

from rtmd.drivers.station import BACKENDS, backend_class, backend_options_model, check_host, validate_backend_options

#: Keyword arguments only code can give (a clock, an open bus, a station model): never options.
CODE_ONLY = {"clock", "bus", "model"}
#: Keyword arguments the daemon sets itself from its own keys: never options either.
DAEMON_SET = {"watchdog_timeout_s", "time_scale"}


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_options_model_has_the_backends_keyword_arguments_and_their_defaults(backend: str) -> None:
    params = {n: p for n, p in inspect.signature(backend_class(backend).__init__).parameters.items()
              if p.kind is inspect.Parameter.KEYWORD_ONLY and n not in CODE_ONLY | DAEMON_SET}
    fields = backend_options_model(backend).model_fields
    # a keyword argument added to the backend must be added to its OPTIONS (or to CODE_ONLY / DAEMON_SET)
    assert set(fields) == set(params)
    for name, field in fields.items():
        assert field.default == params[name].default, name


def _errors(backend: str, options: dict) -> list[tuple[str, str]]:
    with pytest.raises(ValidationError) as err:
        validate_backend_options(backend, options)
    return [(".".join(str(p) for p in e["loc"]), e["msg"]) for e in err.value.errors()]


def test_an_unknown_option_names_the_key_the_backend_and_the_known_options() -> None:
    assert _errors("modbus", {"hots": "10.0.0.5", "port": 5020}) == [
        ("hots", "unknown option for backend modbus; known: host, port, serial_port, baudrate, bytesize, "
                 "parity, stopbits, device_id, timeout_s, retries, connect_attempts, backoff_initial_s, "
                 "backoff_max_s, stale_after_s, pipeline_reads")]
    assert _errors("modbus", {"port": 5020}) == [
        ("", "Value error, the modbus backend needs exactly one of host (Modbus TCP) or serial_port (RTU)")]
    (key, msg), = _errors("sim", {"scenraio": "S2"})
    assert key == "scenraio" and msg.startswith("unknown option for backend sim; known: scenario, resolution")


def test_mistyped_or_out_of_range_options_are_named() -> None:
    errs = dict(_errors("modbus", {"host": "127.0.0.1", "port": "502", "device_id": 300, "timeout_s": float("inf")}))
    assert set(errs) == {"port", "device_id", "timeout_s"}
    assert "valid integer" in errs["port"] and "247" in errs["device_id"] and "finite" in errs["timeout_s"]
    assert "not a python-can interface" in dict(_errors("can", {"interface": "socketcna"}))["interface"]
    assert "unknown scenario 'S3'" in dict(_errors("sim", {"scenario": "S3"}))["scenario"]


def test_valid_options_pass_unchanged_and_reserved_keys_say_who_sets_them() -> None:
    given = {"host": "plc-1.example", "port": 1502, "timeout_s": 1}
    assert validate_backend_options("modbus", given) == given
    assert validate_backend_options("can", {"interface": "virtual", "channel": "x"}) == {"interface": "virtual",
                                                                                           "channel": "x"}
    with pytest.raises(ValidationError, match="set by station.watchdog_timeout_s"):
        validate_backend_options("sim", {"watchdog_timeout_s": 5.0},
                                 reserved={"watchdog_timeout_s": "set by station.watchdog_timeout_s"})


@pytest.mark.parametrize("host", ["127.0.0.1", "0.0.0.0", "::1", "::", "localhost", "plc-1.plant.example",
                                  "example.com."])
def test_ip_addresses_and_host_names_are_hosts(host: str) -> None:
    assert check_host(host) == host


@pytest.mark.parametrize("host", ["", "bad host", "-plc", "plc-", "a..b", "999.1.1.1", "10.0.0", "x" * 64,
                                  "http://plc", "plc:502"])
def test_anything_else_is_refused_saying_why(host: str) -> None:
    with pytest.raises(ValueError, match="IP address"):
        check_host(host)
