"""Benchmarks of the daemon: control-cycle wall time over Modbus TCP, supervision tick cost, RSS over 24 h.

Run (one BLAS thread, as the daemon runs)::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_daemon.py cycle
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_daemon.py supervision
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_daemon.py rss [--plant-hours 24 --time-scale 100]
    .venv/bin/python benchmarks/bench_install.py --keep /tmp/rtmd-daemon-install   # the mold PC's install
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_daemon.py rss \
        --daemon-python /tmp/rtmd-daemon-install/venv/bin/python
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_daemon.py safety

``cycle``: a ControlLoop over ``ModbusStation`` -> the sim station's Modbus TCP server on
127.0.0.1, the default controller following a ramp/hold recipe. The station (its model and its
server) runs in its own process, as an I/O station is its own machine: the bench steps its plant
over a pipe between ticks (explicit clock, lock step), so the timed cycle holds the daemon's work
and the loopback I/O only; ``--in-process`` serves it from the bench's own event loop instead;
each control cycle is timed from the read to the end of its record and checkpoint (the whole
cycle), and split at the record stage: read to actuation (until the duties and the enable are
written: the control latency) and the record stage (the durable writes, which follow the
actuation and are awaited before the cycle ends); its station reads are counted. As in the daemon,
a cycle does not share its instant with a supervision tick (it runs :data:`CYCLE_OFFSET_S` after
one), so its own judge stage evaluates the safety layer.
``--profile FILE``: the cycles (``supervision``: the ticks) under cProfile, the stats written to FILE
and the top entries printed. Each timed figure comes with this process's CPU time
(``time.process_time``): no waiting for a core in it, though cores shared with other jobs still
slow it.
``supervision``: the supervision tick (read, safety evaluation, metrics, watchdog kick) over the
same loopback, and ``Supervisor.evaluate`` alone. ``rss``: ``rtmd run`` as a subprocess over
Modbus TCP against the server in this process (its model driven at the time scale), its VmRSS
sampled every plant hour; ``--daemon-python`` runs it with another interpreter, the daemon-only
install's (``bench_install.py --keep DIR``: no extras, so none of rich, matplotlib, cvxopt in its
imports), from a folder outside the repository so that install's rtmd is the one imported.
``safety``: the degraded-control figures of docs/safety.md (the
scenarios of tests/safety/test_daemon_integration.py). Prints Markdown for docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: The daemon's systemd unit: the process environment ``rss`` runs the daemon with.
UNIT = REPO / "systemd" / "rtmd.service"
sys.path.insert(0, str(REPO))

from rtmd.daemon.config import DaemonConfig, parse_config
from rtmd.daemon.service import ControlLoop, ExplicitClockDriver, build_components, freeze_startup_heap
from rtmd.drivers.modbus import ModbusStation
from rtmd.drivers.modbus_server import StationModbusServer
from rtmd.drivers.sim import ModelClock, StationModel, build_station_model
from rtmd.recipe import Recipe

__all__ = ["main"]

#: PWM cycles per plant step of the simulated station (speed; the mean duty is exact).
PLANT_CYCLES = 10
#: Percentile reported besides the median.
TAIL_PERCENTILE = 99
#: Ramp 23 -> 120 C at 2 C/min, then hold: the cycle benchmark's and the RSS run's recipe.
RECIPE_TOML = """
name = "bench"
[[segments]]
kind = "ramp"
name = "ramp to 120"
target_c = 120.0
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold 120"
duration_s = {hold_s}
[[segments]]
kind = "end"
action = "heaters_off"
"""
#: RSS run: supervision period (plant s) and station watchdog (plant s) at the time scale.
RSS_SUPERVISION_S = 5.0
RSS_WATCHDOG_S = 200.0
#: Plant seconds per hour.
HOUR_S = 3600.0
#: Wall time allowed for ``rtmd run`` to start, s.
START_TIMEOUT_WALL_S = 60.0
#: Plant seconds a benchmarked control cycle runs after the supervision tick it would coincide with.
CYCLE_OFFSET_S = 1e-3
#: Station I/O floor: reads per plant second stepped (the heartbeat must move within the stale limit).
FLOOR_READS_PER_PLANT_S = 10
#: Entries of the cProfile summary printed by ``--profile``.
PROFILE_TOP = 25


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def warm(model: StationModel) -> StationModel:
    """One plant step heaters off (the plant factorizes now, not in the first timed cycle)."""
    model.advance(model.plant_cycles_per_step * model.timing.pwm_cycle_s)
    model.reset_watchdog()
    return model


class RemoteStation:
    """A simulated station (model and Modbus TCP server) in a child process, stepped over a pipe.

    Quacks as the model for :class:`ExplicitClockDriver` (``advance``, ``time_s``). The child
    serves the station's registers while it waits for the next step; a step blocks its server
    (lock step: the bench waits for it).
    """

    def __init__(self, port: int, pipelined: bool = False) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve_station, args=(child, port, pipelined), daemon=True)
        self._proc.start()
        reply = self._conn.recv()  # the server listens when the child says so
        if reply[0] != "ready":
            raise RuntimeError(f"station process: {reply}")
        self.time_s = float(reply[1])

    def advance(self, dt_s: float) -> None:
        """Step the child's plant by ``dt_s`` plant seconds."""
        self._conn.send(("advance", float(dt_s)))
        self.time_s = float(self._conn.recv()[1])

    def close(self) -> None:
        """Stop the child's server and the child."""
        if self._proc.is_alive():
            self._conn.send(("stop", 0.0))
            self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.kill()


