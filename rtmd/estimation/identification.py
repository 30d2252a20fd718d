"""The ROM pipeline: excitation -> ARX identification -> state space -> validation (issue 3).

:func:`identify_reference` runs, on the plant of a mold:

1. the identification excitation (:data:`~rtmd.model.excitation.IDENTIFICATION_DESIGN`)
   on the nominal-convection plant (h = 15 W/(m2 K), as the paper);
2. a held-out excitation with another staircase and another seed, same plant;
3. ARX fits (Eq. ARX_eq) for every order pair of :data:`ORDER_CANDIDATES`,
   each checked (stable, physical static gains) and scored by its free-run
   simulation error on the held-out run; the smallest model within
   :data:`ORDER_PARSIMONY` of the best score is chosen;
4. the state space with the perturbation pattern (Eq. ROM_ss_eq_pert): the heater
   groups whose static gain to the control sensors is best conditioned
   (:func:`~rtmd.model.rom.select_perturbation_pattern`), refused if P is not
   detectable from the control sensors;
5. the validation of :func:`validate_s1`: S1's reference profile followed by a
   feedforward + proportional duty on the VARIABLE-convection plant (which the
   ROM never saw); ROM alone vs ROM + perturbation observer vs the plant.

It lives in the estimation layer, above :mod:`rtmd.model` whose ARX fit and state space it
uses, because step 5 needs the observer (:mod:`rtmd.estimation.observer`).

Units: temperatures C, rises K, duties 0..1, times s.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from rtmd import __version__
from rtmd.estimation.observer import PerturbationObserver
from rtmd.model.arx import ArxModel, ModelRefusedError, arx_state_matrices, check_physical, fit_arx, static_gain
from rtmd.model.excitation import (
    IDENTIFICATION_DESIGN,
    VALIDATION_DESIGN,
    ExcitationDesign,
    IdentificationData,
    run_excitation,
)
from rtmd.model.rom import (
    ReducedOrderModel,
    build_statespace,
    perturbation_gain_condition,
    select_perturbation_pattern,
)
from rtmd.mold import Mold
from rtmd.plant.thermal import PlantSettings, ThermalPlant

__all__ = [
    "OrderResult",
    "S1Validation",
    "IdentificationReport",
    "identify",
    "identify_reference",
    "select_orders",
    "validate_s1",
    "s1_reference_c",
    "ORDER_CANDIDATES",
    "ORDER_PARSIMONY",
    "MAX_AUGMENTED_STATES",
    "MAX_PERTURBATION_CONDITION",
    "MIN_RISE_FOR_RELATIVE_K",
    "DEFAULT_SEED",
]

#: (r, s) pairs tried (r output lags, s+1 input terms).
ORDER_CANDIDATES: tuple[tuple[int, int], ...] = tuple((r, s) for r in (1, 2, 3) for s in (1, 2, 3))
#: The smallest model whose held-out error is within this factor of the best is chosen
#: (fewer states: a faster QP and a better-conditioned perturbation observer).
ORDER_PARSIMONY = 1.15
#: Largest augmented state (r n_y + s n_u + n_p) a candidate may have (the MPC must stay fast).
MAX_AUGMENTED_STATES = 150
#: Largest condition number of the static gain from P to the control sensors (detectability).
MAX_PERTURBATION_CONDITION = 1e6
#: Relative errors are evaluated where the true rise is at least this, K (small rises make ratios meaningless).
MIN_RISE_FOR_RELATIVE_K = 20.0
#: Seed of the shipped reference ROM.
DEFAULT_SEED = 20240613
#: Seed offsets: held-out excitation and S1 validation use their own seeds.
_HELDOUT_SEED_OFFSET = 1
_VALIDATION_SEED_OFFSET = 2

#: S1 (spec scenarios.md): ramp 2 C/min to 120 C, hold to 10000 s, ramp to 180 C, hold to 20000 s.
S1_RAMP_C_PER_S = 2.0 / 60.0
S1_FIRST_LEVEL_C = 120.0
S1_FIRST_HOLD_END_S = 10000.0
S1_SECOND_LEVEL_C = 180.0
S1_END_S = 20000.0
#: Proportional gain of the validation duty law on the mean control reading, duty per K.
VALIDATION_KP_PER_K = 0.05


def s1_reference_c(t_s: NDArray[np.float64] | float, start_c: float) -> NDArray[np.float64]:
    """S1's reference temperature at times ``t_s``, C, starting from ``start_c``."""
    t = np.asarray(t_s, dtype=float)
    first = np.minimum(start_c + S1_RAMP_C_PER_S * t, S1_FIRST_LEVEL_C)
    second = np.minimum(S1_FIRST_LEVEL_C + S1_RAMP_C_PER_S * (t - S1_FIRST_HOLD_END_S), S1_SECOND_LEVEL_C)
    return np.where(t < S1_FIRST_HOLD_END_S, first, second)


