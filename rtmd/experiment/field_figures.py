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

import numpy as np

from rtmd.experiment.figures import _title
from rtmd.experiment.harness import RunResult
from rtmd.model.field import reference_field_map
from rtmd.model.rom import reference_rom
from rtmd.mold import Mold
from rtmd.plant.grid import RESOLUTIONS, build_grid
from rtmd.plant.surface import FACES, cavity_surface
from rtmd.plots import plot_surface

__all__ = ["plot_field"]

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
    tcs = [(tc.id, tc.x_mm, tc.y_mm, tc.face) for tc in mold.thermocouples.channels]
    return plot_surface(path, [("true", surf.points_mm, surf.face, surf.shape, true_v),
                               ("estimate", fmap.points_mm, fmap.face, fmap.shape, est_v)],
                        FACES, tcs, title=f"{_title(r)}: cavity surface at t = {s.field_t_s[k]:.0f} s")
