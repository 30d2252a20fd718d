"""Runs fault cases: the station and the daemon as separate processes over Modbus TCP.

For each :class:`~rtmd.reliability.cases.FaultCase`: a fresh state directory, the simulated
station (``rtmd station --modbus-tcp 127.0.0.1:PORT --control-socket ...``, watchdog disabled
until the daemon arms it) and ``rtmd run --config <generated> --time-scale S --allow-root``
(recipe S1 autostarted, no resume), both at the same time scale. The runner waits until the
heaters are energised, injects the case's steps at their plant times through the station's
fault channel (or signals the daemon), observes, then measures from the station's own output
changes, the daemon's log and the records database (:mod:`rtmd.reliability.measure`).

Times are plant (station) seconds unless named ``_wall_s``.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rtmd.core.atomic import write_text_atomic
from rtmd.reliability.cases import (
    MATRIX_BUS_LOSS_S,
    MATRIX_SUPERVISION_S,
    MATRIX_TS_S,
    MATRIX_WATCHDOG_S,
    FaultCase,
    Step,
)
from rtmd.reliability.fault_channel import FaultChannelError, send_request
from rtmd.reliability.measure import (
    CaseResult,
    alarms_from_log,
    first_alarm_wall,
    first_fault_reason,
    heaters_off_delay,
    judge,
    largest_lag_c,
    last_error_line,
    records_gaps,
    saturation_fraction,
)

__all__ = ["MatrixSettings", "run_case", "run_matrix", "free_port", "write_daemon_config", "hot_plant_state",
           "records_check", "records_after", "DEFAULT_TIME_SCALE", "ChildProcess", "child_env", "station_args"]

#: Time scale of the matrix: the supervision period (10 s) is 100 ms of wall time and the
#: heartbeat staleness window (2 ticks) 200 ms, which a loaded 2-core machine keeps; the
#: station watchdog (300 s) is 3 s of wall time (>= the daemon's 1 s floor).
DEFAULT_TIME_SCALE = 100.0
#: Plant cycles per plant step of the station (speed; the cycles' mean duty is exact).
STATION_PLANT_CYCLES = 10
#: Wall time allowed for a process to start (imports, ROM, first read), s.
START_TIMEOUT_WALL_S = 90.0
#: Wall time allowed for a process to stop, s.
STOP_TIMEOUT_WALL_S = 20.0
#: Case ``station_late``: wall s between the daemon's start and the station's.
LATE_STATION_WALL_S = 5.0
#: Poll period of the station's state, wall s.
POLL_WALL_S = 0.05
#: Heating duty of the hot-start preparation (all heaters), 0..1.
HOT_START_DUTY = 0.9
#: Plant step of the hot-start preparation, s.
HOT_START_STEP_S = 20.0
#: Longest hot-start preparation, plant s.
HOT_START_MAX_S = 20000.0
#: Bytes per read of a relayed child's output.
RELAY_CHUNK_BYTES = 65536
#: Daemon duty rate limit of the matrix, per cycle.
MATRIX_RATE_LIMIT = 0.5
#: The repository root (the processes run from it).
REPO = Path(__file__).resolve().parents[2]
#: Folder of the wall-clock-jump ``sitecustomize`` (put on the daemon's PYTHONPATH in clock-jump cases).
CLOCK_JUMP_DIR = Path(__file__).resolve().parent / "clock_jump"
#: Environment variable naming the jump file of :mod:`rtmd.reliability.clock_jump.sitecustomize`.
CLOCK_JUMP_VARIABLE = "RTMD_RELIABILITY_CLOCK_JUMP_FILE"


@dataclass(frozen=True)
class MatrixSettings:
    """How the matrix runs.

    time_scale : plant s per wall s (both processes).
    workdir : where the per-case folders go (None: a fresh temporary folder).
    keep : keep the per-case folders (logs, records) after the run.
    """

    time_scale: float = DEFAULT_TIME_SCALE
    workdir: Path | None = None
    keep: bool = False


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (pymodbus' listener cannot bind port 0)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_daemon_config(state: Path, port: int, time_scale: float, start: str = "normal", *,
                        recipe: str = "S1", recipes_dir: Path | None = None) -> Path:
    """Write the matrix daemon's config into ``state`` (a broken one for the refusal cases); return its path.

    ``recipe`` is started at once (a shipped name, or one in ``recipes_dir``).
    """
    extra_model = ""
    records = "rtmd-records.sqlite"
    extra = ""
    if start == "corrupt_rom":
        # the shipped ROM's metadata with its matrices file cut in half (a torn copy)
        from rtmd.model.rom import rom_paths
        src_npz, src_json = rom_paths(REPO / "rtmd" / "data" / "reference_rom")
        shutil.copyfile(src_json, state / "corrupt_rom.json")
        data = src_npz.read_bytes()
        (state / "corrupt_rom.npz").write_bytes(data[: len(data) // 2])
        extra_model = f'rom_path = "{state / "corrupt_rom"}"\n'
    elif start == "records_unwritable":
        blocker = state / "not_a_folder"
        blocker.write_text("a file where the records folder should be\n")
        records = str(blocker / "rtmd-records.sqlite")
    elif start == "config_error":
        extra = "[controller.settings]\nhorizon = -3\nno_such_key = 1\n"
    cfg = state / "rtmd.toml"
    cfg.write_text(f"""# generated by rtmd.reliability.runner ({start})
