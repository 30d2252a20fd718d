"""Figures (matplotlib, Agg backend): temperature tracking with power commands below."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = ["plot_tracking"]


def plot_tracking(path: str | Path, times_s: NDArray[np.float64], temps_c: NDArray[np.float64],
                  labels: Sequence[str], power_w: NDArray[np.float64] | None = None,
                  reference_c: NDArray[np.float64] | None = None, title: str = "",
                  power_labels: Sequence[str] | None = None) -> None:
    """Temperatures (C) over time (h) on top, heater powers (W) below, written to a PNG file."""
    from rtmd.extras import require_extra

    require_extra("matplotlib", "a figure").use("Agg")
    import matplotlib.pyplot as plt

    rows = 2 if power_w is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(10, 7 if rows == 2 else 4.5), sharex=True, squeeze=False)
    th = np.asarray(times_s) / 3600.0
    ax = axes[0, 0]
    for j, lab in enumerate(labels):
        ax.plot(th, temps_c[:, j], lw=1.0, label=lab)
    if reference_c is not None:
        ax.plot(th, reference_c, "k--", lw=1.2, label="reference")
    ax.set_ylabel("temperature (C)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=7, loc="lower right")
    if title:
        ax.set_title(title)
    if power_w is not None:
        axp = axes[1, 0]
        axp.plot(th, power_w, lw=0.8)
        axp.plot(th, power_w.sum(axis=1), "k", lw=1.2, label="total")
        axp.set_ylabel("power (W)")
        axp.grid(alpha=0.3)
        axp.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (h)")
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(p)
