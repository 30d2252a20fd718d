"""Per-step MPC solve time, per variant and solver, at paper size and at 5x scale.

Closed-loop S1-like runs (recipe of ``shared/spec/scenarios.md``) with the ROM
itself as the plant and the true state as the estimate, so only the
controller is timed (``ControlResult.solve_time_s``: QP update + solve +
exact refinement + KKT check). Paper size: the shipped reference ROM (20 heaters, 14 outputs,
Np = 6). 5x: a lumped-network ROM of a scaled mold (100 heaters, 50 outputs,
10 control sensors, Np = 20).

Usage: ``python benchmarks/bench_mpc.py [--write] [--steps N]``; ``--write``
replaces the "Control: MPC solve time" section of docs/benchmarks.md.
BLAS runs single-threaded (OPENBLAS_NUM_THREADS=1): these matrices are small
and a multi-threaded BLAS on a loaded 2-core machine is 10x slower.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rtmd.control.base import ControlInputs, ControllerSettings, build_controller
from rtmd.control.qp import OsqpQP
from rtmd.estimation.estimate import ObserverEstimate
from rtmd.experiment.synthetic import scaled_mold, scaled_rom
from rtmd.model.rom import reference_rom
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold, reference_mold

AMBIENT_C = 23.0
RAMP_C_PER_S = 2.0 / 60.0
SECTION = "## Control: MPC solve time"
#: the refinement's step count in a solver status ("... (12 active-set steps)")
ACTIVE_SET_STEPS = re.compile(r"\((\d+) active-set steps\)")


def uptime() -> str:
    """The output of ``uptime`` (load averages over 1, 5, 15 min), or os.getloadavg if it is missing."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "load average: " + ", ".join(f"{v:.2f}" for v in os.getloadavg())
DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"


def s1_reference_c(t_s: np.ndarray) -> np.ndarray:
    """S1: 2 C/min to 120 C, hold until 10000 s, 2 C/min to 180 C."""
    first = np.minimum(AMBIENT_C + RAMP_C_PER_S * t_s, 120.0)
    second = np.minimum(120.0 + RAMP_C_PER_S * (t_s - 10000.0), 180.0)
    return np.where(t_s < 10000.0, first, second)


