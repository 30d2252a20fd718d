"""The CAN path of the fault matrix, in one process on python-can's virtual bus.

python-can's ``virtual`` interface only connects buses of one process, so the CAN cases run the
daemon (:class:`rtmd.daemon.service.Daemon`, its own monotonic schedule, operator socket and
records) and the simulated station (:class:`rtmd.drivers.sim.StationModel` behind
:class:`rtmd.drivers.can_node.StationCanNode`, driven by a :class:`rtmd.drivers.sim.ModelClock`) in one
event loop, joined by a virtual channel of their own. The daemon builds its station from its
configuration (``backend = "can"``, ``interface = "virtual"``), as ``rtmd run`` would. Faults are
injected through the same station fault API as the Modbus matrix
(:func:`rtmd.reliability.fault_channel.handle_request`), plus two that only exist in process:
the daemon's side of the bus going down (``bus_down``) and a control cycle that hangs in its
worker thread while the event loop (and with it the CAN heartbeat task) lives on (``hang_cycle``).

Time scale: the CAN head's watchdog is fixed at :data:`rtmd.drivers.can.CAN_WATCHDOG_S` (10 s) and
the daemon refuses a watchdog shorter than ``service.min_watchdog_wall_s`` (1 s) of wall time,
so the highest time scale is 10 (:data:`CAN_TIME_SCALE`). Measured as the Modbus matrix: the
heaters-off time from the station's own outputs (a :class:`HeaterOutputTracker` on the model),
the alarms from the daemon's active alarms (polled), the records from the database.
Times are plant (station) seconds unless named ``_wall``.
"""
from __future__ import annotations

import asyncio
import itertools
import math
import os
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import structlog

from rtmd.drivers.can import CAN_WATCHDOG_S, CanStation
from rtmd.reliability.cases import Expectation, FaultCase, Step
from rtmd.reliability.fault_channel import HeaterOutputTracker, handle_request
from rtmd.reliability.measure import CaseResult, heaters_off_delay, judge
from rtmd.reliability.runner import MATRIX_RATE_LIMIT, STATION_PLANT_CYCLES, records_check

__all__ = [
    "CAN_TIME_SCALE", "CAN_SUPERVISION_S", "CAN_LIVENESS_S", "CanFaultCase", "CAN_CASES", "can_case_by_name",
    "can_daemon_config", "run_can_case", "run_can_matrix",
]

#: Shortest station watchdog in wall time the daemon accepts (``service.min_watchdog_wall_s`` default), s.
MIN_WATCHDOG_WALL_S = 1.0
#: Time scale of the CAN cases: the fixed 10 s CAN watchdog at the daemon's 1 s wall-time floor.
CAN_TIME_SCALE = CAN_WATCHDOG_S / MIN_WATCHDOG_WALL_S
#: Supervision period of the CAN daemon, plant s (the config needs watchdog > 2 supervision periods).
CAN_SUPERVISION_S = 2.0
#: Control period of the CAN daemon, plant s.
CAN_TS_S = 200.0
#: ``station.options.liveness_s`` of the cases that set it: the CAN heartbeat task stops this long
#: after the last watchdog kick of an alive loop (two supervision ticks missed), plant s.
CAN_LIVENESS_S = 2.0 * CAN_SUPERVISION_S
#: The daemon stops kicking once its last successful cycle is older than 1.5 Ts
#: (:data:`rtmd.daemon.service.ALIVE_FACTOR`), plant s.
CAN_ALIVE_S = 1.5 * CAN_TS_S
#: PWM allowance: a zero duty takes effect within one 2 s PWM cycle, two for the cycle in progress, plant s.
PWM_ALLOWANCE_S = 2.0 * 2.0
#: Heaters off by the station's own watchdog after the last heartbeat it applied, plant s.
CAN_WATCHDOG_OFF_S = CAN_WATCHDOG_S + CAN_SUPERVISION_S + PWM_ALLOWANCE_S
#: Burst allowance of the daemon's CAN frame staleness in this bench, wall s (``station.options.stale_margin_s``
#: = this x the time scale). The station shares the daemon's process and GIL here, and the daemon's
#: first solve holds it for longer than the default 20 ms (0.2 station s at S = 10: every temperature
#: frame went stale at once and tripped sensors_insufficient on a healthy bench); 2 station s is still
#: a fifth of the CAN watchdog.
CAN_BENCH_BURST_WALL_S = 0.2
#: How late the station of the start case begins to send, wall s (5 periods of the 0x184 frame at S = 1).
STATION_LATE_WALL_S = 0.5
#: Poll period of the runner (alarms, station state), wall s.
POLL_WALL_S = 0.02
#: Wall time allowed for the daemon's start and the first heating, s.
START_TIMEOUT_WALL_S = 60.0
#: Wall time the stopping daemon may take, s.
STOP_TIMEOUT_WALL_S = 30.0
#: Wall period of the model clock's ticks, s.
CLOCK_TICK_WALL_S = 0.005

