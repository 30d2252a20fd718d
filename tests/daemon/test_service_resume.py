"""Resume from a checkpoint after a downtime: the observer propagates the missed periods (issue 7, finding 3).

The loop runs a hold at 70 C, stops cleanly (heaters off), the simulated plant cools for
DOWNTIME_PERIODS control periods, and a new loop resumes the run from the checkpoint. Its first
cycle's estimates of the auxiliary channels T7..T14 (virtual nodes; the station reads them too, so
their readings are an independent truth) must be as close to the plant as before the stop, and
much closer than what the old resume gave: one update treating the whole downtime as one Ts
with the checkpoint's duties.
"""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from rtmd.daemon.checkpoint import read_checkpoint
from rtmd.daemon.records import RecordsReader
from rtmd.recipe import Recipe
from tests.daemon.conftest import make_config, make_loop

#: Control periods the daemon is down (heaters off), and the plant time the run holds before.
DOWNTIME_PERIODS = 12
RUN_BEFORE_S = 3000.0
#: Station watchdog of this test, plant s: longer than the downtime, so the restarted daemon does
#: not find its station's watchdog tripped (that would latch a fault, a separate matter).
WATCHDOG_S = 3600.0
#: Supervision period of this test, plant s (coarser than the other tests': speed).
SUPERVISION_S = 10.0

HOLD_TOML = """
name = "hold45"
[[segments]]
kind = "ramp"
name = "ramp"
target_c = 70.0
rate_c_per_min = 2.5
[[segments]]
kind = "hold"
name = "hold"
duration_s = 20000.0
[[segments]]
kind = "end"
action = "heaters_off"
"""


def _aux_error(rec: dict, k: int, aux: np.ndarray) -> float:
    return float(np.nanmax(np.abs(rec["estimates_c"][k][aux] - rec["readings_c"][k][aux])))


def test_resume_after_a_downtime_propagates_the_observer_over_the_missed_periods(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, station={"watchdog_timeout_s": WATCHDOG_S},
                      service={"supervision_period_s": SUPERVISION_S})
    recipe = Recipe.from_toml(HOLD_TOML, source="hold45")

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(recipe, drv.t_s)
        await drv.run_until(drv.t_s + RUN_BEFORE_S)
        run_id, aux = loop.recorder.run_id, np.asarray(loop.mold.auxiliary_indices)
        await loop.shutdown("restart")
        cp = read_checkpoint(cfg.checkpoint.path)
        model.advance(DOWNTIME_PERIODS * loop.Ts_s)  # the plant cools, heaters off
        loop2, drv2, _ = make_loop(cfg, components, model=model)
        await drv2.start()
        first_cycle_t = drv2._next_cycle_t
        await drv2.run_until(first_cycle_t + 1.0)
        await loop2.shutdown("test")
        return run_id, aux, cp, first_cycle_t, loop2

    run_id, aux, cp, first_cycle_t, loop2 = asyncio.run(main())
    assert cp.extra["heaters_off_t_s"] >= cp.t_s and cp.extra["observer_t_s"] == cp.t_s
    # the first cycle after the resume is on the checkpoint's grid, DOWNTIME_PERIODS + 1 periods on
    n = (first_cycle_t - cp.extra["observer_t_s"]) / loop2.Ts_s
    assert abs(n - round(n)) < 1e-6 and round(n) >= DOWNTIME_PERIODS
    rec = RecordsReader(cfg.records.path).cycles(run_id)
    k_first = int(np.flatnonzero(rec["cycle"] == cp.cycle + 1)[0])
    # (the explicit driver runs a cycle on the first supervision tick at or after its time)
    assert 0.0 <= rec["t_s"][k_first] - first_cycle_t <= cfg.service.supervision_period_s + 1e-6
    before = _aux_error(rec, k_first - 1, aux)
    honest = _aux_error(rec, k_first, aux)
    # the old resume: one update over the whole downtime with the checkpoint's duties
    old = components.build_observer()
    old.set_state(cp.observer_state)
    readings = np.asarray(rec["readings_c"][k_first], dtype=float)
    z, ok = loop2._observer_readings(readings, np.isfinite(readings))  # the fitted channels the loop uses
    est_old = old.update(z, np.asarray(cp.duties), ok)
    one_ts = float(np.nanmax(np.abs(est_old.temperatures_c[aux] - rec["readings_c"][k_first][aux])))
    # measured: 0.17 C before, 0.30 C propagated, 1.81 C one-Ts (docs/operation.md, "Restart")
    assert honest < 0.5 * one_ts
    assert honest < before + 0.5


def test_each_cycles_checkpoint_names_that_cycles_records_row_and_holds_its_state(tmp_path: Path,
                                                                                  components) -> None:
    """The checkpoint's write starts before the records row is written (they overlap): it must still
    name the row the same cycle wrote, idle cycles included, and hold the state after that cycle."""
    cfg = make_config(tmp_path)
    seen: list[tuple[int, float, int | None, list[float]]] = []

    async def main():
        loop, drv, _ = make_loop(cfg, components)
        await drv.start()
        cp = read_checkpoint(cfg.checkpoint.path)
        assert cp is not None and cp.run_id is None and cp.mode == "idle"   # the idle cycle's checkpoint
        loop.start_recipe(Recipe.from_toml(HOLD_TOML, source="hold45"), drv.t_s)
        for _ in range(4):
            await drv.run_until(drv.t_s + 200.0)
            cp = read_checkpoint(cfg.checkpoint.path)
            assert cp is not None
            seen.append((cp.cycle, cp.t_s, cp.run_id, list(cp.duties)))
        await loop.shutdown("test over")

    asyncio.run(main())
    reader = RecordsReader(cfg.records.path)
    run = reader.run(-1)
    cyc = reader.cycles(run.id)
    rows = {int(c): (float(t), list(map(float, d))) for c, t, d in zip(cyc["cycle"], cyc["t_s"], cyc["duties"],
                                                                     strict=True)}
    assert len(seen) == 4
    for cycle, t_s, run_id, duties in seen:
        assert run_id == run.id
        assert cycle in rows, (cycle, sorted(rows))
        assert rows[cycle][0] == t_s   # the row of the same cycle, not the one before or after
        np.testing.assert_allclose(duties, rows[cycle][1], atol=1e-12)   # the duties that cycle applied
