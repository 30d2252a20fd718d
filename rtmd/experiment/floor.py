"""``rtmd experiment floor``: the homogeneity floor of the mold (issue 17, item 3).

For a hold temperature T_h, the steady heater duties u (0..1, heat only) that make the cavity
surface as uniform as the heaters allow, on the high-fidelity plant (its variable convection,
nominal parameters, its own steady state :meth:`ThermalPlant.steady_state`):

    minimise  sum_i w_i (T_i(u) - T_h)^2   subject to   sum_i w_i T_i(u) = T_h,   0 <= u <= 1,

with T_i the steady temperatures of the outputs and w_i their normalised weights. With the mean
pinned at T_h the objective is the square of the weighted RMS spread around the mean. Two output
sets: the cavity surface field (:mod:`rtmd.plant.surface`, area weights) and the 14 thermocouple
points T1..T14 (equal weights, the paper's Eq. RMSE_eq1 at a steady state). Each optimum is then
judged on both: the surface RMS and max-min of the 14-point optimum show what forcing the points
together does to the rest of the cavity.

Method. At fixed convection the steady state is affine in the duties, T(u) = T_0 + G u, so the
influence matrix G takes one steady solve per heater (:meth:`ThermalPlant.steady_state` with
``convection_at``). The convection is linearised at the current estimate of the optimum's steady
field (a uniform T_h to start); the bounded, mean-constrained least squares is a small QP (OSQP,
finished exactly on its active set by :class:`rtmd.control.qp.OsqpQP`); the optimum's true
steady state (nonlinear convection) becomes the next linearisation field, until the duties move
less than :data:`DUTY_TOL`. The reported figures are those of the true steady solve with the
final duties (not of the affine model); the affine model's error there is reported too.

Units: C, duties 0..1, areas m2, positions mm.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from rtmd.control.qp import OsqpQP
from rtmd.core.indicators import field_extremes, field_range, field_spread
from rtmd.plant.surface import FACES, CavitySurface, cavity_surface
from rtmd.plant.thermal import CavityState, PlantSettings, ThermalPlant

__all__ = [
    "DUTY_REGULARISATION",
    "DUTY_TOL",
    "FLOOR_HOLDS_C",
    "FLOOR_RAMP_C_PER_MIN",
    "MAX_CONVECTION_ITERATIONS",
    "FloorOptimum",
    "FloorResult",
    "Objective",
    "floor_at",
    "floor_markdown",
    "optimal_duties",
    "run_floor",
    "steady_influence",
    "write_floor_json",
]

#: Hold temperatures of the floor, C: the 180 C hold of S1 and the 120 C hold of S1/S2.
FLOOR_HOLDS_C: tuple[float, ...] = (180.0, 120.0)
#: Ramp rate of the ramp floor, C/min: the rate of the spec's ramps (scenarios.md), into each hold.
FLOOR_RAMP_C_PER_MIN = 2.0
#: Seconds per minute.
SECONDS_PER_MINUTE = 60.0
#: The convection linearisation is iterated until no duty moves more than this (0..1).
DUTY_TOL = 1e-7
#: Most linearisation iterations (it takes 3 to 5 on the reference mold).
MAX_CONVECTION_ITERATIONS = 30
#: Tikhonov weight on the duties' deviation from their mean, C^2 per duty^2: picks one optimum
#: where the outputs do not fix every duty (14 points, 20 heaters), far below any spread term.
DUTY_REGULARISATION = 1e-8
#: OSQP tolerances of the floor QP (the active-set refinement then makes it exact).
QP_EPS = 1e-10

Objective = Literal["surface", "points"]


@dataclass(frozen=True)
class FloorOptimum:
    """One optimum judged on both output sets, from the plant's true steady state, C.

    Attributes
    ----------
    objective : which spread was minimised, "surface" or "points" (T1..T14).
    duties : the steady duties, one per heater, 0..1.
    surface_rms_c, surface_range_c, surface_mean_c : area-weighted RMS spread, max - min and mean
        of the cavity surface field.
    points_rms_c, points_range_c, points_mean_c : the same over T1..T14 (equal weights).
    cold_mm, hot_mm : positions of the coldest and hottest surface node, mm.
    iterations : convection linearisation iterations.
    affine_error_c : max |affine model - true steady state| over the outputs at the optimum, C.
    power_w : total heater power, W.
    """

    objective: str
    duties: tuple[float, ...]
    surface_rms_c: float
    surface_range_c: float
    surface_mean_c: float
    points_rms_c: float
    points_range_c: float
    points_mean_c: float
    cold_mm: tuple[float, float, float]
    hot_mm: tuple[float, float, float]
    iterations: int
    affine_error_c: float
    power_w: float


@dataclass(frozen=True)
class FloorResult:
    """The floor at one hold: the surface optimum beside the 14-point optimum."""

    hold_c: float
    resolution: str
    cavity: str
    convection: str
    n_surface_nodes: int
    surface_shape: tuple[int, int]
    heater_ids: tuple[str, ...]
    surface: FloorOptimum
    points: FloorOptimum
    ramp_c_per_min: float | None = None
    ramp_surface: FloorOptimum | None = None
    ramp_points: FloorOptimum | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


def steady_influence(plant: ThermalPlant, outputs: Any, convection_at: NDArray[np.float64],
                     ramp_c_per_s: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Affine steady map of the outputs at convection frozen at ``convection_at`` (cell temps, C).

    Returns (G, y0) with y(u) = y0 + G u: ``outputs`` is a matrix (n_out x n_cells, sparse or
    dense) taking cell temperatures to the outputs; G is (n_out x n_heaters), C per unit duty;
    y0 (n_out,) the outputs with every heater off, C.
    """
    n = plant.n_heaters
    D = np.hstack([np.zeros((n, 1)), np.eye(n)])
    T = plant.steady_state(D, convection_at=convection_at, ramp_c_per_s=ramp_c_per_s)
    Y = np.asarray(outputs @ T)
    return Y[:, 1:] - Y[:, :1], Y[:, 0]


