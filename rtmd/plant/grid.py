"""Structured finite-volume grid of the mold (steel blocks, spacer, cavity).

Cell faces fall on every material interface (cavity edges, spacer, the sensor
layer), and the grid is mirror-symmetric through x=0 and y=0, so mirrored
duties give mirrored temperatures. All lengths here are in metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from rtmd.mold import Mold

__all__ = ["Resolution", "RESOLUTIONS", "Grid", "build_grid", "axis_edges"]

MM = 1e-3
#: Width of the cell layer centred on a cartridge plane, mm (about a cartridge bore diameter).
CARTRIDGE_BORE_MM = 10.0


@dataclass(frozen=True)
class Resolution:
    """Target cell sizes in mm along x, y and z (cells are at most this large)."""

    dx_mm: float
    dy_mm: float
    dz_mm: float

    def __post_init__(self) -> None:
        for name in ("dx_mm", "dy_mm", "dz_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Resolution.{name} must be a positive number of mm, got {v!r}")


#: Named resolutions: "test" (~8k cells, seconds per scenario) and "paper" (~76k cells,
#: the order of the paper's 76,952-node FE model).
RESOLUTIONS: dict[str, Resolution] = {
    "coarse": Resolution(50.0, 50.0, 33.0),
    "test": Resolution(30.0, 30.0, 25.0),
    "paper": Resolution(10.0, 10.0, 10.0),
}


def axis_edges(breakpoints_mm: list[float], max_step_mm: float) -> NDArray[np.float64]:
    """Cell edges (m) through all ``breakpoints_mm``; each segment split into equal cells <= max_step."""
    bp = sorted({round(b, 9) for b in breakpoints_mm})
    edges = [bp[0]]
    for a, b in pairwise(bp):
        n = max(1, math.ceil((b - a) / max_step_mm - 1e-9))
        edges.extend(a + (b - a) * (k + 1) / n for k in range(n))
    return np.asarray(edges) * MM


@dataclass(frozen=True)
class Grid:
    """A structured grid: edges per axis (m), cell centres, sizes and the cavity mask."""

    xe: NDArray[np.float64]
    ye: NDArray[np.float64]
    ze: NDArray[np.float64]
    cavity_mask: NDArray[np.bool_]  # shape (nx, ny, nz)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz) cell counts."""
        return (len(self.xe) - 1, len(self.ye) - 1, len(self.ze) - 1)

    @property
    def n_cells(self) -> int:
        """Total number of cells (unknowns)."""
        nx, ny, nz = self.shape
        return nx * ny * nz

    @property
    def xc(self) -> NDArray[np.float64]:
        """Cell centres along x, m."""
        return 0.5 * (self.xe[1:] + self.xe[:-1])

    @property
    def yc(self) -> NDArray[np.float64]:
        """Cell centres along y, m."""
        return 0.5 * (self.ye[1:] + self.ye[:-1])

    @property
    def zc(self) -> NDArray[np.float64]:
        """Cell centres along z, m."""
        return 0.5 * (self.ze[1:] + self.ze[:-1])

    @property
    def dx(self) -> NDArray[np.float64]:
        """Cell sizes along x, m."""
        return np.diff(self.xe)

    @property
    def dy(self) -> NDArray[np.float64]:
        """Cell sizes along y, m."""
        return np.diff(self.ye)

    @property
    def dz(self) -> NDArray[np.float64]:
        """Cell sizes along z, m."""
        return np.diff(self.ze)

    @property
    def volumes(self) -> NDArray[np.float64]:
        """Cell volumes (m3), shape (nx, ny, nz)."""
        return self.dx[:, None, None] * self.dy[None, :, None] * self.dz[None, None, :]

    def index(self, i: int | NDArray, j: int | NDArray, k: int | NDArray) -> NDArray[np.int64]:
        """Flat cell index (C order) of cell (i, j, k)."""
        nx, ny, nz = self.shape
        return (np.asarray(i) * ny + np.asarray(j)) * nz + np.asarray(k)


def build_grid(mold: Mold, res: Resolution) -> Grid:
    """Build the symmetric grid of ``mold`` at resolution ``res``.

    The thermocouple layer (cavity face to 2 x depth into the steel) is one cell
    thick on each side so that each tip sits on a cell-centre plane.
    """
    st, cav = mold.steel, mold.cavity
    tc_layer = 2.0 * mold.thermocouples.depth_mm
    xb = [st.x_mm[0], cav.x_mm[0], 0.0, cav.x_mm[1], st.x_mm[1]]
    yb = [st.y_mm[0], cav.y_mm[0], 0.0, cav.y_mm[1], st.y_mm[1]]
    z0, z1 = cav.z_mm
    zb = [st.z_mm[0], z0 - tc_layer, z0, z1, z1 + tc_layer, st.z_mm[1]]
    # a cell layer centred on each cartridge plane, one bore wide, so every resolution
    # places the cartridge heat at the same depth
    for h in mold.heaters:
        if h.kind == "cartridge" and h.z_mm is not None and h.x_mm is not None:
            zb += [h.z_mm - CARTRIDGE_BORE_MM / 2, h.z_mm + CARTRIDGE_BORE_MM / 2]
            xb += [h.x_mm - CARTRIDGE_BORE_MM / 2, h.x_mm + CARTRIDGE_BORE_MM / 2]
    xe = axis_edges(xb, res.dx_mm)
    ye = axis_edges(yb, res.dy_mm)
    ze = axis_edges(zb, res.dz_mm)
    xc = 0.5 * (xe[1:] + xe[:-1])
    yc = 0.5 * (ye[1:] + ye[:-1])
    zc = 0.5 * (ze[1:] + ze[:-1])
    inx = (xc > cav.x_mm[0] * MM) & (xc < cav.x_mm[1] * MM)
    iny = (yc > cav.y_mm[0] * MM) & (yc < cav.y_mm[1] * MM)
    inz = (zc > z0 * MM) & (zc < z1 * MM)
    mask = inx[:, None, None] & iny[None, :, None] & inz[None, None, :]
    return Grid(xe=xe, ye=ye, ze=ze, cavity_mask=mask)


def hat_weights(centres: NDArray[np.float64], pos: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Linear-interpolation weights of point ``pos`` between the two nearest cell centres.

    Outside the centre range the nearest centre gets weight 1.
    """
    if pos <= centres[0]:
        return np.array([0]), np.array([1.0])
    if pos >= centres[-1]:
        return np.array([len(centres) - 1]), np.array([1.0])
    j = int(np.searchsorted(centres, pos) - 1)
    t = (pos - centres[j]) / (centres[j + 1] - centres[j])
    return np.array([j, j + 1]), np.array([1.0 - t, t])


def overlap_lengths(edges: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.float64]:
    """Length (m) of [lo, hi] inside each cell of an axis."""
    return np.clip(np.minimum(edges[1:], hi) - np.maximum(edges[:-1], lo), 0.0, None)
