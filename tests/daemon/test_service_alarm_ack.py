"""Operator alarm handling: ``ack`` (recorded, shown, not a reset) and ``shelve`` of a warning for a time.

A real warning of the safety layer: the control sensors of the simulated mold spread by 1.5..3 C on
the first ramp of S1 at full power (docs/results.md's logs), so with ``spread_band_c = 0.5`` and no
delay the spread warning is up from about 400 s into the ramp until its end (2900 s); the spread
alarm (severity ``alarm``) follows ``spread_alarm_s`` later.
"""
from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from rtmd.daemon.records import RecordsReader
from rtmd.recipe import load_recipe
from tests.daemon.conftest import make_config, make_loop

WARNING = "spread_warning"
SAFETY = {"spread_band_c": 0.5, "spread_warning_s": 0.0, "spread_alarm_s": 1200.0}


def _gauge(loop, code: str) -> float:
    return loop.metrics.registry.get_sample_value("rtmd_alarm_active",
                                                  {"code": code, "severity": loop.metrics.alarm_severities[code]})


def test_ack_and_shelve_a_warning(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, safety=SAFETY)

    async def main() -> dict:
        out: dict = {}
        loop, drv, _ = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(load_recipe("S1"), drv.t_s)
        t0 = drv.t_s
        await drv.run_until(t0 + 800.0)
        sev = loop.alarm_severities()
        assert sev.get(WARNING) == "warning", sev
        with pytest.raises(ValueError, match="no active alarm 'overtemp'"):
            await loop.command("ack", {"code": "overtemp"}, drv.t_s)
        t_ack = drv.t_s
        assert (await loop.command("ack", {"code": WARNING}, t_ack))["acknowledged"] == [WARNING]
        st = loop.status(drv.t_s)
        out["acked"] = st["acknowledged_alarms"]
        out["alarms_after_ack"] = st["alarms"]
        assert loop.mode == "auto"  # an ack is not a reset: nothing else changes
        out["gauge_before"] = _gauge(loop, WARNING)
        with pytest.raises(ValueError, match="for_s"):
            await loop.command("shelve", {"code": WARNING, "for_s": -5}, drv.t_s)
        t_sh = drv.t_s
        res = await loop.command("shelve", {"code": WARNING, "for_s": 300.0}, t_sh)
        out["until"], out["t_sh"] = res["until_t_s"], t_sh
        out["gauge_shelved"] = _gauge(loop, WARNING)
        await drv.run_until(t_sh + 200.0)
        out["gauge_still_shelved"] = _gauge(loop, WARNING)
        out["status_shelved"] = loop.status(drv.t_s)["shelved_alarms"]
        await drv.run_until(t_sh + 400.0)
        out["active_after"] = WARNING in loop.alarm_severities()
        out["gauge_after"] = _gauge(loop, WARNING)
        out["shelved_after"] = dict(loop.shelved)
        # the spread alarm (severity alarm) comes 1200 s after the spread began: it cannot be shelved
        await drv.run_until(t0 + 2000.0)
        assert loop.alarm_severities().get("spread_alarm") == "alarm"
        with pytest.raises(ValueError, match=r"only warnings can be shelved, not spread_alarm \(alarm\)"):
            await loop.command("shelve", {"code": "spread_alarm", "for_s": 60.0}, drv.t_s)
        out["run_id"] = loop.recorder.run_id
        await loop.shutdown("test")
        return out

    out = asyncio.run(main())
    assert set(out["acked"]) == {WARNING} and WARNING in out["alarms_after_ack"]
    assert out["gauge_before"] == 1.0
    assert out["until"] == pytest.approx(out["t_sh"] + 300.0)
    assert out["gauge_shelved"] == 0.0 and out["gauge_still_shelved"] == 0.0
    assert out["status_shelved"] == {WARNING: pytest.approx(out["until"])}
    # the time ended with the warning still up: it is active again
    assert out["active_after"] and out["gauge_after"] == 1.0 and out["shelved_after"] == {}
    events = [(t, d) for t, k, d in RecordsReader(cfg.records.path).events(out["run_id"]) if k == "alarm"]
    kinds = [(d["kind"], d["code"]) for _, d in events if d["kind"] in ("acknowledged", "shelved", "unshelved")]
    assert kinds == [("acknowledged", WARNING), ("shelved", WARNING), ("unshelved", WARNING)]
    unshelved_t = [t for t, d in events if d["kind"] == "unshelved"][0]
    assert out["until"] <= unshelved_t <= out["until"] + cfg.service.supervision_period_s + 1e-6
