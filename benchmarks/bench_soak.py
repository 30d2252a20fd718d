"""Soak: the daemon against the simulated station (processes, Modbus TCP) for plant days with benign disturbances.

    .venv/bin/python benchmarks/bench_soak.py --plant-days 1.5 --time-scale 100 --report docs/reliability.md

Recipe: ramp 2 C/min to 150 C, then hold for the rest of the soak. Every 1-3 plant hours
(seeded) one benign disturbance: an ambient step to 15..30 C, or a noise burst (sensor noise
3x for 10 plant minutes). Measured: the daemon's RSS (VmRSS) after the first plant hour and at
the end, the control cycle's wall time p99 over the first and the last 6 plant hours (records
``cycle_time_s``), every alarm raised after the warm-up (a false alarm on a healthy plant), the
heaters-off episodes, and the records check. Writes the "Soak" section of the report.
"""
from __future__ import annotations

import argparse
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rtmd.reliability.fault_channel import send_request
from rtmd.reliability.measure import alarms_from_log
from rtmd.reliability.report import write_section
from rtmd.reliability.runner import (
    START_TIMEOUT_WALL_S,
    ChildProcess,
    child_env,
    free_port,
    records_check,
    station_args,
    write_daemon_config,
)

#: Plant seconds per hour and per day.
HOUR_S = 3600.0
DAY_S = 86400.0
#: Hold temperature of the soak recipe, C.
SOAK_HOLD_C = 150.0
#: Warm-up excluded from the alarm count and the start figures: the ramp to the hold, plant s.
WARMUP_S = 2.0 * HOUR_S
#: Window of the start / end cycle-time p99, plant s.
P99_WINDOW_S = 6.0 * HOUR_S
#: Interval between disturbances, plant s (uniform).
DISTURB_EVERY_S = (1.0 * HOUR_S, 3.0 * HOUR_S)
#: Ambient range of the ambient steps, C.
AMBIENT_RANGE_C = (15.0, 30.0)
#: Noise burst: factor on the sensor noise, and duration, plant s.
NOISE_BURST_FACTOR = 3.0
NOISE_BURST_S = 600.0
#: Poll period of the soak's own loop, wall s.
POLL_WALL_S = 0.2
SECTION = "## Soak"


def soak_recipe(days: float) -> str:
    """TOML of the soak recipe: ramp to the hold temperature, hold for ``days`` plant days."""
    return f"""name = "soak"
[[segments]]
kind = "ramp"
name = "ramp"
target_c = {SOAK_HOLD_C}
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold"
duration_s = {days * DAY_S}
[[segments]]
kind = "end"
action = "heaters_off"
"""


def with_safety_time_scale(cfg: Path, time_scale: float) -> None:
    """Give the daemon's safety layer the soak's time scale (its current-lag tolerance in wall time).

    ``safety.time_scale`` is not derived from ``service.time_scale`` by the daemon yet
    (docs/safety.md, "Integration"); the matrix config has no ``[safety]`` table, so one is appended.
    """
    text = cfg.read_text()
    if "[safety]" in text:
        raise SystemExit(f"{cfg} already has a [safety] table: set time_scale = {time_scale:g} in it")
    cfg.write_text(text + f"[safety]\ntime_scale = {time_scale}\n")