[station]
backend = "modbus"
watchdog_timeout_s = {MATRIX_WATCHDOG_S}
bus_loss_timeout_s = {MATRIX_BUS_LOSS_S}
[station.options]
host = "127.0.0.1"
port = {port}
[model]
Ts_s = {MATRIX_TS_S}
{extra_model}[controller]
variant = "symmetric"
duty_rate_limit = {MATRIX_RATE_LIMIT}
[service]
supervision_period_s = {MATRIX_SUPERVISION_S}
time_scale = {time_scale}
state_directory = "{state}"
resume_within_wall_s = 0.0
autostart_recipe = "{recipe}"
{'' if recipes_dir is None else f'[recipes]{chr(10)}directory = "{recipes_dir}"{chr(10)}'}[metrics]
enabled = false
[records]
path = "{records}"
[operator]
socket_path = "rtmd.sock"
{extra}""")
    return cfg


def hot_plant_state(target_c: float, cache: Path) -> Path:
    """A saved S1 plant state whose mean control reading first reached ``target_c`` (C) under full heating.

    Built once per target with :data:`HOT_START_DUTY` on every heater and cached in ``cache``.
    """
    from rtmd.drivers.sim import build_station_model

    path = cache / f"plant_hot_{target_c:g}.npy"
    if path.exists():
        return path
    model = build_station_model("S1", resolution="test", plant_cycles_per_step=STATION_PLANT_CYCLES)
    plant = model.plant
    duties = np.full(plant.n_heaters, HOT_START_DUTY)
    control = np.asarray(plant.mold.control_indices, dtype=int)
    while float(np.mean(plant.true_sensor_temperatures()[control])) < target_c:
        if plant.time_s > HOT_START_MAX_S:
            raise RuntimeError(f"hot start: the plant did not reach {target_c} C in {HOT_START_MAX_S} s")
        plant.step(duties, HOT_START_STEP_S)
    cache.mkdir(parents=True, exist_ok=True)
    np.save(path, np.array(plant.get_state(), dtype=object), allow_pickle=True)
    return path


def records_check(db: Path) -> tuple[bool, str]:
    """(intact, note): integrity check and every run's cycle numbers without a gap."""
    if not db.exists():
        return True, "no records database (no run)"
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0)
    try:
        ok = con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        notes = []
        gaps_all: list[int] = []
        for (run_id, status) in con.execute("SELECT id, status FROM runs ORDER BY id").fetchall():
            cyc = [c for (c,) in con.execute("SELECT cycle FROM cycles WHERE run_id = ? ORDER BY cycle", (run_id,))]
            gaps = records_gaps(cyc)
            gaps_all += gaps
            notes.append(f"run {run_id} ({status}): {len(cyc)} cycles" + (f", gaps {gaps}" if gaps else ""))
    finally:
        con.close()
    return ok and not gaps_all, ("integrity ok; " if ok else "INTEGRITY FAILED; ") + "; ".join(notes)


