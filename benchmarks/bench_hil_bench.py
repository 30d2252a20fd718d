"""Benchmark of the HIL bench: how fast the simulated station runs, and a daemon's start and scrape.

Run: ``.venv/bin/python benchmarks/bench_hil_bench.py``. Prints a Markdown block for the
"HIL bench and deployment" section of docs/benchmarks.md: plant seconds the in-process
simulated station computes per wall second on one core (the ceiling of ``--time-scale``,
shared with the daemon when the station is in-process), and the wall time from ``rtmd run
--config deploy/bench/sim.toml`` to its exporter serving, and of one scrape.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rtmd.drivers.sim import build_station_model
from tests.deploy.conftest import BENCH_TIME_SCALE, start_daemon

#: Plant seconds simulated per measurement.
PLANT_SPAN_S = 400.0
#: Duty of every heater during the measurement (0..1).
DUTY = 0.5
#: Duty register counts of full duty (0.01 % counts, io-map.md).
FULL_COUNTS = 10000
#: Scrapes timed.
N_SCRAPES = 20


def plant_speed() -> float:
    """Plant seconds per wall second of the S1 station model at test resolution, heaters at DUTY."""
    m = build_station_model("S1", resolution="test")
    m.set_enable(True)
    m.write_duty_counts([int(DUTY * FULL_COUNTS)] * 20)
    t = time.perf_counter()
    m.advance(PLANT_SPAN_S)
    return PLANT_SPAN_S / (time.perf_counter() - t)


def daemon_timings() -> tuple[float, float]:
    """(wall s from exec to the exporter serving, mean wall ms of one scrape)."""
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        d = start_daemon(Path(tmp))
        d.wait_cycles(1, timeout_s=60.0)
        startup = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(N_SCRAPES):
            d.scrape()
        scrape_ms = (time.perf_counter() - t) / N_SCRAPES * 1e3
        d.stop()
    return startup, scrape_ms


def main() -> None:
    speed = plant_speed()
    startup, scrape_ms = daemon_timings()
    print("| quantity | value |")
    print("| --- | --- |")
    print(f"| in-process simulated station (S1, test resolution, duty {DUTY:g}) | {speed:.0f} plant s per wall s |")
    print(f"| `rtmd run` on deploy/bench/sim.toml at S = {BENCH_TIME_SCALE:g}: exec to first cycle scraped | "
          f"{startup:.1f} s |")
    print(f"| one scrape of the exporter (mean of {N_SCRAPES}) | {scrape_ms:.1f} ms |")


if __name__ == "__main__":
    main()
