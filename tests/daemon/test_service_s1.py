"""A full S1 (shared/spec/scenarios.md) through the daemon's control loop on the explicit clock (slow).

The test samples the station's readings itself every 10 s and computes the paper's indicators
(Eqs. RMSE_eq1..4) with its own reference profile, independently of the loop's recipe runner, its
samples and the records' summary; the stored summary must match within 0.1 C.
"""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from rtmd.daemon.records import RecordsReader
from rtmd.drivers.codec import decode_image
from rtmd.recipe import load_recipe
from tests.daemon.conftest import make_config, make_loop

#: S1 of scenarios.md: ramps at 2 C/min, holds at 120 C until 10000 s and 180 C until 20000 s.
RAMP_C_PER_S = 2.0 / 60.0
HOLD1_C, HOLD1_END_S = 120.0, 10000.0
HOLD2_C, HOLD2_END_S = 180.0, 20000.0
#: Indicator window of S1 and the sample period of the indicators, s.
T_I_S, T_F_S, SAMPLE_S = 10000.0, 20000.0, 10.0
#: Agreement required between the stored summary and the independent computation, C (issue 7).
INDICATOR_TOL_C = 0.1
#: Tracking required once a hold has settled, C (the paper's MPC keeps the hold within 1-2 C).
HOLD_BAND_C = 2.0
#: Settling allowance after the end of a ramp before the hold band applies, s.
SETTLE_S = 1500.0


def s1_reference(t_s: np.ndarray, start_c: float) -> np.ndarray:
    """The S1 reference at recipe times ``t_s`` from a start at ``start_c``, C."""
    t1 = (HOLD1_C - start_c) / RAMP_C_PER_S
    t2 = HOLD1_END_S + (HOLD2_C - HOLD1_C) / RAMP_C_PER_S
    return np.select([t_s < t1, t_s < HOLD1_END_S, t_s < t2],
                     [start_c + RAMP_C_PER_S * t_s, HOLD1_C, HOLD1_C + RAMP_C_PER_S * (t_s - HOLD1_END_S)],
                     HOLD2_C)


def indicators(y: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """The four indicators over a window of samples ``y`` (k, n) against ``ref`` (k,)."""
    e_ref = y - ref[:, None]
    e_avg = y - y.mean(axis=1, keepdims=True)
    return {"rmse_ref_global_c": float(np.sqrt(np.mean(e_ref ** 2))),
            "rmse_avg_global_c": float(np.sqrt(np.mean(e_avg ** 2))),
            "rmse_ref_stat_c": float(np.sqrt(np.mean(e_ref[-1] ** 2))),
            "rmse_avg_stat_c": float(np.sqrt(np.mean(e_avg[-1] ** 2)))}


@pytest.mark.slow
def test_full_s1_follows_the_recipe_records_every_cycle_and_summarises(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)
    samples: list[tuple[float, np.ndarray]] = []

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        t0 = drv.t_s
        start_c = loop.start_recipe(load_recipe("S1"), t0)["start_temp_c"]

        def sample(t: float) -> None:
            if abs((t - t0) / SAMPLE_S - round((t - t0) / SAMPLE_S)) < 1e-6:
                samples.append((t - t0, decode_image(model.image).temperatures_c.copy()))

        await drv.run_until(t0 + HOLD2_END_S + 2 * loop.Ts_s, on_tick=sample)
        st = loop.status(drv.t_s)
        await loop.shutdown("test")
        return st, model, start_c

    st, model, start_c = asyncio.run(main())
    assert st["mode"] == "idle" and not st["alarms"], st["alarms"]
    assert not model.enabled and np.all(model.duty_counts == 0)
    reader = RecordsReader(cfg.records.path)
    info = reader.run(-1)
    assert info.status == "finished" and info.recipe == "S1"
    cyc = reader.cycles(info.id)
    # every cycle from the start to the end of the recipe, one per Ts, none missing, all solved
    np.testing.assert_allclose(np.diff(cyc["t_s"]), 200.0)
    assert cyc["cycle"].tolist() == list(range(len(cyc["t_s"])))
    assert cyc["t_s"][-1] >= HOLD2_END_S - 200.0
    solved = [x for x, seg in zip(cyc["solver_status"], cyc["segment_name"], strict=False) if seg != "end"]
    assert set(solved) == {"solved"}  # every cycle before the end segment solved (no fallback)
    # the loop follows the recipe: both holds within the band once settled
    ts = np.array([t for t, _ in samples])
    y = np.array([v for _, v in samples])
    ref = s1_reference(ts, start_c)
    holds = ((HOLD1_END_S / 2, HOLD1_END_S, HOLD1_C), (HOLD1_END_S + 1800 + SETTLE_S, HOLD2_END_S, HOLD2_C))
    for lo, hi, target in holds:
        sel = (ts >= lo) & (ts <= hi)
        assert np.max(np.abs(y[sel][:, :6] - target)) < HOLD_BAND_C
    # the stored summary against the independent computation over all 14 fitted sensors
    sel = (ts >= T_I_S) & (ts <= T_F_S)
    mine = indicators(y[sel], ref[sel])
    s = info.summary
    assert s["t_i_s"] == pytest.approx(T_I_S, abs=1.0) and s["t_f_s"] == pytest.approx(T_F_S, abs=1.0)
    for k, v in mine.items():
        assert s[k] == pytest.approx(v, abs=INDICATOR_TOL_C), (k, s[k], v)
    # and what the experiment harness computes from the same samples (rtmd.core.indicators)
    from rtmd.core.indicators import compute_indicators as harness_indicators
    theirs = harness_indicators(ts, y, ref, T_I_S, T_F_S).as_dict()
    for k in mine:
        assert s[k] == pytest.approx(theirs[k], abs=INDICATOR_TOL_C), (k, s[k], theirs[k])
    assert s["energy_kwh"] > 0