def optimal_duties(G: NDArray[np.float64], y0: NDArray[np.float64], weights: NDArray[np.float64],
                   target_c: float, *, regularisation: float = DUTY_REGULARISATION) -> NDArray[np.float64]:
    """Duties minimising sum w (y0 + G u - target)^2 with sum w (y0 + G u) = target, 0 <= u <= 1.

    ``weights`` are normalised here. Raises RuntimeError if the QP has no solution (the mean
    cannot reach ``target_c`` within the duty bounds).
    """
    w = np.asarray(weights, dtype=float) / np.sum(weights)
    n = G.shape[1]
    WG = G * w[:, None]
    P = 2.0 * (G.T @ WG + regularisation * (np.eye(n) - np.full((n, n), 1.0 / n)))
    P = 0.5 * (P + P.T)
    q = 2.0 * WG.T @ (y0 - target_c)
    m = w @ G
    b = target_c - float(w @ y0)
    A = np.vstack([m[None, :], np.eye(n)])
    lo = np.concatenate([[b], np.zeros(n)])
    hi = np.concatenate([[b], np.ones(n)])
    qp = OsqpQP(P, A, eps_abs=QP_EPS, eps_rel=QP_EPS, max_iter=200000, time_limit_s=30.0)
    sol = qp.solve(q, lo, hi)
    if not sol.solved:
        raise RuntimeError(f"floor QP at {target_c} C not solved: {sol.status} (is the hold reachable?)")
    return np.clip(sol.x, 0.0, 1.0)


def _judge(plant: ThermalPlant, surf: CavitySurface, u: NDArray[np.float64], T: NDArray[np.float64],
           objective: str, iterations: int, affine_error: float) -> FloorOptimum:
    f = T[surf.cells]
    pts = np.asarray(plant.interpolation_matrix(plant.sensor_points_mm) @ T)
    ex = field_extremes(f, surf.points_mm)
    eq = np.ones(pts.size)
    return FloorOptimum(
        objective=objective, duties=tuple(float(x) for x in u),
        surface_rms_c=float(field_spread(f, surf.area_m2)), surface_range_c=float(field_range(f)),
        surface_mean_c=float(f @ surf.weights),
        points_rms_c=float(field_spread(pts, eq)), points_range_c=float(field_range(pts)),
        points_mean_c=float(pts.mean()), cold_mm=ex.cold_mm, hot_mm=ex.hot_mm,
        iterations=iterations, affine_error_c=affine_error,
        power_w=float(plant.heater_power_w(u).sum()),
    )


