"""Figures of a closed-loop run, like the paper's (matplotlib, Agg backend, PNG).

- :func:`plot_tracking`: the control sensors' readings and the reference over the
  whole run, the power commands of the 20 heaters (and their total) below;
- :func:`plot_final_hold`: the zoom at the final hold (180 C in S1, 185 C in S2)
  for the control sensors and, where fitted, the auxiliary ones;
- :func:`plot_comparison`: the spread (max - min over the fitted sensors, true
  temperatures) of several runs of one scenario, to compare controllers.

Files are written atomically (temporary name, then rename). Times are shown in h,
temperatures C, powers W.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rtmd.core.atomic import atomic_path
from rtmd.experiment.harness import RunResult

__all__ = ["plot_tracking", "plot_final_hold", "plot_comparison", "FIGURE_DPI"]

#: Resolution of the PNG files, dots per inch.
FIGURE_DPI = 100
#: Seconds per hour (time axes in h).
S_PER_H = 3600.0
#: Plant seconds shown before the final hold starts in the zoom.
ZOOM_LEAD_S = 600.0


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: str | Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=FIGURE_DPI)
    _pyplot().close(fig)
    return Path(path)


def _title(r: RunResult) -> str:
    plant = "" if r.overrides.nominal else f", plant {r.overrides.label()}"
    return f"{r.scenario}, {r.controller} controller{plant}"


def plot_tracking(r: RunResult, path: str | Path, control_indices: Sequence[int]) -> Path:
    """Readings of the control sensors and the reference (top), power commands per heater (bottom)."""
    plt = _pyplot()
    s = r.samples
    th = s.t_s / S_PER_H
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(10, 7), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for i in control_indices:
        ax.plot(th, s.readings_c[:, i], lw=0.9, label=r.sensor_ids[i])
    ax.plot(th, s.reference_c, "k--", lw=1.2, label="reference")
    for t in r.window_s:
        ax.axvline(t / S_PER_H, color="0.5", lw=0.7, ls=":")
    ax.set_ylabel("temperature (C)")
    ax.set_title(_title(r) + ": control sensors")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=7, loc="lower right")
    power = s.duties * r.rated_w[None, :]
    axp.plot(th, power, lw=0.6)
    axp.plot(th, power.sum(axis=1), "k", lw=1.1, label="total")
    axp.set_ylabel("power command (W)")
    axp.set_xlabel("time (h)")
    axp.grid(alpha=0.3)
    axp.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return _save(fig, path)


def plot_final_hold(r: RunResult, path: str | Path, control_indices: Sequence[int],
                    auxiliary_indices: Sequence[int]) -> Path:
    """Zoom at the final hold: control sensors solid, fitted auxiliary sensors dashed, the reference."""
    plt = _pyplot()
    s = r.samples
    start, end = r.final_hold_s
    sel = (s.t_s >= start - ZOOM_LEAD_S) & (s.t_s <= end)
    th = s.t_s[sel] / S_PER_H
    fig, ax = plt.subplots(figsize=(10, 5))
    fitted = set(r.fitted)
    for i in control_indices:
        ax.plot(th, s.readings_c[sel, i], lw=0.9, label=r.sensor_ids[i])
    for i in auxiliary_indices:
        if r.sensor_ids[i] in fitted:
            ax.plot(th, s.readings_c[sel, i], lw=0.9, ls="--", label=r.sensor_ids[i])
    ax.plot(th, s.reference_c[sel], "k", lw=1.4, label="reference")
    ax.axvline(start / S_PER_H, color="0.5", lw=0.7, ls=":")
    level = float(s.reference_c[sel][-1])
    ax.set_ylim(level - 4.0, level + 4.0)
    ax.set_xlabel("time (h)")
    ax.set_ylabel("temperature (C)")
    ax.set_title(_title(r) + f": final hold at {level:g} C (readings; dashed: auxiliary)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=5, fontsize=7, loc="lower right")
    fig.tight_layout()
    return _save(fig, path)


def plot_comparison(results: Sequence[RunResult], path: str | Path) -> Path:
    """Spread (max - min) of the fitted sensors' true temperatures over [t_i, t_f], one line per run."""
    if not results:
        raise ValueError("plot_comparison needs at least one run")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for r in results:
        s = r.samples
        cols = [r.sensor_ids.index(x) for x in r.fitted]
        t_i, t_f = r.window_s
        sel = (s.t_s >= t_i) & (s.t_s <= t_f)
        y = s.true_c[sel][:, cols]
        ax.plot(s.t_s[sel] / S_PER_H, y.max(axis=1) - y.min(axis=1), lw=1.0, label=r.controller)
    ax.set_xlabel("time (h)")
    ax.set_ylabel("spread max - min (C)")
    ax.set_title(f"{results[0].scenario}: spread of the fitted sensors (true temperatures) in [t_i, t_f]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
