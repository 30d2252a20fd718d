"""The cavity surface heatmap of a closed-loop run (issue 17): the true field beside the estimate.

At one plant time (default t_f), four panels: the plant's true surface and the observer's
estimate (rows), the upper and lower cavity faces (columns), on one colour scale; the
thermocouples of each face marked and named, the coldest and hottest node of each field labelled.
Nodes: the plant's cavity surface at the run's resolution (:mod:`rtmd.plant.surface`) for the truth,
the field map's nodes (:mod:`rtmd.model.field`) for the estimate. PNG, written atomically.

Units: positions mm, temperatures C, times s.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.experiment.harness import RunResult
from rtmd.model.field import reference_field_map
from rtmd.model.rom import reference_rom
from rtmd.mold import Mold
from rtmd.plant.grid import RESOLUTIONS, build_grid
from rtmd.plant.surface import FACES, cavity_surface

__all__ = ["plot_field"]

#: Colour map of the heatmaps (cold blue, hot red).
FIELD_CMAP = "coolwarm"


def _panel(ax: Any, points: NDArray[np.float64], face_idx: NDArray[np.int64], shape: tuple[int, int],
           values: NDArray[np.float64], face: int, vmin: float, vmax: float, mold: Mold) -> Any:
    sel = face_idx == face
    P = points[sel]
    x = P[:, 0].reshape(shape)[:, 0]
    y = P[:, 1].reshape(shape)[0, :]
    V = values[sel].reshape(shape)
    im = ax.pcolormesh(x, y, V.T, shading="nearest", cmap=FIELD_CMAP, vmin=vmin, vmax=vmax)
    for t in mold.thermocouples.channels:
        if t.face == FACES[face]:
            ax.plot(t.x_mm, t.y_mm, "k^", ms=4)
            ax.annotate(t.id, (t.x_mm, t.y_mm), fontsize=6, xytext=(2, 2), textcoords="offset points")
    for k, (label, fn) in enumerate((("cold", np.argmin), ("hot", np.argmax))):
        i = int(fn(V))
        ix, iy = np.unravel_index(i, V.shape)
        ax.plot(x[ix], y[iy], "o", mfc="none", mec="k", ms=8)
        ax.annotate(f"{label} {V[ix, iy]:.2f}", (x[ix], y[iy]), fontsize=7, xytext=(4, -10 - 8 * k),
                    textcoords="offset points")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    return im


def plot_field(r: RunResult, path: str | Path, mold: Mold, t_s: float | None = None) -> Path | None:
    """Heatmaps of the true and estimated cavity surface of run ``r`` at ``t_s`` (default t_f).

    Returns the PNG path, or None when the run sampled no field estimate (no field map).
    """
    s = r.samples
    if s.field_true_c is None or s.field_est_c is None or s.field_t_s is None:
        return None
    fmap = reference_field_map(reference_rom())
    if fmap is None:
        return None
    t = r.window_s[1] if t_s is None else float(t_s)
    k = int(np.flatnonzero(s.field_t_s <= t + 1e-6)[-1])
    surf = cavity_surface(build_grid(mold, RESOLUTIONS[r.bench.resolution]), mold)
    true_v, est_v = s.field_true_c[k], s.field_est_c[k]
    both = np.concatenate([true_v, est_v[np.isfinite(est_v)]])
    vmin, vmax = float(both.min()), float(both.max())
    from rtmd.experiment.figures import _pyplot, _save, _title

    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    im = None
    for row, (name, pts, fidx, shape, vals) in enumerate((
            ("true", surf.points_mm, surf.face, surf.shape, true_v),
            ("estimate", fmap.points_mm, fmap.face, fmap.shape, est_v))):
        for face in range(len(FACES)):
            ax = axes[row, face]
            im = _panel(ax, pts, fidx, shape, vals, face, vmin, vmax, mold)
            ax.set_title(f"{name}, {FACES[face]} face", fontsize=9)
    fig.colorbar(im, ax=axes, label="temperature (C)", shrink=0.8)
    fig.suptitle(f"{_title(r)}: cavity surface at t = {s.field_t_s[k]:.0f} s", fontsize=10)
    return _save(fig, path)