def rss_mb(pid: int) -> float:
    """Resident set size of a process, MB (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return float(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant-days", type=float, default=2.0)
    ap.add_argument("--time-scale", type=float, default=150.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    state = Path(tempfile.mkdtemp(prefix="rtmd-soak-"))
    (state / "recipes").mkdir()
    (state / "recipes" / "soak.toml").write_text(soak_recipe(args.plant_days))
    port = free_port()
    sock = state / "station.sock"
    station = ChildProcess(station_args(port, args.time_scale, sock), state / "station.log", child_env())
    deadline = time.monotonic() + START_TIMEOUT_WALL_S
    while "ready" not in station.text():
        if station.p.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"station did not start: {station.text()[-2000:]}")
        time.sleep(POLL_WALL_S)
    cfg = write_daemon_config(state, port, args.time_scale, recipe="soak", recipes_dir=state / "recipes")
    with_safety_time_scale(cfg, args.time_scale)
    daemon = ChildProcess([sys.executable, "-m", "rtmd.cli", "run", "--config", str(cfg), "--time-scale",
                           f"{args.time_scale:g}", "--allow-root"], state / "daemon0.log", child_env())
    wall0 = time.monotonic()
    t0 = float(send_request(sock, {"cmd": "state"})["time_s"])
    end_t = t0 + args.plant_days * DAY_S
    base_noise = float(send_request(sock, {"cmd": "state"})["noise_sigma_c"])
    next_disturb = t0 + WARMUP_S + rng.uniform(*DISTURB_EVERY_S)
    noise_until = None
    rss: list[tuple[float, float]] = []
    next_rss = t0 + HOUR_S
    disturbances = {"ambient": 0, "noise": 0}
    log_offset_warm = None
    try:
        while True:
            st = send_request(sock, {"cmd": "state"})
            t = float(st["time_s"])
            if daemon.p.poll() is not None:
                raise SystemExit(f"daemon exited: {daemon.text()[-3000:]}")
            if t >= end_t:
                break
            if log_offset_warm is None and t >= t0 + WARMUP_S:
                log_offset_warm = daemon.size()
            if t >= next_rss:
                rss.append((t - t0, rss_mb(daemon.p.pid)))
                next_rss += HOUR_S
            if noise_until is not None and t >= noise_until:
                send_request(sock, {"cmd": "fault", "method": "set_noise", "args": {"sigma_c": base_noise}})
                noise_until = None
            if t >= next_disturb:
                if rng.random() < 0.5:
                    amb = float(rng.uniform(*AMBIENT_RANGE_C))
                    send_request(sock, {"cmd": "fault", "method": "set_ambient", "args": {"ambient_c": amb}})
                    disturbances["ambient"] += 1
                elif noise_until is None:
                    send_request(sock, {"cmd": "fault", "method": "set_noise",
                                        "args": {"sigma_c": base_noise * NOISE_BURST_FACTOR}})
                    noise_until = t + NOISE_BURST_S
                    disturbances["noise"] += 1
                next_disturb = t + rng.uniform(*DISTURB_EVERY_S)
            time.sleep(POLL_WALL_S)
        st = send_request(sock, {"cmd": "state"})
        rss.append((float(st["time_s"]) - t0, rss_mb(daemon.p.pid)))
        station_rss = rss_mb(station.p.pid)
    finally:
        daemon.stop()
        station.stop()
    wall = time.monotonic() - wall0
    text = daemon.text()
    alarms_all = alarms_from_log(text.splitlines())
    alarms_after = alarms_from_log(text[log_offset_warm or 0:].splitlines())
    offs = [(tt - t0, e) for tt, e in st["changes"] if not e and tt - t0 > WARMUP_S]
    db = state / "rtmd-records.sqlite"
    con = sqlite3.connect(db)
    rows = con.execute("SELECT t_s, cycle_time_s FROM cycles WHERE run_id = (SELECT MAX(id) FROM runs) "
                       "AND cycle_time_s IS NOT NULL ORDER BY cycle").fetchall()
    con.close()
    tc = np.array(rows, dtype=float)
    t_first = tc[0, 0]
    first = tc[(tc[:, 0] >= t_first + WARMUP_S) & (tc[:, 0] < t_first + WARMUP_S + P99_WINDOW_S), 1]
    last = tc[tc[:, 0] >= tc[-1, 0] - P99_WINDOW_S, 1]
    p99_first_ms = float(np.percentile(first, 99)) * 1e3
    p99_last_ms = float(np.percentile(last, 99)) * 1e3
    intact, note = records_check(db)
    rss_start = rss[0][1]
    rss_end = rss[-1][1]
    rss_hours = [f"{h / HOUR_S:.0f} h: {m:.1f}" for h, m in rss[:: max(1, len(rss) // 8)]]
    lines = [
        SECTION, "",
        f"Generated by `.venv/bin/python benchmarks/bench_soak.py --plant-days {args.plant_days:g} "
        f"--time-scale {args.time_scale:g} --seed {args.seed}"
        + (f" --report {args.report}`" if args.report else "`") + ":",
        f"`rtmd station` and `rtmd run` as processes over Modbus TCP, recipe ramp 2 C/min to {SOAK_HOLD_C:g} C "
        f"then hold, {args.plant_days:g} plant days in {wall / 60:.1f} min of wall time;",
        f"benign disturbances every 1-3 plant h after a {WARMUP_S / HOUR_S:g} h warm-up: "
        f"{disturbances['ambient']} ambient steps ({AMBIENT_RANGE_C[0]:g}..{AMBIENT_RANGE_C[1]:g} C), "
        f"{disturbances['noise']} noise bursts ({NOISE_BURST_FACTOR:g}x for {NOISE_BURST_S / 60:g} min); "
        f"safety layer at `time_scale = {args.time_scale:g}` "
        "(docs/safety.md, \"Windows in ticks and in wall time\").", "",
        "| figure | start | end |", "|---|---|---|",
        f"| daemon RSS (VmRSS), MB (after 1 plant h / at the end) | {rss_start:.1f} | {rss_end:.1f} |",
        f"| control cycle wall time p99, ms (first / last {P99_WINDOW_S / HOUR_S:g} plant h of the hold) "
        f"| {p99_first_ms:.1f} | {p99_last_ms:.1f} |",
        "",
        f"- daemon RSS over the soak (MB): {', '.join(rss_hours)}; station RSS at the end {station_rss:.1f} MB",
        f"- cycles recorded: {len(tc)}; records: {'intact' if intact else 'NOT intact'} ({note})",
        f"- alarms after the warm-up: {', '.join(f'`{a}`' for a in alarms_after) if alarms_after else 'none'}"
        f" (whole run, warm-up included: {', '.join(f'`{a}`' for a in alarms_all) if alarms_all else 'none'})",
        f"- heaters switched off after the warm-up: {len(offs)} times",
    ]
    body = "\n".join(lines) + "\n"
    print(body)
    if args.report is not None:
        write_section(args.report, SECTION, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