def floor_at(plant: ThermalPlant, hold_c: float, objective: Objective, *, ramp_c_per_s: float = 0.0) -> FloorOptimum:
    """The steady optimum of ``objective`` at ``hold_c`` (C) on ``plant``, from its true steady state.

    With ``ramp_c_per_s`` > 0: the quasi-steady field of a ramp at that rate passing ``hold_c``
    (:meth:`ThermalPlant.steady_state`), the floor of the spread on a ramp.

    Raises RuntimeError if the linearisation does not settle within MAX_CONVECTION_ITERATIONS.
    """
    if not math.isfinite(hold_c):
        raise ValueError(f"hold temperature must be finite, got {hold_c!r}")
    surf = cavity_surface(plant.grid, plant.mold)
    if objective == "surface":
        outputs: Any = surf.selection(plant.T.size)
        weights = surf.weights
    elif objective == "points":
        outputs = plant.interpolation_matrix(plant.sensor_points_mm)
        weights = np.full(plant.n_sensors, 1.0 / plant.n_sensors)
    else:
        raise ValueError(f"floor objective must be 'surface' or 'points', got {objective!r}")
    T_lin = np.full(plant.T.size, float(hold_c))
    u_prev: NDArray[np.float64] | None = None
    saved = plant.T.copy()
    try:
        for it in range(1, MAX_CONVECTION_ITERATIONS + 1):
            G, y0 = steady_influence(plant, outputs, T_lin, ramp_c_per_s)
            u = optimal_duties(G, y0, weights, float(hold_c))
            plant.T = T_lin  # start the fixed point from the linearisation field
            T_true = plant.steady_state(u, ramp_c_per_s=ramp_c_per_s)
            err = float(np.max(np.abs(np.asarray(outputs @ T_true) - (y0 + G @ u))))
            T_lin = T_true
            if u_prev is not None and np.max(np.abs(u - u_prev)) <= DUTY_TOL:
                return _judge(plant, surf, u, T_true, objective, it, err)
            u_prev = u
    finally:
        plant.T = saved
    raise RuntimeError(f"floor at {hold_c} C ({objective}): the convection linearisation did not settle "
                       f"in {MAX_CONVECTION_ITERATIONS} iterations")


def run_floor(holds_c: Sequence[float] = FLOOR_HOLDS_C, *, resolution: str = "test",
              cavity: CavityState = "empty", ramp_c_per_min: float | None = FLOOR_RAMP_C_PER_MIN) -> list[FloorResult]:
    """The floor at each hold on the nominal plant (variable convection) of the reference mold.

    With ``ramp_c_per_min`` also the floor on a ramp at that rate through each hold temperature
    (quasi-steady, :meth:`ThermalPlant.steady_state` with ``ramp_c_per_s``); None: holds only.
    """
    plant = ThermalPlant(settings=PlantSettings(resolution=resolution, convection="variable", cavity=cavity))
    surf = cavity_surface(plant.grid, plant.mold)
    out = []
    for h in holds_c:
        out.append(FloorResult(
            hold_c=float(h), resolution=resolution, cavity=cavity, convection="variable",
            n_surface_nodes=surf.n_nodes, surface_shape=surf.shape, heater_ids=tuple(plant.mold.heater_ids),
            surface=floor_at(plant, float(h), "surface"), points=floor_at(plant, float(h), "points"),
            ramp_c_per_min=ramp_c_per_min,
            ramp_surface=None if ramp_c_per_min is None else floor_at(
                plant, float(h), "surface", ramp_c_per_s=ramp_c_per_min / SECONDS_PER_MINUTE),
            ramp_points=None if ramp_c_per_min is None else floor_at(
                plant, float(h), "points", ramp_c_per_s=ramp_c_per_min / SECONDS_PER_MINUTE)))
    return out