_channels = itertools.count()


@dataclass(frozen=True)
class CanFaultCase(FaultCase):
    """A CAN row of the matrix: a :class:`FaultCase` plus the daemon's ``station.options`` extras.

    Step kinds: ``station`` (the fault API, as on Modbus), ``bus_down`` (the daemon's CAN bus is
    shut down: its cable cut), ``hang_cycle`` (the controller's step blocks in its worker thread
    until the end of the case). ``station_late_wall_s``: a start case without steps: the station's
    CAN node starts sending this long (wall s) after the daemon was started, as when both boot together.
    """

    station_options: dict[str, Any] = field(default_factory=dict)
    station_late_wall_s: float | None = None


_TRIPS = ("sensors_insufficient", "bus_loss", "station_stale", "watchdog_tripped", "control_cycle_failed",
          "supervision_failed", "sensor_stale")
_LOSS_ALARMS = ("station_stale", "bus_loss", "control_cycle_failed", "watchdog_tripped", "sensors_insufficient",
                "sensor_stale")

CAN_CASES: tuple[CanFaultCase, ...] = (
    CanFaultCase("can_tc_open", "CAN: thermocouple T1 (control) open circuit",
                 "sensor_open:T1 alarm, T1 masked, control continues on 5 sensors, no trip",
                 (Step(0.0, "station", "set_sensor_fault", {"channel": 1, "kind": "open"}),),
                 Expectation(alarms=("sensor_open",), no_alarms=_TRIPS, degraded=True),
                 fault_after_s=20.0, observe_s=CAN_TS_S),
    CanFaultCase("can_stall_30s", "CAN: station silent 30 s (sends nothing, applies nothing)",
                 "the CAN head's fixed 10 s watchdog drops the heaters (no heartbeat applied); the daemon sees "
                 "stale frames and latches; heaters stay off after the station comes back",
                 (Step(0.0, "station", "stall", {"duration_s": 30.0}),),
                 Expectation(heaters_off_within_s=CAN_WATCHDOG_OFF_S, alarms=_LOSS_ALARMS, off_at_end=True),
                 fault_after_s=60.0, observe_s=90.0),
    CanFaultCase("can_garbled", "CAN: station sends garbled frames (wrong length) from the fault on",
                 "the daemon drops every garbled frame (counted), its readings go stale: trip, enable dropped "
                 "(the station still applies 0x206) within the 10 s watchdog",
                 (Step(0.0, "station", "set_answer_mode", {"mode": "garbage"}),),
                 Expectation(heaters_off_within_s=CAN_WATCHDOG_OFF_S, alarms=_LOSS_ALARMS, off_at_end=True),
                 fault_after_s=60.0, observe_s=60.0),
    CanFaultCase("can_power_cycle", "CAN: station power-cycles (enable off, CAN watchdog 10 s, heartbeat 0)",
                 "heaters off at once (station defaults); the daemon latches a fault and does not re-enable",
                 (Step(0.0, "station", "power_cycle", {}),),
                 Expectation(heaters_off_within_s=1.0, alarms=("",), off_at_end=True),
                 fault_after_s=60.0, observe_s=60.0),
    CanFaultCase("can_bus_down", "CAN: the daemon's side of the bus goes down (cable cut: sends fail, "
                 "nothing received)",
                 "no heartbeat reaches the station: its 10 s watchdog drops the heaters; the daemon's sends fail "
                 "and its frames go stale: trip, latched",
                 (Step(0.0, "bus_down"),),
                 Expectation(heaters_off_within_s=CAN_WATCHDOG_OFF_S, alarms=_LOSS_ALARMS, off_at_end=True),
                 fault_after_s=60.0, observe_s=60.0),
    CanFaultCase("can_cycle_hung", "CAN: a control cycle hangs in its worker thread (event loop alive), "
                 "default station options (liveness_s unset)",
                 "loss of control: the daemon stops kicking after 1.5 Ts, and the heaters must be off within the "
                 "10 s CAN watchdog after that (issue 10: heaters off within the watchdog after every loss of "
                 "control)",
                 (Step(0.0, "hang_cycle"),),
                 Expectation(heaters_off_within_s=CAN_ALIVE_S + CAN_WATCHDOG_OFF_S, off_at_end=True),
                 fault_after_s=60.0, observe_s=CAN_ALIVE_S + 3 * CAN_WATCHDOG_OFF_S),
    CanFaultCase("can_cycle_hung_liveness", "CAN: a control cycle hangs in its worker thread, "
                 f"station.options.liveness_s = {CAN_LIVENESS_S:g} s",
                 "the daemon stops kicking 1.5 Ts after its last good cycle; the heartbeat task stops "
                 f"{CAN_LIVENESS_S:g} s later and the 10 s CAN watchdog drops the heaters",
                 (Step(0.0, "hang_cycle"),),
                 Expectation(heaters_off_within_s=CAN_ALIVE_S + CAN_LIVENESS_S + CAN_WATCHDOG_OFF_S,
                             off_at_end=True),
                 fault_after_s=60.0, observe_s=CAN_ALIVE_S + 3 * CAN_WATCHDOG_OFF_S,
                 station_options={"liveness_s": CAN_LIVENESS_S}),
    CanFaultCase("can_start_before_station", "CAN: the daemon starts before the station's first frame "
                 f"(the node starts sending {STATION_LATE_WALL_S:g} s of wall time later, as at a common boot)",
                 "the daemon waits for (or retries) the station's first frames, then starts the recipe: control "
                 "runs, no alarm",
                 (), Expectation(no_alarms=_TRIPS, degraded=True), fault_after_s=0.0, observe_s=CAN_TS_S / 2,
                 station_late_wall_s=STATION_LATE_WALL_S),
)


