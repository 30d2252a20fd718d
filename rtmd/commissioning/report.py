"""Step (f): the commissioning report, markdown and one PNG (matplotlib, Agg).

The markdown names the provenance (mold, date, data hash, budget, plant hours),
the check tables of step (a), the fitted parameters with their standard errors
(heater gains beside their electrical ratio, loss, ambient, offsets), the
validation table of step (d) and the zone tunings of step (e). The figure
shows the run (readings and the mean duty) and, on the held-out part, the
readings against each model's free run for two control channels.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rtmd.commissioning.checks import CheckReport
from rtmd.commissioning.greybox import simulate_segment
from rtmd.core.atomic import atomic_path, write_text_atomic
from rtmd.model.rom import ReducedOrderModel
from rtmd.mold import Mold

if TYPE_CHECKING:
    from rtmd.commissioning.pipeline import CommissionResult

__all__ = ["write_report", "render_markdown", "plot_run"]

#: Channels drawn on the held-out panel.
PLOT_CHANNELS = ("T1", "T5")


def _f(v: float | None, d: int = 3) -> str:
    return "-" if v is None or not math.isfinite(float(v)) else f"{float(v):.{d}f}"


def render_markdown(result: CommissionResult, *, mold: Mold, prior: ReducedOrderModel,
                    checks: CheckReport | None, electrical_ratio: NDArray[np.float64] | None,
                    figure_name: str) -> str:
    """The report's markdown text."""
    p = result.provenance
    fit = result.fit
    run = p.get("run", {})
    ids_u, ids_y = list(mold.heater_ids), list(mold.sensor_ids)
    lines = [f"# Commissioning report: {p['mold_name']}", "",
             f"- source: {p['source']}",
             f"- date: {p['date']}",
             f"- mold fingerprint: `{p['mold_fingerprint'][:16]}...`",
             f"- data SHA-256: `{p['data_sha256']}`",
             f"- data: {p['n_periods']} periods of {p['Ts_s']:g} s in {p['n_segments']} segment(s), "
             f"{p['plant_hours']:.2f} plant hours; training {p['train_periods']}, held out {p['heldout_periods']}"]
    for key, label in (("budget_h", "budget, plant h"), ("max_c", "max-c, C"), ("hottest_c", "hottest reading, C"),
                       ("guard_cuts", "temperature-guard cuts"), ("wall_s", "wall time of the run, s")):
        if key in run:
            lines.append(f"- {label}: {run[key] if not isinstance(run[key], float) else f'{run[key]:.2f}'}")
    if "design" in run and run["design"]:
        d = run["design"]
        lines.append(f"- excitation: levels {d.get('levels_c')} C, hold {d.get('hold_s')} s, perturbation "
                     f"+-{d.get('perturbation_amplitude')} duty per heater")
    lines += ["", f"![run]({figure_name})", ""]
    if checks is not None:
        lines += ["## (a) Heater and thermocouple check", "", checks.markdown(), ""]
        faults = checks.faults()
        lines += ["Wiring faults: " + ("; ".join(faults) if faults else "none"), ""]
    lines += ["## (c) Grey-box refinement of the FE ROM", "",
              f"Fitted on {fit.n_residuals} multi-step prediction residuals ({fit.rms_train_k.get('horizon_steps')} "
              f"steps) with {fit.n_parameters} parameters, {fit.nfev} evaluations, {fit.wall_s:.1f} s; training RMS "
              f"{fit.rms_train_k['prior']:.3f} K (prior ROM) -> {fit.rms_train_k['commissioned']:.3f} K. Standard "
              f"errors inflated for residual lag-1 autocorrelation {fit.rho:.2f}.", "",
              "- loss coefficients lambda: " + "; ".join(
                  f"{lab} {lam:+.4f} +- {se:.4f} (losses x {1 + lam:.3f})"
                  for lab, lam, se in zip(fit.params.loss_labels, fit.params.loss, fit.loss_se, strict=True)),
              f"- ambient: {fit.ambient_c:.2f} +- {fit.ambient_se_c:.2f} C ({fit.ambient_source})", "",
              ("| heater | gain (thermal coupling where the electrical ratio was measured: the fit's inputs are then "
               "ratio x duty) | s.e. | prior | electrical ratio |"), "|---|---|---|---|---|"]
    for j, h in enumerate(ids_u):
        el = None if electrical_ratio is None else float(electrical_ratio[j])
        lines.append(f"| {h} | {_f(fit.params.gains[j])} | {_f(fit.gains_se[j])} | {_f(fit.gain_prior[j])} "
                     f"| {_f(el)} |")
    lines += ["", "| channel | level C | offset C | s.e. C |", "|---|---|---|---|"]
    for i, ch in enumerate(ids_y):
        if fit.fitted[i]:
            lines.append(f"| {ch} | {_f(fit.params.levels_c[i], 2)} | {fit.offsets_c[i]:+.2f} "
                         f"| {_f(fit.levels_se_c[i])} |")
    lines += ["", "## (d) Validation on the held-out end of the run", "",
              f"{result.validation.n_samples} held-out samples; RMS against the readings, K. `shipped`: the FE ROM "
              f"with the mold file's ambient ({mold.ambient_c:g} C) and no offsets, as the daemon runs it today; "
              f"`shipped+ambient`: the same with the measured ambient; `commissioned`: this ROM with its ambient "
              f"and offsets.", "", result.validation.markdown(), "",
              "## (e) PID tunings per zone (FOPDT + SIMC on the commissioned ROM)", "",
              "| zone sensor | heaters | K K/duty | tau s | theta s | Kc duty/K | tau_I s | tau_D s |",
              "|---|---|---|---|---|---|---|---|"]
    for z in result.zones:
        lines.append(f"| {z.sensor} | {' '.join(z.heaters)} | {z.process.gain:.2f} | {z.process.tau_s:.0f} | "
                     f"{z.process.theta_s:.0f} | {z.gains.kc:.4f} | {z.gains.tau_i_s:.0f} | {z.gains.tau_d_s:.0f} |")
    lines += ["", "## Output", "",
              f"- ROM: `{result.paths['rom_json'].name}` / `{result.paths['rom_npz'].name}` "
              f"(`[model] rom_path = \"{result.paths['rom_json'].with_suffix('')}\"`); "
              "metadata `extra.sensor_offsets_c`, "
              f"`extra.ambient_c`, `extra.commissioning`",
              f"- PID tunings: `{result.paths['tunings'].name}`", ""]
    return "\n".join(lines)