def _serve_station(conn, port: int, pipelined: bool) -> None:  # the child process's body
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

    async def serve() -> None:
        model = warm(build_station_model("S1", resolution="test", plant_cycles_per_step=PLANT_CYCLES))
        server = StationModbusServer(model, port=port, pipelined=pipelined)
        await server.start()
        conn.send(("ready", model.time_s))
        try:
            while True:
                cmd, arg = await asyncio.to_thread(conn.recv)
                if cmd == "stop":
                    return
                model.advance(arg)
                conn.send(("time", model.time_s))
        finally:
            await server.stop()

    asyncio.run(serve())


def stats_ms(x: list[float]) -> str:
    a = 1e3 * np.asarray(x)
    return (f"median {np.median(a):.2f} ms, p{TAIL_PERCENTILE} {np.percentile(a, TAIL_PERCENTILE):.2f} ms, "
            f"max {a.max():.2f} ms (n = {a.size})")


def bench_config(state: Path, supervision_s: float) -> DaemonConfig:
    return parse_config({"service": {"state_directory": str(state), "supervision_period_s": supervision_s},
                         "station": {"watchdog_timeout_s": 30.0}, "controller": {"duty_rate_limit": 0.3},
                         "metrics": {"enabled": False}}, base=state)


async def _loop_over_modbus(state: Path, supervision_s: float, plant_s: float, *, time_ticks: bool,
                            profile: Path | None = None, in_process: bool = False,
                            pipeline_reads: bool = False) -> dict:
    cfg = bench_config(state, supervision_s)
    comps = build_components(cfg)
    port = free_port()
    server: StationModbusServer | None = None
    remote: RemoteStation | None = None
    model: StationModel | RemoteStation
    if in_process:
        model = warm(build_station_model("S1", resolution="test", plant_cycles_per_step=PLANT_CYCLES))
        server = StationModbusServer(model, port=port, pipelined=pipeline_reads)
        await server.start()
    else:
        model = remote = await asyncio.to_thread(RemoteStation, port, pipeline_reads)
    station = ModbusStation(host="127.0.0.1", port=port, watchdog_timeout_s=30.0, pipeline_reads=pipeline_reads)
    loop = ControlLoop(cfg, station, comps)
    drv = ExplicitClockDriver(loop, model)
    cycle_s: list[float] = []
    reads_per_cycle: list[int] = []
    reads = [0]
    cycle_cpu_s: list[float] = []
    to_actuation_s: list[float] = []
    record_s: list[float] = []
    cycle_start = [0.0]
    step_s: list[float] = []
    tick_s: list[float] = []
    tick_cpu_s: list[float] = []
    evaluate_s: list[float] = []
    cycle, tick, evaluate = loop.control_cycle, loop.supervision_tick, loop.supervisor.evaluate

    read_inputs = loop.station.read_inputs

    async def counted_read():
        reads[0] += 1
        return await read_inputs()

    loop.station.read_inputs = counted_read  # type: ignore[method-assign]
    prof = None
    if profile is not None:
        import cProfile

        import rtmd.daemon.service as service

        async def inline(fn, /, *a, **kw):  # profiled in this thread (cProfile sees one thread only)
            return fn(*a, **kw)

        service.asyncio.to_thread = inline  # type: ignore[attr-defined]  # profiling aid only
        prof = cProfile.Profile()

    async def timed_cycle(t: float) -> None:
        r0 = reads[0]
        if prof is not None and not time_ticks:
            prof.enable()
        w, c = time.perf_counter(), time.process_time()
        cycle_start[0] = w
        await cycle(t + CYCLE_OFFSET_S)
        cycle_s.append(time.perf_counter() - w)
        cycle_cpu_s.append(time.process_time() - c)
        if prof is not None and not time_ticks:
            prof.disable()
        reads_per_cycle.append(reads[0] - r0)

    async def timed_tick(t: float) -> None:
        if prof is not None:
            prof.enable()
        w, c = time.perf_counter(), time.process_time()
        await tick(t)
        tick_s.append(time.perf_counter() - w)
        tick_cpu_s.append(time.process_time() - c)
        if prof is not None:
            prof.disable()

    def timed_evaluate(inp):
        w = time.perf_counter()
        v = evaluate(inp)
        evaluate_s.append(time.perf_counter() - w)
        return v

    record = loop._record

    async def timed_record(*a, **kw):  # the record stage: after the duties and the enable are written
        w = time.perf_counter()
        to_actuation_s.append(w - cycle_start[0])
        try:
            return await record(*a, **kw)
        finally:
            record_s.append(time.perf_counter() - w)

    vars(loop)["_record"] = timed_record  # the stage split: the instance attribute shadows the method
    step = loop.controller.step

    def timed_step(inputs):
        w = time.perf_counter()
        res = step(inputs)
        step_s.append(time.perf_counter() - w)
        return res

    loop.controller.step = timed_step  # type: ignore[method-assign]
    loop.control_cycle = timed_cycle  # type: ignore[method-assign]
    if time_ticks:
        loop.supervision_tick = timed_tick  # type: ignore[method-assign]
        loop.supervisor.evaluate = timed_evaluate  # type: ignore[method-assign]
    try:
        await drv.start()
        loop.start_recipe(Recipe.from_toml(RECIPE_TOML.format(hold_s=1e5), source="bench"), drv.t_s)
        freeze_startup_heap()  # as the daemon process does once, at its start
        await drv.run_until(drv.t_s + plant_s)
        alarms = loop.alarm_messages()
        await loop.shutdown("bench")
    finally:
        if server is not None:
            await server.stop()
        if remote is not None:
            remote.close()
    from rtmd.daemon.records import RecordsReader
    rd = RecordsReader(cfg.records.path)
    internal = [float(x) for x in rd.cycles(rd.run(-1).id)["cycle_time_s"]]
    solve = [float(x) for x in rd.cycles(rd.run(-1).id)["solve_time_s"] if x is not None and np.isfinite(x)]
    if prof is not None and profile is not None:
        import pstats
        prof.dump_stats(str(profile))
        pstats.Stats(str(profile)).sort_stats("cumulative").print_stats(PROFILE_TOP)
    return {"cycle": cycle_s[1:], "cycle_cpu": cycle_cpu_s[1:], "tick_cpu": tick_cpu_s,
            "internal": internal, "to_actuation": to_actuation_s[1:], "record": record_s[1:],
            "solve": solve, "step": step_s, "tick": tick_s, "evaluate": evaluate_s, "alarms": alarms,
            "controller": comps.controller_name,
            "reads": reads_per_cycle[1:]}


