"""The floor of a whole ramp: the best any controller at the control period can do (issue 17, item 3).

:mod:`rtmd.experiment.floor` gives the steady floor of a hold and the quasi-steady field of a
ramp that has run long enough to settle. A ramp of the spec (120 to 180 C at 2 C/min, 30 min)
starts from a settled hold and ends before its field settles, and a controller with preview may
heat ahead of it. This module computes the floor of that finite ramp on the high-fidelity plant:
the duty schedule u_0..u_{N-1} (zero-order hold over the control period Ts, heat only,
0 <= u <= 1) that minimises, over the samples of the ramp and of the hold after it,

    J = sum_s [ spread_w(z_s)^2 + W_MEAN (mean_w(z_s) - r_s)^2 ] + R_MOVE sum_k |u_k - u_{k-1}|^2,

with z the outputs of the objective: the cavity surface field (the steel layer behind both faces,
area weights: :mod:`rtmd.plant.surface`), the 14 thermocouple points or the six control points
(equal weights); spread_w the weighted RMS spread around the weighted mean (Eq. RMSE_eq1 with
weights), r the reference. The mean is held to the reference (W_MEAN large: any controller must
follow the recipe). The mold starts settled at the surface floor's duties of the first hold
(:func:`rtmd.experiment.floor.floor_at`), and the schedule may act :data:`PREVIEW_STEPS` periods
before the ramp (the MPC's horizon sees that far ahead).

Method. From that start the plant's response to the schedule is the free response plus the sum
of each heater's response to a pulse of one period, shifted to the period it is applied in
(superposition; the plant is linear at frozen convection, and its natural convection changes
slowly over the ramp): one free and one pulse run per heater, the objective on samples every
:data:`OBJECTIVE_SAMPLE_S`, a bounded linear least squares (BVLS on the Cholesky factor of the
normal equations). The schedule is then run on the plant itself, sampled every
:data:`CHECK_SAMPLE_S` as the indicators are, and every figure reported is from that run (the
superposition's error is reported beside them). Figures: RMS over the ramp's samples of the
surface spread, of the T1..T14 and of the T1..T6 spreads and of the surface mean's tracking error;
the largest surface max - min on the ramp; the surface RMS over the hold after it.

Units: C, s, duties 0..1.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import linalg as sla
from scipy.optimize import lsq_linear

from rtmd.core.indicators import field_range, field_spread
from rtmd.experiment.floor import floor_at
from rtmd.plant.surface import CavitySurface, cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

__all__ = [
    "CONTROL_PERIOD_S",
    "RAMP_CASES",
    "RampCase",
    "RampFigures",
    "RampFloor",
    "RampObjective",
    "ramp_floor",
    "ramp_floors",
    "ramp_floor_markdown",
]

RampObjective = Literal["surface", "points", "control"]
#: Objectives of the report, in order.
RAMP_OBJECTIVES: tuple[RampObjective, ...] = ("surface", "points", "control")
#: The control period, s (scenarios.md: Ts = 200 s).
CONTROL_PERIOD_S = 200.0
#: Weight of the mean's tracking error against the spread (C^2 per C^2): the mean follows the recipe.
W_MEAN = 100.0
#: Weight of the duty moves, per duty^2: picks one schedule where the spread does not fix every duty.
R_MOVE = 1e-4
#: Control periods before the ramp the schedule may act in (the MPC's horizon: Np = 6).
PREVIEW_STEPS = 6
#: Control periods of the hold after the ramp in the objective (the settling the indicators see).
HOLD_STEPS = 12
#: Sample period of the objective, s (four per control period).
OBJECTIVE_SAMPLE_S = 50.0
#: Sample period of the check run, s (the indicators' 10 s).
CHECK_SAMPLE_S = 10.0
#: Duty of the pulse runs above the start duties (below them where that would pass 1).
PULSE_DUTY = 0.2
#: Tolerance and iteration cap of the schedule's bounded least squares (BVLS).
LSQ_TOL = 1e-12
LSQ_MAX_ITER = 20000
#: Seconds per minute.
SECONDS_PER_MINUTE = 60.0


@dataclass(frozen=True)
class RampCase:
    """A ramp of the scenarios: from a settled hold at ``start_c`` to ``end_c`` at ``rate_c_per_min``."""

    name: str
    start_c: float
    end_c: float
    rate_c_per_min: float


#: The ramps into the final holds of S1 (120 -> 180 C) and S2 (120 -> 185 C), 2 C/min (scenarios.md),
#: on the empty mold (S2's filled cavity couples the halves more; its floor is not lower).
RAMP_CASES: tuple[RampCase, ...] = (
    RampCase("S1 ramp 120 -> 180 C", 120.0, 180.0, 2.0),
    RampCase("S2 ramp 120 -> 185 C (empty cavity)", 120.0, 185.0, 2.0),
)


@dataclass(frozen=True)
class RampFigures:
    """One schedule's homogeneity on the plant, C (RMS over the ramp's samples unless said).

    surface_rms_c, surface_range_max_c : surface spread, and its largest max - min on the ramp.
    points_rms_c, control_rms_c : spread of T1..T14 and of T1..T6 (equal weights).
    mean_error_rms_c : surface mean against the reference.
    hold_surface_rms_c : surface spread over the hold periods after the ramp.
    superposition_error_c : largest |predicted - run| over the outputs and the objective's samples.
    """

    surface_rms_c: float
    surface_range_max_c: float
    points_rms_c: float
    control_rms_c: float
    mean_error_rms_c: float
    hold_surface_rms_c: float
    superposition_error_c: float


@dataclass(frozen=True)
class RampFloor:
    """The floor of one ramp for one objective: its schedule and the plant's figures under it."""

    case: str
    objective: str
    Ts_s: float
    n_preview: int
    n_ramp: int
    n_hold: int
    resolution: str
    duties: tuple[tuple[float, ...], ...]
    figures: RampFigures

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