def can_case_by_name(name: str) -> CanFaultCase:
    """The CAN case called ``name``; a clear error listing the known names otherwise."""
    for c in CAN_CASES:
        if c.name == name:
            return c
    raise ValueError(f"unknown CAN fault case {name!r}; known: {', '.join(c.name for c in CAN_CASES)}")


def can_daemon_config(state: Path, channel: str, options: dict[str, Any] | None = None) -> Path:
    """Write the CAN daemon's config into ``state`` (recipe S1 at once, no resume); return its path."""
    opts = {"stale_margin_s": CAN_BENCH_BURST_WALL_S * CAN_TIME_SCALE, **(options or {})}
    extra = "".join(f"{k} = {v!r}\n" for k, v in opts.items())
    cfg = state / "rtmd.toml"
    cfg.write_text(f"""# generated by rtmd.reliability.can_matrix
[station]
backend = "can"
watchdog_timeout_s = {CAN_WATCHDOG_S}
[station.options]
interface = "virtual"
channel = "{channel}"
{extra}[model]
Ts_s = {CAN_TS_S}
[controller]
variant = "symmetric"
duty_rate_limit = {MATRIX_RATE_LIMIT}
[service]
supervision_period_s = {CAN_SUPERVISION_S}
time_scale = {CAN_TIME_SCALE}
state_directory = "{state}"
resume_within_wall_s = 0.0
autostart_recipe = "S1"
[metrics]
enabled = false
[records]
path = "rtmd-records.sqlite"
[operator]
socket_path = "rtmd.sock"
""")
    return cfg


@lru_cache(maxsize=1)
def _components(cfg_text_key: str) -> Any:
    """The daemon's pure parts (mold, ROM, controller factories), built once per process."""
    from rtmd.daemon.config import load_config
    from rtmd.daemon.service import build_components

    return build_components(load_config(Path(cfg_text_key)))


class _AlarmWatch:
    """Station time (s) at which each alarm key of the daemon was first seen active."""

    def __init__(self) -> None:
        self.first: dict[str, float] = {}

    def poll(self, loop: Any, t_s: float) -> None:
        keys = list(loop.alarm_messages())
        if loop.fault is not None:
            keys += list(loop.fault.keys)
        for k in keys:
            if k and k not in self.first:
                self.first[k] = t_s


