"""The fault matrix: one :class:`FaultCase` per fault, with the outcome it must show.

Each case starts a normal S1 run (the daemon's recipe S1 against the simulated station over
Modbus TCP), waits until the heaters are energised, then at ``fault_after_s`` plant seconds
later applies its :class:`Step` s (a station fault through the fault channel, a signal to
the daemon, a restart), observes for ``observe_s`` plant seconds and checks
:class:`Expectation`. Cases with ``start`` set never get that far: the daemon must refuse to
start and the heaters must never be enabled.

Times are plant (= station) seconds; the station watchdog of the matrix is
:data:`MATRIX_WATCHDOG_S`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from rtmd.daemon.metrics import SATURATED_DUTY  # a recorded duty at or above it is full duty

__all__ = [
    "MATRIX_WATCHDOG_S", "MATRIX_SUPERVISION_S", "MATRIX_BUS_LOSS_S", "DRIFT_5C_PER_H", "SATURATED_DUTY",
    "WEAK_HEATER_POWER_SCALE", "MATRIX_TS_S", "WATCHDOG_PLUS_TICK_S", "HOSTILE_CASES",
    "Step", "Expectation", "FaultCase", "CASES", "case_by_name",
]

#: Station watchdog of the matrix, plant s (the daemon arms it; heaters off within it after any loss of control).
MATRIX_WATCHDOG_S = 300.0
#: Supervision period of the matrix daemon, plant s.
MATRIX_SUPERVISION_S = 10.0
#: Failed reads for this long count as a bus loss, plant s.
MATRIX_BUS_LOSS_S = 200.0
#: Slow thermocouple drift of the matrix: +5 C per hour, C/s.
DRIFT_5C_PER_H = 5.0 / 3600.0
#: A trip the safety layer latches on its tick acts within one supervision period plus the
#: 2 s PWM cycle in which a zero duty takes effect, plant s.
ONE_TICK_S = MATRIX_SUPERVISION_S + 2.0 * 2.0
#: A trip on a condition that must last (contactor feedback 2 s) is seen by the tick after the one
#: that first saw it: two supervision periods plus the PWM allowance, plant s.
TWO_TICKS_S = 2.0 * MATRIX_SUPERVISION_S + 2.0 * 2.0
#: Issue 14: after any fault that makes the mold unsafe the heaters are off within the station's
#: watchdog timeout plus one supervision tick (and the 2 s PWM cycles in which a zero duty takes effect),
#: even when the station refuses the daemon's off-writes or turns its outputs back on.
WATCHDOG_PLUS_TICK_S = MATRIX_WATCHDOG_S + ONE_TICK_S
#: A frozen heartbeat: the first read after the freeze may still carry the last increment (one tick),
#: the driver refuses the reads once the heartbeat has stood still for the safety layer's
#: heartbeat_timeout_s (the daemon gives the driver that limit: two ticks at the matrix's 10 s tick),
#: seen by the next read (one tick), plus the PWM allowance. Far inside the watchdog + one tick that
#: every case must meet.
STALE_BOUND_S = 4.0 * MATRIX_SUPERVISION_S + 2.0 * 2.0
#: Plant s between the trip and a second master forcing the outputs back on (case outputs_forced_on).
FORCED_ON_AFTER_TRIP_S = 100.0
#: The simulated station's default re-arm limit of the safety layer (safety.watchdog_rearm_max_failures).
REARM_LIMIT = 3
#: Power factor of the weak-heater case: every heater at 60 % of its rated power. The S1 ramp
#: (2 C/min) needs C * 2 C/min + L(100 C) = 8.2 + 0.7 = 8.9 kW at 100 C (docs/safety.md: C = 247 kJ/K);
#: 60 % of the 10.6 kW installed is 6.4 kW, 72 % of that: the mold heats at most 1.4 C/min there.
WEAK_HEATER_POWER_SCALE = 0.6
#: Control period of the matrix daemon (model.Ts_s of the generated config), plant s.
MATRIX_TS_S = 200.0
#: A failure found by the next control cycle acts within one Ts plus the PWM cycle, plant s.
ONE_CYCLE_S = MATRIX_TS_S + 2.0 * 2.0
#: A fault half-way between two control cycles (plant s after the first write): the next cycle comes
#: about Ts / 2 later, so "within one Ts" holds with half a period of margin for the cycle's own time.
MID_PERIOD_FAULT_S = 2.5 * MATRIX_TS_S
#: The weak-heater case's lag grows all through its observation, so every cycle after the fault asks
#: for full duty but the ones the duty rate limit (0.5 per cycle) needs to get there: at least 80 %.
WEAK_MIN_SATURATION = 0.8
#: The checks a healthy but weak mold must never trip (heat arrives, the currents are not near 0).
_WEAK_FALSE_TRIPS = ("loop_break", "runaway", "heater_open", "heater_stuck_on", "overtemp")

StepKind = Literal["station", "signal", "restart", "clock_jump", "disk_full",
                   "bus_down", "hang_cycle"]  # the last two: the CAN matrix (rtmd.reliability.can_matrix)
StartKind = Literal["normal", "corrupt_rom", "config_error", "records_unwritable", "station_late"]


@dataclass(frozen=True)
class Step:
    """One scripted action at ``at_s`` plant s after the fault time.

    kind : ``station`` (call ``method(**args)`` of the station's fault API), ``signal`` (send
        ``args["signal"]``, e.g. ``"SIGKILL"``, to the daemon), ``restart`` (start the daemon again),
        ``clock_jump`` (step the daemon's wall clock by ``args["offset_s"]`` wall s:
        :mod:`rtmd.reliability.clock_jump`), ``disk_full`` (from now on every write of the daemon to
        a regular file past ``args.get("limit_bytes", 0)`` bytes fails, EFBIG: ``RLIMIT_FSIZE`` set on
        the running daemon, which binds root too; its stdout is relayed through a pipe, as under systemd).
    """

    at_s: float
    kind: StepKind
    method: str | None = None
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Expectation:
    """What a case must show.

    heaters_off_within_s : heaters de-energised within this many plant s of the fault
        (None: they must stay energised: control continues).
    alarms : at least one alarm whose code starts with one of these (empty: none required).
    no_alarms : none of these codes may be raised (false trips).
    degraded : control must continue (daemon in ``auto`` at the end, heaters energised).
    off_at_end : heaters must be off at the end of the observation (no automatic re-enable).
    daemon_refuses : the daemon must exit non-zero at start and the heaters never be enabled.
    off_after_alarm_s : heaters de-energised within this many plant s of the first expected alarm
        (a trip acts on its tick), None: not checked.
    min_saturation : at least this fraction of the heater duties recorded after the fault at full
        duty (:data:`SATURATED_DUTY`): the controller asks for all the power there is (None: not checked).
    """

    heaters_off_within_s: float | None = None
    alarms: tuple[str, ...] = ()
    no_alarms: tuple[str, ...] = ()
    degraded: bool = False
    off_at_end: bool = False
    daemon_refuses: bool = False
    off_after_alarm_s: float | None = None
    min_saturation: float | None = None


@dataclass(frozen=True)
class FaultCase:
    """A row of the fault matrix.

    name : short identifier (``--cases`` selects by it).
    fault : what is injected, in words.
    expected : the expected outcome, in words (the report's column).
    steps : the scripted actions (times after the fault time).
    expect : the checked expectation.
    fault_after_s : plant s after the heaters were first energised (a normal run) to the fault.
    observe_s : plant s observed after the fault.
    start : how the daemon is started (a broken configuration, ROM or records path).
    hot_start_c : start the plant from a saved state at about this mean temperature, C (None: ambient).
    stop_at_end : stop the daemon with SIGTERM at the end of the observation and measure its exit status.
    fault_step : index of the step that is the fault the heaters-off time is measured from (the steps
        before it set the scene, e.g. a trip before a second master forces the outputs on).
    """

    name: str
    fault: str
    expected: str
    steps: tuple[Step, ...] = ()
    expect: Expectation = Expectation()
    fault_after_s: float = 400.0
    observe_s: float = 800.0
    start: StartKind = "normal"
    hot_start_c: float | None = None
    stop_at_end: bool = False
    fault_step: int = 0


def _sensor(channel: int, kind: str, **extra: Any) -> Step:
    return Step(0.0, "station", "set_sensor_fault", {"channel": channel, "kind": kind, **extra})


_TRIPS = ("sensors_insufficient", "bus_loss", "station_stale", "watchdog_tripped", "control_cycle_failed",
          "supervision_failed", "records_unwritable")

CASES: tuple[FaultCase, ...] = (
    FaultCase("tc_open", "thermocouple T1 (control) open circuit",
              "sensor_open:T1 alarm, T1 masked, control continues on 5 sensors, no trip",
              (_sensor(1, "open"),),
              Expectation(alarms=("sensor_open",), no_alarms=_TRIPS, degraded=True)),
    FaultCase("tc_short", "thermocouple T2 (control) short circuit",
              "sensor_short:T2 alarm, T2 masked, control continues, no trip",
              (_sensor(2, "short"),),
              Expectation(alarms=("sensor_short",), no_alarms=_TRIPS, degraded=True)),
    FaultCase("tc_stuck", "thermocouple T3 (control) stuck at its last count",
              "sensor_stuck:T3 within the frozen window (60 ticks: 600 s at the 10 s tick) while its heaters work, "
              "masked, control continues",
              (_sensor(3, "stuck"),),
              Expectation(alarms=("sensor_stuck",), no_alarms=_TRIPS, degraded=True)),
    FaultCase("tc_drift", "thermocouple T4 (control) drifting +5 C/h for 1 h",
              "no false trip; control continues (a 5 C/h drift is below the plausibility bands)",
              (_sensor(4, "drift", drift_c_per_s=DRIFT_5C_PER_H),),
              Expectation(no_alarms=_TRIPS, degraded=True), observe_s=3600.0),
    FaultCase("tc_two_failed", "thermocouples T1 and T2 (control) open",
              "two sensor_open alarms, control continues on 4 sensors (min_healthy_control = 4)",
              (_sensor(1, "open"), _sensor(2, "open")),
              Expectation(alarms=("sensor_open",), no_alarms=_TRIPS, degraded=True)),
    FaultCase("tc_three_failed", "thermocouples T1, T2 and T3 (control) open",
              "sensors_insufficient trip on the next tick: heaters off, latched",
              (_sensor(1, "open"), _sensor(2, "open"), _sensor(3, "open")),
              Expectation(heaters_off_within_s=ONE_TICK_S, alarms=("sensors_insufficient",), off_at_end=True,
                          off_after_alarm_s=ONE_TICK_S)),
    FaultCase("heater_open_cartridge", "cartridge U5 open circuit",
              "heater_open:U5 within two PWM cycles of a duty > 20 %, U5 excluded, control continues",
              (Step(0.0, "station", "set_heater_fault", {"heater": "U5", "fault": "open"}),),
              Expectation(alarms=("heater_open",), no_alarms=_TRIPS, degraded=True)),
    FaultCase("heater_open_belt", "belt U17 open circuit",
              "heater_open:U17, U17 excluded, control continues",
              (Step(0.0, "station", "set_heater_fault", {"heater": "U17", "fault": "open"}),),
              Expectation(alarms=("heater_open",), no_alarms=_TRIPS, degraded=True)),
    FaultCase("estop", "e-stop pressed, released 300 s later",
              "station drops the enable at once; estop trip latched; heaters stay off after the release",
              (Step(0.0, "station", "set_estop", {"pressed": True}),
               Step(300.0, "station", "set_estop", {"pressed": False})),
              Expectation(heaters_off_within_s=1.0, alarms=("estop",), off_at_end=True)),
    FaultCase("contactor_mismatch", "contactor feedback reads open while enabled",
              "contactor_mismatch trip once the mismatch has lasted 2 s (seen by the second tick): enable dropped, "
              "latched",
              (Step(0.0, "station", "force_contactor", {"closed": False}),),
              Expectation(heaters_off_within_s=TWO_TICKS_S, alarms=("contactor_mismatch",), off_at_end=True,
                          off_after_alarm_s=ONE_TICK_S)),
    FaultCase("stall_5s", "station stalls 5 s (no answers, no refresh)",
              "ride through: reads retried, no trip, control continues",
              (Step(0.0, "station", "stall", {"duration_s": 5.0}),),
              Expectation(no_alarms=_TRIPS, degraded=True)),
    FaultCase("stall_30s", "station stalls 30 s",
              "ride through: shorter than station.bus_loss_timeout_s (200 s), reads retried, no trip, control "
              "continues; the station watchdog (300 s) covers the gap",
              (Step(0.0, "station", "stall", {"duration_s": 30.0}),),
              Expectation(no_alarms=_TRIPS, degraded=True)),
    FaultCase("stall_10min", "station stalls 10 min",
              "station watchdog drops the heaters within 300 s; trip latched after the stall",
              (Step(0.0, "station", "stall", {"duration_s": 600.0}),),
              Expectation(heaters_off_within_s=MATRIX_WATCHDOG_S, alarms=("station_stale", "bus_loss",
                                                                          "control_cycle_failed",
                                                                          "watchdog_tripped"),
                          off_at_end=True), observe_s=1000.0),
    FaultCase("power_cycle", "station power-cycles (enable off, watchdog 10 s default, heartbeat 0)",
              "heaters off at once (station defaults); daemon latches a fault and does not re-enable",
              (Step(0.0, "station", "power_cycle", {}),),
              Expectation(heaters_off_within_s=1.0, alarms=("",), off_at_end=True)),
    FaultCase("answer_exception", "station answers every request with Modbus exception 4",
              "reads and writes fail: trip; the unkicked station watchdog drops the heaters within 300 s",
              (Step(0.0, "station", "set_answer_mode", {"mode": "exception"}),),
              Expectation(heaters_off_within_s=MATRIX_WATCHDOG_S,
                          alarms=("bus_loss", "control_cycle_failed", "station_stale", "watchdog_tripped"),
                          off_at_end=True)),
    FaultCase("answer_garbage", "station answers with garbage bytes",
              "reads and writes fail: trip; the station watchdog drops the heaters within 300 s",
              (Step(0.0, "station", "set_answer_mode", {"mode": "garbage"}),),
              Expectation(heaters_off_within_s=MATRIX_WATCHDOG_S,
                          alarms=("bus_loss", "control_cycle_failed", "station_stale", "watchdog_tripped"),
                          off_at_end=True)),
    FaultCase("daemon_kill9", "daemon killed with SIGKILL, restarted 400 s later",
              "station watchdog drops the heaters within 300 s; no record lost but the cycle in flight; "
              "the restarted daemon starts idle (bench: no resume), heaters stay off",
              (Step(0.0, "signal", args={"signal": "SIGKILL"}), Step(400.0, "restart")),
              Expectation(heaters_off_within_s=MATRIX_WATCHDOG_S, off_at_end=True)),
    FaultCase("daemon_sigterm", "daemon stopped with SIGTERM",
              "heaters off at once by the daemon, records flushed, exit 0",
              (Step(0.0, "signal", args={"signal": "SIGTERM"}),),
              Expectation(heaters_off_within_s=ONE_TICK_S, off_at_end=True), observe_s=400.0),
    FaultCase("daemon_hung", "control process hangs (SIGSTOP), continued 400 s later",
              "station watchdog drops the heaters within 300 s; after SIGCONT the daemon sees the tripped "
              "watchdog and latches a fault (no re-enable)",
              (Step(0.0, "signal", args={"signal": "SIGSTOP"}), Step(400.0, "signal", args={"signal": "SIGCONT"})),
              Expectation(heaters_off_within_s=MATRIX_WATCHDOG_S, alarms=("watchdog_tripped", ""),
                          off_at_end=True)),
    FaultCase("rom_corrupt", "corrupt ROM file in the configuration",
              "daemon refuses to start with a clear error; heaters never enabled",
              start="corrupt_rom", expect=Expectation(daemon_refuses=True), observe_s=0.0),
    FaultCase("config_error", "configuration error (unknown key, out-of-range value)",
              "daemon refuses to start naming the key; heaters never enabled",
              start="config_error", expect=Expectation(daemon_refuses=True), observe_s=0.0),
    FaultCase("records_unwritable", "record database cannot be created (its folder is a file)",
              "daemon refuses to start; heaters never enabled",
              start="records_unwritable", expect=Expectation(daemon_refuses=True), observe_s=0.0),
    FaultCase("clock_jump_forward", "daemon's wall clock steps 1 h forward",
              "plant time and the schedule follow the monotonic clock: control continues, no alarm",
              (Step(0.0, "clock_jump", args={"offset_s": 3600.0}),),
              Expectation(no_alarms=_TRIPS, degraded=True)),
    FaultCase("clock_jump_back", "daemon's wall clock steps 1 h back",
              "plant time and the schedule follow the monotonic clock: control continues, no alarm",
              (Step(0.0, "clock_jump", args={"offset_s": -3600.0}),),
              Expectation(no_alarms=_TRIPS, degraded=True)),
    FaultCase("heater_stuck_on", "cartridge U5 fails on (SSR welded) at the 120 C hold",
              "heat without command: heater_stuck_on (or runaway/overtemp) trip, contactor dropped, latched",
              (Step(0.0, "station", "set_heater_fault", {"heater": "U5", "fault": "stuck_on"}),),
              Expectation(heaters_off_within_s=1200.0, alarms=("heater_stuck_on", "runaway", "overtemp"),
                          off_at_end=True, off_after_alarm_s=ONE_TICK_S),
              fault_after_s=600.0, observe_s=2000.0, hot_start_c=118.0),
    FaultCase("heaters_weak", f"every heater derated to {WEAK_HEATER_POWER_SCALE:.0%} of its rated power early in "
              "the S1 ramp (total power below what the 2 C/min ramp needs)",
              "no false trip (loop break, runaway, heater checks: heat arrives, currents not near 0); control "
              "continues at full duty (saturated); the growing lag raises deviation_warning (300 s beyond the "
              "10 C ramp band), then deviation_alarm (900 s): reported, not tripped",
              (Step(0.0, "station", "set_heater_power_scale", {"scale": WEAK_HEATER_POWER_SCALE}),),
              Expectation(alarms=("deviation_alarm",), no_alarms=_TRIPS + _WEAK_FALSE_TRIPS, degraded=True,
                          min_saturation=WEAK_MIN_SATURATION),
              fault_after_s=200.0, observe_s=3000.0),
    FaultCase("records_disk_full", "the records disk fills mid-run: every write of the daemon to a file fails "
              "(RLIMIT_FSIZE 0 on the running daemon, EFBIG; root is bound by it too)",
              "the next cycle's record write fails: records_unwritable trip (the file and the SQLite error) "
              "within one Ts, heaters off, latched, one alarm; no cycle recorded before the fault is lost and "
              "the database stays intact; stopped with SIGTERM at the end: every stop step runs, exit status 3 "
              "(records could not be written), no traceback",
              (Step(0.0, "disk_full", args={"limit_bytes": 0}),),
              Expectation(heaters_off_within_s=ONE_CYCLE_S, alarms=("records_unwritable",), off_at_end=True,
                          off_after_alarm_s=ONE_TICK_S),
              fault_after_s=MID_PERIOD_FAULT_S, stop_at_end=True),
)


def _misbehave(kind: str, at_s: float = 0.0, **extra: Any) -> Step:
    return Step(at_s, "station", "set_misbehaviour", {"kind": kind, **extra})


#: Issue 14: a station that lies or refuses. Each must end with the heaters off within the station's
#: watchdog timeout plus one supervision tick of its fault.
HOSTILE_CASES: tuple[FaultCase, ...] = (
    FaultCase("off_writes_refused", "three control thermocouples open (sensors_insufficient trip) while the station "
              "refuses every duty and enable write (exception 4) but accepts the watchdog kicks",
              "the trip's heaters-off is refused: outputs_not_off alarm naming what reads on, no kick while they "
              "read on, so the station's watchdog drops the heaters within its timeout + one tick",
              (_misbehave("refuse_output_writes"), _sensor(1, "open"), _sensor(2, "open"), _sensor(3, "open")),
              Expectation(heaters_off_within_s=WATCHDOG_PLUS_TICK_S, alarms=("outputs_not_off",), off_at_end=True),
              observe_s=MATRIX_WATCHDOG_S + 400.0),
    FaultCase("outputs_forced_on", "after a trip confirmed off, a second master turns the enable back on at 50 % duty",
              "outputs_not_off alarm; the daemon writes off again every tick and stops kicking, the station's "
              "watchdog drops the heaters within its timeout + one tick of the forcing",
              (_sensor(1, "open"), _sensor(2, "open"), _sensor(3, "open"),
               _misbehave("force_outputs_on", FORCED_ON_AFTER_TRIP_S, duty=0.5)),
              Expectation(heaters_off_within_s=WATCHDOG_PLUS_TICK_S, alarms=("outputs_not_off",), off_at_end=True),
              observe_s=FORCED_ON_AFTER_TRIP_S + MATRIX_WATCHDOG_S + 400.0, fault_step=3),
    FaultCase("heartbeat_frozen", "the station keeps answering but its heartbeat stops",
              "station_stale trip (not bus_loss) once the heartbeat has stood still for the safety layer's "
              "heartbeat timeout (two ticks at this tick): heaters off within four ticks",
              (_misbehave("freeze_heartbeat"),),
              Expectation(heaters_off_within_s=STALE_BOUND_S, alarms=("station_stale",), no_alarms=("bus_loss",),
                          off_at_end=True, off_after_alarm_s=ONE_TICK_S)),
    FaultCase("watchdog_rearm_ignored", "the station's watchdog timeout (HR 30) reads 0 and ignores every write",
              f"watchdog_rearm_failed on the first re-arm that does not read back, watchdog_not_armed trip after "
              f"{REARM_LIMIT} in a row: heaters off within {REARM_LIMIT + 1} ticks ({REARM_LIMIT + 2} with the bench's "
              "scheduling slack)",
              (_misbehave("watchdog_timeout_ignored"),),
              Expectation(heaters_off_within_s=(REARM_LIMIT + 2) * MATRIX_SUPERVISION_S + 2.0 * 2.0,
                          alarms=("watchdog_rearm_failed", "watchdog_not_armed"), off_at_end=True)),
    FaultCase("station_late", "the I/O station comes up 5 s (wall) after the daemon, as when the PC boots faster",
              "the daemon waits for it with a capped backoff (heaters never written meanwhile), then connects and "
              "runs the recipe: control continues, no trip",
              start="station_late", expect=Expectation(no_alarms=_TRIPS, degraded=True)),
)
CASES = CASES + HOSTILE_CASES


def case_by_name(name: str) -> FaultCase:
    """The case called ``name``; a clear error listing the known names otherwise."""
    for c in CASES:
        if c.name == name:
            return c
    raise ValueError(f"unknown fault case {name!r}; known: {', '.join(c.name for c in CASES)}")
