"""Benchmark of the ROM chain: identification time, ROM size, observer cost per cycle.

Run: ``.venv/bin/python benchmarks/bench_identify.py [--resolution test]``. Prints a
Markdown block for the "ROM identification and observer" section of docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from rtmd.estimation.identification import DEFAULT_SEED, S1Validation, identify_reference
from rtmd.estimation.observer import PerturbationObserver
from rtmd.model.rom import build_statespace, perturbation_pattern
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import reference_mold

#: Observer updates timed per variant.
N_UPDATES = 500
#: Wrong-start check: every reading this far off at start, K, then this many cycles.
WRONG_START_K = 8.0
WRONG_START_CYCLES = 60
#: Duties of the wrong-start check: 0.3 +- 0.2 per heater, seed 1 (as tests/estimation).
WRONG_START_DUTY_MEAN, WRONG_START_DUTY_SD, WRONG_START_SEED = 0.3, 0.2, 1


def slowest_observer_mode_steps(aug: AugmentedModel) -> float:
    """Time constant of the slowest mode of the stationary observer, (I - K H) A_m, in steps."""
    obs = PerturbationObserver(aug, ambient_c=23.0, steady_state=True)
    H = aug.C_m[obs.measured]
    K = obs._K_ss
    lam = np.max(np.abs(np.linalg.eigvals((np.eye(aug.n_states) - K @ H) @ aug.A_m)))
    return float(-1.0 / np.log(lam))


def wrong_start_worst_k(aug: AugmentedModel) -> float:
    """Worst output error (any of the 14), K, after WRONG_START_CYCLES from an offset start on the model."""
    rng = np.random.default_rng(WRONG_START_SEED)
    us = np.clip(WRONG_START_DUTY_MEAN + WRONG_START_DUTY_SD * rng.standard_normal((WRONG_START_CYCLES, aug.n_inputs)),
                 0.0, 1.0)
    n_p = aug.n_perturbations
    n_x = aug.n_states - n_p
    x = np.concatenate([np.linalg.solve(np.eye(n_x) - aug.A_m[:n_x, :n_x], aug.B_m[:n_x] @ us[0]), np.zeros(n_p)])
    obs = PerturbationObserver(aug, ambient_c=23.0)
    ctrl = obs.measured
    obs.initialize(aug.C_m[ctrl] @ x + 23.0 + WRONG_START_K, us[0])
    for u in us:
        x = aug.A_m @ x + aug.B_m @ u
        est = obs.update(aug.C_m[ctrl] @ x + 23.0, u)
    return float(np.max(np.abs(est.y_rise_k - aug.C_m @ x)))


def replay_virtual_rms_c(aug: AugmentedModel, v: S1Validation) -> float:
    """Virtual-node RMS error over the recorded S1 run, C, of an observer on ``aug`` (default tuning)."""
    obs = PerturbationObserver(aug, measured=v.measured, ambient_c=v.ambient_c)
    post = [obs.initialize(v.readings_c[0, list(v.measured)], np.zeros(aug.n_inputs)).temperatures_c]
    for k, u in enumerate(v.duties):
        post.append(obs.update(v.readings_c[k + 1, list(v.measured)], u).temperatures_c)
    rms = v.rms_error_c(np.asarray(post))
    virtual = [i for i in range(rms.size) if i not in v.measured]
    return float(np.sqrt(np.mean(rms[virtual] ** 2)))


def time_observer(rom, steady_state: bool) -> float:
    """Mean wall time of one observer update, ms."""
    obs = PerturbationObserver(rom.augmented(), ambient_c=23.0, steady_state=steady_state)
    obs.initialize(np.full(6, 23.0), np.zeros(20))
    u = np.full(20, 0.2)
    z = np.full(6, 60.0)
    t = time.perf_counter()
    for _ in range(N_UPDATES):
        obs.update(z, u)
    return (time.perf_counter() - t) / N_UPDATES * 1e3


def main() -> None:
    """Run the benchmark and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--resolution", default="test")
    args = ap.parse_args()
    mold = reference_mold()
    t0 = time.perf_counter()
    rom, report = identify_reference(mold, resolution=args.resolution, seed=DEFAULT_SEED)
    total = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        npz, js = rom.save(Path(d) / "rom")
        size_kib = (npz.stat().st_size + js.stat().st_size) / 1024
    t = report.timings_s
    v = report.validation.summary()
    ss = rom.statespace
    print(f"- resolution `{args.resolution}`, seed {DEFAULT_SEED}, {os.cpu_count()} CPUs, "
          f"BLAS threads {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}")
    print(f"- identification data (2 excitation runs, {report.data['identification']['n_samples']} + "
          f"{report.data['heldout']['n_samples']} samples of 200 s): {t['data_generation_s']:.1f} s")
    print(f"- order selection ({len(report.orders)} ARX fits + checks + held-out scores): "
          f"{t['order_selection_s']:.2f} s")
    print(f"- S1 validation (plant + ROM + observer, 100 steps): {t['validation_s']:.1f} s")
    print(f"- whole `identify_reference`: {total:.1f} s")
    print(f"- ROM: r={rom.r}, s={rom.s}, n_p={rom.n_p}; {ss.n_states} ARX states, "
          f"{ss.n_states + rom.n_p} augmented states; files {size_kib:.1f} KiB (npz + json)")
    print(f"- observer update: time-varying {time_observer(rom, False):.2f} ms, "
          f"stationary gain {time_observer(rom, True):.3f} ms (mean of {N_UPDATES})")
    print(f"- S1 on the variable-convection plant: worst max relative error ROM alone "
          f"{100 * v['rom_worst_max_rel']:.2f} %, ROM + observer {100 * v['observer_worst_max_rel']:.2f} %; "
          f"virtual nodes RMS {v['virtual_rms_c']:.3f} C")
    faces_pattern, _ = perturbation_pattern(mold)
    faces = build_statespace(rom.arx, faces_pattern, Ts_s=ss.Ts_s, output_ids=ss.output_ids,
                             input_ids=ss.input_ids).augmented()
    ctrl = list(mold.control_indices)
    for name, aug in (("selected groups", rom.augmented()), ("one group per face", faces)):
        n_x = aug.n_states - aug.n_perturbations
        Gp = aug.C_m[ctrl, :n_x] @ np.linalg.solve(np.eye(n_x) - aug.A_m[:n_x, :n_x], aug.A_m[:n_x, n_x:])
        sv = np.linalg.svd(Gp, compute_uv=False)
        print(f"- P as {name}: P-to-sensor gain condition {sv[0] / sv[-1]:.3g} (weakest direction "
              f"{100 * sv[-1]:.3f} K per 100 W at T1..T6), slowest stationary-observer mode "
              f"{slowest_observer_mode_steps(aug):.1f} steps, worst of 14 outputs {WRONG_START_CYCLES} cycles "
              f"after a {WRONG_START_K:.0f} K wrong start {wrong_start_worst_k(aug):.3g} K, "
              f"S1 virtual-node RMS {replay_virtual_rms_c(aug, report.validation):.3f} C")


if __name__ == "__main__":
    main()
