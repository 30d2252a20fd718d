"""Figures (matplotlib, Agg backend): temperature tracking with power commands below; the cavity
surface as a heatmap per face, thermocouples marked, cold and hot spots labelled (issue 17)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.core.atomic import atomic_path

__all__ = ["plot_tracking", "heater_groups", "surface_panel", "plot_surface"]

#: Panel titles of the heater groups, in the order they are drawn.
GROUP_UPPER, GROUP_LOWER, GROUP_BELTS = "upper cartridges", "lower cartridges", "belts"
#: Distinct hues of the qualitative colour map (tab10); past them a panel's lines change dash style.
N_HUES = 10
#: Dash styles taken in turn, one per N_HUES lines of a panel.
LINE_STYLES = ("-", "--", ":", "-.")
#: Colour map of the surface heatmaps (cold blue, hot red).
FIELD_CMAP = "coolwarm"
#: Resolution of the written figures, dots per inch.
FIGURE_DPI = 110


def _style(k: int) -> dict[str, Any]:
    """Colour and dash of a panel's k-th line: no two lines of a panel alike up to 40 lines."""
    import matplotlib.pyplot as plt

    return {"color": plt.get_cmap("tab10")(k % N_HUES), "linestyle": LINE_STYLES[(k // N_HUES) % len(LINE_STYLES)]}


def heater_groups(mold: Any, heater_ids: Sequence[str]) -> dict[str, list[int]]:
    """Panels of the heaters of a run, from the mold definition: cartridges above the cavity's mid-plane
    (upper platen), those below (lower platen), belts; each a list of column indices into ``heater_ids``.

    A heater the mold does not define goes in a panel ``other heaters`` (a run recorded on another
    mold). Empty groups are left out.
    """
    cav = mold.cavity.z_mm
    mid_mm = 0.5 * (cav[0] + cav[1])
    by_id = {h.id: h for h in mold.heaters}
    groups: dict[str, list[int]] = {GROUP_UPPER: [], GROUP_LOWER: [], GROUP_BELTS: [], "other heaters": []}
    for j, hid in enumerate(heater_ids):
        h = by_id.get(hid)
        if h is None:
            groups["other heaters"].append(j)
        elif h.kind == "belt":
            groups[GROUP_BELTS].append(j)
        else:
            groups[GROUP_UPPER if h.z_mm > mid_mm else GROUP_LOWER].append(j)
    return {k: v for k, v in groups.items() if v}


def plot_tracking(path: str | Path, times_s: NDArray[np.float64], temps_c: NDArray[np.float64],
                  labels: Sequence[str], power_w: NDArray[np.float64] | None = None,
                  reference_c: NDArray[np.float64] | None = None, title: str = "",
                  power_labels: Sequence[str] | None = None,
                  power_groups: dict[str, list[int]] | None = None) -> None:
    """Temperatures (C) over time (h) on top, heater powers (W) below, written to a PNG file.

    ``power_groups`` (panel title -> column indices of ``power_w``, e.g. :func:`heater_groups`) draws
    one power panel per group, each line labelled with its ``power_labels`` entry in a colour of its
    own; without it one panel holds every heater and the total. Every line has a legend entry.
    """
    from rtmd.extras import require_extra

    require_extra("matplotlib", "a figure").use("Agg")
    import matplotlib.pyplot as plt

    n_p = 0 if power_w is None else power_w.shape[1]
    if power_w is not None and power_labels is None:
        power_labels = [f"heater {j + 1}" for j in range(n_p)]
    if power_w is not None and power_groups is None:
        power_groups = {"heaters": list(range(n_p))}
    panels = [] if power_w is None else list((power_groups or {}).items())
    rows = 1 + len(panels)
    fig, axes = plt.subplots(rows, 1, figsize=(11, 4.5 + 2.4 * len(panels)), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [2.0] + [1.0] * len(panels)})
    th = np.asarray(times_s) / 3600.0
    ax = axes[0, 0]
    for j, lab in enumerate(labels):
        ax.plot(th, temps_c[:, j], lw=1.0, label=lab, **_style(j))
    if reference_c is not None:
        ax.plot(th, reference_c, "k--", lw=1.2, label="reference")
    ax.set_ylabel("temperature (C)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=1 if len(labels) < 8 else 2, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    if title:
        ax.set_title(title)
    for r, (name, cols) in enumerate(panels, start=1):
        assert power_w is not None and power_labels is not None  # panels only with powers (labels defaulted)
        axp = axes[r, 0]
        for k, j in enumerate(cols):
            # a duty is held over its control period: steps, not lines between cycles
            axp.plot(th, power_w[:, j], lw=0.9, label=power_labels[j], drawstyle="steps-post",
                     **_style(k))
        axp.plot(th, power_w[:, cols].sum(axis=1), "k", lw=1.2, label="sum",
                 drawstyle="steps-post")
        axp.set_ylabel(f"{name}\npower (W)")
        axp.grid(alpha=0.3)
        axp.legend(ncol=1 if len(cols) < 10 else 2, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1, 0].set_xlabel("time (h)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def surface_panel(ax: Any, points_mm: NDArray[np.float64], face_idx: NDArray[np.int64], shape: tuple[int, int],
                  values_c: NDArray[np.float64], face: int, face_name: str, vmin: float, vmax: float,
                  thermocouples: Sequence[tuple[str, float, float, str]]) -> Any:
    """One cavity face of a surface field on ``ax``: a heatmap of ``values_c`` (C) at the nodes of
    face index ``face`` (a regular ``shape`` grid of x by y, mm), the thermocouples of that face
    (``(id, x mm, y mm, face name)``) marked and named, the coldest and hottest node circled and
    labelled with their temperature. Returns the mesh (for a colour bar)."""
    sel = face_idx == face
    P = points_mm[sel]
    x = P[:, 0].reshape(shape)[:, 0]
    y = P[:, 1].reshape(shape)[0, :]
    V = values_c[sel].reshape(shape)
    mesh = ax.pcolormesh(x, y, V.T, shading="nearest", cmap=FIELD_CMAP, vmin=vmin, vmax=vmax)
    for tc_id, tx, ty, tface in thermocouples:
        if tface == face_name:
            ax.plot(tx, ty, "k^", ms=4)
            ax.annotate(tc_id, (tx, ty), fontsize=6, xytext=(2, 2), textcoords="offset points")
    finite = np.where(np.isfinite(V), V, np.nan)
    if np.isfinite(finite).any():
        for k, (label, pick) in enumerate((("cold", np.nanargmin), ("hot", np.nanargmax))):
            ix, iy = np.unravel_index(int(pick(finite)), V.shape)
            ax.plot(x[ix], y[iy], "o", mfc="none", mec="k", ms=8)
            ax.annotate(f"{label} {V[ix, iy]:.2f} C", (x[ix], y[iy]), fontsize=7, xytext=(4, -10 - 8 * k),
                        textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    return mesh


def plot_surface(path: str | Path, rows: Sequence[tuple[str, NDArray[np.float64], NDArray[np.int64],
                                                      tuple[int, int], NDArray[np.float64]]],
                 faces: Sequence[str], thermocouples: Sequence[tuple[str, float, float, str]],
                 title: str = "") -> Path:
    """Cavity surface heatmaps written to a PNG: one row per field (``(name, points mm, face index,
    shape per face, values C)``: a true field beside its estimate, or one estimate), one column per
    face of ``faces``, on one colour scale over every row."""
    from rtmd.extras import require_extra

    require_extra("matplotlib", "a figure").use("Agg")
    import matplotlib.pyplot as plt

    finite = np.concatenate([np.asarray(v, dtype=float)[np.isfinite(v)] for *_, v in rows])
    if finite.size == 0:
        raise ValueError("no finite surface temperature to draw")
    vmin, vmax = float(finite.min()), float(finite.max())
    fig, axes = plt.subplots(len(rows), len(faces), figsize=(5.5 * len(faces), 3.75 * len(rows) + 0.5),
                             squeeze=False)
    meshes = []
    for r, (name, pts, fidx, shape, vals) in enumerate(rows):
        for f, face_name in enumerate(faces):
            ax = axes[r, f]
            meshes.append(surface_panel(ax, pts, fidx, shape, np.asarray(vals, dtype=float), f, face_name,
                                        vmin, vmax, thermocouples))
            ax.set_title(f"{name}, {face_name} face", fontsize=9)
    fig.colorbar(meshes[-1], ax=axes, label="temperature (C)", shrink=0.8)
    if title:
        fig.suptitle(title, fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=FIGURE_DPI)
    plt.close(fig)
    return Path(path)