async def _run_case(case: CanFaultCase, state: Path) -> CaseResult:
    import can

    from rtmd.daemon.config import load_config
    from rtmd.daemon.service import Daemon
    from rtmd.drivers.can_node import StationCanNode
    from rtmd.drivers.sim import ModelClock, build_station_model

    r = CaseResult(name=case.name)
    channel = f"rtmd-rel-{os.getpid()}-{next(_channels)}"
    cfg_path = can_daemon_config(state, channel, case.station_options)
    cfg = load_config(cfg_path)
    # the daemon's parts first: a CAN head whose watchdog (fixed 10 s) ran while they were built would
    # have tripped before the daemon's first heartbeat
    daemon = Daemon(cfg, time_scale=CAN_TIME_SCALE, components=_components(str(cfg_path)))
    model = build_station_model("S1", resolution="test", plant_cycles_per_step=STATION_PLANT_CYCLES)
    # the first plant step factorizes the conduction matrix: before the clock runs (as rtmd station)
    model.advance(model.plant_cycles_per_step * model.timing.pwm_cycle_s)
    tracker = HeaterOutputTracker()
    model.tick_listeners.append(tracker)
    node_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    node = StationCanNode(model, node_bus)
    model.reset_watchdog()
    aio = asyncio.get_running_loop()
    clock = ModelClock(model, time_scale=CAN_TIME_SCALE, tick_wall_s=CLOCK_TICK_WALL_S)
    clock.on_advance.append(node.pump)
    if case.station_late_wall_s is not None:
        return await _run_start_case(case, r, daemon, model, tracker, node, node_bus, clock, state)
    node.start(aio)
    clock.start()
    hang = threading.Event()
    watch = _AlarmWatch()
    task = aio.create_task(daemon.run())

    async def until(pred: Any, timeout_wall_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_wall_s
        while not pred():
            if task.done():
                raise RuntimeError(f"the daemon ended while waiting for {what}: {task.exception()!r}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout_wall_s:g} s wall waiting for {what}")
            watch.poll(daemon.loop, model.time_s)
            await asyncio.sleep(POLL_WALL_S)

    try:
        await until(lambda: bool(tracker.changes), START_TIMEOUT_WALL_S, "heaters energised")
        t_fault = tracker.changes[0][0] + case.fault_after_s
        t_actual: float | None = None
        for step in case.steps:
            await until(lambda step=step: model.time_s >= t_fault + step.at_s, START_TIMEOUT_WALL_S
                        + (case.fault_after_s + step.at_s) / CAN_TIME_SCALE, "the fault time")
            if t_actual is None:
                watch.first.clear()  # alarms before the fault do not count
            if step.kind == "station":
                res = handle_request(model, tracker, {"cmd": "fault", "method": step.method, "args": step.args})
                if not res["ok"]:
                    raise RuntimeError(f"station refused the fault: {res['error']}")
            elif step.kind == "bus_down":
                station = daemon.loop.station
                assert isinstance(station, CanStation) and station.bus is not None  # CAN backend, connected
                station.bus.shutdown()
            elif step.kind == "hang_cycle":
                ctl = daemon.loop.controller
                real_step = ctl.step

                def hung_step(inputs: Any, _real: Any = real_step) -> Any:
                    hang.wait()
                    return _real(inputs)

                ctl.step = hung_step  # type: ignore[method-assign]  # the fault: the next solve blocks in its thread
            else:
                raise ValueError(f"step kind {step.kind!r} is not available on the CAN path")
            t_actual = model.time_s if t_actual is None else t_actual
        assert t_actual is not None
        t_end = t_actual + case.observe_s
        await until(lambda: model.time_s >= t_end, START_TIMEOUT_WALL_S + case.observe_s / CAN_TIME_SCALE,
                    "the end of the observation")
        watch.poll(daemon.loop, model.time_s)
        r.heaters_off_s = heaters_off_delay(tracker.changes, t_actual, model.time_s)
        r.off_at_end = not tracker.energised
        r.alarms = list(watch.first)
        firsts = [t for k, t in watch.first.items() if any(k.startswith(p) for p in case.expect.alarms)]
        r.alarm_s = (min(firsts) - t_actual) if firsts and case.expect.alarms else None
        mode = daemon.loop.mode
        r.degraded = mode == "auto" and tracker.energised and r.heaters_off_s is None
        st = daemon.loop.station
        assert isinstance(st, CanStation)  # the CAN matrix runs the daemon on its CAN backend
        r.note = f"daemon mode at end: {mode}; watchdog tripped: {model.watchdog_tripped}"
        r.detail = (f"frames received by the daemon {st.store.received}, wrong length {st.store.wrong_length}; "
                    f"heartbeats sent {st.heartbeats_sent}")
    except (TimeoutError, RuntimeError, OSError) as err:
        r.note = f"runner error: {type(err).__name__}: {err}"
        r.records_ok = False
    finally:
        daemon.request_stop("matrix case over")
        # a hung solve is released only once the daemon has switched the heaters off and closed the
        # loop to writes, so the cycle it finishes cannot energise anything
        deadline = time.monotonic() + STOP_TIMEOUT_WALL_S
        while not daemon.loop.closed and not task.done() and time.monotonic() < deadline:
            await asyncio.sleep(POLL_WALL_S)
        hang.set()
        try:
            rc = await asyncio.wait_for(task, STOP_TIMEOUT_WALL_S)
            if rc != 0:
                r.note += f"; daemon exit {rc}"
        except Exception as err:
            r.note += f"; daemon stop failed: {type(err).__name__}: {err}"
            r.records_ok = False
        await clock.stop()
        node.stop()
        node_bus.shutdown()
    if r.records_ok:
        r.records_ok, r.records_note = records_check(state / "rtmd-records.sqlite")
    else:
        r.records_note = r.note
    return r


async def _run_start_case(case: CanFaultCase, r: CaseResult, daemon: Any, model: Any, tracker: HeaterOutputTracker,
                          node: Any, node_bus: Any, clock: Any, state: Path) -> CaseResult:
    """A start case: the daemon first, the station's node and clock ``case.station_late_wall_s`` later."""
    aio = asyncio.get_running_loop()
    task = aio.create_task(daemon.run())
    watch = _AlarmWatch()
    await asyncio.sleep(float(case.station_late_wall_s or 0.0))
    node.start(aio)
    clock.start()
    t_start = model.time_s
    deadline = time.monotonic() + START_TIMEOUT_WALL_S + case.observe_s / CAN_TIME_SCALE
    while model.time_s < t_start + case.observe_s and not task.done() and time.monotonic() < deadline:
        watch.poll(daemon.loop, model.time_s)
        await asyncio.sleep(POLL_WALL_S)
    r.ever_enabled = bool(tracker.changes)
    # never enabled: there was nothing to switch off (the measured column says so)
    r.heaters_off_s = heaters_off_delay(tracker.changes, t_start, model.time_s) if r.ever_enabled else None
    r.off_at_end = not tracker.energised
    r.alarms = list(watch.first)
    r.degraded = daemon.loop.mode == "auto" and tracker.energised and r.heaters_off_s is None
    if task.done():
        err = task.exception()
        r.daemon_rc = 0 if err is None else 1
        r.detail = "the daemon ended at startup" + ("" if err is None else f": {type(err).__name__}: {err}")
        r.note = f"heaters {'enabled' if r.ever_enabled else 'never enabled'}"
    else:
        r.note = f"daemon mode at end: {daemon.loop.mode}"
        daemon.request_stop("matrix case over")
        try:
            await asyncio.wait_for(task, STOP_TIMEOUT_WALL_S)
        except Exception as err:
            r.note += f"; daemon stop failed: {type(err).__name__}: {err}"
    await clock.stop()
    node.stop()
    node_bus.shutdown()
    r.records_ok, r.records_note = records_check(state / "rtmd-records.sqlite")
    return r


def run_can_case(case: CanFaultCase, *, workdir: Path | None = None, keep: bool = False) -> CaseResult:
    """Run one CAN case in a fresh event loop and return its judged :class:`CaseResult`."""
    root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="rtmd-rel-can-"))
    root.mkdir(parents=True, exist_ok=True)
    state = Path(tempfile.mkdtemp(prefix=f"{case.name[:12]}-", dir=root))  # a Unix socket path < 108 bytes
    wall0 = time.monotonic()
    saved = structlog.get_config()
    with open(state / "daemon.log", "w") as fh:
        # the in-process daemon's JSON log lines go to the case's file, not into the runner's output
        structlog.configure(processors=[structlog.processors.add_log_level,
                                        structlog.processors.TimeStamper(fmt="iso", utc=True),
                                        structlog.processors.JSONRenderer(default=str)],
                            logger_factory=structlog.PrintLoggerFactory(file=fh), cache_logger_on_first_use=False)
        try:
            r = asyncio.run(_run_case(case, state))
        finally:
            structlog.configure(**saved)
    r.wall_s = time.monotonic() - wall0
    judge(case.expect, r)
    if not keep and r.passed:
        shutil.rmtree(state, ignore_errors=True)
    else:
        r.note += f" (records in {state})"
    return r


def run_can_matrix(cases: list[CanFaultCase], *, workdir: Path | None = None, keep: bool = False,
                   progress: Any = None) -> list[CaseResult]:
    """Run ``cases`` one after the other; ``progress(result)`` after each."""
    out = []
    for c in cases:
        res = run_can_case(c, workdir=workdir, keep=keep)
        out.append(res)
        if progress is not None:
            progress(res)
    return out


assert math.isclose(CAN_TIME_SCALE * MIN_WATCHDOG_WALL_S, CAN_WATCHDOG_S)
