"""The common interface of every controller: inputs, result, settings, protocol, factory.

All controllers (the three MPC variants of the paper's section "Control
architectures" and the decentralized PID baseline) are pure objects: built once
from the mold, the ROM and the settings, then ``step(inputs) -> ControlResult``
once per control period Ts. They never touch time, sockets or files.

Units: temperatures in C (rises above ambient in K inside the model), duties as
fractions 0..1 of each heater's rated power, powers in W, times in s.

Reference convention: ``ControlInputs.reference_c[k]`` is the reference
temperature at time t + (k + 1) Ts, i.e. aligned with the MPC's predicted
outputs Y = [Y_{t+1}; ...; Y_{t+Np}] of Eq. MPC_eq.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol, cast, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from rtmd.control.corner_cost import CORNER_WEIGHT
from rtmd.control.field_cost import FIELD_MEAN_WEIGHT, FIELD_RAMP_FACTOR, FIELD_SPREAD_WEIGHT
from rtmd.control.solver_defaults import (
    OSQP_EPS_ABS,
    OSQP_EPS_REL,
    OSQP_MAX_ITER,
    OSQP_POLISHING,
    OSQP_TIME_LIMIT_S,
)
from rtmd.estimation.estimate import ObserverEstimate

if TYPE_CHECKING:
    from rtmd.model.statespace import AugmentedModel
    from rtmd.mold import Mold

__all__ = [
    "ControlInputError",
    "ControlInputs",
    "ControlResult",
    "Controller",
    "ControllerSettings",
    "CONTROLLER_NAMES",
    "build_controller",
    "check_model_matches_mold",
    "validate_common_inputs",
    "STATUS_SOLVED",
    "STATUS_FALLBACK",
]

#: Names accepted by :func:`build_controller`.
CONTROLLER_NAMES: tuple[str, ...] = ("pid", "standard", "extended", "symmetric")
#: The controllers whose cost weighs the virtual nodes, and so the surface field by default (issue 17).
FIELD_COST_VARIANTS: tuple[str, ...] = ("extended", "symmetric")
#: ``ControlResult.status`` of an optimal (or, for PID, normal) step.
STATUS_SOLVED = "solved"
#: ``ControlResult.status`` when the solver failed and the shifted previous plan was applied.
STATUS_FALLBACK = "fallback"


class ControlInputError(ValueError):
    """Bad controller input (NaN in the state or reference, wrong shape, short reference, ...).

    Raised before any duty is computed: a controller that raises emits nothing.
    """


@dataclass(frozen=True)
class ControlInputs:
    """What a controller receives each cycle.

    Attributes
    ----------
    estimate : the observer's posterior (required by the MPC variants; the PID
        uses it only to replace an invalid reading), or None.
    readings_c : (n_outputs,) thermocouple readings, C, NaN where invalid.
    valid : (n_outputs,) which readings are valid.
    reference_c : (>= Np,) reference temperature, C; element k is the reference at
        t + (k + 1) Ts, the same for all outputs.
    u_prev : (n_inputs,) duties applied during the last cycle, 0..1.
    umax : (n_inputs,) per-heater maximum duty 0..1 (0 for a failed heater).
    intersample_reference_c : optional (Np n + 1,) the reference at t + m Ts / n, m = 0..Np n
        (n >= 2 substeps; m = 0 now), C: for the MPC's corner cost (rtmd/control/corner_cost.py);
        None: the reference between instants is not known (no corner cost).
    """

    estimate: ObserverEstimate | None
    readings_c: NDArray[np.float64]
    valid: NDArray[np.bool_]
    reference_c: NDArray[np.float64]
    u_prev: NDArray[np.float64]
    umax: NDArray[np.float64]
    intersample_reference_c: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class ControlResult:
    """What a controller returns each cycle.

    Attributes
    ----------
    duties : (n_inputs,) duties to apply, 0..1, satisfying all hard constraints.
    status : "solved" or "fallback" (solver failure: previous plan shifted and clipped).
    iterations : solver iterations (OSQP ADMM iterations, Hildreth sweeps; 0 for PID).
    solve_time_s : wall time of the optimisation (or PID update), s.
    predicted_c : (Np, n_outputs) predicted temperatures, C, or None (PID).
    cost : value of the MPC cost J (Eq. MPC_optim / MPC_ext_optim) of the applied plan, or None.
    fallback : True when ``status == "fallback"``.
    message : human-readable detail (solver status, relaxed constraints, ...).
    """

    duties: NDArray[np.float64]
    status: str
    iterations: int
    solve_time_s: float
    predicted_c: NDArray[np.float64] | None
    cost: float | None
    fallback: bool
    message: str = ""


@runtime_checkable
class Controller(Protocol):
    """Life cycle shared by all controllers: build once, then ``step`` every Ts.

    ``model_based``: the controller plans with the ROM, whose inputs are duties of heaters at their
    rated power; the daemon then hands it rated-power-equivalent duties (each heater's duty times
    its real / rated power, :mod:`rtmd.estimation.heater_power`) and writes its plan back as duties.
    A controller without a model (the PID) gets and gives plain duties: its feedback absorbs a
    heater's tolerance, and its bumpless transfer compares the duty in force with its own output.

    ``wants_intersample_reference``: the controller weighs the reference between the control instants
    (the MPC's corner cost, :mod:`rtmd.control.corner_cost`); the daemon then also hands it
    ``ControlInputs.intersample_reference_c``.
    """

    model_based: bool

    @property
    def wants_intersample_reference(self) -> bool:
        """Whether ``step`` wants ``ControlInputs.intersample_reference_c`` (see above)."""
        ...

    def step(self, inputs: ControlInputs) -> ControlResult:
        """Compute the duties for this cycle (raises :class:`ControlInputError` on bad input)."""
        ...

    def prepare(self, inputs: ControlInputs) -> bool:
        """Ready, off the control path, what a later ``step`` of ``inputs`` will need (the MPC: the QP
        structure of a new ramp pattern or corner); True if anything was built. Changes nothing that
        ``step`` reads otherwise, so it may run in another thread; raises as ``step`` would."""
        ...

    def reset(self) -> None:
        """Forget the internal state (plan, integrators) as if just built."""
        ...

    def get_state(self) -> dict[str, Any]:
        """JSON-serializable internal state, for checkpoints."""
        ...

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by :meth:`get_state` (raises ValueError if it does not fit)."""
        ...


class ControllerSettings(BaseModel):
    """Validated controller settings (paper defaults: Np = 6, Q = 1, R = 0.01).

    Weight scaling: ``q_weight`` multiplies squared tracking errors in C (= K),
    ``r_weight`` multiplies squared duty increments in duty fractions (0..1) of
    each heater's rated power, as ``shared/spec/scenarios.md`` fixes for the
    paper's Q = 1, R = 0.01. With these units a duty step of 0.1 (10 % of a
    heater's rating) costs 0.01 x 0.1^2 = 1e-4, as much as a 0.01 C error on one
    output for one step.

    ``split_weight`` (default 0.01) adds ``split_weight * sum_k ||U_k - mean(U_k)||^2``
    over the control horizon. With ``r_weight > 0`` alone the Hessian G'QG + R is
    positive definite, but its smallest eigenvalue (5.8e-4 on the shipped ROM,
    condition ~1e6) belongs to the power splits between the 20 heaters that the 6
    sensors cannot see; the QP's answer along them then depends on the solver and
    its stopping point (the standard MPC's S1 indicators differed by up to 1.0 C
    between OSQP, OSQP polished and Hildreth). The penalty pins those splits toward
    even duties and makes the problem well conditioned: the three solvers then
    agree within 0.01 C (``rtmd experiment reproducibility``).

    Every number must be finite (``q_weight = inf`` is refused naming the key).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    horizon: int = Field(default=6, ge=1, le=200, description="prediction horizon Np, steps")
    control_horizon: int | None = Field(
        default=None, ge=1, le=200, description="control horizon Nc <= Np (moves blocked after Nc); None = Np")
    q_weight: float = Field(default=1.0, gt=0, description="Q on tracking error, per C^2")
    q_virtual_weight: float | None = Field(
        default=None, ge=0, description="Q on the virtual nodes (extended variants); None = q_weight")
    r_weight: float = Field(default=0.01, gt=0, description="R on duty increments, per (duty fraction)^2")
    split_weight: float = Field(default=0.01, ge=0, description="penalty on U_k - mean(U_k), per duty^2")
    rate_limit: float | None = Field(default=None, gt=0, le=1, description="max |dU| per cycle, duty/cycle")
    power_limit_w: float | None = Field(default=None, gt=0, description="total power limit W; None = sum rated")
    solver: Literal["osqp", "hildreth"] = "osqp"
    osqp_eps_abs: float = Field(default=OSQP_EPS_ABS, gt=0, lt=1, description="OSQP eps_abs (exact refinement follows)")
    osqp_eps_rel: float = Field(default=OSQP_EPS_REL, gt=0, lt=1, description="OSQP eps_rel (exact refinement follows)")
    osqp_time_limit_s: float = Field(default=OSQP_TIME_LIMIT_S, gt=0, description="OSQP wall-time limit per solve, s")
    osqp_max_iter: int = Field(default=OSQP_MAX_ITER, ge=1)
    osqp_polishing: bool = Field(default=OSQP_POLISHING, description="OSQP's own polish (superseded by refine_exact)")
    refine_exact: bool = Field(default=True, description="finish each solve with the exact active-set refinement")
    warm_start: bool = Field(default=True, description="warm start OSQP from the previous plan shifted")
    warm_start_dual: bool = Field(default=True, description="also warm start the duals (shifted)")
    hildreth_max_sweeps: int = Field(default=1000, ge=1)
    hildreth_tol: float = Field(default=1e-11, gt=0, lt=1, description="dual change / primal violation tol")
    field_cost: bool | None = Field(
        default=None, description="MPC: add the cavity surface field's spread and mean-tracking cost (issue 17; "
                                  "needs the ROM's field map, rtmd/control/field_cost.py). None: the daemon turns "
                                  "it on for the extended and symmetric MPC when the ROM has a field map "
                                  "(rtmd.daemon.service.build_components); a controller built directly takes "
                                  "None as off")
    field_spread_weight: float = Field(default=FIELD_SPREAD_WEIGHT, ge=0,
                                       description="q_s on the squared area-weighted surface spread, per C^2 per step")
    field_mean_weight: float = Field(default=FIELD_MEAN_WEIGHT, ge=0,
                                     description="q_m on the squared surface-mean error, per C^2 per step")
    field_ramp_factor: float = Field(default=FIELD_RAMP_FACTOR, ge=0, le=1,
                                     description="factor on q_s and q_m at predicted instants where the "
                                                 "reference moves (ramps), 0..1")
    corner_weight: float = Field(default=CORNER_WEIGHT, ge=0,
                                 description="MPC: q_c on the outputs interpolated between two control instants "
                                             "at the reference's corners there (a ramp ending between instants), "
                                             "per C^2 per corner sample (rtmd/control/corner_cost.py; default "
                                             "the paper's Q); 0: off")
    field_map_path: str | None = Field(
        default=None, description="field map artifact (without suffix) of the ROM; None = the shipped one")
    sample_time_s: float | None = Field(
        default=None, gt=0, description="control period, s; None = the model's Ts (required for PID w/o model)")
    pid_tuning: Literal["simc", "lambda"] = "simc"
    pid_tau_c_s: float | None = Field(
        default=None, gt=0, description="closed-loop time constant, s; None = rule default (SIMC: theta)")
    pid_derivative: bool = Field(
        default=False, description="add derivative tau_D = theta/3 (improved SIMC); off by default: theta/3 "
                                   "(35-65 s on the reference mold) is below Ts = 200 s, the sampled derivative "
                                   "only kicks (S1 true ref,global 1.20 C with it, 1.02 C without)")
    pid_derivative_filter_n: float = Field(default=10.0, gt=0, description="derivative filter N (tau_f = tau_D/N)")
    pid_feedforward: bool = Field(
        default=True, description="ramp feedforward (r - T_amb + (T_ar - Ts) dr/dt) / K from the tuning fit")
    pid_gains: tuple[tuple[float, ...], ...] | None = Field(
        default=None, description="explicit (Kc duty/K, tau_I s, tau_D s[, K K/duty, T_ar s]) per heater, as "
                                  "rtmd.control.tuning.tune_zones_from_data gives them; None = tune from the model")

    @model_validator(mode="after")
    def _check(self) -> ControllerSettings:
        if self.control_horizon is not None and self.control_horizon > self.horizon:
            raise ValueError(f"control_horizon {self.control_horizon} exceeds horizon {self.horizon}")
        if self.pid_gains is not None:
            for k, g in enumerate(self.pid_gains):
                if len(g) not in (3, 5):
                    raise ValueError(f"pid_gains[{k}] has {len(g)} numbers: need (Kc, tau_I, tau_D) or "
                                     f"(Kc, tau_I, tau_D, K, T_ar)")
                kc, ti, td = g[:3]
                if not (np.isfinite(g).all() and kc >= 0 and ti > 0 and td >= 0):
                    raise ValueError(f"pid_gains[{k}] = {tuple(g)}: need Kc >= 0, tau_I > 0, tau_D >= 0")
                if len(g) == 5 and not (g[3] > 0 and g[4] >= 0):
                    raise ValueError(f"pid_gains[{k}] = {tuple(g)}: need the feedforward gain K > 0 and T_ar >= 0")
        return self

    @property
    def nc(self) -> int:
        """Control horizon Nc (``control_horizon`` or Np)."""
        return self.control_horizon if self.control_horizon is not None else self.horizon


def check_model_matches_mold(mold: Mold, model: AugmentedModel) -> None:
    """Raise ValueError unless the model's inputs/outputs are the mold's heaters/thermocouples, in order."""
    heaters = list(mold.heater_ids)
    sensors = list(mold.sensor_ids)
    if model.n_inputs != len(heaters):
        raise ValueError(f"model has {model.n_inputs} inputs but the mold has {len(heaters)} heaters")
    if model.n_outputs != len(sensors):
        raise ValueError(f"model has {model.n_outputs} outputs but the mold has {len(sensors)} thermocouples")
    if tuple(model.input_ids) != tuple(heaters):
        raise ValueError(f"model input_ids {list(model.input_ids)} do not match the mold heaters {heaters}")
    if tuple(model.output_ids) != tuple(sensors):
        raise ValueError(f"model output_ids {list(model.output_ids)} do not match the mold sensors {sensors}")
    shapes = {"A_m": model.A_m.shape, "B_m": model.B_m.shape, "C_m": model.C_m.shape}
    n = model.n_states
    if shapes["A_m"] != (n, n) or shapes["B_m"][0] != n or shapes["C_m"][1] != n:
        raise ValueError(f"inconsistent augmented model shapes {shapes}")
    for name in ("A_m", "B_m", "C_m"):
        if not np.all(np.isfinite(getattr(model, name))):
            raise ValueError(f"model matrix {name} contains non-finite values")


def _vector(value: object, name: str, n: int) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ControlInputError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def validate_common_inputs(
    inputs: ControlInputs, *, n_outputs: int, n_inputs: int, horizon: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Check the parts of ``inputs`` every controller uses; return (reference_c[:horizon], u_prev, umax).

    Raises
    ------
    ControlInputError
        Reference shorter than ``horizon`` or non-finite; ``u_prev``/``umax`` of the wrong
        length, non-finite or outside 0..1; ``readings_c``/``valid`` of the wrong length; a
        reading flagged valid that is not finite.
    """
    ref = np.asarray(inputs.reference_c, dtype=np.float64).reshape(-1)
    if ref.size < horizon:
        raise ControlInputError(f"reference_c has {ref.size} steps, the horizon needs {horizon}")
    ref = ref[:horizon]
    if not np.all(np.isfinite(ref)):
        raise ControlInputError(f"reference_c contains NaN/inf at steps {np.flatnonzero(~np.isfinite(ref)).tolist()}")
    u_prev = _vector(inputs.u_prev, "u_prev", n_inputs)
    umax = _vector(inputs.umax, "umax", n_inputs)
    for name, arr in (("u_prev", u_prev), ("umax", umax)):
        bad = ~np.isfinite(arr) | (arr < 0) | (arr > 1)
        if bad.any():
            raise ControlInputError(f"{name} must be finite duties in 0..1; "
                                    f"bad at indices {np.flatnonzero(bad).tolist()}")
    readings = _vector(inputs.readings_c, "readings_c", n_outputs)
    valid = np.asarray(inputs.valid, dtype=bool)
    if valid.shape != (n_outputs,):
        raise ControlInputError(f"valid must have shape ({n_outputs},), got {valid.shape}")
    bad = valid & ~np.isfinite(readings)
    if bad.any():
        raise ControlInputError(f"readings_c flagged valid but not finite at indices {np.flatnonzero(bad).tolist()}")
    return ref, u_prev, umax


def build_controller(
    name: str, mold: Mold, model: AugmentedModel | None, settings: ControllerSettings | None = None
) -> Controller:
    """Build a controller by name: "pid", "standard", "extended" or "symmetric".

    Parameters
    ----------
    name : controller name (see :data:`CONTROLLER_NAMES`).
    mold : the mold definition (heaters, thermocouples, mirror pairs, rated powers).
    model : the ROM in augmented form (Eq. ROM_ss_eq_ext); required by the MPC variants and
        by the PID unless ``settings.pid_gains`` is given.
    settings : controller settings; None = defaults.

    Raises
    ------
    ValueError
        Unknown name, missing model, or a model whose dimensions do not match the mold.
    """
    settings = settings if settings is not None else ControllerSettings()
    if name not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {name!r}; expected one of {list(CONTROLLER_NAMES)}")
    if model is not None:
        check_model_matches_mold(mold, model)
    if name == "pid":
        from rtmd.control.pid import PIDController

        return PIDController(mold=mold, model=model, settings=settings)
    if model is None:
        raise ValueError(f"the {name} MPC needs a ROM (model=None given)")
    from rtmd.control.mpc import MPCController, MPCVariant

    variant = cast("MPCVariant", name)  # one of CONTROLLER_NAMES other than "pid": an MPC variant
    return MPCController(mold=mold, model=model, settings=settings, variant=variant)
