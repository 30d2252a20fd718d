"""Benchmark of the thermal plant: S1 (20,000 s) wall time and peak memory per resolution.

Run: ``OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_plant.py [--resolutions test paper]
[--solvers cholmod superlu]``.
The duties follow S1's reference with a proportional law on the mean sensor
temperature, changed every 200 s as the controller would, so the factorization
reuse is the same as in a closed loop. The same duty on every heater keeps the
field mirror-symmetric, so the step matrix's mirror decomposition solves one
symmetry class of four (rtmd.plant.factorization); the "asymmetric" runs
scale each heater's rated power by a seeded factor within a tolerance, which
breaks both mirror planes and makes every step solve all four classes. Also
reports the step-matrix factor and solve times with and without the mirror
decomposition, the heating headroom of full power at 100 C and 180 C, and the
time-step error of each integrator and step (open loop, against TR-BDF2 at a
10 s step).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import time
import tracemalloc

import numpy as np
import scipy.sparse as sp

from rtmd.plant.factorization import GridMirror, factorize_spd, mirror_axes_of
from rtmd.plant.thermal import DEFAULT_MAX_SUBSTEP_S, MIRROR_AXES, TR_BDF2_D, PlantSettings, ThermalPlant

S1_DURATION_S = 20_000.0
TS_S = 200.0
RAMP_C_PER_S = 2.0 / 60.0
GAIN_PER_K = 0.3  # duty per K of error of the proportional follower
#: Time-step accuracy run: seeded random duties in this range, one draw per Ts, against this fine step.
ACCURACY_SEED = 1
ACCURACY_DUTY_RANGE = (0.2, 1.0)
REFERENCE_SUBSTEP_S = 10.0
#: Configurations timed and checked: (integrator, internal step s); None = the plant's default step.
CONFIGS: tuple[tuple[str, float | None], ...] = (
    ("tr-bdf2", None), ("tr-bdf2", 100.0), ("backward-euler", 20.0), ("backward-euler", 100.0),
)
#: Asymmetric S1 runs (TR-BDF2 at these steps): each heater's rated power times U(1 -/+ tolerance), seeded.
ASYMMETRIC_STEPS_S: tuple[float | None, ...] = (None, 100.0)
ASYMMETRIC_POWER_TOLERANCE = 0.05
ASYMMETRIC_SEED = 2
#: Step-matrix timing: the TR-BDF2 matrix at this internal step, solves timed over this many right-hand sides.
MATRIX_STEP_S = 100.0
MATRIX_SOLVES = 20


def s1_reference(t_s: float, start_c: float) -> float:
    """S1: ramp 2 C/min to 120, hold to 10000 s, ramp to 180, hold to 20000 s."""
    t1 = (120.0 - start_c) / RAMP_C_PER_S
    if t_s <= t1:
        return start_c + RAMP_C_PER_S * t_s
    if t_s <= 10_000.0:
        return 120.0
    return min(180.0, 120.0 + RAMP_C_PER_S * (t_s - 10_000.0))


def asymmetric_power_scale(n_heaters: int) -> tuple[float, ...]:
    """Seeded rated-power factors within the tolerance: no two mirror partners equal."""
    rng = np.random.default_rng(ASYMMETRIC_SEED)
    tol = ASYMMETRIC_POWER_TOLERANCE
    return tuple(float(v) for v in rng.uniform(1.0 - tol, 1.0 + tol, n_heaters))


def run_s1(resolution: str, integrator: str, max_substep_s: float | None, solver: str,
           asymmetric: bool = False) -> dict:
    """One S1 run with the proportional follower; returns its wall time and memory figures."""
    kw: dict = {"linear_solver": solver, "integrator": integrator}
    if max_substep_s is not None:
        kw["max_substep_s"] = max_substep_s
    if asymmetric:
        kw["heater_power_scale"] = asymmetric_power_scale(20)
    tracemalloc.start()
    t0 = time.perf_counter()
    plant = ThermalPlant(settings=PlantSettings(resolution=resolution, **kw))
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    while plant.time_s < S1_DURATION_S - 1e-9:
        err = s1_reference(plant.time_s + TS_S, 23.0) - float(np.mean(plant.readings()[:6]))
        plant.step(np.full(20, float(np.clip(0.15 + GAIN_PER_K * err, 0.0, 1.0))), TS_S)
    run_s = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "resolution": resolution, "integrator": integrator, "solver": solver, "cells": plant.grid.n_cells,
        "duties": "asymmetric" if asymmetric else "symmetric",
        "substep_s": plant.settings.max_substep_s,
        "build_s": round(build_s, 2), "s1_wall_s": round(run_s, 2),
        "real_time_factor": round(S1_DURATION_S / run_s, 0),
        "peak_traced_mb": round(peak / 2**20, 1),
        "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def open_loop_trajectory(resolution: str, integrator: str, substep_s: float) -> np.ndarray:
    """True sensor temperatures (C) every Ts over S1's length under seeded random duties (open loop).

    Open loop, so that two step sizes see the same input and differ only by the
    time-stepping error (the follower above would feed that error back).
    """
    rng = np.random.default_rng(ACCURACY_SEED)
    plant = ThermalPlant(settings=PlantSettings(resolution=resolution, integrator=integrator,
                                                max_substep_s=substep_s))
    out = []
    for _ in range(int(S1_DURATION_S / TS_S)):
        plant.step(rng.uniform(*ACCURACY_DUTY_RANGE, plant.n_heaters), TS_S)
        out.append(plant.true_sensor_temperatures())
    return np.array(out)


def time_step_errors(resolution: str, configs: list[tuple[str, float]]) -> list[dict]:
    """Largest and mean |T - T_ref| (C) over the 14 sensors and 100 Ts, against TR-BDF2 at a fine step."""
    ref = open_loop_trajectory(resolution, "tr-bdf2", REFERENCE_SUBSTEP_S)
    rows = []
    for integrator, h in configs:
        d = np.abs(open_loop_trajectory(resolution, integrator, h) - ref)
        rows.append({"resolution": resolution, "integrator": integrator, "substep_s": h,
                     "reference": f"tr-bdf2 {REFERENCE_SUBSTEP_S:g} s",
                     "max_error_c": round(float(d.max()), 3), "mean_error_c": round(float(d.mean()), 4)})
    return rows


def _best_s(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def step_matrix_timing(resolution: str, solver: str) -> dict:
    """Factor and solve times (s, ms) of the TR-BDF2 step matrix, whole and by mirror classes.

    Solves are the median over random right-hand sides (every class solved) and
    over mirror-symmetric ones (the odd classes skipped).
    """
    plant = ThermalPlant(settings=PlantSettings(resolution=resolution, linear_solver=solver))
    M = sp.diags(plant.capacity_j_k / (TR_BDF2_D * MATRIX_STEP_S) + plant._u0_cells) + plant._laplacian
    shape = plant.grid.shape
    mirror = GridMirror(shape, MIRROR_AXES)
    rng = np.random.default_rng(0)
    rand = rng.uniform(0.0, 1e3, (MATRIX_SOLVES, M.shape[0]))
    sym = rand.reshape(MATRIX_SOLVES, *shape)
    sym = (sym + sym[:, ::-1] + sym[:, :, ::-1] + sym[:, ::-1, ::-1]).reshape(MATRIX_SOLVES, -1)
    out: dict = {"resolution": resolution, "solver": solver, "cells": plant.grid.n_cells,
                 "grid": "x".join(map(str, shape)), "mirror_axes": list(mirror_axes_of(M, mirror))}
    for name, kw in (("full", {}), ("mirror", {"mirror": mirror})):
        box: dict = {}
        def factor(box: dict = box, kw: dict = kw) -> None:
            box.update(s=factorize_spd(M, solver, **kw))
        out[f"{name}_factor_s"] = round(_best_s(factor, 2), 3)
        for rhs_kind, rhs in (("random", rand), ("symmetric", sym)):
            times = []
            for b in rhs:
                t0 = time.perf_counter()
                box["s"](b)
                times.append(time.perf_counter() - t0)
            out[f"{name}_solve_{rhs_kind}_ms"] = round(1e3 * float(np.median(times)), 2)
    return out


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
    ap.add_argument("--solvers", nargs="+", default=["cholmod"], choices=["cholmod", "superlu"],
                    help="step-matrix factorizations to time (rtmd.plant.factorization)")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the time-step error runs")
    args = ap.parse_args()
    load_start = os.getloadavg()
    rows, errors, matrices = [], [], []
    for res in args.resolutions:
        for solver in args.solvers:
            for integrator, h in CONFIGS:
                rows.append(run_s1(res, integrator, h, solver))
            for h in ASYMMETRIC_STEPS_S:
                rows.append(run_s1(res, "tr-bdf2", h, solver, asymmetric=True))
    # after the S1 runs, whose max RSS would otherwise include both factors held here
    for res in args.resolutions:
        for solver in args.solvers:
            matrices.append(step_matrix_timing(res, solver))
    for res in args.resolutions:
        if not args.no_accuracy:
            errors += time_step_errors(res, [(i, h or DEFAULT_MAX_SUBSTEP_S) for i, h in CONFIGS])
    print(json.dumps({"load_average_start": [round(v, 2) for v in load_start],
                      "step_matrix": matrices, "s1": rows, "time_step_error": errors, "headroom": headroom(),
                      "load_average_end": [round(v, 2) for v in os.getloadavg()]}, indent=2))


if __name__ == "__main__":
    main()
