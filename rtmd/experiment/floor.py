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
less than :data:`DUTY_TOL` (the minimax: until its affine model matches the true steady state to
:data:`MINIMAX_AFFINE_TOL_C`). The reported figures are those of the true steady solve with the
final duties (not of the affine model); the affine model's error there is reported too.

Issue 16: a third output set, the control points T1..T6 of S2 (:data:`CONTROL_SENSORS`), with the
floor of S2's final ramp (2 C/min to 185 C, cavity filled with the impregnated preform):
:func:`run_s2_ramp_floor` gives the power balance of the quasi-steady ramp, whether it is feasible
within 0..1, and T1..T6's spread under the mean-pinned least squares, the minimax of the worst
deviation from the reference, the surface optimum and uniform duties (``--s2-ramp``).

Units: C, duties 0..1, areas m2, positions mm, power W.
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
from rtmd.experiment.overrides import PlantOverrides
from rtmd.experiment.scenarios import SCENARIOS
from rtmd.mold import reference_mold
from rtmd.plant.surface import FACES, CavitySurface, cavity_surface
from rtmd.plant.thermal import CavityState, PlantSettings, ThermalPlant

__all__ = [
    "DUTY_REGULARISATION",
    "DUTY_TOL",
    "FLOOR_HOLDS_C",
    "FLOOR_RAMP_C_PER_MIN",
    "CONTROL_DUTY_REGULARISATION",
    "CONTROL_SENSORS",
    "MAX_CONVECTION_ITERATIONS",
    "MINIMAX_AFFINE_TOL_C",
    "MINIMAX_PROXIMITY",
    "Method",
    "FloorOptimum",
    "FloorResult",
    "Objective",
    "S2_RAMP_CAVITY",
    "S2_RAMP_TEMPS_C",
    "S2RampFloor",
    "floor_at",
    "floor_markdown",
    "minimax_duties",
    "optimal_duties",
    "run_floor",
    "run_s2_ramp_floor",
    "s2_ramp_floor_at",
    "s2_ramp_floor_markdown",
    "steady_influence",
    "uniform_duties",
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
#: The same weight for the control objective T1..T6: 20 heaters against 6 points leave a 14-dimensional
#: set of duties with (next to) zero spread on a ramp, and at 1e-8 the QP does not resolve the one it
#: picks to better than 1e-3 in duty, so the linearisation never settles; at 1e-2 it settles and
#: costs under 1e-3 C of T1..T6 max - min (S2's ramp at 185 C).
CONTROL_DUTY_REGULARISATION = 1e-2
#: The minimax LP (:func:`minimax_duties`) settles when the affine model it was solved on matches the
#: true steady state of its duties to this, C: its optimum jumps between vertices of a degenerate set
#: (6 points, 20 heaters), so the duties need not settle while the figures do.
MINIMAX_AFFINE_TOL_C = 1e-5
#: Weight of the minimax LP's pull towards the previous iteration's duties, C per unit duty: keeps
#: its optimum from jumping between vertices of a degenerate set; moves the worst deviation by at
#: most this x 20 heaters.
MINIMAX_PROXIMITY = 1e-6
#: A duty this close to 1 counts as saturated in the reports (0..1).
DUTY_AT_ONE_TOL = 1e-6
#: OSQP tolerances of the floor QP (the active-set refinement then makes it exact).
QP_EPS = 1e-10

#: The control thermocouples of S2 (only these are fitted in molding, scenarios.md).
CONTROL_SENSORS: tuple[str, ...] = SCENARIOS["S2"].fitted

#: "surface": the cavity surface field; "points": T1..T14; "control": T1..T6 (:data:`CONTROL_SENSORS`).
Objective = Literal["surface", "points", "control"]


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
    control_rms_c, control_range_c, control_mean_c : the same over the control points T1..T6
        (:data:`CONTROL_SENSORS`, equal weights).
    control_max_dev_c : max |T_i - mean of T1..T6| over T1..T6, C.
    control_max_ref_dev_c : max |T_i - target| over T1..T6 (the target: the hold or the
        ramp's temperature the optimum was pinned to), C.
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
    control_rms_c: float
    control_range_c: float
    control_mean_c: float
    control_max_dev_c: float
    control_max_ref_dev_c: float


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


def _control_indices(plant: ThermalPlant) -> list[int]:
    """Channel indices (0-based) of the control points :data:`CONTROL_SENSORS` in the plant's mold."""
    return SCENARIOS["S2"].fitted_indices(plant.mold)


def _judge(plant: ThermalPlant, surf: CavitySurface, u: NDArray[np.float64], T: NDArray[np.float64],
           objective: str, iterations: int, affine_error: float, target_c: float) -> FloorOptimum:
    f = T[surf.cells]
    pts = np.asarray(plant.interpolation_matrix(plant.sensor_points_mm) @ T)
    ctl = pts[_control_indices(plant)]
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
        control_rms_c=float(field_spread(ctl, np.ones(ctl.size))), control_range_c=float(field_range(ctl)),
        control_mean_c=float(ctl.mean()), control_max_dev_c=float(np.max(np.abs(ctl - ctl.mean()))),
        control_max_ref_dev_c=float(np.max(np.abs(ctl - target_c))),
    )


def _objective_outputs(plant: ThermalPlant, surf: CavitySurface,
                       objective: Objective) -> tuple[Any, NDArray[np.float64]]:
    """The output matrix (n_out x n_cells) and normalised weights of ``objective``."""
    if objective == "surface":
        return surf.selection(plant.T.size), surf.weights
    if objective == "points":
        return plant.interpolation_matrix(plant.sensor_points_mm), np.full(plant.n_sensors, 1.0 / plant.n_sensors)
    if objective == "control":
        pts = plant.sensor_points_mm[_control_indices(plant)]
        return plant.interpolation_matrix(pts), np.full(len(pts), 1.0 / len(pts))
    raise ValueError(f"floor objective must be 'surface', 'points' or 'control', got {objective!r}")


def uniform_duties(G: NDArray[np.float64], y0: NDArray[np.float64], weights: NDArray[np.float64],
                   target_c: float) -> NDArray[np.float64]:
    """The one duty for every heater that puts the weighted mean of y0 + G u at ``target_c`` (C).

    The baseline the floor is compared with. Raises RuntimeError if that duty is outside 0..1.
    """
    w = np.asarray(weights, dtype=float) / np.sum(weights)
    c = (target_c - float(w @ y0)) / float(w @ G.sum(axis=1))
    if not 0.0 <= c <= 1.0:
        raise RuntimeError(f"uniform duties for a mean at {target_c} C would be {c:.3f}, outside 0..1")
    return np.full(G.shape[1], c)


def minimax_duties(G: NDArray[np.float64], y0: NDArray[np.float64], target_c: float, *,
                   near: NDArray[np.float64] | None = None,
                   proximity: float = MINIMAX_PROXIMITY) -> NDArray[np.float64]:
    """Duties minimising max_i |y0_i + (G u)_i - target_c| with 0 <= u <= 1 (a linear programme).

    No mean constraint: the smallest worst deviation from ``target_c`` (C) the outputs can have.
    With ``near`` (duties): plus ``proximity`` (C per unit duty) x sum |u - near|, which picks,
    among the (often many) minimisers, one next to ``near``. Raises RuntimeError if the LP fails.
    """
    from scipy.optimize import linprog

    n_out, n = G.shape
    ones = np.ones((n_out, 1))
    A_ub = np.vstack([np.hstack([G, -ones]), np.hstack([-G, -ones])])
    b_ub = np.concatenate([target_c - y0, y0 - target_c])
    cost = np.zeros(n + 1)
    cost[n] = 1.0  # minimise t, the worst deviation, C
    bounds: list[tuple[float, float | None]] = [(0.0, 1.0)] * n + [(0.0, None)]
    if near is not None:  # d_j >= |u_j - near_j|, weighted by proximity
        eye = np.eye(n)
        zeros = np.zeros((2 * n_out, n))
        A_ub = np.vstack([np.hstack([A_ub, zeros]),
                          np.hstack([eye, np.zeros((n, 1)), -eye]),
                          np.hstack([-eye, np.zeros((n, 1)), -eye])])
        b_ub = np.concatenate([b_ub, near, -near])
        cost = np.concatenate([cost, np.full(n, proximity)])
        bounds = bounds + [(0.0, None)] * n
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if not res.success:
        raise RuntimeError(f"minimax floor LP at {target_c} C not solved: {res.message}")
    return np.clip(np.asarray(res.x[:n], dtype=float), 0.0, 1.0)


#: How the duties of :func:`floor_at` are chosen: the mean-pinned least squares of the floor, one
#: duty for every heater with the mean pinned (the baseline), or the minimax of the worst deviation.
Method = Literal["least_squares", "uniform", "minimax"]


def floor_at(plant: ThermalPlant, hold_c: float, objective: Objective, *, ramp_c_per_s: float = 0.0,
             method: Method = "least_squares") -> FloorOptimum:
    """The steady optimum of ``objective`` at ``hold_c`` (C) on ``plant``, from its true steady state.

    With ``ramp_c_per_s`` > 0: the quasi-steady field of a ramp at that rate passing ``hold_c``
    (:meth:`ThermalPlant.steady_state`), the floor of the spread on a ramp. ``method``: see
    :data:`Method` (:func:`optimal_duties`, :func:`uniform_duties`, :func:`minimax_duties`).

    Raises RuntimeError if the linearisation does not settle within MAX_CONVECTION_ITERATIONS,
    or if the duties cannot reach ``hold_c`` within 0..1.
    """
    if not math.isfinite(hold_c):
        raise ValueError(f"hold temperature must be finite, got {hold_c!r}")
    surf = cavity_surface(plant.grid, plant.mold)
    outputs, weights = _objective_outputs(plant, surf, objective)
    if method not in ("least_squares", "uniform", "minimax"):
        raise ValueError(f"floor method must be 'least_squares', 'uniform' or 'minimax', got {method!r}")
    T_lin = np.full(plant.T.size, float(hold_c))
    u_prev: NDArray[np.float64] | None = None
    saved = plant.T.copy()
    try:
        for it in range(1, MAX_CONVECTION_ITERATIONS + 1):
            G, y0 = steady_influence(plant, outputs, T_lin, ramp_c_per_s)
            if method == "least_squares":
                u = optimal_duties(G, y0, weights, float(hold_c), regularisation=(
                    CONTROL_DUTY_REGULARISATION if objective == "control" else DUTY_REGULARISATION))
            elif method == "uniform":
                u = uniform_duties(G, y0, weights, float(hold_c))
            else:
                u = minimax_duties(G, y0, float(hold_c), near=u_prev)
            plant.T = T_lin  # start the fixed point from the linearisation field
            T_true = plant.steady_state(u, ramp_c_per_s=ramp_c_per_s)
            err = float(np.max(np.abs(np.asarray(outputs @ T_true) - (y0 + G @ u))))
            T_lin = T_true
            settled = u_prev is not None and np.max(np.abs(u - u_prev)) <= DUTY_TOL
            if method == "minimax":  # the LP's optimum is a vertex of a degenerate set: judge the model
                settled = u_prev is not None and err <= MINIMAX_AFFINE_TOL_C
            if settled:
                name = objective if method == "least_squares" else f"{objective}, {method}"
                return _judge(plant, surf, u, T_true, name, it, err, float(hold_c))
            u_prev = u
    finally:
        plant.T = saved
    raise RuntimeError(f"floor at {hold_c} C ({objective}, {method}): the convection linearisation did not "
                       f"settle in {MAX_CONVECTION_ITERATIONS} iterations")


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


#: Temperatures on S2's final ramp (2 C/min, 120 -> 185 C from t_i = 6600 s) where its floor is computed, C.
S2_RAMP_TEMPS_C: tuple[float, ...] = (150.0, 170.0, 185.0)
#: The cavity on S2's final ramp: the resin front has crossed the preform by 6600 s (injection at
#: 6000 s, 600 s fill), so every cavity cell is impregnated panel (scenarios.md, reference-mold.md).
S2_RAMP_CAVITY: CavityState = "panel"


@dataclass(frozen=True)
class S2RampFloor:
    """The floor of T1..T6 on S2's final ramp at one temperature, on one plant (quasi-steady ramp).

    Attributes
    ----------
    plant : the plant's overrides ("nominal" when none).
    temperature_c : the ramp's temperature, C; ramp_c_per_min : its rate, C/min.
    capacity_j_k : heat capacity of the mold and filled cavity, J/K.
    loss_w : loss to ambient of the mold uniform at ``temperature_c``, W.
    needed_w : capacity x rate + loss_w, the power a uniform ramp needs, W.
    installed_w : the power at every duty 1 (power scales and faults applied), W.
    power_fraction : needed_w / installed_w.
    full_power_rate_c_per_min : the quasi-steady rate at every duty 1, (installed - loss) / capacity, C/min.
    feasible : the quasi-steady ramp can hold the mean of T1..T6 at ``temperature_c`` within 0..1
        (the uniform-duty solve and the floor QP have a solution).
    control : duties minimising the RMS spread of T1..T6, their mean pinned at ``temperature_c``.
    minimax : duties minimising max |T_i - temperature_c| over T1..T6 (no mean constraint).
    surface : duties minimising the surface spread (surface mean pinned), judged at T1..T6.
    uniform : one duty for every heater, mean of T1..T6 at ``temperature_c`` (the baseline).
        The four optima are None when the ramp is not feasible.
    """

    plant: str
    temperature_c: float
    ramp_c_per_min: float
    capacity_j_k: float
    loss_w: float
    needed_w: float
    installed_w: float
    power_fraction: float
    full_power_rate_c_per_min: float
    feasible: bool
    control: FloorOptimum | None
    minimax: FloorOptimum | None
    surface: FloorOptimum | None
    uniform: FloorOptimum | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


def s2_ramp_floor_at(plant: ThermalPlant, temperature_c: float, *, ramp_c_per_min: float = FLOOR_RAMP_C_PER_MIN,
                     label: str = "nominal") -> S2RampFloor:
    """The T1..T6 floor of a quasi-steady ramp at ``ramp_c_per_min`` (C/min) through ``temperature_c`` (C).

    ``plant`` should have the filled cavity (:data:`S2_RAMP_CAVITY`). Feasibility is the uniform-duty
    solve (the mean of T1..T6 at ``temperature_c`` with one duty <= 1); when it fails no optimum is
    computed. The power balance uses the mold uniform at ``temperature_c``.
    """
    rate_c_per_s = ramp_c_per_min / SECONDS_PER_MINUTE
    capacity = plant.total_capacity_j_k
    loss = plant.heat_loss_w(np.full(plant.T.size, float(temperature_c)))
    installed = float(plant.heater_power_w(np.ones(plant.n_heaters)).sum())
    needed = capacity * rate_c_per_s + loss
    optima: dict[str, FloorOptimum | None] = {"control": None, "minimax": None, "surface": None, "uniform": None}
    try:
        optima["uniform"] = floor_at(plant, temperature_c, "control", ramp_c_per_s=rate_c_per_s, method="uniform")
        optima["control"] = floor_at(plant, temperature_c, "control", ramp_c_per_s=rate_c_per_s)
    except RuntimeError:
        optima = dict.fromkeys(optima)
    feasible = optima["control"] is not None
    if feasible:
        optima["minimax"] = floor_at(plant, temperature_c, "control", ramp_c_per_s=rate_c_per_s, method="minimax")
        optima["surface"] = floor_at(plant, temperature_c, "surface", ramp_c_per_s=rate_c_per_s)
    return S2RampFloor(
        plant=label, temperature_c=float(temperature_c), ramp_c_per_min=float(ramp_c_per_min),
        capacity_j_k=capacity, loss_w=loss, needed_w=needed, installed_w=installed,
        power_fraction=needed / installed,
        full_power_rate_c_per_min=(installed - loss) / capacity * SECONDS_PER_MINUTE,
        feasible=feasible, **optima)


def run_s2_ramp_floor(temps_c: Sequence[float] = S2_RAMP_TEMPS_C, *, resolution: str = "test",
                      ramp_c_per_min: float = FLOOR_RAMP_C_PER_MIN,
                      plants: Sequence[tuple[str, PlantOverrides]] = (("nominal", PlantOverrides()),),
                      ) -> list[S2RampFloor]:
    """The T1..T6 floor on S2's final ramp (filled cavity) at each temperature, on each plant.

    ``plants``: (label, overrides) pairs, e.g. the perturbed family
    (:data:`rtmd.experiment.robustness.ROBUSTNESS_FAMILY`); sensor offsets do not matter here
    (the floor is on the true temperatures).
    """
    out: list[S2RampFloor] = []
    for label, overrides in plants:
        base = PlantSettings(resolution=resolution, convection="variable", cavity=S2_RAMP_CAVITY)
        mold = reference_mold()
        plant = ThermalPlant(mold, overrides.apply(base, mold))
        out.extend(s2_ramp_floor_at(plant, float(t), ramp_c_per_min=ramp_c_per_min, label=label) for t in temps_c)
    return out


def s2_ramp_floor_markdown(results: Sequence[S2RampFloor], command: str) -> str:
    """The S2 final-ramp floor as a markdown section (power balance, T1..T6 figures), with its command."""
    lines = ["## The floor of T1..T6 on S2's final ramp (filled cavity, `rtmd experiment floor --s2-ramp`)", "",
             (f"Produced by `{command}`. Quasi-steady field of a uniform ramp (every cell rising at the rate) "
              f"through each temperature, on the high-fidelity plant (variable convection) with the cavity "
              f"filled as after S2's injection ({S2_RAMP_CAVITY}, no exotherm). `needed`: capacity x rate + "
              "loss of the mold uniform at that temperature; `full-power rate`: the quasi-steady rate at "
              "every duty 1. Rows: the duties minimising the RMS spread of T1..T6 (mean pinned at the "
              "temperature); those minimising max |T_i - T| over T1..T6 (minimax, no mean constraint); the "
              "surface optimum (surface mean pinned) judged at T1..T6; one duty for every heater (mean of "
              "T1..T6 pinned). Figures over T1..T6, C: RMS spread and max - min; `max dev` max |T_i - mean|; "
              "`max ref dev` max |T_i - T|; plus the surface RMS spread. Every figure is from the plant's "
              "true steady state with those duties."), ""]
    for plant_label in dict.fromkeys(r.plant for r in results):
        rows = [r for r in results if r.plant == plant_label]
        lines += [f"### Plant: {plant_label}", "",
                  "| T (C) | needed (W) | installed (W) | fraction | full-power rate (C/min) | feasible |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r.temperature_c:.0f} | {r.needed_w:.0f} | {r.installed_w:.0f} | {r.power_fraction:.3f} | "
                  f"{r.full_power_rate_c_per_min:.2f} | {'yes' if r.feasible else 'no'} |" for r in rows]
        lines += ["", ("| T (C) | duties minimising | T1..T6 RMS | T1..T6 max-min | max dev | max ref dev | "
                       "T1..T6 mean | surface RMS | power (W) | duties at 1 |"),
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            named = (("T1..T6 spread", r.control), ("T1..T6 minimax", r.minimax),
                     ("surface spread", r.surface), ("uniform", r.uniform))
            for name, o in named:
                if o is None:
                    continue
                at_one = sum(d >= 1.0 - DUTY_AT_ONE_TOL for d in o.duties)
                lines.append(f"| {r.temperature_c:.0f} | {name} | {o.control_rms_c:.3f} | {o.control_range_c:.3f} | "
                             f"{o.control_max_dev_c:.3f} | {o.control_max_ref_dev_c:.3f} | {o.control_mean_c:.3f} | "
                             f"{o.surface_rms_c:.3f} | {o.power_w:.0f} | {at_one} |")
        lines.append("")
    return "\n".join(lines)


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


def write_floor_json(results: Sequence[FloorResult], path: Path, *, whole_ramps: Sequence[Any] | None = None,
                     s2_ramp: Sequence[S2RampFloor] | None = None) -> None:
    """Write the floor results as JSON (atomically): the list of holds, or with ``whole_ramps``
    (:class:`rtmd.experiment.ramp_floor.RampFloor`) and/or ``s2_ramp`` (:class:`S2RampFloor`)
    ``{"holds": [...], "whole_ramps": [...], "s2_ramp": [...]}`` (the keys given)."""
    from rtmd.experiment.report import write_text_atomic

    holds = [r.as_dict() for r in results]
    doc: Any = holds
    if whole_ramps is not None or s2_ramp is not None:
        doc = {"holds": holds}
        if whole_ramps is not None:
            doc["whole_ramps"] = [f.as_dict() for f in whole_ramps]
        if s2_ramp is not None:
            doc["s2_ramp"] = [f.as_dict() for f in s2_ramp]
    write_text_atomic(path, json.dumps(doc, indent=2) + "\n")
