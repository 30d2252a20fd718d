"""Benchmark of the thermal plant: S1 (20,000 s) wall time and peak memory per resolution.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_plant.py [--resolutions test paper]
[--solvers cholmod superlu]``.
The duties follow S1's reference with a proportional law on the mean sensor
temperature, changed every 200 s as the controller would, so the factorization
reuse is the same as in a closed loop. Also reports the heating headroom of
full power at 100 C and 180 C, and the time-step error of the paper grid's
coarser internal step (largest sensor difference against the 20 s step over S1).
"""
from __future__ import annotations

import argparse
import json
import resource
import time
import tracemalloc

import numpy as np

from rtmd.plant.thermal import PlantSettings, ThermalPlant

S1_DURATION_S = 20_000.0
TS_S = 200.0
RAMP_C_PER_S = 2.0 / 60.0
GAIN_PER_K = 0.3  # duty per K of error of the proportional follower


def s1_reference(t_s: float, start_c: float) -> float:
    """S1: ramp 2 C/min to 120, hold to 10000 s, ramp to 180, hold to 20000 s."""
    t1 = (120.0 - start_c) / RAMP_C_PER_S
    if t_s <= t1:
        return start_c + RAMP_C_PER_S * t_s
    if t_s <= 10_000.0:
        return 120.0
    return min(180.0, 120.0 + RAMP_C_PER_S * (t_s - 10_000.0))


def run_s1(resolution: str, max_substep_s: float | None, solver: str = "cholmod") -> tuple[dict, np.ndarray]:
    """One S1 run; returns its figures and the true sensor temperatures (C) every Ts."""
    kw = {"linear_solver": solver}
    if max_substep_s is not None:
        kw["max_substep_s"] = max_substep_s
    tracemalloc.start()
    t0 = time.perf_counter()
    plant = ThermalPlant(settings=PlantSettings(resolution=resolution, **kw))
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    trajectory = []
    while plant.time_s < S1_DURATION_S - 1e-9:
        err = s1_reference(plant.time_s + TS_S, 23.0) - float(np.mean(plant.readings()[:6]))
        plant.step(np.full(20, float(np.clip(0.15 + GAIN_PER_K * err, 0.0, 1.0))), TS_S)
        trajectory.append(plant.true_sensor_temperatures())
    run_s = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "resolution": resolution, "solver": solver, "cells": plant.grid.n_cells,
        "substep_s": plant.settings.max_substep_s,
        "build_s": round(build_s, 2), "s1_wall_s": round(run_s, 2),
        "real_time_factor": round(S1_DURATION_S / run_s, 0),
        "peak_traced_mb": round(peak / 2**20, 1),
        "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "final_mean_c": round(float(np.mean(plant.true_sensor_temperatures())), 2),
    }, np.array(trajectory)


def headroom() -> dict:
    """Full-power heating rate (C/min) when the mold passes 100 C and 180 C."""
    plant = ThermalPlant(settings=PlantSettings(resolution="test"))
    out = {}
    for level in (100.0, 180.0):
        while plant.mean_steel_temperature_c() < level:
            plant.step(np.ones(20), 50.0)
        loss = plant.heat_loss_w()
        rate = (float(np.sum(plant.rated_w)) - loss) / plant.total_capacity_j_k * 60.0
        out[f"{level:.0f}C"] = {"loss_w": round(loss, 0), "full_power_rate_c_per_min": round(rate, 2),
                                 "power_for_2c_per_min_w": round(plant.total_capacity_j_k * 2 / 60 + loss, 0)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolutions", nargs="+", default=["test", "paper"])
    ap.add_argument("--paper-substep", type=float, default=100.0,
                    help="internal step at paper resolution, s (the test grid uses the default 20 s)")
    ap.add_argument("--solvers", nargs="+", default=["cholmod"], choices=["cholmod", "superlu"],
                    help="step-matrix factorizations to time (rtmd.plant.factorization)")
    args = ap.parse_args()
    rows, out = [], {}
    for solver in args.solvers:
        for res in args.resolutions:
            row, traj = run_s1(res, None, solver)
            rows.append(row)
            if res == "paper":
                row_coarse, traj_coarse = run_s1(res, args.paper_substep, solver)
                rows.append(row_coarse)
                out["paper_substep_error_c"] = {
                    "substep_s": args.paper_substep,
                    "max_abs_sensor_difference_vs_default_c": round(float(np.max(np.abs(traj_coarse - traj))), 3),
                }
    out.update({"s1": rows, "headroom": headroom()})
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