def records_after(db: Path, wall_after: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cycles recorded at or after UNIX wall time ``wall_after``, every run, oldest first.

    Returns (duties (n, 20) 0..1, reference (n,) C (NaN: none), control readings (n, k) C (NaN: not OK)),
    the control channels of the reference mold.
    """
    from rtmd.mold import reference_mold

    control = list(reference_mold().control_indices)
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0)
    try:
        rows = con.execute("SELECT duties, reference_c, readings_c FROM cycles WHERE wall >= ? ORDER BY wall",
                           (wall_after,)).fetchall()
    finally:
        con.close()

    def arr(text: str) -> np.ndarray:
        return np.array([np.nan if v is None else v for v in json.loads(text)], dtype=float)

    duties = np.array([arr(d) for d, _, _ in rows]).reshape(len(rows), -1)
    ref = np.array([np.nan if r is None else float(r) for _, r, _ in rows])
    readings = np.array([arr(y)[control] for _, _, y in rows]).reshape(len(rows), len(control))
    return duties, ref, readings


def station_args(port: int, time_scale: float, control_socket: Path, plant_state: Path | None = None) -> list[str]:
    """Command line of the simulated station (S1, Modbus TCP on loopback, watchdog off until armed)."""
    args = [sys.executable, "-m", "rtmd.cli", "station", "--modbus-tcp", f"127.0.0.1:{port}",
            "--time-scale", f"{time_scale:g}", "--scenario", "S1",
            "--plant-cycles-per-step", str(STATION_PLANT_CYCLES), "--control-socket", str(control_socket),
            "--initial-watchdog-s", "0"]
    if plant_state is not None:
        args += ["--plant-state", str(plant_state)]
    return args


class ChildProcess:
    """A child process (run from the repository root) with stdout and stderr in the file ``log``.

    ``relay``: the child writes into a pipe and a thread of this process copies it into ``log``
    (as under systemd, where stdout is the journal's pipe): a child whose file writes are made to
    fail (a full disk) still logs.
    """

    def __init__(self, args: list[str], log: Path, env: dict[str, str], *, relay: bool = False) -> None:
        self.log = log
        self._fh = open(log, "wb")
        self._relay: threading.Thread | None = None
        out = subprocess.PIPE if relay else self._fh
        self.p = subprocess.Popen(args, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
        if relay:
            self._relay = threading.Thread(target=self._copy, name=f"relay-{log.name}", daemon=True)
            self._relay.start()

    def _copy(self) -> None:
        assert self.p.stdout is not None
        fd = self.p.stdout.fileno()
        while chunk := os.read(fd, RELAY_CHUNK_BYTES):
            self._fh.write(chunk)
            self._fh.flush()

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def size(self) -> int:
        return self.log.stat().st_size

    def stop(self) -> int | None:
        if self.p.poll() is None:
            try:
                self.p.send_signal(signal.SIGCONT)
                self.p.send_signal(signal.SIGTERM)
                self.p.wait(timeout=STOP_TIMEOUT_WALL_S)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        if self._relay is not None:
            self._relay.join(timeout=STOP_TIMEOUT_WALL_S)
            if self.p.stdout is not None:
                self.p.stdout.close()
        self._fh.close()
        return self.p.returncode


def child_env() -> dict[str, str]:
    """The environment of the child processes: unbuffered output, one BLAS thread."""
    return {**os.environ, "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def _wait_for(pred: Any, timeout_wall_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_wall_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_wall_s:g} s wall waiting for {what}")
        time.sleep(POLL_WALL_S)


class _Bench:
    """One station and its daemon(s) for one case."""

    def __init__(self, case: FaultCase, state: Path, settings: MatrixSettings, cache: Path) -> None:
        self.case, self.state, self.s = case, state, settings
        self.port = free_port()
        self.sock = state / "station.sock"
        self.daemons: list[ChildProcess] = []
        self._station_args = station_args(self.port, settings.time_scale, self.sock,
                                          None if case.hot_start_c is None else
                                          hot_plant_state(case.hot_start_c, cache))
        self.station: ChildProcess | None = None
        if case.start != "station_late":
            self.start_station()
        self.cfg = write_daemon_config(state, self.port, settings.time_scale, case.start)

    def start_station(self) -> None:
        """Start the station process and wait for its ready line."""
        self.station = ChildProcess(self._station_args, self.state / "station.log", child_env())
        station = self.station
        _wait_for(lambda: "ready" in station.text() or station.p.poll() is not None,
                  START_TIMEOUT_WALL_S, "the station's ready line")
        if station.p.poll() is not None:
            raise RuntimeError(f"station exited: {station.text()[-2000:]}")

    def state_now(self) -> dict[str, Any]:
        return send_request(self.sock, {"cmd": "state"})

    def start_daemon(self) -> ChildProcess:
        n = len(self.daemons)
        env = child_env()
        if any(st.kind == "clock_jump" for st in self.case.steps):
            env["PYTHONPATH"] = os.pathsep.join([str(CLOCK_JUMP_DIR), str(REPO), env.get("PYTHONPATH", "")])
            env[CLOCK_JUMP_VARIABLE] = str(self.state / "clock_jump")
        relay = any(st.kind == "disk_full" for st in self.case.steps)
        d = ChildProcess([sys.executable, "-m", "rtmd.cli", "run", "--config", str(self.cfg), "--time-scale",
                          f"{self.s.time_scale:g}", "--allow-root"], self.state / f"daemon{n}.log", env, relay=relay)
        self.daemons.append(d)
        return d

    def wait_plant(self, t_s: float) -> dict[str, Any]:
        """Sleep until station time ``t_s``; return the station state then."""
        while True:
            st = self.state_now()
            left = t_s - st["time_s"]
            if left <= 0:
                return st
            time.sleep(min(max(left / self.s.time_scale, 0.005), 0.5))

    def apply(self, step: Step) -> float:
        """Apply one step; return the station time it took effect."""
        d = self.daemons[-1]
        if step.kind == "station":
            return float(send_request(self.sock, {"cmd": "fault", "method": step.method, "args": step.args})["time_s"])
        if step.kind == "signal":
            sig = signal.Signals[step.args["signal"]]
            d.p.send_signal(sig)
            t = float(self.state_now()["time_s"])
            if sig is signal.SIGKILL:
                d.p.wait(timeout=STOP_TIMEOUT_WALL_S)
            return t
        if step.kind == "clock_jump":
            write_text_atomic(self.state / "clock_jump", f"{float(step.args['offset_s'])!r}\n")
            return float(self.state_now()["time_s"])
        if step.kind == "disk_full":
            # RLIMIT_FSIZE binds root too (no capability lifts it): past the limit every write to a
            # regular file fails with EFBIG (Python ignores SIGXFSZ); pipes and sockets are not files
            limit = int(step.args.get("limit_bytes", 0))
            _, hard = resource.prlimit(d.p.pid, resource.RLIMIT_FSIZE)
            resource.prlimit(d.p.pid, resource.RLIMIT_FSIZE, (limit, hard))
            return float(self.state_now()["time_s"])
        if step.kind == "restart":
            self.start_daemon()
            return float(self.state_now()["time_s"])
        raise ValueError(f"unknown step kind {step.kind!r}")

    def close(self) -> None:
        for d in self.daemons:
            d.stop()
        if self.station is not None:
            self.station.stop()


def _daemon_status(state: Path) -> dict[str, Any] | None:
    from rtmd.daemon.control_socket import ControlError, send_command
    try:
        return send_command(state / "rtmd.sock", "status", timeout_s=5.0)
    except (ControlError, OSError):
        return None


def run_case(case: FaultCase, settings: MatrixSettings | None = None) -> CaseResult:
    """Run one case end to end and return its judged :class:`CaseResult`."""
    settings = settings or MatrixSettings()
    root = Path(settings.workdir) if settings.workdir else Path(tempfile.mkdtemp(prefix="rtmd-rel-"))
    root.mkdir(parents=True, exist_ok=True)
    # a short folder: a Unix socket path must stay below 108 bytes
    state = Path(tempfile.mkdtemp(prefix=f"{case.name[:12]}-", dir=root))
    cache = root / "cache"
    r = CaseResult(name=case.name)
    wall0 = time.monotonic()
    bench = None
    fault_wall: float | None = None
    try:
        bench = _Bench(case, state, settings, cache)
        daemon = bench.start_daemon()
        if case.start == "station_late":
            time.sleep(LATE_STATION_WALL_S)  # the daemon starts first, as when a PC boots faster than its station
            if daemon.p.poll() is not None:
                raise RuntimeError(f"the daemon exited before the station came up: {daemon.text()[-500:]}")
            bench.start_station()
        if case.expect.daemon_refuses:
            try:
                daemon.p.wait(timeout=START_TIMEOUT_WALL_S)
            except subprocess.TimeoutExpired:
                pass
            time.sleep(MATRIX_SUPERVISION_S / settings.time_scale * 5)
            st = bench.state_now()
            r.daemon_rc = daemon.p.poll()
            r.ever_enabled = any(e for _, e in st["changes"])
            r.off_at_end = not st["energised"]
            last = [ln for ln in daemon.text().splitlines() if ln.strip()]
            r.note = (last[-1][:300] if last else "")
        else:
            st = _wait_for(lambda: (lambda s: s if s["changes"] else None)(bench.state_now()),
                           START_TIMEOUT_WALL_S + case.fault_after_s / settings.time_scale, "heaters energised")
            t_on = float(st["changes"][0][0])
            t_fault = t_on + case.fault_after_s
            bench.wait_plant(t_fault)
            log_offset = daemon.size()
            t_actual = None
            fault_wall = time.time()
            for k, step in enumerate(case.steps):
                bench.wait_plant(t_fault + step.at_s)
                t = bench.apply(step)
                if k == case.fault_step:
                    t_actual, fault_wall = t, time.time()
            t_fault = t_actual if t_actual is not None else t_fault
            end = bench.wait_plant(t_fault + case.observe_s)
            status = _daemon_status(state) if bench.daemons[-1].p.poll() is None else None
            end = bench.state_now()
            changes = [(float(t), bool(e)) for t, e in end["changes"]]
            r.heaters_off_s = heaters_off_delay(changes, t_fault, float(end["time_s"]))
            r.off_at_end = not end["energised"]
            logs = bench.daemons[0].text()[log_offset:].splitlines()
            for d in bench.daemons[1:]:
                logs += d.text().splitlines()
            r.alarms = alarms_from_log(logs)
            wall_alarm = first_alarm_wall(logs, case.expect.alarms) if case.expect.alarms else None
            if wall_alarm is not None:
                r.alarm_s = max(0.0, (wall_alarm - fault_wall) * settings.time_scale)
            mode = None if status is None else status.get("mode")
            r.degraded = mode == "auto" and bool(end["energised"]) and r.heaters_off_s is None
            r.note = f"daemon mode at end: {mode}; true max {end['true_max_c']:.1f} C"
            if case.name == "daemon_sigterm":
                r.daemon_rc = bench.daemons[0].p.wait(timeout=STOP_TIMEOUT_WALL_S)
                r.note += f"; exit status {r.daemon_rc}"
            if case.stop_at_end:
                last_daemon = bench.daemons[-1]
                r.daemon_rc = last_daemon.stop()
                reason, tail = first_fault_reason(logs), last_error_line(last_daemon.text())
                r.detail = "; ".join(filter(None, [reason and f"alarm message: {reason}",
                                                   tail and f"the SIGTERM stop ended in a traceback: {tail}"]))
    except (TimeoutError, RuntimeError, FaultChannelError, OSError, subprocess.SubprocessError) as err:
        r.note = f"runner error: {type(err).__name__}: {err}"
        r.records_ok = False
    finally:
        if bench is not None:
            bench.close()
    r.records_ok, r.records_note = (records_check(state / "rtmd-records.sqlite") if r.records_ok
                                    else (False, r.note))
    if case.expect.min_saturation is not None and r.records_ok and fault_wall is not None:
        duties, ref, readings = records_after(state / "rtmd-records.sqlite", fault_wall)
        r.saturation = saturation_fraction(duties)
        r.max_lag_c = largest_lag_c(ref, readings)
    r.wall_s = time.monotonic() - wall0
    judge(case.expect, r)
    if not settings.keep and r.passed:
        shutil.rmtree(state, ignore_errors=True)
    else:
        r.note += f" (logs in {state})"
    return r


def run_matrix(cases: list[FaultCase], settings: MatrixSettings | None = None,
               progress: Any = None) -> list[CaseResult]:
    """Run ``cases`` one after the other; ``progress(result)`` after each."""
    out = []
    for c in cases:
        res = run_case(c, settings)
        out.append(res)
        if progress is not None:
            progress(res)
    return out

