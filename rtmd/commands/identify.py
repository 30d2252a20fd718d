"""``rtmd identify``: excitation -> ARX identification -> state space -> S1 validation; writes the ROM.

Prints the order table and the per-channel validation figures, writes the ROM
(``<out>.npz`` + ``<out>.json``) and the validation figure: plant (variable
convection) vs ROM alone vs ROM + perturbation observer, as the paper's
figure "ROM validation with respect to Finite Element Model, before and after
the implementation of Kalman filter perturbation estimator".

The shipped ROM was made with ``rtmd identify --out rtmd/data/reference_rom``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rtmd.extras import require_extra
from rtmd.model.identification import DEFAULT_SEED, S1Validation, identify_reference
from rtmd.mold import load_mold

__all__ = ["register", "run", "plot_validation"]

#: Channels drawn in the validation figure: two control sensors and two virtual nodes per face.
PLOT_CHANNELS = ("T1", "T5", "T7", "T11")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``identify`` subcommand."""
    p = sub.add_parser("identify", help="identify the reduced-order model (ARX + perturbation observer)")
    p.add_argument("--resolution", default="test", help="plant resolution: coarse, test or paper")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the excitation data set")
    p.add_argument("--mold", type=Path, default=None, help="mold definition TOML (default: reference mold)")
    p.add_argument("--out", type=Path, default=Path("out/rom"), help="ROM path without extension")
    p.add_argument("--plot", type=Path, default=None, help="validation figure PNG (default: <out>.png)")
    p.set_defaults(func=run)


def plot_validation(path: str | Path, v: S1Validation, channels: tuple[str, ...] = PLOT_CHANNELS) -> None:
    """Plant vs ROM alone vs ROM + observer over S1 (temperatures, C, and errors, K), written to a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = [v.output_ids.index(c) for c in channels if c in v.output_ids]
    th = v.times_s / 3600.0
    fig, axes = plt.subplots(2, 1, figsize=(10, 8), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, i in enumerate(idx):
        c = colors[n % len(colors)]
        tag = "" if i in v.measured else " (virtual)"
        axes[0].plot(th, v.true_c[:, i], color=c, lw=1.6, label=f"{v.output_ids[i]} plant{tag}")
        axes[0].plot(th, v.rom_c[:, i], color=c, lw=1.0, ls="--", label=f"{v.output_ids[i]} ROM alone")
        axes[0].plot(th, v.observer_c[:, i], color=c, lw=1.0, ls=":", label=f"{v.output_ids[i]} ROM + observer")
        axes[1].plot(th, v.rom_c[:, i] - v.true_c[:, i], color=c, lw=1.0, ls="--")
        axes[1].plot(th, v.observer_c[:, i] - v.true_c[:, i], color=c, lw=1.0, ls=":")
    axes[0].plot(th, v.reference_c, "k-", lw=0.8, alpha=0.5, label="S1 reference")
    axes[0].set_ylabel("temperature (C)")
    axes[0].legend(ncol=3, fontsize=7, loc="lower right")
    axes[0].set_title("ROM validation against the variable-convection plant, before and after the "
                      "Kalman perturbation observer", fontsize=10)
    axes[1].set_ylabel("error (K): dashed ROM alone, dotted ROM + observer")
    axes[1].set_xlabel("time (h)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(p)


def run(args: argparse.Namespace) -> int:
    """Run the identification pipeline as the arguments say; write the ROM and the figure."""
    mold = load_mold(args.mold)
    Progress = require_extra("rich.progress", "rtmd identify").Progress  # imported here: rtmd[sim] only
    with Progress() as bar:
        tasks: dict[str, int] = {}

        def progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total)
            bar.update(tasks[stage], completed=done)

        rom, report = identify_reference(mold, resolution=args.resolution, seed=args.seed, progress=progress)
    npz, js = rom.save(args.out)
    png = args.plot if args.plot is not None else Path(args.out).with_suffix(".png")
    assert report.validation is not None
    plot_validation(png, report.validation)
    t = report.timings_s
    print(f"identification data: {report.data['identification']['n_samples']} samples of {rom.Ts_s:.0f} s, "
          f"range {report.data['identification']['range_c'][0]:.1f}..{report.data['identification']['range_c'][1]:.1f} C, "
          f"seed {args.seed}, {args.resolution} resolution")
    print("orders (free-run and one-step errors on the held-out run, nominal convection):")
    print(report.order_table())
    ss = rom.statespace
    print(f"chosen r={rom.r}, s={rom.s}: {ss.n_states} ARX states + {rom.n_p} perturbations "
          f"({', '.join(rom.perturbation_labels)}); spectral radius {report.static_check['spectral_radius']:.5f}, "
          f"static gains {report.static_check['min_gain_k']:.2f}..{report.static_check['max_gain_k']:.2f} K per unit "
          f"duty, P-to-sensor gain condition {report.perturbation_condition:.3g}")
    print("validation on S1, variable-convection plant (relative error of the rise above ambient, "
          f"where the rise >= {report.validation.summary()['min_rise_for_relative_k']:.0f} K):")
    print(report.validation_table())
    print(f"time: data {t['data_generation_s']:.1f} s, orders {t['order_selection_s']:.1f} s, "
          f"validation {t['validation_s']:.1f} s, total {t['total_s']:.1f} s")
    size = npz.stat().st_size + js.stat().st_size
    print(f"wrote {npz} and {js} ({size / 1024:.1f} KiB) and {png}")
    return 0 if np.isfinite(report.validation.summary()["observer_worst_max_rel"]) else 1