def _where(args: argparse.Namespace) -> str:
    """Where the station runs and how the snapshot is read, for the printed figures."""
    where = "in the bench's event loop" if args.in_process else "in its own process"
    how = ("the six reads of a snapshot pipelined (`pipeline_reads`, a station that queues them)"
           if args.pipeline_reads else "the six reads of a snapshot one after the other (default)")
    return f"{where}; {how}"


def cmd_cycle(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as d:
        r = asyncio.run(_loop_over_modbus(Path(d), 5.0, args.cycles * 200.0, time_ticks=False,
                                          profile=args.profile, in_process=args.in_process,
                                          pipeline_reads=args.pipeline_reads))
    where = _where(args)
    print(f"- control cycle over Modbus TCP loopback, controller `{r['controller']}`, {args.cycles} cycles "
          f"of a 2 C/min ramp to 120 C and its hold (test-resolution sim behind the server, {where}):")
    print(f"  - whole cycle (read, judge, observe, plan, limit, actuate, record: SQLite row, checkpoint): "
          f"{stats_ms(r['cycle'])}")
    print(f"  - of which read to actuation (the read's start until the duties and the enable are on the "
          f"station; the control latency, no durable write in it): {stats_ms(r['to_actuation'])}")
    print(f"  - of which the record stage (metrics, the SQLite row and the checkpoint written at once in two "
          f"worker threads, each with its fsyncs; awaited before the cycle ends): {stats_ms(r['record'])}")
    print(f"  - the same, this process's CPU time (`time.process_time`: the daemon's threads, not the station's "
          f"process; no waiting in it, though cores shared with other jobs still slow it): {stats_ms(r['cycle_cpu'])}")
    n_reads = sorted(set(r["reads"]))
    print(f"  - station reads per cycle: {', '.join(map(str, n_reads))} (over {len(r['reads'])} cycles)")
    print(f"  - read to write (the `cycle_time_s` of the record): {stats_ms(r['internal'])}")
    print(f"  - controller `step` (QP build, solve, refinement; wall time in its worker thread): {stats_ms(r['step'])}")
    print(f"  - the controller's own `solve_time_s`: {stats_ms(r['solve'])}")
    print(f"  - alarms during the run: {sorted(r['alarms']) or 'none'}")
    if args.series is not None:  # each cycle's figures, in order, to see where the tail falls
        args.series.write_text(json.dumps({k: r[k] for k in ("cycle", "cycle_cpu", "to_actuation", "record",
                                                             "step")}))


async def _io_floor(n: int, pipeline_reads: bool) -> tuple[list[float], list[float]]:
    """The station I/O alone over the same loopback (station in its own process): ``read_inputs``
    (six requests) and one watchdog kick, timed back to back without a daemon around them."""
    port = free_port()
    remote = await asyncio.to_thread(RemoteStation, port, pipeline_reads)
    st = ModbusStation(host="127.0.0.1", port=port, watchdog_timeout_s=30.0, pipeline_reads=pipeline_reads)
    reads: list[float] = []
    kicks: list[float] = []
    try:
        await st.connect()
        for i in range(n):
            if i % FLOOR_READS_PER_PLANT_S == 0:  # the heartbeat moves on, as between real ticks
                await asyncio.to_thread(remote.advance, 1.0)
            w = time.perf_counter()
            await st.read_inputs()
            reads.append(time.perf_counter() - w)
            w = time.perf_counter()
            await st.kick_watchdog()
            kicks.append(time.perf_counter() - w)
    finally:
        await st.close()
        remote.close()
    return reads, kicks


def cmd_supervision(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as d:
        r = asyncio.run(_loop_over_modbus(Path(d), 1.0, args.ticks * 1.0, time_ticks=True,
                                          profile=args.profile, in_process=args.in_process,
                                          pipeline_reads=args.pipeline_reads))
    where = _where(args)
    print(f"- supervision tick over Modbus TCP loopback (station {where}), 1 s ticks, {args.ticks} ticks "
          f"of the same run:")
    print(f"  - whole tick (read of every input, safety evaluation, metrics, watchdog kick): {stats_ms(r['tick'])}")
    print(f"  - the same, this process's CPU time (`time.process_time`): {stats_ms(r['tick_cpu'])}")
    print(f"  - `Supervisor.evaluate` alone: {stats_ms(r['evaluate'])}")
    if not args.in_process:
        reads, kicks = asyncio.run(_io_floor(args.ticks, args.pipeline_reads))
        print(f"  - the station I/O alone (no daemon): `read_inputs` {stats_ms(reads)}; one watchdog kick "
              f"{stats_ms(kicks)}")
    print(f"  - alarms during the run: {sorted(r['alarms']) or 'none'}")


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


async def _rss(args: argparse.Namespace, state: Path) -> list[tuple[float, float]]:
    model = warm(build_station_model("S1", resolution="test", plant_cycles_per_step=PLANT_CYCLES))
    model.set_watchdog_timeout(0)  # disabled until the daemon arms it
    port = free_port()
    server = StationModbusServer(model, port=port)
    clock = ModelClock(model, time_scale=args.time_scale)
    recipes = state / "recipes"
    recipes.mkdir()
    (recipes / "bench.toml").write_text(RECIPE_TOML.format(hold_s=args.plant_hours * HOUR_S))
    cfg = state / "rtmd.toml"
    cfg.write_text(f"""
[station]
backend = "modbus"
watchdog_timeout_s = {RSS_WATCHDOG_S}
bus_loss_timeout_s = 30.0
[station.options]
host = "127.0.0.1"
port = {port}
[controller]
duty_rate_limit = 0.3
[service]
supervision_period_s = {RSS_SUPERVISION_S}
time_scale = {args.time_scale}
state_directory = "{state}"
autostart_recipe = "bench"
[recipes]
directory = "{recipes}"
[metrics]
enabled = true
port = 0
[logging]
level = "warning"
""")
    await server.start()
    clock.start()
    env = {**os.environ, **unit_environment()}
    log = open(state / "daemon.log", "wb")
    python, cwd = (sys.executable, REPO) if args.daemon_python is None else (args.daemon_python, state)
    if args.daemon_python is not None:
        env.pop("PYTHONPATH", None)
    proc = await asyncio.create_subprocess_exec(python, "-m", "rtmd.cli", "run", "--config", str(cfg),
                                                "--allow-root", cwd=cwd, env=env, stdout=log, stderr=log)
    samples: list[tuple[float, float]] = []
    try:
        db = state / "rtmd-records.sqlite"
        t_start = time.monotonic()
        while not db.exists():
            assert proc.returncode is None and time.monotonic() - t_start < START_TIMEOUT_WALL_S
            await asyncio.sleep(0.1)
        w0 = time.monotonic()
        hour_wall = HOUR_S / args.time_scale
        for h in range(int(args.plant_hours) + 1):
            await asyncio.sleep(max(0.0, w0 + h * hour_wall - time.monotonic()))
            assert proc.returncode is None, "the daemon died"
            samples.append((float(h), _rss_kib(proc.pid) / 1024.0))
            print(f"  plant hour {h:2d}: RSS {samples[-1][1]:.1f} MiB", file=sys.stderr, flush=True)
        proc.terminate()
        await asyncio.wait_for(proc.wait(), timeout=30.0)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await clock.stop()
        await server.stop()
        log.close()
    import sqlite3
    con = sqlite3.connect(state / "rtmd-records.sqlite")
    n_cycles = con.execute("SELECT COUNT(*) FROM cycles").fetchone()[0]
    alarms = [json.loads(r[0]) for r in con.execute("SELECT detail FROM events WHERE kind = 'alarm'")]
    for a in alarms:
        t = a.get("t_s")
        print(f"  alarm event at plant {'?' if t is None else f'{t:.0f}'} s: {a.get('kind')} {a.get('code')} "
              f"{a.get('source') or ''} ({a.get('severity', '')}): {a.get('message', '')}", file=sys.stderr)
    samples.append((-1.0, float(n_cycles)))
    samples.append((-2.0, float(len(alarms))))
    return samples


def unit_environment(unit: Path = UNIT) -> dict[str, str]:
    """The process settings the systemd unit gives the daemon (its ``Environment=`` lines: BLAS
    threads, malloc arenas, ...), without the installed layout's paths (``RTMD_*``), for the
    daemon this bench runs."""
    env: dict[str, str] = {}
    for line in unit.read_text().splitlines():
        if line.startswith("Environment="):
            for word in line.removeprefix("Environment=").split():
                key, _, value = word.partition("=")
                if not key.startswith("RTMD_"):
                    env[key] = value
    return env


def cmd_rss(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as d:
        s = asyncio.run(_rss(args, Path(d)))
    n_alarms = int(s.pop()[1])
    n_cycles = int(s.pop()[1])
    h = np.array([x for x, _ in s])
    rss = np.array([y for _, y in s])
    late = h >= h.max() / 2
    slope = np.polyfit(h[late], rss[late], 1)[0] if late.sum() >= 2 else float("nan")
    who = "" if args.daemon_python is None else f" from {args.daemon_python}"
    print(f"- `rtmd run`{who} (a subprocess; its RSS alone) over Modbus TCP at time scale {args.time_scale:g} "
          f"(supervision {RSS_SUPERVISION_S:g} s, "
          f"Ts 200 s), {args.plant_hours:g} h of plant time, {n_cycles} cycle records, {n_alarms} alarm events; "
          f"the unit's environment: {' '.join(f'{k}={v}' for k, v in unit_environment().items())}:")
    print(f"  - RSS after start {rss[0]:.1f} MiB, after 1 h {rss[min(1, rss.size - 1)]:.1f} MiB, after "
          f"{h[-1]:.0f} h {rss[-1]:.1f} MiB, max {rss.max():.1f} MiB; slope over the second half "
          f"{slope * 1024:.1f} KiB per plant hour")


def cmd_safety(args: argparse.Namespace) -> None:
    from tests.safety.test_daemon_integration import (
        FAILED_HEATER,
        FAILED_SENSOR,
        FAULT_T_S,
        WINDOW,
        Scenario,
        open_heater,
        open_sensor,
        run_scenario,
    )
    comps = build_components(DaemonConfig())
    t_end = WINDOW[1]
    runs = {
        "healthy": Scenario("healthy", t_end),
        f"T{FAILED_SENSOR} open at {FAULT_T_S['sensor']:.0f} s": Scenario(
            "sensor", t_end, {FAULT_T_S["sensor"]: open_sensor(FAILED_SENSOR)}),
        f"{FAILED_HEATER} open at {FAULT_T_S['heater']:.0f} s, excluded (Umax = 0)": Scenario(
            "excl", t_end, {FAULT_T_S["heater"]: open_heater(FAILED_HEATER)}),
        f"{FAILED_HEATER} open at {FAULT_T_S['heater']:.0f} s, not excluded": Scenario(
            "kept", t_end, {FAULT_T_S["heater"]: open_heater(FAILED_HEATER)}, exclude_heaters=False),
    }
    print(f"True spread (max - min of the noiseless plant at the 14 thermocouple positions) over "
          f"{WINDOW[0]:.0f}..{WINDOW[1]:.0f} s of a ramp to 120 C and its hold, controller `{comps.controller_name}`:")
    print("| run | mean spread | max spread | fault seen | other alarms raised (first time, recipe s) "
          "| mode at the end |")
    print("|---|---|---|---|---|---|")
    detect = ("sensor_open", "heater_open", "sensors_insufficient")
    for name, sc in runs.items():
        with tempfile.TemporaryDirectory() as d:
            r = run_scenario(Path(d), comps, sc)
        mean, mx = r.spread()
        t_fault = min(sc.faults) if sc.faults else None
        seen = ", ".join(f"`{k}` +{v - t_fault:.0f} s" for k, v in r.first_event_t.items()
                         if t_fault is not None and k.split(":")[0] in detect) or "-"
        other = ", ".join(f"`{k}` {v:.0f}" for k, v in r.first_event_t.items()
                          if k.split(":")[0] not in detect) or "none"
        print(f"| {name} | {mean:.2f} C | {mx:.2f} C | {seen} | {other} | {r.status['mode']} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    """Parse the subcommand and print its figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("cycle")
    c.add_argument("--cycles", type=int, default=60)
    c.add_argument("--series", type=Path, default=None, help="write each cycle's figures (s) to this JSON file")
    s = sub.add_parser("supervision")
    s.add_argument("--ticks", type=int, default=1500)
    for q, what in ((c, "cycles"), (s, "ticks")):
        q.add_argument("--profile", type=Path, default=None, help=f"profile the {what} (cProfile) into this file")
        q.add_argument("--in-process", action="store_true",
                       help="serve the station from the bench's own event loop (the old measurement)")
        q.add_argument("--pipeline-reads", action="store_true",
                       help="the driver's pipeline_reads option against a station that queues pipelined requests")
    r = sub.add_parser("rss")
    r.add_argument("--plant-hours", type=float, default=24.0)
    r.add_argument("--time-scale", type=float, default=100.0)
    r.add_argument("--daemon-python", type=Path, default=None,
                   help="run `rtmd run` with this interpreter (a daemon-only install's; default: this one)")
    sub.add_parser("safety")
    args = p.parse_args(argv)
    print(f"(BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f})")
    {"cycle": cmd_cycle, "supervision": cmd_supervision, "rss": cmd_rss, "safety": cmd_safety}[args.what](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