def plot_run(path: Path, result: CommissionResult, *, mold: Mold, prior: ReducedOrderModel) -> Path:
    """The run and the held-out free runs as a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    segs = result.train + result.held
    fig, axes = plt.subplots(3, 1, figsize=(10, 10))
    ids = list(mold.sensor_ids)
    for seg in segs:
        th = seg.t_s / 3600.0
        for i in range(len(ids)):
            axes[0].plot(th, seg.readings_c[:, i], lw=0.7, color="C0" if i < 6 else "C1", alpha=0.7)
        axes[1].step(th[:-1], seg.duties.mean(axis=1), where="post", color="k", lw=0.8)
    axes[0].set_ylabel("readings C (blue T1..T6, orange T7..T14)")
    axes[1].set_ylabel("mean duty")
    fit = result.fit
    models = {"shipped": (prior.arx, np.full(len(ids), float(mold.ambient_c))),
              "commissioned": (fit.params.model(prior.arx), fit.params.levels_c)}
    for n, ch in enumerate(PLOT_CHANNELS):
        i = ids.index(ch)
        for seg in result.held:
            th = seg.t_s / 3600.0
            axes[2].plot(th, seg.readings_c[:, i], color=f"C{n}", lw=1.4, label=f"{ch} reading")
            for ls, (name, (m, lv)) in zip(("--", ":"), models.items(), strict=False):
                sim = simulate_segment(m, seg, lv)
                axes[2].plot(th, sim[:, i], color=f"C{n}", lw=1.0, ls=ls, label=f"{ch} {name} free run")
    axes[2].set_ylabel("held out: C")
    axes[2].legend(fontsize=7, ncol=2)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_xlabel("plant time (h)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def write_report(out_dir: Path, result: CommissionResult, *, mold: Mold, prior: ReducedOrderModel,
                 checks: CheckReport | None, electrical_ratio: NDArray[np.float64] | None) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.png`` into ``out_dir``; return their paths."""
    from rtmd.commissioning.pipeline import FIGURE_FILE, REPORT_FILE

    png = plot_run(out_dir / FIGURE_FILE, result, mold=mold, prior=prior)
    md = out_dir / REPORT_FILE
    write_text_atomic(md, render_markdown(result, mold=mold, prior=prior, checks=checks,
                                          electrical_ratio=electrical_ratio, figure_name=png.name))
    return md, png
