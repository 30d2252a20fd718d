"""The cavity surface of the plant: one node per grid cell of the steel layer on each cavity face.

The grid (:mod:`rtmd.plant.grid`) puts a cell face on the cavity face (z = +-1.5 mm) and makes
the steel layer behind it, the thermocouple layer, one cell thick (2 x the tip depth), so its
cell centres lie at the thermocouples' depth, 1 mm behind the face. The cavity surface field is
the temperature of that layer's cells whose (x, y) centre lies over the cavity (both mold halves,
upper face first), each weighted by its area dx dy: the plant's own resolution of the surface, what
the thermocouples T1..T14 sample at 14 points (the same depth, the same trilinear interpolation).
An "area-weighted RMS spread" is over these nodes (:func:`rtmd.core.indicators.field_spread`).

Units: positions mm (as the mold definition), areas m2, temperatures C.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from rtmd.mold import CAVITY_FACES, Mold
from rtmd.plant.grid import MM, Grid

__all__ = ["FACES", "CavitySurface", "cavity_surface"]

#: The cavity faces, in node order: the upper half's face (z = +1.5 mm) then the lower half's.
FACES: tuple[str, ...] = CAVITY_FACES


@dataclass(frozen=True)
class CavitySurface:
    """Nodes of the cavity surface field, face by face, x-major within a face.

    Attributes
    ----------
    points_mm : (n, 3) node positions x, y, z, mm (cell centres of the thermocouple layer).
    area_m2 : (n,) area each node stands for, m2 (sums to twice the cavity's 400 x 300 mm).
    face : (n,) index into :data:`FACES` of each node.
    shape : (nx, ny) nodes per face along x and y.
    cells : (n,) flat plant-grid cell index of each node.
    """

    points_mm: NDArray[np.float64]
    area_m2: NDArray[np.float64]
    face: NDArray[np.int64]
    shape: tuple[int, int]
    cells: NDArray[np.int64]

    @property
    def n_nodes(self) -> int:
        """Number of nodes (both faces)."""
        return int(self.area_m2.size)

    @property
    def weights(self) -> NDArray[np.float64]:
        """Area weights normalised to sum 1 (dimensionless)."""
        return np.asarray(self.area_m2 / self.area_m2.sum(), dtype=np.float64)

    def selection(self, n_cells: int) -> sp.csr_matrix:
        """Sparse (n_nodes x n_cells) 0/1 matrix taking plant cell temperatures to the field, C."""
        n = self.n_nodes
        return sp.csr_matrix((np.ones(n), (np.arange(n), self.cells)), shape=(n, n_cells))

    def face_grid(self, values: NDArray[np.float64], face: int) -> NDArray[np.float64]:
        """Values of one face's nodes as an (nx, ny) array (x along the first axis)."""
        v = np.asarray(values, dtype=float)
        if v.shape != (self.n_nodes,):
            raise ValueError(f"field must have {self.n_nodes} node values, got shape {v.shape}")
        return np.asarray(v[self.face == face].reshape(self.shape), dtype=np.float64)


def cavity_surface(grid: Grid, mold: Mold) -> CavitySurface:
    """The :class:`CavitySurface` of ``grid`` (the plant's grid of ``mold``).

    Raises ValueError if the grid has no cell layer right behind a cavity face or no cell over
    the cavity (a grid not built by :func:`rtmd.plant.grid.build_grid` for this mold).
    """
    cav = mold.cavity
    xc, yc, zc = grid.xc / MM, grid.yc / MM, grid.zc / MM
    ze = grid.ze / MM
    ix = np.flatnonzero((xc > cav.x_mm[0]) & (xc < cav.x_mm[1]))
    iy = np.flatnonzero((yc > cav.y_mm[0]) & (yc < cav.y_mm[1]))
    if ix.size == 0 or iy.size == 0:
        raise ValueError("cavity surface: no grid cell centre lies over the cavity")
    layers = []
    for name, z_face, side in (("upper", cav.z_mm[1], 1), ("lower", cav.z_mm[0], -1)):
        k_edge = np.flatnonzero(np.isclose(ze, z_face, atol=1e-6))
        if k_edge.size != 1:
            raise ValueError(f"cavity surface: no cell face on the {name} cavity face z = {z_face} mm")
        layers.append(int(k_edge[0]) if side > 0 else int(k_edge[0]) - 1)
    I, J = np.meshgrid(ix, iy, indexing="ij")
    a = (grid.dx[I] * grid.dy[J]).ravel()
    pts, area, face, cells = [], [], [], []
    for f, k in enumerate(layers):
        pts.append(np.column_stack([xc[I].ravel(), yc[J].ravel(), np.full(I.size, zc[k])]))
        area.append(a)
        face.append(np.full(I.size, f, dtype=np.int64))
        cells.append(grid.index(I.ravel(), J.ravel(), np.full(I.size, k)))
    return CavitySurface(points_mm=np.vstack(pts), area_m2=np.concatenate(area), face=np.concatenate(face),
                         shape=(int(ix.size), int(iy.size)), cells=np.concatenate(cells).astype(np.int64))
