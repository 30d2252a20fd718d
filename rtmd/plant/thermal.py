"""High-fidelity thermal plant of the mold: 3D finite-volume conduction on sparse matrices.

This is the project's stand-in for the paper's Abaqus FE model (section
"Continuous model"): two steel blocks, the spacer and the cavity on a
structured grid (:mod:`rtmd.plant.grid`); cartridges as volumetric sources
along their bores, belts as surface fluxes under the lateral insulation;
insulation in series with the variable convection laws (Eqs. conv_ec1,
conv_ec2) or the constant h = 15 W/(m2 K) of the nominal model; the cavity
content (air gap, dry preform, impregnated panel), resin injection and the
Kamal-Sourour exotherm; thermocouple readings with lag, noise and steps.

Time stepping is TR-BDF2 (second order, L-stable: stable for any step and
damping stiff modes; backward Euler as an option). The convection
coefficient depends on temperature; it is split into a fixed linear part
U0 (in the factorized matrix) and a lagged correction (U(T^n) - U0)(T^n - Tamb)
on the right-hand side, so the matrix is factorized once per step size and
cavity state, never per step (both TR-BDF2 stages share one matrix). The
factorization is CHOLMOD's supernodal Cholesky (:mod:`rtmd.plant.factorization`).
Energy is accounted exactly for either scheme:
electrical + exotherm + injected enthalpy = stored + lost.

Units: temperatures C, powers W, energies J, times s, lengths m (grid) and
mm (points given by the caller, as in the mold definition).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from rtmd.core.convection import FACE_GROUPS, convection_h
from rtmd.mold import Mold, reference_mold
from rtmd.plant.cure import advance_cure, heat_per_volume_j_m3
from rtmd.plant.factorization import LINEAR_SOLVERS, GridMirror, LinearSolver, factorize_spd
from rtmd.plant.grid import MM, RESOLUTIONS, Grid, Resolution, build_grid, hat_weights, overlap_lengths
from rtmd.plant.sensors import ThermocoupleModel

__all__ = ["PlantSettings", "EnergyLedger", "ThermalPlant", "HeaterFault", "CavityState"]

CavityState = Literal["empty", "dry_preform", "panel"]
HeaterFault = Literal["open", "stuck_on"]
#: Content codes stored per cavity cell.
EMPTY, DRY, PANEL = 0, 1, 2
_CONTENT_CODE = {"empty": EMPTY, "dry_preform": DRY, "panel": PANEL}
#: Volumetric heat capacity of the air in an empty cavity, J/(m3 K).
AIR_VOLUMETRIC_HEAT_J_M3K = 1.2 * 1005.0
#: dT (K) at which the fixed linear part U0 of the variable convection is evaluated.
CONVECTION_LINEARISATION_DT_K = 90.0
#: Cell temperature at which the "linearised" convection freezes the mold's laws, C (the middle of
#: the 120 C and 185 C holds of the scenarios).
LINEARISED_AT_C = 150.0
#: Fixed-point passes of the linearised h and the surface fraction it sets (the 4th moves h by
#: less than 1e-7 W/(m2 K) on the reference mold).
LINEARISED_PASSES = 4
#: Default largest internal time step, s (TR-BDF2: 0.05 C from a 10 s step over 100 random Ts; docs/benchmarks.md).
DEFAULT_MAX_SUBSTEP_S = 50.0
#: TR-BDF2 with gamma = 2 - sqrt(2): diagonal d = gamma / 2 and weight w = sqrt(2) / 4 of its ESDIRK form.
TR_BDF2_D = 1.0 - math.sqrt(2.0) / 2.0
TR_BDF2_W = math.sqrt(2.0) / 4.0
Integrator = Literal["tr-bdf2", "backward-euler"]
#: The integrators :class:`PlantSettings` accepts.
INTEGRATORS: tuple[str, ...] = ("tr-bdf2", "backward-euler")
#: Grid axes (x, y) whose mid-plane is a mirror plane of the mold (rtmd.plant.grid).
MIRROR_AXES = (0, 1)
#: How many factorizations (per step size and cavity state) are kept.
FACTOR_CACHE_SIZE = 4
#: The steady state's convection fixed point stops when no cell moves more than this, C.
STEADY_TOL_C = 1e-9
#: Most fixed-point iterations of the steady state's variable convection (it needs about 10).
STEADY_MAX_ITER = 100


@dataclass(frozen=True)
class PlantSettings:
    """How to build a plant of a mold; every field overridable (robustness, faults).

    Parameters
    ----------
    resolution : "coarse", "test", "paper" or a :class:`Resolution`.
    convection : "variable" (the laws of the mold), "nominal" (constant h of the ROM) or
        "linearised" (the mold's laws frozen, face by face, at the surface temperatures of a mold
        whose cells are at ``linearised_at_c``: a linear plant with the laws' losses there).
    convection_scale : factor on the convection coefficient h of every outer face (any
        law; 1.2 = +20 %), for a shop whose air moves more or less than the laws' fit.
    linearised_at_c : cell temperature at which "linearised" freezes the laws, C (default
        :data:`LINEARISED_AT_C`, the middle of the 120 and 185 C holds).
    ambient_c : ambient temperature, C (None: the mold's).
    steel_conductivity_w_mk : overrides the steel conductivity, W/(m K).
    heater_power_scale : factor on every rated power (scalar or one per heater).
    failed_heaters : heater ids that are open circuit (no power) from the start.
    cavity : initial cavity content.
    initial_temperature_c : uniform initial temperature, C (None: ambient).
    sensor_offsets_c : calibration offset per thermocouple channel, C.
    seed : seed of the sensor noise.
    max_substep_s : largest internal time step, s.
    integrator : "tr-bdf2" (second order, L-stable, the default) or
        "backward-euler" (first order, L-stable); both exactly energy-conserving.
    linear_solver : factorization of the step matrix, "cholmod" (supernodal
        Cholesky, fast) or "superlu" (the reference); see :mod:`rtmd.plant.factorization`.
    """

    resolution: str | Resolution = "test"
    convection: Literal["variable", "nominal", "linearised"] = "variable"
    convection_scale: float = 1.0
    linearised_at_c: float = LINEARISED_AT_C
    ambient_c: float | None = None
    steel_conductivity_w_mk: float | None = None
    heater_power_scale: float | tuple[float, ...] = 1.0
    failed_heaters: tuple[str, ...] = ()
    cavity: CavityState = "empty"
    initial_temperature_c: float | None = None
    sensor_offsets_c: tuple[float, ...] | None = None
    seed: int = 0
    max_substep_s: float = DEFAULT_MAX_SUBSTEP_S
    integrator: Integrator = "tr-bdf2"
    linear_solver: LinearSolver = "cholmod"

    def resolved(self) -> Resolution:
        """The resolution as a :class:`Resolution`."""
        if isinstance(self.resolution, Resolution):
            return self.resolution
        try:
            return RESOLUTIONS[self.resolution]
        except KeyError:
            raise ValueError(
                f"PlantSettings.resolution: unknown {self.resolution!r}, expected one of {sorted(RESOLUTIONS)}"
            ) from None


@dataclass
class EnergyLedger:
    """Energy flows since the start, J: electrical in, exotherm, injected enthalpy, lost to ambient."""

    electrical_j: float = 0.0
    exotherm_j: float = 0.0
    injected_j: float = 0.0
    lost_j: float = 0.0


@dataclass
class _Injection:
    start_s: float
    fill_time_s: float
    temperature_c: float


@dataclass
class _Boundary:
    cells: NDArray[np.int64]
    area: NDArray[np.float64]
    r_fixed: NDArray[np.float64]  # half-cell steel + insulation, m2 K / W
    group: NDArray[np.int64]      # index into FACE_GROUPS


@dataclass
class _Factor:
    key: tuple
    solve: object


class ThermalPlant:
    """The mold's 3D thermal plant. Build once, then :meth:`step` with 20 duties.

    Parameters
    ----------
    mold : the mold definition (default: the reference mold).
    settings : :class:`PlantSettings`.
    """

    def __init__(self, mold: Mold | None = None, settings: PlantSettings | None = None) -> None:
        self.mold = mold or reference_mold()
        self.settings = settings or PlantSettings()
        s = self.settings
        if not (math.isfinite(s.max_substep_s) and s.max_substep_s > 0):
            raise ValueError(f"PlantSettings.max_substep_s must be > 0, got {s.max_substep_s}")
        if s.convection not in ("variable", "nominal", "linearised"):
            raise ValueError(f"PlantSettings.convection must be 'variable', 'nominal' or 'linearised', "
                             f"got {s.convection!r}")
        if not (isinstance(s.linearised_at_c, (int, float)) and math.isfinite(s.linearised_at_c)):
            raise ValueError(f"PlantSettings.linearised_at_c must be a finite temperature, got {s.linearised_at_c!r}")
        if not (math.isfinite(s.convection_scale) and s.convection_scale > 0):
            raise ValueError(f"PlantSettings.convection_scale must be > 0, got {s.convection_scale}")
        if s.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(
                f"PlantSettings.linear_solver must be one of {list(LINEAR_SOLVERS)}, got {s.linear_solver!r}"
            )
        if s.integrator not in INTEGRATORS:
            raise ValueError(f"PlantSettings.integrator must be one of {list(INTEGRATORS)}, got {s.integrator!r}")
        if s.cavity not in _CONTENT_CODE:
            raise ValueError(f"PlantSettings.cavity must be one of {sorted(_CONTENT_CODE)}, got {s.cavity!r}")
        self.grid: Grid = build_grid(self.mold, s.resolved())
        self.n_heaters = len(self.mold.heaters)
        self.n_sensors = len(self.mold.thermocouples.channels)
        self.ambient_c = float(self.mold.ambient_c if s.ambient_c is None else s.ambient_c)
        self.k_steel = float(s.steel_conductivity_w_mk or self.mold.steel.conductivity_w_mk)
        if not self.k_steel > 0:
            raise ValueError("PlantSettings.steel_conductivity_w_mk must be > 0")

        self.rated_w = np.asarray(self.mold.rated_power_w, dtype=float)
        scale = np.broadcast_to(np.asarray(s.heater_power_scale, dtype=float), (self.n_heaters,)).copy()
        if np.any(~np.isfinite(scale)) or np.any(scale < 0):
            raise ValueError("PlantSettings.heater_power_scale must be finite and >= 0")
        self.power_scale = scale
        self.heater_faults: dict[int, HeaterFault] = {}
        ids = self.mold.heater_ids
        for hid in s.failed_heaters:
            if hid not in ids:
                raise ValueError(f"PlantSettings.failed_heaters: unknown heater {hid!r}")
            self.heater_faults[ids.index(hid)] = "open"

        g = self.grid
        nx, ny, nz = g.shape
        self._vol = g.volumes.ravel()
        self._cav_cells = np.flatnonzero(g.cavity_mask.ravel())
        self.content = np.full(self._cav_cells.size, _CONTENT_CODE[s.cavity], dtype=np.int8)
        self.alpha = np.zeros(self._cav_cells.size)
        self._cav_x = np.broadcast_to(g.xc[:, None, None], g.shape).ravel()[self._cav_cells]
        self._boundary = self._build_boundary()
        self._group_faces = [np.flatnonzero(self._boundary.group == gi) for gi in range(len(FACE_GROUPS))]
        self._h0 = self._h_linear()
        self._surface_factor = self._surface_fraction()
        self._heater_matrix = self._build_heater_matrix()
        self.sensor_points_mm = self._sensor_points_mm()
        self._sensor_interp = self.interpolation_matrix(self.sensor_points_mm)
        self._q_per_alpha = heat_per_volume_j_m3(self.mold.resin)

        T0 = self.ambient_c if s.initial_temperature_c is None else float(s.initial_temperature_c)
        self.T = np.full(g.n_cells, T0)
        self.time_s = 0.0
        self.ledger = EnergyLedger()
        self._injection: _Injection | None = None
        self._factors: list[_Factor] = []
        self._rebuild_properties()
        tcs = self.mold.thermocouples
        offsets = None if s.sensor_offsets_c is None else np.asarray(s.sensor_offsets_c, dtype=float)
        self.sensors = ThermocoupleModel(
            self.n_sensors, lag_s=tcs.lag_s, noise_sigma_c=tcs.noise_sigma_c,
            resolution_c=tcs.resolution_c, offsets_c=offsets, seed=s.seed,
        )
        self.sensors.reset(self.true_sensor_temperatures())
        self.last_power_w = np.zeros(self.n_heaters)

    # ------------------------------------------------------------------ build
    def _build_boundary(self) -> _Boundary:
        g, mold = self.grid, self.mold
        nx, ny, nz = g.shape
        dx, dy, dz = g.dx, g.dy, g.dz
        r_tb = mold.insulation["top_bottom"].resistance_m2k_w
        r_lat = mold.insulation["lateral"].resistance_m2k_w
        cells, area, rf, grp = [], [], [], []
        I, J, K = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")

        def add(sel_i, sel_j, sel_k, a, half, r_ins, group):
            c = g.index(sel_i, sel_j, sel_k).ravel()
            cells.append(c)
            area.append(np.asarray(a).ravel())
            rf.append(np.asarray(half).ravel() / self.k_steel + r_ins)
            grp.append(np.full(c.size, FACE_GROUPS.index(group)))

        # top (z max) and bottom (z min)
        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        a_xy = dx[:, None] * dy[None, :]
        add(ii, jj, np.full_like(ii, nz - 1), a_xy, np.full_like(a_xy, dz[-1] / 2), r_tb, "upper")
        add(ii, jj, np.zeros_like(ii), a_xy, np.full_like(a_xy, dz[0] / 2), r_tb, "lower")
        # x faces
        jj, kk = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
        a_yz = dy[:, None] * dz[None, :]
        add(np.zeros_like(jj), jj, kk, a_yz, np.full_like(a_yz, dx[0] / 2), r_lat, "lateral")
        add(np.full_like(jj, nx - 1), jj, kk, a_yz, np.full_like(a_yz, dx[-1] / 2), r_lat, "lateral")
        # y faces
        ii, kk = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
        a_xz = dx[:, None] * dz[None, :]
        add(ii, np.zeros_like(ii), kk, a_xz, np.full_like(a_xz, dy[0] / 2), r_lat, "lateral")
        add(ii, np.full_like(ii, ny - 1), kk, a_xz, np.full_like(a_xz, dy[-1] / 2), r_lat, "lateral")
        del I, J, K
        return _Boundary(np.concatenate(cells), np.concatenate(area), np.concatenate(rf), np.concatenate(grp))

    def _build_heater_matrix(self) -> sp.csc_matrix:
        """Sparse (n_cells x n_heaters) matrix of power fractions: each column sums to 1."""
        g = self.grid
        nx, ny, nz = g.shape
        rows, cols, vals = [], [], []
        I: NDArray[Any]
        J: NDArray[Any]
        K: NDArray[Any]
        for h_idx, h in enumerate(self.mold.heaters):
            if h.kind == "cartridge":
                assert h.x_mm is not None and h.y_mm is not None and h.z_mm is not None  # the mold requires them
                ix, wx = hat_weights(g.xc, h.x_mm * MM)
                iz, wz = hat_weights(g.zc, h.z_mm * MM)
                ly = overlap_lengths(g.ye, h.y_mm[0] * MM, h.y_mm[1] * MM)
                jy = np.flatnonzero(ly)
                wy = ly[jy] / ly.sum()
                W = wx[:, None, None] * wy[None, :, None] * wz[None, None, :]
                I, J, K = np.meshgrid(ix, jy, iz, indexing="ij")
            else:
                face = h.face
                if face in ("x-", "x+"):
                    i0 = 0 if face == "x-" else nx - 1
                    a = g.dy[:, None] * g.dz[None, :]
                    J, K = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
                    I = np.full_like(J, i0)
                else:
                    j0 = 0 if face == "y-" else ny - 1
                    a = g.dx[:, None] * g.dz[None, :]
                    I, K = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
                    J = np.full_like(I, j0)
                W = a / a.sum()
            idx = g.index(I, J, K).ravel()
            rows.append(idx)
            cols.append(np.full(idx.size, h_idx))
            vals.append(W.ravel())
        M = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(g.n_cells, self.n_heaters),
        )
        return M

    def _sensor_points_mm(self) -> NDArray[np.float64]:
        cav, d = self.mold.cavity, self.mold.thermocouples.depth_mm
        pts = []
        for t in self.mold.thermocouples.channels:
            z = cav.z_mm[1] + d if t.face == "upper" else cav.z_mm[0] - d
            pts.append((t.x_mm, t.y_mm, z))
        return np.asarray(pts, dtype=float)

    def interpolation_matrix(self, points_mm: ArrayLike) -> sp.csr_matrix:
        """Sparse matrix mapping cell temperatures to trilinear values at ``points_mm`` (N x 3, mm)."""
        P = np.atleast_2d(np.asarray(points_mm, dtype=float))
        if P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError("points must be an (N, 3) array of finite x, y, z in mm")
        g = self.grid
        st = self.mold.steel
        lo = np.array([st.x_mm[0], st.y_mm[0], st.z_mm[0]])
        hi = np.array([st.x_mm[1], st.y_mm[1], st.z_mm[1]])
        bad = np.flatnonzero(np.any((P < lo - 1e-9) | (P > hi + 1e-9), axis=1))
        if bad.size:
            raise ValueError(f"point(s) {bad.tolist()} lie outside the steel block")
        rows, cols, vals = [], [], []
        for n, (x, y, z) in enumerate(P * MM):
            ix, wx = hat_weights(g.xc, x)
            iy, wy = hat_weights(g.yc, y)
            iz, wz = hat_weights(g.zc, z)
            W = wx[:, None, None] * wy[None, :, None] * wz[None, None, :]
            I, J, K = np.meshgrid(ix, iy, iz, indexing="ij")
            idx = g.index(I, J, K).ravel()
            rows.append(np.full(idx.size, n))
            cols.append(idx)
            vals.append(W.ravel())
        return sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(P.shape[0], g.n_cells),
        )

    def _rebuild_properties(self) -> None:
        """Conductivity and capacity fields from the steel and the cavity content; clears factors."""
        g, mold = self.grid, self.mold
        cc = mold.cavity_content
        n = g.n_cells
        k = np.full(n, self.k_steel)
        rc = np.full(n, mold.steel.density_kg_m3 * mold.steel.specific_heat_j_kgk)
        gap_h = cc.empty.gap_conductance_w_m2k
        cav_height = (mold.cavity.z_mm[1] - mold.cavity.z_mm[0]) * MM
        k_c = np.where(
            self.content == EMPTY, gap_h * cav_height,
            np.where(self.content == DRY, cc.dry_preform.conductivity_w_mk, cc.panel.conductivity_w_mk),
        )
        rc_c = np.where(
            self.content == EMPTY, AIR_VOLUMETRIC_HEAT_J_M3K,
            np.where(self.content == DRY,
                     cc.dry_preform.density_kg_m3 * cc.dry_preform.specific_heat_j_kgk,
                     cc.panel.density_kg_m3 * cc.panel.specific_heat_j_kgk),
        )
        k[self._cav_cells] = k_c
        rc[self._cav_cells] = rc_c
        self._k = k
        self.capacity_j_k = rc * self._vol
        self._laplacian = self._build_laplacian(k)
        b = self._boundary
        self._u0 = b.area / (b.r_fixed + 1.0 / self._h0)  # W/K per boundary face
        self._u0_cells = np.bincount(b.cells, weights=self._u0, minlength=n)
        self._conductance = (self._laplacian + sp.diags(self._u0_cells)).tocsr()  # A of C dT/dt = -A T + s, W/K
        self._factors.clear()

    def _build_laplacian(self, k: NDArray[np.float64]) -> sp.csr_matrix:
        g = self.grid
        nx, ny, nz = g.shape
        kk = k.reshape(nx, ny, nz)
        dx, dy, dz = g.dx, g.dy, g.dz
        rows, cols, gs = [], [], []
        # x neighbours
        R = dx[:-1, None, None] / (2 * kk[:-1]) + dx[1:, None, None] / (2 * kk[1:])
        G = (dy[None, :, None] * dz[None, None, :]) / R
        a = np.arange(nx * ny * nz).reshape(nx, ny, nz)
        rows.append(a[:-1].ravel())
        cols.append(a[1:].ravel())
        gs.append(G.ravel())
        R = dy[None, :-1, None] / (2 * kk[:, :-1]) + dy[None, 1:, None] / (2 * kk[:, 1:])
        G = (dx[:, None, None] * dz[None, None, :]) / R
        rows.append(a[:, :-1].ravel())
        cols.append(a[:, 1:].ravel())
        gs.append(G.ravel())
        R = dz[None, None, :-1] / (2 * kk[:, :, :-1]) + dz[None, None, 1:] / (2 * kk[:, :, 1:])
        G = (dx[:, None, None] * dy[None, :, None]) / R
        rows.append(a[:, :, :-1].ravel())
        cols.append(a[:, :, 1:].ravel())
        gs.append(G.ravel())
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        w = np.concatenate(gs)
        n = nx * ny * nz
        off = sp.coo_matrix((w, (r, c)), shape=(n, n))
        off = off + off.T
        diag = np.asarray(off.sum(axis=1)).ravel()
        return (sp.diags(diag) - off).tocsr()

    def _h_linear(self) -> NDArray[np.float64]:
        """h (W/(m2 K)) per boundary face used in the factorized matrix."""
        b, conv = self._boundary, self.mold.convection
        scale = self.settings.convection_scale
        if self.settings.convection == "nominal":
            return np.full(b.cells.size, conv.nominal_h_w_m2k * scale)
        h = np.empty(b.cells.size)
        for gi, group in enumerate(FACE_GROUPS):
            sel = b.group == gi
            h[sel] = convection_h(getattr(conv, group), CONVECTION_LINEARISATION_DT_K, conv.dT_range_k)
        if self.settings.convection == "linearised":
            # each face's law at its own surface temperature for cells at linearised_at_c (the
            # surface temperature follows from h through the insulation: a short fixed point)
            for _ in range(LINEARISED_PASSES):
                dT = (self.settings.linearised_at_c - self.ambient_c) * self._surface_fraction(h * scale)
                for gi, group in enumerate(FACE_GROUPS):
                    sel = b.group == gi
                    h[sel] = convection_h(getattr(conv, group), dT[sel], conv.dT_range_k)
        return h * scale

    def boundary_h(self, T: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Convection coefficient per boundary face (W/(m2 K)) at cell temperatures ``T``.

        dT is the steel surface temperature minus ambient, the surface temperature
        estimated from the cell centre through the half-cell steel resistance.
        """
        b, conv = self._boundary, self.mold.convection
        scale = self.settings.convection_scale
        if self.settings.convection == "nominal":
            return np.full(b.cells.size, conv.nominal_h_w_m2k * scale)
        if self.settings.convection == "linearised":
            return self._h0.copy()
        T = self.T if T is None else T
        dT_surf = (T[b.cells] - self.ambient_c) * self._surface_factor
        h = np.empty(b.cells.size)
        for group, sel in zip(FACE_GROUPS, self._group_faces, strict=True):
            h[sel] = convection_h(getattr(conv, group), dT_surf[sel], conv.dT_range_k)
        return h * scale

    def _surface_fraction(self, h: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Per face: (surface - ambient) / (cell centre - ambient) along the series path at ``h`` (default h0)."""
        b, ins = self._boundary, self.mold.insulation
        r_half = b.r_fixed - np.where(
            b.group == FACE_GROUPS.index("lateral"),
            ins["lateral"].resistance_m2k_w, ins["top_bottom"].resistance_m2k_w,
        )
        u = 1.0 / (b.r_fixed + 1.0 / (self._h0 if h is None else h))
        return np.asarray(1.0 - u * r_half, dtype=np.float64)

    def _factor(self, dt: float):
        key = (round(dt, 9), self.content.tobytes())
        for f in self._factors:
            if f.key == key:
                return f.solve
        M = sp.diags(self.capacity_j_k / dt) + self._conductance
        # the grid's mirror planes x = 0 and y = 0 split M into quarter systems while the
        # content is symmetric (factorize_spd checks; the resin front mid-fill breaks x)
        solve = factorize_spd(M, self.settings.linear_solver, mirror=GridMirror(self.grid.shape, MIRROR_AXES))
        self._factors.insert(0, _Factor(key, solve))
        del self._factors[FACTOR_CACHE_SIZE:]
        return solve

    # --------------------------------------------------------------- operation
    def validate_duties(self, duties: ArrayLike) -> NDArray[np.float64]:
        """Check a duty vector (length n_heaters, each in 0..1, finite); return it as floats."""
        u = np.asarray(duties, dtype=float)
        if u.shape != (self.n_heaters,):
            raise ValueError(f"duties must have length {self.n_heaters}, got shape {u.shape}")
        bad = np.flatnonzero(~np.isfinite(u))
        if bad.size:
            raise ValueError(f"duties not finite for heater(s) {[self.mold.heater_ids[i] for i in bad]}")
        bad = np.flatnonzero((u < 0) | (u > 1))
        if bad.size:
            raise ValueError(
                f"duties outside 0..1 for heater(s) "
                f"{ {self.mold.heater_ids[i]: float(u[i]) for i in bad} }"
            )
        return u

    def heater_power_w(self, duties: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mean electrical power per heater (W) for the given duties, with faults applied."""
        u = duties.copy()
        for i, f in self.heater_faults.items():
            u[i] = 0.0 if f == "open" else 1.0
        return u * self.rated_w * self.power_scale

    def set_heater_fault(self, heater: str | int, fault: HeaterFault | None) -> None:
        """Make a heater open circuit, stuck on (full power whatever its duty), or healthy (None)."""
        i = self.mold.heater_ids.index(heater) if isinstance(heater, str) else int(heater)
        if fault is None:
            self.heater_faults.pop(i, None)
        elif fault in ("open", "stuck_on"):
            self.heater_faults[i] = fault
        else:
            raise ValueError(f"unknown heater fault {fault!r}")

    def set_ambient(self, ambient_c: float) -> None:
        """Change the ambient temperature (C) from now on."""
        if not math.isfinite(ambient_c):
            raise ValueError("ambient temperature must be finite")
        self.ambient_c = float(ambient_c)

    def schedule_injection(self, start_s: float, *, fill_time_s: float | None = None,
                           temperature_c: float | None = None) -> None:
        """Inject resin from ``start_s``: a front crosses the cavity along x in ``fill_time_s``.

        Each dry-preform cell becomes impregnated panel when the front passes its
        centre; the resin arrives at ``temperature_c`` and mixes with the cell.
        """
        r = self.mold.resin
        inj = _Injection(float(start_s), float(fill_time_s or r.fill_time_s),
                         float(r.injection_temperature_c if temperature_c is None else temperature_c))
        if not (math.isfinite(inj.start_s) and inj.fill_time_s > 0 and math.isfinite(inj.temperature_c)):
            raise ValueError("injection start, fill time and temperature must be finite, fill time > 0")
        self._injection = inj

    def _apply_injection(self) -> None:
        inj = self._injection
        if inj is None or self.time_s < inj.start_s:
            return
        cav = self.mold.cavity
        frac = min(1.0, (self.time_s - inj.start_s) / inj.fill_time_s)
        front = (cav.x_mm[0] + frac * (cav.x_mm[1] - cav.x_mm[0])) * MM
        newly = (self.content == DRY) & (self._cav_x <= front + 1e-12)
        if not newly.any():
            return
        cc = self.mold.cavity_content
        rc_dry = cc.dry_preform.density_kg_m3 * cc.dry_preform.specific_heat_j_kgk
        rc_pan = cc.panel.density_kg_m3 * cc.panel.specific_heat_j_kgk
        cells = self._cav_cells[newly]
        vol = self._vol[cells]
        c_resin = (rc_pan - rc_dry) * vol
        self.ledger.injected_j += float(np.sum(c_resin * inj.temperature_c))
        self.T[cells] = (rc_dry * vol * self.T[cells] + c_resin * inj.temperature_c) / (rc_pan * vol)
        self.content[newly] = PANEL
        self.alpha[newly] = 0.0
        self._rebuild_properties()

    def step(self, duties: ArrayLike, dt_s: float) -> None:
        """Advance the plant by ``dt_s`` seconds holding ``duties`` (0..1 per heater).

        Raises ValueError (state unchanged) for a bad duty vector or a non-positive step.
        """
        u = self.validate_duties(duties)
        if not (isinstance(dt_s, (int, float, np.floating)) and math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"time step must be a positive number of seconds, got {dt_s!r}")
        n_sub = max(1, math.ceil(dt_s / self.settings.max_substep_s - 1e-9))
        h = float(dt_s) / n_sub
        power = self.heater_power_w(u)
        self.last_power_w = power
        q_heat = self._heater_matrix @ power
        for _ in range(n_sub):
            self._substep(q_heat, float(power.sum()), h)

    def _substep(self, q_heat: NDArray[np.float64], p_total: float, h: float) -> None:
        self._apply_injection()
        b = self._boundary
        Tn = self.T
        # lagged convection correction (zero in nominal mode)
        if self.settings.convection == "variable":
            u_now = b.area / (b.r_fixed + 1.0 / self.boundary_h(Tn))
            corr_faces = (u_now - self._u0) * (Tn[b.cells] - self.ambient_c)
            corr: NDArray[np.float64] | float = np.bincount(b.cells, weights=corr_faces,
                                                            minlength=Tn.size).astype(np.float64, copy=False)
        else:
            corr_faces = np.zeros(b.cells.size)
            corr = 0.0
        # exotherm (explicit in T^n over the step)
        q_exo = np.zeros_like(Tn)
        panel = self.content == PANEL
        e_exo = 0.0
        if panel.any():
            cells = self._cav_cells[panel]
            a_new = advance_cure(self.mold.resin, self.alpha[panel], Tn[cells], h)
            dE = (a_new - self.alpha[panel]) * self._q_per_alpha * self._vol[cells]
            self.alpha[panel] = a_new
            q_exo[cells] = dE / h
            e_exo = float(dE.sum())
        source = q_heat + q_exo + self._u0_cells * self.ambient_c - corr  # W, constant over the step
        if self.settings.integrator == "backward-euler":
            T_new = self._factor(h)(self.capacity_j_k / h * Tn + source)
            loss = self._loss_w(T_new, corr_faces)
        else:
            T_new, loss = self._tr_bdf2(Tn, source, corr_faces, h)
        self.T = T_new
        self.time_s += h
        L = self.ledger
        L.electrical_j += p_total * h
        L.exotherm_j += e_exo
        L.lost_j += loss * h
        self.sensors.advance(self.true_sensor_temperatures(), h)

    def _loss_w(self, T: NDArray[np.float64], corr_faces: NDArray[np.float64]) -> float:
        """Heat lost to ambient (W) at cell temperatures ``T`` with the lagged correction."""
        b = self._boundary
        return float(np.sum(self._u0 * (T[b.cells] - self.ambient_c)) + np.sum(corr_faces))

    def _tr_bdf2(self, Tn: NDArray[np.float64], source: NDArray[np.float64],
                 corr_faces: NDArray[np.float64], h: float) -> tuple[NDArray[np.float64], float]:
        """One TR-BDF2 step of C dT/dt = g(T) = -A T + source; returns T^{n+1} (C) and the mean loss (W).

        Written as the ESDIRK of Hosea and Shampine (gamma = 2 - sqrt 2): stage
        values T^n, Z (at t + gamma h, trapezoidal) and T^{n+1} (BDF2), weights
        b = (w, w, d). Both implicit stages solve with C/(d h) + A, the matrix
        of a backward-Euler step of d h, so one factorization serves both.
        The update is C (T^{n+1} - T^n) = h (w g1 + w g2 + d g3) exactly, hence
        the loss over the step is the same weighted sum of the stage losses.
        """
        d, w = TR_BDF2_D, TR_BDF2_W
        solve = self._factor(d * h)
        c_dh = self.capacity_j_k / (d * h)
        g1 = source - self._conductance @ Tn
        Z = solve(c_dh * Tn + g1 + source)
        g2 = c_dh * (Z - Tn) - g1
        T_new = solve(c_dh * Tn + (w / d) * (g1 + g2) + source)
        loss = (w * self._loss_w(Tn, corr_faces) + w * self._loss_w(Z, corr_faces)
                + d * self._loss_w(T_new, corr_faces))
        return T_new, loss

    # ------------------------------------------------------------------ views
    def stored_energy_j(self) -> float:
        """Heat content sum(C_i T_i) relative to 0 C, J."""
        return float(self.capacity_j_k @ self.T)

    def true_sensor_temperatures(self) -> NDArray[np.float64]:
        """Noiseless temperatures at the 14 thermocouple tips, C."""
        return self._sensor_interp @ self.T

    def readings(self) -> NDArray[np.float64]:
        """One sample of the 14 thermocouple readings (lag, offset, noise, 0.1 C steps), C."""
        return self.sensors.read()

    def temperature_at(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """Noiseless temperatures at arbitrary points (N x 3, mm), C."""
        return self.interpolation_matrix(points_mm) @ self.T

    def degree_of_cure(self) -> float:
        """Volume-averaged degree of cure of the impregnated panel (0 before injection)."""
        panel = self.content == PANEL
        if not panel.any():
            return 0.0
        v = self._vol[self._cav_cells[panel]]
        return float(np.sum(self.alpha[panel] * v) / np.sum(v))

    def cavity_fill_fraction(self) -> float:
        """Fraction of the cavity cells impregnated with resin."""
        return float(np.mean(self.content == PANEL))

    def heat_loss_w(self, T: NDArray[np.float64] | None = None) -> float:
        """Instantaneous loss to ambient at the current state (or at cell temperatures ``T``, C), W."""
        b = self._boundary
        T = self.T if T is None else T
        u = b.area / (b.r_fixed + 1.0 / self.boundary_h(T))
        return float(np.sum(u * (T[b.cells] - self.ambient_c)))

    def steady_state(self, duties: ArrayLike, *, convection_at: NDArray[np.float64] | None = None,
                     ramp_c_per_s: float = 0.0, tol_c: float = STEADY_TOL_C,
                     max_iter: int = STEADY_MAX_ITER) -> NDArray[np.float64]:
        """Cell temperatures (C) at which C dT/dt = 0 under constant ``duties`` (0..1 per heater).

        The steady form of the step equation: K T + sum_faces U(T) (T_face - T_amb) = Q(duties),
        with K the conduction Laplacian, U = area / (r_fixed + 1 / h(T)) the boundary conductance
        (W/K) of each outer face and Q the heater powers (faults applied), at the current ambient
        and cavity content; the exotherm is left out (no steady state while the resin cures).
        With ``convection_at`` (cell temperatures, C) the convection is frozen at that field and the
        answer is affine in the duties: ``duties`` may then be an (n_heaters, m) matrix, one steady
        field per column (n_cells, m). Otherwise the variable convection is a fixed point, iterated
        from the current state until no cell moves more than ``tol_c``. The plant is not changed.

        ``ramp_c_per_s`` (C/s) gives instead the quasi-steady field of a uniform ramp at that rate:
        every cell rising at the same rate, C dT/dt = C rate, so K T + loss(T) = Q - C rate (the
        shape a long ramp settles to, with the loss at the instant's temperatures).

        Raises ValueError for bad duties, RuntimeError if the fixed point does not converge.
        """
        D = np.asarray(duties, dtype=float)
        if D.ndim == 2 and convection_at is None:
            raise ValueError("a matrix of duties needs convection_at (the variable convection is not affine)")
        if D.ndim == 2 and D.shape[0] != self.n_heaters:
            raise ValueError(f"duties must have {self.n_heaters} rows, got shape {D.shape}")
        cols = D if D.ndim == 2 else self.validate_duties(D)[:, None]
        for c in cols.T:
            self.validate_duties(c)
        if not math.isfinite(ramp_c_per_s):
            raise ValueError(f"ramp_c_per_s must be finite, got {ramp_c_per_s!r}")
        q = self._heater_matrix @ np.column_stack([self.heater_power_w(c) for c in cols.T])
        q = q - (self.capacity_j_k * float(ramp_c_per_s))[:, None]
        b = self._boundary

        def frozen(T_conv: NDArray[np.float64]) -> NDArray[np.float64]:
            u_face = b.area / (b.r_fixed + 1.0 / self.boundary_h(T_conv))
            u_cells = np.bincount(b.cells, weights=u_face, minlength=self.T.size)
            solve = factorize_spd(self._laplacian + sp.diags(u_cells), self.settings.linear_solver,
                                  mirror=GridMirror(self.grid.shape, MIRROR_AXES))
            return np.column_stack([solve(q[:, j] + u_cells * self.ambient_c) for j in range(q.shape[1])])

        if convection_at is not None:
            T_conv = np.asarray(convection_at, dtype=float)
            if T_conv.shape != self.T.shape:
                raise ValueError(f"convection_at must have {self.T.size} cell temperatures, got {T_conv.shape}")
            out = frozen(T_conv)
            return out if D.ndim == 2 else out[:, 0]
        T = self.T.copy()
        for _ in range(max_iter):
            T_new = frozen(T)[:, 0]
            if self.settings.convection != "variable" or np.max(np.abs(T_new - T)) <= tol_c:
                return T_new
            T = T_new
        raise RuntimeError(f"steady state: the variable convection did not converge in {max_iter} iterations")

    def mean_steel_temperature_c(self) -> float:
        """Capacity-weighted mean temperature, C."""
        return float(self.capacity_j_k @ self.T / self.capacity_j_k.sum())

    @property
    def total_capacity_j_k(self) -> float:
        """Total heat capacity of the mold and content, J/K."""
        return float(self.capacity_j_k.sum())

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """A copy of the full dynamic state (for benches that resume mid-run)."""
        inj = self._injection
        return {
            "T": self.T.copy(), "alpha": self.alpha.copy(), "content": self.content.copy(),
            "time_s": self.time_s, "ambient_c": self.ambient_c,
            "ledger": (self.ledger.electrical_j, self.ledger.exotherm_j, self.ledger.injected_j, self.ledger.lost_j),
            "injection": None if inj is None else (inj.start_s, inj.fill_time_s, inj.temperature_c),
            "faults": dict(self.heater_faults), "sensors": self.sensors.get_state(),
        }

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (same mold and settings)."""
        T = np.asarray(state["T"], dtype=float)
        if T.shape != self.T.shape:
            raise ValueError(f"plant state has {T.size} cells, this plant has {self.T.size}")
        self.T = T.copy()
        self.alpha = np.asarray(state["alpha"], dtype=float).copy()
        self.content = np.asarray(state["content"], dtype=np.int8).copy()
        self.time_s = float(state["time_s"])
        self.ambient_c = float(state["ambient_c"])
        self.ledger = EnergyLedger(*state["ledger"])
        inj = state["injection"]
        self._injection = None if inj is None else _Injection(*inj)
        self.heater_faults = dict(state["faults"])
        self.sensors.set_state(state["sensors"])
        self._rebuild_properties()
