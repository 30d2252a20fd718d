"""`rtmd ctl`: duty parsing and the status text an operator reads."""
from __future__ import annotations

import pytest

from rtmd.commands.ctl import _print_status, parse_duties


def _status(**kw) -> dict:
    s = {"mode": "auto", "alive": True, "t_s": 400.0, "run_id": 1, "cycle": 2, "recipe": "S1",
         "segment": "ramp to 120", "reference_c": 36.3, "readings_c": {"T1": 35.0},
         "duties": {f"U{i}": 1.0 if i in (1, 2) else 0.5 for i in range(1, 21)}, "power_w": 6000.0,
         "alarms": {}}
    s.update(kw)
    return s


def test_status_names_the_saturated_heaters(capsys: pytest.CaptureFixture[str]) -> None:
    _print_status(_status(saturated=0.1, saturated_heaters=["U1", "U2"]))
    out = capsys.readouterr().out
    assert "saturated U1, U2 at full duty (10% of the heaters)" in out


def test_status_without_saturation_says_nothing_of_it(capsys: pytest.CaptureFixture[str]) -> None:
    _print_status(_status(saturated=0.0, saturated_heaters=[]))
    assert "saturated" not in capsys.readouterr().out


def test_parse_duties_forms_and_errors() -> None:
    heaters = [f"U{k}" for k in range(1, 21)]
    assert parse_duties("0.3", heaters) == [0.3] * 20
    d = parse_duties("U1=0.3,u5=0.2", heaters)
    assert d[0] == 0.3 and d[4] == 0.2 and sum(d) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="outside 0..1"):
        parse_duties("30", heaters)


def test_parse_duties_takes_the_count_and_names_from_the_mold() -> None:
    heaters = ["H1", "H2", "H3"]
    assert parse_duties("0.1,0.2,0.3", heaters) == [0.1, 0.2, 0.3]
    assert parse_duties("H3=0.5", heaters) == [0.0, 0.0, 0.5]
    with pytest.raises(ValueError, match="expected 1 or 3 values, got 4"):
        parse_duties("0.1,0.2,0.3,0.4", heaters)
    with pytest.raises(ValueError, match="heater must be one of H1..H3"):
        parse_duties("U4=0.5", heaters)


def test_status_while_waiting_for_the_station_names_it_and_its_last_error(
        capsys: pytest.CaptureFixture[str]) -> None:
    _print_status(_status(mode="waiting_for_station", alive=False, run_id=None, recipe=None, segment=None,
                          reference_c=None, readings_c={}, station={
                              "address": "modbus 10.0.0.5:502", "answered": False, "waiting": True, "attempts": 7,
                              "waited_wall_s": 93.2, "last_error": "StationConnectionError: refused"}))
    out = capsys.readouterr().out
    assert out.startswith("mode waiting_for_station  alive False")
    assert ("WAITING FOR THE STATION modbus 10.0.0.5:502 (7 tries, 93 s; heaters off, nothing written): "
            "StationConnectionError: refused") in out


def test_status_of_a_station_that_answered_says_nothing_of_waiting(capsys: pytest.CaptureFixture[str]) -> None:
    _print_status(_status(station={"address": "sim", "answered": True, "waiting": False}))
    assert "WAITING" not in capsys.readouterr().out


def test_status_marks_acknowledged_and_shelved_alarms(capsys: pytest.CaptureFixture[str]) -> None:
    _print_status(_status(alarms={"spread_warning": "warning: spread", "overtemp:T1": "trip: hot"},
                          acknowledged_alarms={"overtemp:T1": 812.0},
                          shelved_alarms={"spread_warning": 1400.0}))
    out = capsys.readouterr().out
    assert "overtemp:T1: trip: hot  [acknowledged t=812 s]" in out
    assert "spread_warning: warning: spread  [shelved until t=1400 s]" in out


def _ctl(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> list[tuple]:
    import argparse

    import rtmd.daemon.control_socket as cs
    from rtmd.commands import ctl

    sent: list[tuple] = []
    monkeypatch.setattr(cs, "send_command", lambda path, cmd, **kw: sent.append((cmd, kw)) or {"ok": True})
    sub = argparse.ArgumentParser().add_subparsers()
    ctl.register(sub)
    args = sub.choices["ctl"].parse_args(["--socket", "/nonexistent.sock", *argv])
    assert ctl.run(args) == 0
    return sent


def test_ack_and_shelve_send_the_code_and_the_time(monkeypatch: pytest.MonkeyPatch) -> None:
    assert _ctl(["ack", "deviation_warning:T5"], monkeypatch) == [("ack", {"code": "deviation_warning:T5"})]
    assert _ctl(["shelve", "spread_warning", "--for-s", "600"], monkeypatch) == \
        [("shelve", {"code": "spread_warning", "for_s": 600.0})]


@pytest.mark.parametrize("argv, msg", [
    (["ack"], "ctl ack needs a CODE"),
    (["shelve", "spread_warning"], "ctl shelve needs --for-s"),
    (["status", "--for-s", "5"], "--for-s is only for ctl shelve"),
])
def test_ack_and_shelve_argument_errors(argv: list[str], msg: str, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match=msg):
        _ctl(argv, monkeypatch)


def test_status_names_the_heaters_off_their_rating_only(capsys: pytest.CaptureFixture[str]) -> None:
    ratios = {f"U{i}": 1.0 for i in range(1, 21)}
    _print_status(_status(heater_power_ratio=ratios))
    assert "heaters   " not in capsys.readouterr().out  # all at their rating: nothing to say
    _print_status(_status(heater_power_ratio={**ratios, "U3": 0.9, "U18": 0.915}))
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("heaters   "))
    assert line == "heaters   U3=90.0% U18=91.5% of rated power (from their currents; planned for)"
    _print_status(_status(heater_power_ratio=None))  # turned off in the config
    assert "heaters   " not in capsys.readouterr().out
