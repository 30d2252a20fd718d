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

from rtmd.estimation.observer import PerturbationObserver
from rtmd.model.identification import DEFAULT_SEED, identify_reference
from rtmd.mold import reference_mold

#: Observer updates timed per variant.
N_UPDATES = 500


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
    print(f"- order selection ({len(report.orders)} ARX fits + checks + held-out scores): {t['order_selection_s']:.2f} s")
    print(f"- S1 validation (plant + ROM + observer, 100 steps): {t['validation_s']:.1f} s")
    print(f"- whole `identify_reference`: {total:.1f} s")
    print(f"- ROM: r={rom.r}, s={rom.s}, n_p={rom.n_p}; {ss.n_states} ARX states, "
          f"{ss.n_states + rom.n_p} augmented states; files {size_kib:.1f} KiB (npz + json)")
    print(f"- observer update: time-varying {time_observer(rom, False):.2f} ms, "
          f"stationary gain {time_observer(rom, True):.3f} ms (mean of {N_UPDATES})")
    print(f"- S1 on the variable-convection plant: worst max relative error ROM alone "
          f"{100 * v['rom_worst_max_rel']:.2f} %, ROM + observer {100 * v['observer_worst_max_rel']:.2f} %; "
          f"virtual nodes RMS {v['virtual_rms_c']:.3f} C")


if __name__ == "__main__":
    main()
