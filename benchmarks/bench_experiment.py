"""Wall time of the closed-loop experiment runs (issue 5): ``rtmd demo`` and the per-controller S1/S2 runs.

Usage: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_experiment.py [S1|S2 ...] [--controller NAME ...]``

Prints, per run, the wall time, the control cycles, the slowest controller step and the
fallbacks; the figures go into docs/benchmarks.md ("Closed-loop experiment").
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from rtmd.daemon.structured_log import configure_logging
from rtmd.experiment.harness import BenchSettings, run_closed_loop


def main(argv: list[str] | None = None) -> int:
    """Run the requested scenarios and controllers once each and print their timings."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("scenarios", nargs="*", default=["S1"])
    p.add_argument("--controller", action="append", default=None)
    args = p.parse_args(argv)
    configure_logging("error", stream=sys.stderr)
    bench = BenchSettings()
    print(f"bench: {bench}; cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}, "
          f"BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    for sc in args.scenarios:
        for c in args.controller or ["symmetric"]:
            t0 = time.perf_counter()
            r = run_closed_loop(sc, c, bench=bench)
            wall = time.perf_counter() - t0
            plant_s = r.samples.t_s[-1] - r.samples.t_s[0]
            print(f"{sc} {c}: wall {wall:.1f} s for {plant_s:.0f} plant s ({plant_s / wall:.0f}x real time), "
                  f"{r.n_cycles} cycles, slowest controller step {r.max_solve_s * 1e3:.1f} ms, "
                  f"{r.n_fallbacks} fallbacks; load average now {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