def _fmt_mm(p: tuple[float, float, float]) -> str:
    face = FACES[0] if p[2] > 0 else FACES[1]
    return f"({p[0]:.0f}, {p[1]:.0f}) {face}"


def floor_markdown(results: Sequence[FloorResult], command: str) -> str:
    """The floor as a markdown section (tables of spreads and duties), with the command that made it."""
    lines = ["## The homogeneity floor (`rtmd experiment floor`)", "",
             (f"Produced by `{command}`. Steady states of the high-fidelity plant (variable convection, "
             "nominal parameters, reference mold); the surface is the steel layer behind both cavity faces "
             "(its cell centres, 1 mm behind the face, the thermocouples' depth), area-weighted "
             "(rtmd/plant/surface.py). Every figure is from the plant's true (nonlinear) steady state "
             "with the duties shown. The ramp rows: the quasi-steady field of a uniform ramp at the spec's "
             "rate (every cell rising at that rate; what a long ramp settles to), the floor of the spread "
             "a ramp allows with these heaters (near full power, duties at 1 bind)."), ""]
    for r in results:
        s, p = r.surface, r.points
        lines += [(f"### Hold {r.hold_c:.0f} C ({r.cavity} cavity, resolution {r.resolution}, "
                  f"{r.n_surface_nodes} surface nodes = 2 faces x {r.surface_shape[0]} x {r.surface_shape[1]})"), "",
                  ("| duties minimising | surface RMS (C) | surface max-min (C) | surface mean (C) | "
                  "T1..T14 RMS (C) | T1..T14 max-min (C) | T1..T14 mean (C) | coldest node (mm) | "
                  "hottest node (mm) | power (W) |"),
                  "|---|---|---|---|---|---|---|---|---|---|"]
        ramp_rows = [] if r.ramp_surface is None or r.ramp_points is None else [
            (r.ramp_surface, f"surface spread, on a {r.ramp_c_per_min:g} C/min ramp through {r.hold_c:.0f} C"),
            (r.ramp_points, f"14-point spread, on a {r.ramp_c_per_min:g} C/min ramp through {r.hold_c:.0f} C")]
        for o, name in ((s, "surface spread"), (p, "14-point spread"), *ramp_rows):
            lines.append(f"| {name} | {o.surface_rms_c:.3f} | {o.surface_range_c:.3f} | {o.surface_mean_c:.3f} | "
                         f"{o.points_rms_c:.3f} | {o.points_range_c:.3f} | {o.points_mean_c:.3f} | "
                         f"{_fmt_mm(o.cold_mm)} | {_fmt_mm(o.hot_mm)} | {o.power_w:.0f} |")
        lines += ["", "| heater | " + " | ".join(r.heater_ids) + " |",
                  "|---|" + "---|" * len(r.heater_ids)]
        for o, name in ((s, "surface"), (p, "14-point"), *((x, f"{n.split(',')[0]}, ramp") for x, n in ramp_rows)):
            lines.append(f"| {name} | " + " | ".join(f"{d:.3f}" for d in o.duties) + " |")
        lines += ["", (f"Linearisation iterations {s.iterations} / {p.iterations}; affine model error at the "
                  f"optimum {s.affine_error_c:.1e} / {p.affine_error_c:.1e} C."), ""]
    return "\n".join(lines)


def write_floor_json(results: Sequence[FloorResult], path: Path, *, whole_ramps: Sequence[Any] | None = None) -> None:
    """Write the floor results as JSON (atomically): the list of holds, or with ``whole_ramps``
    (:class:`rtmd.experiment.ramp_floor.RampFloor`) ``{"holds": [...], "whole_ramps": [...]}``."""
    from rtmd.experiment.report import write_text_atomic

    holds = [r.as_dict() for r in results]
    doc: Any = holds if whole_ramps is None else {"holds": holds, "whole_ramps": [f.as_dict() for f in whole_ramps]}
    write_text_atomic(path, json.dumps(doc, indent=2) + "\n")