def run(mold: Mold, model: AugmentedModel, variant: str, settings: ControllerSettings, n_steps: int,
        *, osqp_every_cycle: bool = False) -> dict[str, float]:
    """Closed loop over n_steps; per-step solve time (s) and iteration statistics.

    ``osqp_every_cycle`` turns off the OSQP solver's exact shortcuts (warm and cold
    active set), so that OSQP runs each constrained cycle: this measures OSQP's own warm
    start against a cold start.
    """
    ctrl = build_controller(variant, mold, model, settings)
    if osqp_every_cycle:
        solver = ctrl._solver  # benchmark-only switch of an OsqpQP option
        assert isinstance(solver, OsqpQP)
        solver.warm_active_set = solver.cold_active_set = False
    n_y, m = model.n_outputs, model.n_inputs
    x = x_prev = np.zeros(model.n_states)
    u = np.zeros(m)
    times, cpu, iters, fallbacks, uncertified, as_steps = [], [], [], 0, 0, []
    for k in range(n_steps):
        ref = s1_reference_c(model.Ts_s * (k + np.arange(1, settings.horizon + 1)))
        est = ObserverEstimate(x_m=x, dx_m=x - x_prev, y_rise_k=model.C_m @ x, ambient_c=AMBIENT_C,
                               perturbation=x[model.n_states - model.n_perturbations:],
                               innovation_c=np.zeros(n_y), valid=np.ones(n_y, bool))
        c0 = time.process_time()
        res = ctrl.step(ControlInputs(est, model.C_m @ x + AMBIENT_C, np.ones(n_y, bool), ref, u, np.ones(m)))
        cpu.append(time.process_time() - c0)
        times.append(res.solve_time_s)
        iters.append(res.iterations)
        fallbacks += int(res.fallback)
        uncertified += int("did not certify" in res.message)
        found = ACTIVE_SET_STEPS.search(res.message)
        as_steps.append(int(found.group(1)) if found else 0)
        u = res.duties
        x_prev, x = x, model.A_m @ x + model.B_m @ u
    t = np.asarray(times) * 1e3
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)), "max_ms": float(t.max()),
            "iter_mean": float(np.mean(iters)), "fallbacks": fallbacks, "uncertified": uncertified,
            "cpu_p99_ms": float(np.percentile(np.asarray(cpu) * 1e3, 99)), "steps": n_steps,
            "as_mean": float(np.mean(as_steps)), "as_max": int(max(as_steps))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100, help="control steps per paper-size run (100 = 20000 s)")
    ap.add_argument("--steps-5x", type=int, default=30, help="control steps per 5x run")
    ap.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    ap.add_argument("--split-weight", type=float, default=None,
                    help="ControllerSettings.split_weight for every run (default: the settings' default)")
    ap.add_argument("--field-cost", action="store_true",
                    help="only the paper-size extended and symmetric MPC (OSQP) with and without the surface "
                         "field cost (issue 17), on the default configuration's shipped ROM and its field map "
                         "(the field terms at the default ramp factor); prints, never writes")
    args = ap.parse_args()
    extra = {} if args.split_weight is None else {"split_weight": args.split_weight}
    if args.field_cost:
        from rtmd.daemon.config import ModelConfig
        from rtmd.model.field import field_map_path_for
        from rtmd.model.rom import load_rom_or_reference

        mold = reference_mold()
        rom_path = ModelConfig().rom_artifact_path()
        rom = load_rom_or_reference(rom_path, mold=mold).augmented()
        fmap = None if rom_path is None else str(field_map_path_for(rom_path))
        print(f"load at start: {uptime()}; ROM {rom_path or 'paper'}")
        for variant in ("extended", "symmetric"):
            for fc in (False, True):
                r = run(mold, rom, variant, ControllerSettings(field_cost=fc, field_map_path=fmap, **extra), args.steps)
                print(f"| paper (20 u, 14 y, Np 6) | {variant} | field cost {'on' if fc else 'off'} | {r['steps']} | "
                      f"median {r['median_ms']:.2f} ms | p99 {r['p99_ms']:.2f} ms | max {r['max_ms']:.2f} ms | "
                      f"CPU p99 {r['cpu_p99_ms']:.2f} ms | fallbacks {r['fallbacks']} | "
                      f"uncertified {r['uncertified']} |", flush=True)
        print(f"load at end: {uptime()}")
        return 0

    def settings(**kw: object) -> ControllerSettings:
        return ControllerSettings(**kw, **extra)

    load_start = uptime()
    rows = []
    mold = reference_mold()
    rom = reference_rom().augmented()
    for variant in ("standard", "extended", "symmetric"):
        for solver in ("osqp", "hildreth"):
            r = run(mold, rom, variant, settings(solver=solver), args.steps)
            rows.append(("paper (20 u, 14 y, Np 6)", variant, solver, "warm" if solver == "osqp" else "-", r))
            print(rows[-1], flush=True)
    warm_osqp = run(mold, rom, "standard", settings(), args.steps, osqp_every_cycle=True)
    rows.append(("paper (20 u, 14 y, Np 6)", "standard", "osqp", "warm, OSQP every cycle", warm_osqp))
    cold = run(mold, rom, "standard", settings(warm_start=False), args.steps)
    rows.append(("paper (20 u, 14 y, Np 6)", "standard", "osqp", "cold", cold))
    warm_iter = warm_osqp["iter_mean"]
    big = scaled_mold(mold, n_heaters=100, n_outputs=50, n_control=10)
    big_rom = scaled_rom(big)
    for nc in (20, 5):
        for variant in ("standard", "extended", "symmetric"):
            s = settings(horizon=20, control_horizon=nc)
            r = run(big, big_rom, variant, s, args.steps_5x)
            rows.append((f"5x (100 u, 50 y, Np 20, Nc {nc})", variant, "osqp", "warm", r))
            print(rows[-1], flush=True)
    r = run(big, big_rom, "symmetric", settings(horizon=20, control_horizon=5, solver="hildreth"),
            min(args.steps_5x, 10))
    rows.append(("5x (100 u, 50 y, Np 20, Nc 5)", "symmetric", "hildreth", "-", r))
    print(rows[-1], flush=True)
    load_end = uptime()
    lines = [
        SECTION, "",
        f"Measured by `OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_mpc.py --write` ({platform.machine()}, "
        f"Python {platform.python_version()}, OPENBLAS_NUM_THREADS=1, shared 2-core machine). "
        "Closed-loop S1-like runs, ROM as plant, true state as estimate; time per step = QP update + solve "
        "+ exact active-set refinement + KKT check (`ControlResult.solve_time_s`). Default "
        f"`ControllerSettings` (split_weight {settings().split_weight:g}). "
        f"Machine load ({os.cpu_count()} cores, `uptime`): at the start `{load_start}`; at the end `{load_end}`. "
        "Targets: p99 < 5 ms at paper size, < 50 ms at 5x (OSQP, the production solver; Hildreth is the "
        "reference).", "",
        "| size | variant | solver | start | steps | median ms | p99 ms | max ms | CPU p99 ms | mean iterations "
        "| active-set steps mean / max | fallbacks | uncertified |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for size, variant, solver, start, r in rows:
        lines.append(f"| {size} | {variant} | {solver} | {start} | {r['steps']} | {r['median_ms']:.2f} | "
                     f"{r['p99_ms']:.2f} | {r['max_ms']:.2f} | {r['cpu_p99_ms']:.2f} | {r['iter_mean']:.1f} | "
                     f"{r['as_mean']:.1f} / {r['as_max']} | {r['fallbacks']} | {r['uncertified']} |")
    lines += ["", f"Warm vs cold OSQP (standard, paper size, {args.steps} steps, OSQP every cycle): mean iterations "
              f"{warm_iter:.1f} vs {cold['iter_mean']:.1f}, ratio {warm_iter / max(cold['iter_mean'], 1e-9):.2f}. "
              "Iterations are ADMM iterations (OSQP) or sweeps (Hildreth); steps whose unconstrained optimum is "
              "feasible, and OSQP steps solved exactly from the previous cycle's active set (OSQP not called), "
              "count 0. CPU p99: this process's CPU time (time.process_time) for the whole `step` "
              "(formulation and prediction included), which other jobs on the machine do not inflate. "
              "Active-set steps: the exact refinement's steps (primal-dual steps plus dual steps, one row "
              "added or dropped each) per control step. Uncertified: steps whose exact refinement did not certify "
              "(ADMM solution applied).", ""]
    text = "\n".join(lines)
    print(text)
    if args.write:
        doc = DOC.read_text() if DOC.exists() else "# Benchmarks\n"
        pattern = re.compile(rf"^{re.escape(SECTION)}\n.*?(?=^## |\Z)", re.S | re.M)
        doc = pattern.sub(text + "\n", doc) if pattern.search(doc) else doc.rstrip("\n") + "\n\n" + text + "\n"
        DOC.parent.mkdir(parents=True, exist_ok=True)
        DOC.write_text(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
