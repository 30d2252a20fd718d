"""``rtmd identify``: excitation -> ARX identification -> state space -> S1 validation; writes the ROM.

Prints the order table and the per-channel validation figures, writes the ROM
(``<out>.npz`` + ``<out>.json``) and the validation figure: plant (variable
convection) vs ROM alone vs ROM + perturbation observer, as the paper's
figure "ROM validation with respect to Finite Element Model, before and after
the implementation of Kalman filter perturbation estimator".

The shipped ROM was made with ``rtmd identify --out rtmd/data/reference_rom``.

``rtmd identify --field [--rom ROM] --out rtmd/data/reference_field`` fits only the cavity surface
field map of a ROM (issue 17, :mod:`rtmd.model.field`): the ROM's own identification and held-out
excitations re-run recording the surface; the ROM itself is not touched. The shipped map was made
with ``rtmd identify --field --out rtmd/data/reference_field``.

``rtmd identify --from-records RUN... [--records FILE] --out DIR`` instead refines the ROM
(``--rom``, default the shipped one) from recorded runs of the daemon: steps (c) to (f) of
``rtmd commission`` (:mod:`rtmd.commissioning`), with ``--out`` the output folder.
"""
from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from rtmd.core.atomic import atomic_path
from rtmd.estimation.identification import DEFAULT_SEED, S1Validation, identify_reference
from rtmd.extras import require_extra
from rtmd.mold import load_mold

__all__ = ["register", "run", "run_from_records", "plot_validation"]

#: Channels drawn in the validation figure: two control sensors and two virtual nodes per face.
PLOT_CHANNELS = ("T1", "T5", "T7", "T11")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``identify`` subcommand."""
    p = sub.add_parser("identify", help="identify the reduced-order model (ARX + perturbation observer)")
    p.add_argument("--resolution", default="test", help="plant resolution: coarse, test or paper")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the excitation data set")
    p.add_argument("--convection", choices=["nominal", "linearised"], default="nominal",
                   help="losses of the identification plant: 'nominal' (the paper's constant h = 15, the "
                        "shipped ROM) or 'linearised' (the mold's convection laws frozen near the operating "
                        "range; docs/rom.md)")
    p.add_argument("--mold", type=Path, default=None, help="mold definition TOML (default: reference mold)")
    p.add_argument("--out", type=Path, default=Path("out/rom"), help="ROM path without extension")
    p.add_argument("--plot", type=Path, default=None, help="validation figure PNG (default: <out>.png)")
    p.add_argument("--from-records", type=int, nargs="+", default=None, metavar="RUN",
                   help="refine the ROM from these recorded runs (-1: the latest) instead; --out is then a folder")
    p.add_argument("--records", type=Path, default=Path("rtmd-records.sqlite"),
                   help="records database of --from-records (default rtmd-records.sqlite)")
    p.add_argument("--rom", type=Path, default=None, help="prior ROM of --from-records (default: the shipped one)")
    p.add_argument("--field", action="store_true",
                   help="fit only the surface field map of --rom (default: the shipped ROM); --out is its path")
    p.add_argument("--ambient-c", type=float, default=None,
                   help="ambient of the recorded runs if known, C (--from-records)")
    p.set_defaults(func=run)


def run_from_records(args: argparse.Namespace) -> int:
    """Steps (c)-(f) of commissioning on recorded runs; print the fit and validation figures."""
    from rtmd.commissioning.pipeline import commission_from_data
    from rtmd.commissioning.records import segments_from_records
    from rtmd.model.rom import load_rom_or_reference

    mold = load_mold(args.mold)
    prior = load_rom_or_reference(args.rom, mold=mold)
    ds = segments_from_records(args.records, args.from_records, mold, Ts_s=prior.Ts_s, ambient_c=args.ambient_c)
    result = commission_from_data(ds.segments, prior, mold, levels_c=ds.levels_c, levels_se_c=None,
                                  fitted=ds.fitted, out_dir=args.out, ambient_c=args.ambient_c, prior_path=args.rom,
                                  source=f"records {args.records} runs {', '.join(map(str, ds.runs))}; "
                                         f"levels from the {ds.levels_source}")
    f, v = result.fit, result.validation
    print(f"{sum(s.n_samples for s in ds.segments)} periods in {len(ds.segments)} segments from runs "
          f"{list(ds.runs)}; levels from the {ds.levels_source}")
    print(f"ambient {f.ambient_c:.2f} C; losses "
          + ", ".join(f"{lab} x {1 + lam:.3f}" for lab, lam in zip(f.params.loss_labels, f.params.loss, strict=True))
          + "; gains "
          + " ".join(f"{h}={g:.3f}" for h, g in zip(mold.heater_ids, f.params.gains, strict=True)))
    print(v.markdown())
    for k, p in result.paths.items():
        print(f"wrote {k}: {p}")
    return 0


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
    with atomic_path(p) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


@contextlib.contextmanager
def _stage_progress() -> Iterator[Callable[[str, int, int], None]]:
    """A rich progress bar per stage; yields ``progress(stage, done, total)`` (rich: rtmd[sim] only)."""
    Progress = require_extra("rich.progress", "rtmd identify").Progress
    with Progress() as bar:
        tasks: dict[str, int] = {}

        def progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total)
            bar.update(tasks[stage], completed=done)

        yield progress


def run_field(args: argparse.Namespace) -> int:
    """Fit the surface field map of ``--rom`` (default the shipped ROM) and write it to ``--out``."""
    from rtmd.model.field_identification import identify_field
    from rtmd.model.rom import load_rom_or_reference

    mold = load_mold(args.mold)
    rom = load_rom_or_reference(args.rom, mold=mold)
    with _stage_progress() as progress:
        fm = identify_field(rom, mold, progress=progress)
    npz, js = fm.save(args.out)
    print(f"field map: {fm.n_nodes} surface nodes (2 faces x {fm.shape[0]} x {fm.shape[1]}) over the ROM's "
          f"{fm.n_states} states; ridge {fm.metrics['ridge']:g}")
    for row in fm.metrics["table"]:
        print(f"  ridge {row['ridge']:g}: train {row['train_rms_k']:.3f} K, held-out {row['heldout_rms_k']:.3f} K "
              f"(max {row['heldout_max_k']:.3f}), held-out from readings {row['heldout_readings_rms_k']:.3f} K RMS")
    print(f"wrote {npz} and {js}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the identification pipeline as the arguments say; write the ROM and the figure."""
    if getattr(args, "from_records", None):
        return run_from_records(args)
    if getattr(args, "field", False):
        return run_field(args)
    mold = load_mold(args.mold)
    with _stage_progress() as progress:
        rom, report = identify_reference(mold, resolution=args.resolution, seed=args.seed,
                                         convection=args.convection, progress=progress)
    npz, js = rom.save(args.out)
    png = args.plot if args.plot is not None else Path(args.out).with_suffix(".png")
    assert report.validation is not None
    plot_validation(png, report.validation)
    t = report.timings_s
    print(f"identification data: {report.data['identification']['n_samples']} samples of {rom.Ts_s:.0f} s, "
          f"range {report.data['identification']['range_c'][0]:.1f}.."
          f"{report.data['identification']['range_c'][1]:.1f} C, "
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