@dataclass(frozen=True)
class OrderResult:
    """One row of the order table: free-run and one-step errors on held-out data, K."""

    r: int
    s: int
    n_augmented: int
    sim_rms_k: float
    sim_max_k: float
    one_step_rms_k: float
    refused: str = ""

    def as_dict(self) -> dict[str, Any]:
        """JSON-serializable row."""
        return {"r": self.r, "s": self.s, "n_augmented": self.n_augmented, "sim_rms_k": self.sim_rms_k,
                "sim_max_k": self.sim_max_k, "one_step_rms_k": self.one_step_rms_k, "refused": self.refused}


@dataclass(frozen=True)
class S1Validation:
    """ROM alone vs ROM + observer vs the variable-convection plant over S1.

    Attributes
    ----------
    times_s : (N+1,) sample times, s.
    true_c, readings_c : (N+1, 14) plant tip temperatures and readings, C.
    rom_c : ROM alone (open loop from the initial state), C.
    observer_c : observer posterior (all 14 outputs from the measured ones), C.
    prior_c : observer one-step prediction before each update, C (row 0 = posterior at start).
    duties : (N, 20) the duties applied.
    reference_c : (N+1,) S1 reference, C.
    output_ids : channel ids; measured : indices fed to the observer.
    """

    times_s: NDArray[np.float64]
    true_c: NDArray[np.float64]
    readings_c: NDArray[np.float64]
    rom_c: NDArray[np.float64]
    observer_c: NDArray[np.float64]
    prior_c: NDArray[np.float64]
    duties: NDArray[np.float64]
    reference_c: NDArray[np.float64]
    ambient_c: float
    output_ids: tuple[str, ...]
    measured: tuple[int, ...]

    def relative_errors(self, estimate_c: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per channel (max, RMS) of |estimate - true| / true rise, where the true rise >= MIN_RISE_FOR_RELATIVE_K."""
        rise = self.true_c - self.ambient_c
        err = np.abs(estimate_c - self.true_c)
        use = rise >= MIN_RISE_FOR_RELATIVE_K
        rel = np.where(use, err / np.where(use, rise, 1.0), np.nan)
        return np.nanmax(rel, axis=0), np.sqrt(np.nanmean(rel ** 2, axis=0))

    def rms_error_c(self, estimate_c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per channel RMS of estimate - true over the whole run, C."""
        rms: NDArray[np.float64] = np.sqrt(np.mean((estimate_c - self.true_c) ** 2, axis=0))
        return rms

    def summary(self) -> dict[str, Any]:
        """Per-channel figures (JSON-serializable): relative errors of ROM, observer and prediction."""
        rom_max, rom_rms = self.relative_errors(self.rom_c)
        obs_max, obs_rms = self.relative_errors(self.observer_c)
        pri_max, pri_rms = self.relative_errors(self.prior_c)
        virtual = [i for i in range(len(self.output_ids)) if i not in self.measured]
        obs_rms_c = self.rms_error_c(self.observer_c)
        rom_rms_c = self.rms_error_c(self.rom_c)
        return {
            "channels": list(self.output_ids),
            "rom_max_rel": rom_max.tolist(), "rom_rms_rel": rom_rms.tolist(),
            "observer_max_rel": obs_max.tolist(), "observer_rms_rel": obs_rms.tolist(),
            "prediction_max_rel": pri_max.tolist(), "prediction_rms_rel": pri_rms.tolist(),
            "rom_rms_c": rom_rms_c.tolist(), "observer_rms_c": obs_rms_c.tolist(),
            "rom_worst_max_rel": float(np.max(rom_max)), "observer_worst_max_rel": float(np.max(obs_max)),
            "prediction_worst_max_rel": float(np.max(pri_max)),
            "virtual_rms_c": float(np.sqrt(np.mean(obs_rms_c[virtual] ** 2))) if virtual else float("nan"),
            "virtual_worst_rms_c": float(np.max(obs_rms_c[virtual])) if virtual else float("nan"),
            "min_rise_for_relative_k": MIN_RISE_FOR_RELATIVE_K,
        }


@dataclass
class IdentificationReport:
    """What :func:`identify_reference` measured: the order table, the choice, timings and validation."""

    orders: list[OrderResult]
    chosen: tuple[int, int]
    perturbation_condition: float
    static_check: dict[str, Any]
    data: dict[str, Any]
    timings_s: dict[str, Any] = field(default_factory=dict)
    validation: S1Validation | None = None

    def order_table(self) -> str:
        """The order table as fixed-width text."""
        lines = [" r  s  states  free-run RMS K  free-run max K  one-step RMS K  status"]
        for o in self.orders:
            status = "refused: " + o.refused if o.refused else ("chosen" if (o.r, o.s) == self.chosen else "ok")
            lines.append(f"{o.r:2d} {o.s:2d} {o.n_augmented:7d} {o.sim_rms_k:15.3f} {o.sim_max_k:15.3f} "
                         f"{o.one_step_rms_k:15.3f}  {status}")
        return "\n".join(lines)

    def validation_table(self) -> str:
        """Per-channel validation figures over S1 as fixed-width text (percent and C)."""
        if self.validation is None:
            return "(no validation run)"
        v = self.validation.summary()
        lines = ["chan  ROM max %  ROM RMS %  obs max %  obs RMS %  pred max %  ROM RMS C  obs RMS C"]
        for i, ch in enumerate(v["channels"]):
            tag = "" if i in self.validation.measured else "  (virtual)"
            lines.append(f"{ch:>4} {100 * v['rom_max_rel'][i]:10.2f} {100 * v['rom_rms_rel'][i]:10.2f} "
                         f"{100 * v['observer_max_rel'][i]:10.2f} {100 * v['observer_rms_rel'][i]:10.2f} "
                         f"{100 * v['prediction_max_rel'][i]:11.2f} {v['rom_rms_c'][i]:10.3f} "
                         f"{v['observer_rms_c'][i]:10.3f}{tag}")
        lines.append(f"worst max relative error: ROM alone {100 * v['rom_worst_max_rel']:.2f} %, "
                     f"ROM + observer {100 * v['observer_worst_max_rel']:.2f} % "
                     f"(one-step prediction {100 * v['prediction_worst_max_rel']:.2f} %)")
        lines.append(f"virtual nodes T7..T14 from T1..T6: RMS {v['virtual_rms_c']:.3f} C "
                     f"(worst channel {v['virtual_worst_rms_c']:.3f} C)")
        return "\n".join(lines)

    def metrics(self) -> dict[str, Any]:
        """JSON-serializable figures stored in the ROM metadata."""
        out = {"orders": [o.as_dict() for o in self.orders], "chosen": list(self.chosen),
               "perturbation_condition": self.perturbation_condition, "static_check": self.static_check,
               "timings_s": self.timings_s}
        if self.validation is not None:
            out["validation_s1"] = self.validation.summary()
        return out


ProgressFn = Callable[[str, int, int], None]


def _score(model: ArxModel, data: IdentificationData) -> tuple[float, float, float]:
    """Free-run RMS and max error against the noiseless held-out run, and one-step RMS against its readings, K."""
    y_true = data.y_true_c - data.ambient_c
    y_meas = data.y_rise_k
    L = model.lag
    sim = model.simulate(y_true[:L + 1], data.u)
    err = sim[L + 1:] - y_true[L + 1:]
    one = model.predict_one_step(y_meas[:-1], data.u)
    err1 = one - y_meas[L + 1:]
    return float(np.sqrt(np.mean(err ** 2))), float(np.max(np.abs(err))), float(np.sqrt(np.mean(err1 ** 2)))


def select_orders(train: list[IdentificationData], heldout: IdentificationData, *, output_ids: list[str],
                  input_ids: list[str], n_p: int,
                  candidates: tuple[tuple[int, int], ...] = ORDER_CANDIDATES,
                  progress: ProgressFn | None = None) -> tuple[list[OrderResult], tuple[int, int], ArxModel]:
    """Fit every candidate order, check it, score it on held-out data; pick the smallest near the best.

    Returns
    -------
    (order table, chosen (r, s), chosen ARX model)

    Raises
    ------
    ModelRefusedError
        If every candidate was refused (the messages are in the error).
    """
    experiments = [(d.y_rise_k, d.u) for d in train]
    n_y, n_u = len(output_ids), len(input_ids)
    rows: list[OrderResult] = []
    models: dict[tuple[int, int], ArxModel] = {}
    for k, (r, s) in enumerate(candidates):
        n_aug = r * n_y + s * n_u + n_p
        if n_aug > MAX_AUGMENTED_STATES:
            rows.append(OrderResult(r, s, n_aug, math.nan, math.nan, math.nan,
                                    refused=f"{n_aug} augmented states > {MAX_AUGMENTED_STATES}"))
            continue
        model = fit_arx(experiments, r, s)
        try:
            check_physical(*arx_state_matrices(model), output_ids=output_ids, input_ids=input_ids)
        except ModelRefusedError as err:
            rows.append(OrderResult(r, s, n_aug, *_score(model, heldout),
                                    refused=str(err).removeprefix("model refused: ")))
        else:
            rows.append(OrderResult(r, s, n_aug, *_score(model, heldout)))
            models[(r, s)] = model
        if progress is not None:
            progress("orders", k + 1, len(candidates))
    accepted = [o for o in rows if not o.refused]
    if not accepted:
        raise ModelRefusedError("every candidate order was refused: "
                                + "; ".join(f"r={o.r} s={o.s}: {o.refused}" for o in rows))
    best = min(o.sim_rms_k for o in accepted)
    near = [o for o in accepted if o.sim_rms_k <= ORDER_PARSIMONY * best]
    pick = min(near, key=lambda o: (o.n_augmented, o.sim_rms_k))
    return rows, (pick.r, pick.s), models[(pick.r, pick.s)]


def validate_s1(rom: ReducedOrderModel, mold: Mold, *, resolution: str = "test", seed: int = 0,
                observer_kwargs: dict[str, Any] | None = None, progress: ProgressFn | None = None) -> S1Validation:
    """Follow S1's profile on the variable-convection plant; compare ROM alone and ROM + observer.

    The duty is the same on every heater: a feedforward (the ROM's static gain
    for the hold, the plant's heat capacity for the ramp) plus a proportional
    term on the mean control reading, clipped to 0..1. The ROM runs open loop
    from ambient on those duties; the observer (:class:`PerturbationObserver`,
    default tuning unless ``observer_kwargs``) sees only the control readings.
    """
    plant = ThermalPlant(mold, PlantSettings(resolution=resolution, convection="variable", seed=seed))
    ss = rom.statespace
    Ts = ss.Ts_s
    n = int(round(S1_END_S / Ts))
    ctrl = list(mold.control_indices)
    amb = plant.ambient_c
    times = np.arange(n + 1, dtype=np.float64) * Ts
    ref = s1_reference_c(times, amb)
    G = static_gain(ss.A, ss.B, ss.C)
    gain_uniform = float(np.mean(G[ctrl].sum(axis=1)))         # K of rise per unit duty on all heaters
    rated_total = float(np.sum(mold.rated_power_w))
    capacity = plant.total_capacity_j_k
    aug = rom.augmented()
    obs = PerturbationObserver(aug, measured=ctrl, ambient_c=amb, **(observer_kwargs or {}))
    n_u = ss.B.shape[1]
    readings = [plant.readings()]
    truth = [plant.true_sensor_temperatures()]
    est0 = obs.initialize(readings[0][ctrl], np.zeros(n_u))
    post = [est0.temperatures_c]
    prior = [est0.temperatures_c]
    duties = np.empty((n, n_u))
    for k in range(n):
        slope = (ref[k + 1] - ref[k]) / Ts
        ff = (ref[k + 1] - amb) / gain_uniform + capacity * slope / rated_total
        u = float(np.clip(ff + VALIDATION_KP_PER_K * (ref[k] - np.mean(readings[-1][ctrl])), 0.0, 1.0))
        duties[k] = u
        x_prior = obs.predict(duties[k])
        prior.append(aug.C_m @ x_prior + amb)
        plant.step(duties[k], Ts)
        readings.append(plant.readings())
        truth.append(plant.true_sensor_temperatures())
        post.append(obs.update(readings[-1][ctrl], duties[k]).temperatures_c)
        if progress is not None:
            progress("validation", k + 1, n)
    x = np.zeros(ss.n_states)
    rom_c = [ss.C @ x + amb]
    for k in range(n):
        x = ss.A @ x + ss.B @ duties[k]
        rom_c.append(ss.C @ x + amb)
    return S1Validation(times_s=times, true_c=np.asarray(truth), readings_c=np.asarray(readings),
                        rom_c=np.asarray(rom_c), observer_c=np.asarray(post), prior_c=np.asarray(prior),
                        duties=duties, reference_c=ref, ambient_c=amb, output_ids=tuple(mold.sensor_ids),
                        measured=tuple(ctrl))


#: Convection of the identification plant: the paper's constant h, or the mold's laws linearised.
IdentificationConvection = Literal["nominal", "linearised"]


def identify(mold: Mold, *, resolution: str = "test", seed: int = DEFAULT_SEED,
             design: ExcitationDesign = IDENTIFICATION_DESIGN, heldout_design: ExcitationDesign = VALIDATION_DESIGN,
             validate: bool = True, convection: IdentificationConvection = "nominal",
             progress: ProgressFn | None = None) -> tuple[ReducedOrderModel, IdentificationReport]:
    """Excitation, order selection, state space and (optionally) S1 validation for ``mold``.

    Parameters
    ----------
    mold : the mold definition.
    resolution : plant resolution ("test", "coarse", "paper").
    seed : seed of the identification excitation and plant noise (held-out and validation use seed+1, seed+2).
    design, heldout_design : excitation designs of the identification and held-out runs.
    validate : run :func:`validate_s1` and store its figures in the ROM metadata.
    convection : the losses of the plant the data come from: "nominal" (the paper's constant
        h = 15 W/(m2 K), the shipped ROM) or "linearised" (the mold's convection laws frozen near the
        operating range, per face group: linear data with the mold's own losses; docs/rom.md).
    progress : called as ``progress(stage, done, total)``.

    Returns
    -------
    (ReducedOrderModel, IdentificationReport)

    Raises
    ------
    ModelRefusedError
        Every order refused, or P not detectable from the control sensors.
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def stage(name: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda k, n: progress(name, k, n))

    def run(d: ExcitationDesign, s: int, name: str) -> IdentificationData:
        plant = ThermalPlant(mold, PlantSettings(resolution=resolution, convection=convection, seed=s))
        return run_excitation(plant, d, seed=s, progress=stage(name))

    if convection not in ("nominal", "linearised"):
        raise ValueError(f"identification convection must be 'nominal' or 'linearised', got {convection!r}")

    data_id = run(design, seed, "excitation")
    data_ho = run(heldout_design, seed + _HELDOUT_SEED_OFFSET, "held-out excitation")
    timings["data_generation_s"] = time.perf_counter() - t0
    output_ids, input_ids = list(mold.sensor_ids), list(mold.heater_ids)
    ctrl = list(mold.control_indices)
    t1 = time.perf_counter()
    rows, chosen, arx = select_orders([data_id], data_ho, output_ids=output_ids, input_ids=input_ids,
                                      n_p=len(ctrl), progress=progress)
    timings["order_selection_s"] = time.perf_counter() - t1
    A, B, C = arx_state_matrices(arx)
    pattern, labels, _ = select_perturbation_pattern(mold, static_gain(A, B, C)[ctrl])
    ss = build_statespace(arx, pattern, Ts_s=design.Ts_s, output_ids=output_ids, input_ids=input_ids)
    static = check_physical(ss.A, ss.B, ss.C, output_ids=output_ids, input_ids=input_ids)
    cond = perturbation_gain_condition(ss, ctrl)
    if not cond < MAX_PERTURBATION_CONDITION:
        raise ModelRefusedError(f"model refused: perturbations {labels} are not detectable from the control "
                                f"sensors (condition number of their static gain {cond:.3g} >= "
                                f"{MAX_PERTURBATION_CONDITION:.0e})")
    report = IdentificationReport(orders=rows, chosen=chosen, perturbation_condition=cond, static_check=static,
                                  data={"identification": data_id.summary(), "heldout": data_ho.summary()},
                                  timings_s=timings)
    rom = ReducedOrderModel(statespace=ss, arx=arx, pattern=pattern, perturbation_labels=tuple(labels),
                            mold_fingerprint=mold.fingerprint(), ambient_ref_c=data_id.ambient_c, data_seed=seed,
                            metrics={}, package_version=__version__,
                            extra={"resolution": resolution, "data": report.data, "mold_name": mold.name,
                                   "convection": convection})
    if validate:
        t2 = time.perf_counter()
        report.validation = validate_s1(rom, mold, resolution=resolution, seed=seed + _VALIDATION_SEED_OFFSET,
                                        progress=progress)
        timings["validation_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    rom = ReducedOrderModel(statespace=ss, arx=arx, pattern=pattern, perturbation_labels=tuple(labels),
                            mold_fingerprint=mold.fingerprint(), ambient_ref_c=data_id.ambient_c, data_seed=seed,
                            metrics=report.metrics(), package_version=__version__, extra=rom.extra)
    return rom, report


def identify_reference(mold: Mold, *, resolution: str = "test", seed: int = DEFAULT_SEED,
                       convection: IdentificationConvection = "nominal",
                       progress: ProgressFn | None = None) -> tuple[ReducedOrderModel, IdentificationReport]:
    """The shipped ROM's recipe: :func:`identify` with the default designs, validated on S1
    (``convection`` "nominal", the paper's; "linearised" makes the alternative of docs/rom.md)."""
    return identify(mold, resolution=resolution, seed=seed, validate=True, convection=convection, progress=progress)
