"""Figures behind docs/safety.md: the reference mold's lumped dynamics, the derived windows,
the margins of normal runs, and the cost of one supervision tick.

Run: .venv/bin/python benchmarks/safety_margins.py   (about a minute on one core)
     .venv/bin/python benchmarks/safety_margins.py --frozen-only   (the frozen-sensor figures, a second)
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rtmd.mold import reference_mold
from rtmd.safety.frozen import chance_repeat_probability, expected_false_frozen_alarms
from rtmd.safety.interlocks import Supervisor
from rtmd.safety.runaway import derive_runaway_window, mold_thermal_dynamics, step_response_lumped
from rtmd.safety.settings import SafetySettings
from tests.safety.bench import StationBench
from tests.safety.test_normal_runs import S1_SHORT

#: The reference mold's sensor noise and the contract's reporting step, C (shared/spec).
SENSOR_NOISE_C, REPORT_STEP_C = 0.1, 0.1
#: Quieter channels than the reference mold's, to show where the argument stops holding, C.
QUIETER_NOISE_C = (0.05, 0.02)
#: The soak's length (plant s) and supervision tick (s); channels judged.
SOAK_S, SOAK_TICK_S, N_CHANNELS = 1.5 * 86400.0, 10.0, 14


def frozen_figures() -> None:
    """Chance repeats of a live channel for the frozen-sensor windows (docs/safety.md)."""
    rows = [("60 s at the 10 s tick (old)", 7), ("60 ticks (60 s at 1 s, 600 s at 10 s)", 61)]
    windows = SOAK_S / SOAK_TICK_S * N_CHANNELS
    for name, n in rows:
        p = chance_repeat_probability(n, noise_sigma_c=SENSOR_NOISE_C, resolution_c=REPORT_STEP_C)
        e = expected_false_frozen_alarms(n, windows, noise_sigma_c=SENSOR_NOISE_C, resolution_c=REPORT_STEP_C)
        print(f"frozen window {name}: {n} readings, chance repeat {p:.3g} per tick and channel "
              f"(sigma {SENSOR_NOISE_C} C, step {REPORT_STEP_C} C); over {SOAK_S / 86400:g} plant days x "
              f"{N_CHANNELS} channels at {SOAK_TICK_S:g} s: {e:.3g} expected")
    for sig in QUIETER_NOISE_C:
        p = chance_repeat_probability(rows[-1][1], noise_sigma_c=sig, resolution_c=REPORT_STEP_C)
        print(f"  61 readings with sigma {sig} C: {p:.3g} per tick and channel")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frozen-only", action="store_true", help="print only the frozen-sensor figures")
    args = ap.parse_args()
    frozen_figures()
    if args.frozen_only:
        return
    mold = reference_mold()
    s = SafetySettings()
    dyn = mold_thermal_dynamics(mold)
    print(f"heat capacity {dyn.heat_capacity_j_k / 1e3:.1f} kJ/K, installed {dyn.installed_power_w / 1e3:.1f} kW")
    for t in (100.0, 180.0, 220.0):
        print(f"loss at {t:.0f} C: {float(dyn.loss_w(t)):.0f} W; "
              f"full-power rate {dyn.full_power_rate_c_per_s(t) * 60:.2f} C/min")
    print(f"conduction lag {dyn.conduction_lag_s:.1f} s + sensor lag {dyn.sensor_lag_s:.1f} s")
    w = derive_runaway_window(step_response_lumped(dyn), dyn, min_power_fraction=s.loop_break_min_power_fraction,
                              max_temperature_c=s.overtemp_limit_c, detect_factor=s.detect_factor)
    print(f"runaway window {w.window_s:.0f} s, offset (band) {w.offset_c:.2f} C, net rate at f_min "
          f"{w.min_net_rate_c_per_s * 60:.2f} C/min, expected rise over the window {w.expected_rise_c:.1f} C")
    sv = Supervisor(s, mold)
    print(f"max plausible sensor rate {sv.max_rate_c_per_s * 60:.1f} C/min; heaters near each sensor "
          f"{sv.near.sum(axis=1).tolist()}")
    bench = StationBench(profile=S1_SHORT, power_scale=0.9)
    inputs, dev, spread, jump, prev = [], {True: 0.0, False: 0.0}, 0.0, 0.0, None
    while bench.t < S1_SHORT.end_s:
        inp = bench.tick()
        v = sv.evaluate(inp)
        bench.control(v)
        inputs.append(inp)
        y = inp.snapshot.temperatures_c
        dev[inp.in_ramp] = max(dev[inp.in_ramp], float(np.abs(y[:6] - inp.reference_c).max()))
        spread = max(spread, float(np.ptp(y[:6])))
        if prev is not None:
            jump = max(jump, float(np.abs(y - prev).max()))
        prev = y
    print(f"S1-like run (coarse, heaters at 90 %, {bench.saturated_ticks} s saturated): max deviation hold "
          f"{dev[False]:.1f} C, ramp {dev[True]:.1f} C; max spread {spread:.1f} C; max step per tick {jump:.1f} C")
    fresh = Supervisor(s, mold)
    t0 = time.perf_counter()
    for inp in inputs:
        fresh.evaluate(inp)
    per = (time.perf_counter() - t0) / len(inputs)
    print(f"Supervisor.evaluate: {per * 1e3:.2f} ms per tick over {len(inputs)} ticks")


if __name__ == "__main__":
    main()
