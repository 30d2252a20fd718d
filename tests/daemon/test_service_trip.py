"""After a trip: the latched loop keeps cycling and recording, and after the reset a new run records again.

Issue 7, finding 4: in one 24 h run on a starved machine the daemon stopped recording cycles (and
kicking the station's watchdog) after a false current trip. These tests walk that path.
"""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from rtmd.daemon.records import RecordsReader
from rtmd.daemon.service import ControlLoop
from tests.daemon.conftest import make_config, running_loop
from tests.daemon.test_service import SHORT

#: Plant time the stuck-on heater is given to trip, the latch lasts, and each later phase runs, s.
#: (The trip needs the MPC to command U5 to 0 against the stuck heater's heat: 400 s after the fault
#: with the observer on T1..T6 alone, 600 s with its offset states; the window leaves a cycle more.)
TRIP_WINDOW_S = 800.0
LATCHED_S = 1000.0
PHASE_S = 600.0


def _cycles_total(loop: ControlLoop) -> float:
    line = next(ln for ln in loop.metrics.exposition().decode().splitlines() if ln.startswith("rtmd_cycles_total "))
    return float(line.split()[1])


def test_after_a_current_trip_and_a_reset_cycles_go_on_and_are_recorded(tmp_path: Path, components) -> None:
    """Issue 7 finding 4 (a 24 h run stopped recording after a false current trip): the trip path
    trip -> latched -> reset -> idle -> new run, every cycle run on time and recorded while a run is open."""
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = await running_loop(cfg, components)
        run1 = loop.recorder.run_id
        model.set_heater_fault("U5", "stuck_on")  # current with duty 0: heater_stuck_on trip
        await drv.run_until(drv.t_s + TRIP_WINDOW_S)
        assert loop.mode == "fault" and any(k.startswith("heater_stuck_on") for k in loop.alarm_messages())
        model.set_heater_fault("U5", None)
        n0, t0 = _cycles_total(loop), drv.t_s
        await drv.run_until(drv.t_s + LATCHED_S)
        latched = (_cycles_total(loop) - n0, drv.t_s - t0, model.watchdog_tripped, model.enabled)
        res = await loop.command("reset", {}, drv.t_s)
        n1, t1 = _cycles_total(loop), drv.t_s
        await drv.run_until(drv.t_s + PHASE_S)  # idle: cycles go on without a run
        idle = (_cycles_total(loop) - n1, drv.t_s - t1, loop.alive(drv.t_s))
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + PHASE_S)
        run2, mode2 = loop.recorder.run_id, loop.mode
        await loop.shutdown("test")
        return run1, run2, latched, res, idle, mode2

    run1, run2, latched, res, idle, mode2 = asyncio.run(main())
    ts = 200.0
    n_latched, span, wd_tripped, enabled = latched
    assert abs(n_latched - span / ts) <= 1 and not wd_tripped and not enabled  # latched: cycling, kicked, off
    assert res["mode"] == "idle" and any(k.startswith("heater_stuck_on") for k in res["cleared"])
    assert abs(idle[0] - idle[1] / ts) <= 1 and idle[2]
    assert mode2 == "auto" and run2 != run1
    reader = RecordsReader(cfg.records.path)
    assert reader.run(run1).status == "fault"
    c1 = reader.cycles(run1)
    np.testing.assert_allclose(np.diff(c1["t_s"]), ts)  # no cycle lost before, at or after the trip
    assert "fault" in c1["mode"] and c1["mode"][0] == "auto"
    n_fault = sum(m == "fault" for m in c1["mode"])
    assert n_fault >= LATCHED_S / ts - 1
    c2 = reader.cycles(run2)
    assert len(c2["t_s"]) >= PHASE_S / ts - 1 and set(c2["mode"]) == {"auto"}
    np.testing.assert_allclose(np.diff(c2["t_s"]), ts)