@dataclass
class _Responses:
    """Free and pulse responses of the outputs [surface nodes; T1..T14] at the objective's samples."""

    u0: NDArray[np.float64]
    T0: NDArray[np.float64]
    free: NDArray[np.float64]  # (n_samples, n_z)
    pulse: NDArray[np.float64]  # (n_heaters, n_samples, n_z), per unit duty over period 0
    per_period: int


def _reference(case: RampCase, t_since_start_s: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
    r = case.start_c + case.rate_c_per_min / SECONDS_PER_MINUTE * t_since_start_s
    return np.asarray(np.clip(r, case.start_c, case.end_c), dtype=np.float64)


def _n_ramp(case: RampCase, Ts_s: float) -> int:
    return math.ceil((case.end_c - case.start_c) / (case.rate_c_per_min / SECONDS_PER_MINUTE * Ts_s) - 1e-9)


def _outputs(plant: ThermalPlant, surf: CavitySurface, interp: Any) -> NDArray[np.float64]:
    return np.concatenate([plant.T[surf.cells], np.asarray(interp @ plant.T)])


def _run(plant: ThermalPlant, T0: NDArray[np.float64], schedule: NDArray[np.float64], Ts_s: float,
         sample_s: float, surf: CavitySurface, interp: Any) -> NDArray[np.float64]:
    """Outputs every ``sample_s`` under ``schedule`` (N, m) from the cell field ``T0``: (N Ts / sample_s, n_z)."""
    plant.T = T0.copy()
    per = round(Ts_s / sample_s)
    out = []
    for u in schedule:
        for _ in range(per):
            plant.step(u, sample_s)
            out.append(_outputs(plant, surf, interp))
    return np.array(out)


def _responses(plant: ThermalPlant, surf: CavitySurface, interp: Any, start_c: float, N: int,
               Ts_s: float) -> _Responses:
    u0 = np.asarray(floor_at(plant, start_c, "surface").duties, dtype=float)
    plant.T = np.full(plant.T.size, float(start_c))
    T0 = plant.steady_state(u0)
    hold = np.tile(u0, (N, 1))
    free = _run(plant, T0, hold, Ts_s, OBJECTIVE_SAMPLE_S, surf, interp)
    pulse = np.empty((u0.size, *free.shape))
    for j in range(u0.size):
        d = PULSE_DUTY if u0[j] + PULSE_DUTY <= 1.0 else -PULSE_DUTY
        sched = hold.copy()
        sched[0, j] += d
        pulse[j] = (_run(plant, T0, sched, Ts_s, OBJECTIVE_SAMPLE_S, surf, interp) - free) / d
    return _Responses(u0=u0, T0=T0, free=free, pulse=pulse, per_period=round(Ts_s / OBJECTIVE_SAMPLE_S))


def _predictor(resp: _Responses, N: int) -> NDArray[np.float64]:
    """Gamma (n_samples, n_z, N m): each output's response to each period's duty deviation."""
    n_s, n_z = resp.free.shape
    m = resp.u0.size
    G = np.zeros((n_s, n_z, N * m))
    for k in range(N):
        lag = k * resp.per_period
        G[lag:, :, k * m:(k + 1) * m] = np.transpose(resp.pulse[:, :n_s - lag, :], (1, 2, 0))
    return G


def _weights(objective: RampObjective, surf: CavitySurface, n_points: int,
             control: Sequence[int]) -> NDArray[np.float64]:
    """Normalised weights over the outputs [surface; T1..T14] (zero outside the objective's)."""
    w = np.zeros(surf.n_nodes + n_points)
    if objective == "surface":
        w[:surf.n_nodes] = surf.area_m2 / surf.area_m2.sum()
    elif objective == "points":
        w[surf.n_nodes:] = 1.0 / n_points
    elif objective == "control":
        w[surf.n_nodes + np.asarray(control, dtype=int)] = 1.0 / len(control)
    else:
        raise ValueError(f"ramp floor objective must be 'surface', 'points' or 'control', got {objective!r}")
    return w


def _schedule(resp: _Responses, G: NDArray[np.float64], w: NDArray[np.float64], ref: NDArray[np.float64],
              in_objective: NDArray[np.bool_], N: int) -> NDArray[np.float64]:
    """The optimal schedule (N, m) of the superposition model."""
    m = resp.u0.size
    Ms = np.diag(w) - np.outer(w, w)  # z' Ms z = weighted spread^2 (Ms 1 = 0)
    H = Ms + W_MEAN * np.outer(w, w)
    n_var = N * m
    P = np.zeros((n_var, n_var))
    q = np.zeros(n_var)
    for s in np.flatnonzero(in_objective):
        Gs = G[s]
        HG = H @ Gs
        P += Gs.T @ HG
        q += HG.T @ resp.free[s] - W_MEAN * ref[s] * (Gs.T @ w)
    D = np.eye(n_var) - np.eye(n_var, k=-m)  # moves, the first one from the settled duties (deviation 0)
    P += R_MOVE * D.T @ D
    P = 0.5 * (P + P.T)
    # J = x' P x + 2 q' x = |L' x + L^-1 q|^2 + const with P = L L', x the deviation from u0
    L = sla.cholesky(P, lower=True)
    lo = np.tile(-resp.u0, N)
    hi = np.tile(1.0 - resp.u0, N)
    sol = lsq_linear(L.T, -sla.solve_triangular(L, q, lower=True), bounds=(lo, hi), method="bvls",
                     tol=LSQ_TOL, max_iter=LSQ_MAX_ITER)
    if not sol.success:
        raise RuntimeError(f"ramp floor: the bounded least squares did not converge: {sol.message}")
    return np.asarray(np.clip(np.tile(resp.u0, N) + sol.x, 0.0, 1.0).reshape(N, m), dtype=np.float64)


def ramp_floors(case: RampCase, objectives: Sequence[RampObjective] = RAMP_OBJECTIVES, *,
                resolution: str = "test", Ts_s: float = CONTROL_PERIOD_S,
                n_preview: int = PREVIEW_STEPS) -> list[RampFloor]:
    """The floor of ``case`` for each objective (module docstring), from one set of pulse runs.

    Raises
    ------
    ValueError
        An unknown objective, a ramp that does not rise, a period the samples do not divide.
    RuntimeError
        The schedule's least squares did not converge.
    """
    if not (case.end_c > case.start_c and case.rate_c_per_min > 0):
        raise ValueError(f"ramp floor: {case.name!r} must rise (end > start, rate > 0)")
    unknown = [o for o in objectives if o not in RAMP_OBJECTIVES]
    if unknown:
        raise ValueError(f"ramp floor objective must be one of {list(RAMP_OBJECTIVES)}, got {unknown}")
    for sample in (OBJECTIVE_SAMPLE_S, CHECK_SAMPLE_S):
        if abs(Ts_s / sample - round(Ts_s / sample)) > 1e-9:
            raise ValueError(f"ramp floor: the period {Ts_s} s is not a multiple of the {sample} s samples")
    plant = ThermalPlant(settings=PlantSettings(resolution=resolution, convection="variable", cavity="empty"))
    surf = cavity_surface(plant.grid, plant.mold)
    interp = plant.interpolation_matrix(plant.sensor_points_mm)
    control = list(plant.mold.control_indices)
    n_pts = plant.n_sensors
    n_ramp = _n_ramp(case, Ts_s)
    N = n_preview + n_ramp + HOLD_STEPS
    resp = _responses(plant, surf, interp, case.start_c, N, Ts_s)
    G = _predictor(resp, N)
    t_obj = (np.arange(resp.free.shape[0]) + 1) * OBJECTIVE_SAMPLE_S - n_preview * Ts_s
    ref_obj = _reference(case, t_obj)
    in_obj = t_obj >= 0.0
    out = []
    for objective in objectives:
        w = _weights(objective, surf, n_pts, control)
        U = _schedule(resp, G, w, ref_obj, in_obj, N)
        run = _run(plant, resp.T0, U, Ts_s, CHECK_SAMPLE_S, surf, interp)
        predicted = resp.free + np.einsum("szv,v->sz", G, (U - resp.u0).ravel())
        per = round(OBJECTIVE_SAMPLE_S / CHECK_SAMPLE_S)
        sup_err = float(np.max(np.abs(predicted[in_obj] - run[per - 1::per][in_obj])))
        t = (np.arange(run.shape[0]) + 1) * CHECK_SAMPLE_S - n_preview * Ts_s
        ramp = (t >= 0.0) & (t <= n_ramp * Ts_s)
        hold = t > n_ramp * Ts_s
        S, Pts = run[:, :surf.n_nodes], run[:, surf.n_nodes:]
        s_sp = np.array([field_spread(f, surf.area_m2) for f in S])
        s_rg = np.array([field_range(f) for f in S])
        p_sp = np.array([field_spread(p, np.ones(n_pts)) for p in Pts])
        c_sp = np.array([field_spread(p[control], np.ones(len(control))) for p in Pts])
        mean_err = S @ (surf.area_m2 / surf.area_m2.sum()) - _reference(case, t)

        def rms(x: NDArray[np.float64], mask: NDArray[np.bool_]) -> float:
            return float(np.sqrt(np.mean(x[mask] ** 2)))

        out.append(RampFloor(
            case=case.name, objective=objective, Ts_s=Ts_s, n_preview=n_preview, n_ramp=n_ramp, n_hold=HOLD_STEPS,
            resolution=resolution, duties=tuple(tuple(float(x) for x in u) for u in U),
            figures=RampFigures(surface_rms_c=rms(s_sp, ramp), surface_range_max_c=float(s_rg[ramp].max()),
                                points_rms_c=rms(p_sp, ramp), control_rms_c=rms(c_sp, ramp),
                                mean_error_rms_c=rms(mean_err, ramp), hold_surface_rms_c=rms(s_sp, hold),
                                superposition_error_c=sup_err)))
    return out


def ramp_floor(case: RampCase, objective: RampObjective, *, resolution: str = "test") -> RampFloor:
    """The floor of ``case`` for one ``objective`` (:func:`ramp_floors`)."""
    return ramp_floors(case, (objective,), resolution=resolution)[0]


#: Names of the objectives in the report.
_OBJECTIVE_NAMES = {"surface": "the surface spread", "points": "the T1..T14 spread", "control": "the T1..T6 spread"}


def ramp_floor_markdown(floors: Sequence[RampFloor]) -> str:
    """The ramp floors as a markdown section (one table per ramp)."""
    lines = ["## The floor of a whole ramp (finite 2 C/min ramps, `rtmd experiment floor --whole-ramp`)", "",
             ("The duty schedule (one duty per heater per control period, 0..1) that minimises the spread of "
              "the named outputs over a spec ramp and the hold after it, its surface mean held to the reference, "
              "on the high-fidelity plant from the settled surface floor of the first hold, acting up to "
              f"{PREVIEW_STEPS} periods ahead of the ramp (rtmd/experiment/ramp_floor.py: pulse responses "
              "of the plant, superposition, bounded least squares). Every figure is from the plant run under "
              f"that schedule, sampled every {CHECK_SAMPLE_S:g} s: RMS over the ramp's samples, C; `max-min` the "
              f"largest surface max - min on the ramp; `hold` the surface RMS over the {HOLD_STEPS} periods "
              "after it; `superposition` the largest error of the model the schedule was optimised on."), ""]
    for case in dict.fromkeys(f.case for f in floors):
        lines += [f"### {case}", "",
                  ("| schedule minimising | surface RMS | surface max-min | T1..T14 RMS | T1..T6 RMS | "
                   "mean error RMS | hold surface RMS | superposition error |"),
                  "|---|---|---|---|---|---|---|---|"]
        for f in (x for x in floors if x.case == case):
            g = f.figures
            lines.append(f"| {_OBJECTIVE_NAMES[f.objective]} | {g.surface_rms_c:.2f} | {g.surface_range_max_c:.2f} | "
                         f"{g.points_rms_c:.2f} | {g.control_rms_c:.2f} | {g.mean_error_rms_c:.2f} | "
                         f"{g.hold_surface_rms_c:.2f} | {g.superposition_error_c:.2f} |")
        lines.append("")
    return "\n".join(lines)
