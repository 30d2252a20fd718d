"""The station's fault channel: requests on a live model and the heater-output tracker."""
from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np

from rtmd.drivers.sim import build_station_model
from rtmd.reliability.fault_channel import (
    FaultChannelServer,
    HeaterOutputTracker,
    handle_request,
    heaters_energised,
    send_request,
)

#: PWM cycles per plant step of the test model (speed).
PLANT_CYCLES = 10


def _model():
    m = build_station_model("S1", resolution="coarse", plant_cycles_per_step=PLANT_CYCLES)
    m.set_watchdog_timeout(0)
    return m


def test_tracker_notes_the_station_time_of_each_output_change() -> None:
    m = _model()
    tr = HeaterOutputTracker()
    m.tick_listeners.append(tr)
    m.advance(1.0)
    assert tr.changes == []
    m.set_enable(True)
    m.write_duty_counts([5000] * 20)
    t_write = m.time_s
    m.advance(0.5)
    # noted on the first 100 ms tick after the write, once
    assert len(tr.changes) == 1 and tr.changes[0][1] and abs(tr.changes[0][0] - (t_write + 0.1)) < 1e-9
    t_stop = m.time_s
    m.set_estop(True)           # the station drops the enable itself
    m.advance(0.3)
    assert len(tr.changes) == 2 and not tr.changes[1][1] and abs(tr.changes[1][0] - (t_stop + 0.1)) < 1e-9
    assert not heaters_energised(m)


def test_stuck_on_heater_counts_as_energised_while_the_contactor_is_closed() -> None:
    m = _model()
    m.set_enable(True)
    assert not heaters_energised(m)  # enabled, every duty 0
    m.set_heater_fault("U5", "stuck_on")
    assert heaters_energised(m)
    m.set_enable(False)
    assert not heaters_energised(m)


def test_handle_request_injects_faults_and_refuses_bad_ones() -> None:
    m = _model()
    tr = HeaterOutputTracker()
    ok = handle_request(m, tr, {"cmd": "fault", "method": "set_sensor_fault", "args": {"channel": 3, "kind": "open"}})
    assert ok["ok"] and m.sensor_faults[2].kind == "open"
    st = handle_request(m, tr, {"cmd": "state"})["result"]
    assert st["sensor_faults"] == {"3": "open"} and st["energised"] is False and len(st["true_c"]) == 14
    assert "unknown fault method" in handle_request(m, tr, {"cmd": "fault", "method": "advance"})["error"]
    assert "channel" in handle_request(m, tr, {"cmd": "fault", "method": "set_sensor_fault",
                                               "args": {"channel": 99, "kind": "open"}})["error"]
    assert "set_estop" in handle_request(m, tr, {"cmd": "fault", "method": "set_estop", "args": {"x": 1}})["error"]
    assert not handle_request(m, tr, ["state"])["ok"]
    assert "unknown cmd" in handle_request(m, tr, {"cmd": "reboot"})["error"]


def test_forced_contactor_feedback_survives_the_input_refresh() -> None:
    m = _model()
    tr = HeaterOutputTracker()
    m.tick_listeners.append(tr)
    m.set_enable(True)
    assert handle_request(m, tr, {"cmd": "fault", "method": "force_contactor", "args": {"closed": False}})["ok"]
    m.advance(1.0)  # ten refreshes
    assert m.contactor_closed and not m.image.contactor_closed
    handle_request(m, tr, {"cmd": "fault", "method": "force_contactor", "args": {"closed": None}})
    m.advance(0.1)
    assert m.image.contactor_closed


def test_channel_over_a_unix_socket(tmp_path: Path) -> None:
    m = _model()
    path = tmp_path / "f.sock"

    async def main() -> tuple[dict, dict]:
        srv = FaultChannelServer(path, m, HeaterOutputTracker())
        await srv.start()
        try:
            loop = asyncio.get_running_loop()
            a = await loop.run_in_executor(None, send_request, path,
                                           {"cmd": "fault", "method": "set_estop", "args": {"pressed": True}})
            b = await loop.run_in_executor(None, send_request, path, {"cmd": "state"})
            return a, b
        finally:
            await srv.stop()

    a, b = asyncio.run(main())
    assert a["method"] == "set_estop" and b["estop"] is True
    assert not path.exists()
    assert json.dumps(b)  # JSON-ready
    assert np.isfinite(b["true_max_c"])


def test_benign_disturbances_change_ambient_and_noise_and_refuse_bad_values() -> None:
    m = _model()
    tr = HeaterOutputTracker()
    assert handle_request(m, tr, {"cmd": "fault", "method": "set_ambient", "args": {"ambient_c": 28.5}})["ok"]
    assert m.plant.ambient_c == 28.5
    assert handle_request(m, tr, {"cmd": "fault", "method": "set_noise", "args": {"sigma_c": 0.3}})["ok"]
    assert m.plant.sensors.noise_sigma_c == 0.3
    bad = handle_request(m, tr, {"cmd": "fault", "method": "set_noise", "args": {"sigma_c": -1}})
    assert not bad["ok"] and "sigma_c" in bad["error"]
    assert not handle_request(m, tr, {"cmd": "fault", "method": "set_ambient", "args": {}})["ok"]


def test_derated_heaters_deliver_and_draw_the_scaled_power_and_bad_scales_are_refused() -> None:
    m = _model()
    tr = HeaterOutputTracker()
    m.set_enable(True)
    m.write_duty_counts([10000] * 20)
    cycle_s = m.plant_cycles_per_step * m.timing.pwm_cycle_s
    m.advance(2 * cycle_s)  # a full plant step at duty 1
    full_w = m.plant.last_power_w.copy()
    full_a = np.asarray(m.image.current_counts, dtype=float) / 100.0  # 0.01 A counts
    scale = 0.6
    ok = handle_request(m, tr, {"cmd": "fault", "method": "set_heater_power_scale", "args": {"scale": scale}})
    assert ok["ok"]
    m.advance(2 * cycle_s)
    np.testing.assert_allclose(m.plant.last_power_w, scale * full_w, rtol=1e-12)
    # the current counts are quantised (contract: 0.01 A): the ratio within one count of each heater
    np.testing.assert_allclose(np.asarray(m.image.current_counts, dtype=float) / 100.0, scale * full_a, atol=0.011)
    assert min(full_a) > 0.5  # a real current to compare, not two zeros
    assert handle_request(m, tr, {"cmd": "state"})["result"]["heater_power_scale"] == [scale] * 20
    for bad in (0.0, 1.5, float("nan")):
        r = handle_request(m, tr, {"cmd": "fault", "method": "set_heater_power_scale", "args": {"scale": bad}})
        assert not r["ok"] and "scale" in r["error"]
