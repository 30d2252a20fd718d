"""The control loop's modes: bumpless manual -> auto, restart from the checkpoint."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from rtmd.daemon.records import RecordsReader
from tests.daemon.conftest import TEST_RATE_LIMIT, make_config, make_loop, running_loop
from tests.daemon.test_service import SHORT


def test_manual_to_auto_is_bumpless(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = await running_loop(cfg, components)
        manual = np.linspace(0.0, 0.9, 20)
        await loop.command("manual", {"duties": manual.tolist()}, drv.t_s)
        await drv.run_until(drv.t_s + 400.0)
        np.testing.assert_allclose(loop.u_prev, manual)
        await loop.command("auto", {}, drv.t_s)
        seen = [loop.u_prev.copy()]
        await drv.run_until(drv.t_s + 600.0, on_tick=lambda t: seen.append(loop.u_prev.copy()))
        await loop.shutdown("test")
        return np.array(seen)

    u = asyncio.run(main())
    steps = np.abs(np.diff(u, axis=0)).max()
    assert steps <= TEST_RATE_LIMIT + 1e-9
    assert np.abs(u[-1] - u[0]).max() > 0.05  # the controller did take over


def test_restart_from_checkpoint_continues_the_run(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path)

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        loop.start_recipe(SHORT, drv.t_s)
        await drv.run_until(drv.t_s + 600.0)
        run_id, cycle, duties = loop.recorder.run_id, loop.cycle_no, loop.u_prev.copy()
        seg = loop.runner.state.segment_name
        await loop.shutdown("restart")
        # a new daemon process on the same station, within the resume window
        loop2, drv2, _ = make_loop(cfg, components, model=model)
        await drv2.start()
        assert loop2.mode == "auto" and loop2.recorder.run_id == run_id
        assert "resuming run" in loop2.resume_reason
        assert loop2.runner.state.segment_name == seg
        assert np.abs(loop2.u_prev - duties).max() <= TEST_RATE_LIMIT + 1e-9
        await drv2.run_until(drv2.t_s + 1000.0)
        await loop2.shutdown("test")
        return run_id, cycle

    run_id, cycle = asyncio.run(main())
    reader = RecordsReader(cfg.records.path)
    info = reader.run(run_id)
    assert info.status == "finished"
    cyc = reader.cycles(run_id)
    assert cyc["cycle"].tolist() == list(range(len(cyc["cycle"])))  # numbering continues, no gap
    assert len(cyc["cycle"]) > cycle
