"""Steps (c) to (f) on a data set: grey-box fit, held-out validation, zone tunings, artifact and report.

:func:`commission_from_data` is shared by ``rtmd commission`` (on the data it
has just gathered) and ``rtmd identify --from-records`` (on recorded runs).
It writes, into the output folder:

- ``commissioned_rom.npz`` / ``.json``: the :class:`~rtmd.model.rom.ReducedOrderModel`
  that ``[model] rom_path`` loads (same mold fingerprint, same Ts, the prior's
  perturbation groups), with ``extra.sensor_offsets_c`` ({channel: C}),
  ``extra.ambient_c`` (C) and ``extra.commissioning`` (provenance: source,
  data SHA-256, budget, plant hours, fit figures, validation);
- ``commissioned_rom_field.npz`` / ``.json``: its cavity surface map, when the prior has one (the
  prior's map re-tied: :func:`rtmd.model.field.retie_field_map`); the daemon finds it beside the ROM;
- ``pid_tunings.json``: the per-zone tunings and the per-heater ``pid_gains``;
- ``report.md`` and ``report.png``.

Units: C, K, s, duty 0..1.
"""
from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rtmd.commissioning.checks import CheckReport
from rtmd.commissioning.data import Segment, data_digest, split_holdout
from rtmd.commissioning.greybox import (
    COUPLING_PRIOR_SIGMA,
    DEFAULT_HORIZON,
    GAIN_PRIOR_SIGMA,
    GreyBoxFit,
    commissioned_rom,
    fit_greybox,
)
from rtmd.commissioning.tuning import ZoneTuning, pid_gains_per_heater, tune_zones
from rtmd.commissioning.validation import ModelUnderTest, ValidationTable, validate_models
from rtmd.core.atomic import write_text_atomic
from rtmd.estimation.heater_power import effective_ratios
from rtmd.model.rom import HEATER_POWER_RATIO_KEY, ReducedOrderModel
from rtmd.mold import Mold

__all__ = ["CommissionResult", "commission_from_data", "loss_groups_by_face", "rated_equivalent",
           "HOLDOUT_FRACTION", "ROM_NAME", "TUNINGS_FILE", "REPORT_FILE", "FIGURE_FILE"]

#: Fraction of the run held out for validation (its end).
HOLDOUT_FRACTION = 0.25
#: Output names in the folder.
ROM_NAME = "commissioned_rom"
TUNINGS_FILE = "pid_tunings.json"
REPORT_FILE = "report.md"
FIGURE_FILE = "report.png"
#: Shortest held-out piece, control periods (the lag plus a horizon).
MIN_HELDOUT_PERIODS = 12


def rated_equivalent(segment: Segment, ratios: NDArray[np.float64]) -> Segment:
    """``segment`` with its duties as rated-power-equivalent duties rho d (ratios per heater)."""
    return replace(segment, duties=segment.duties * ratios[None, :])


def loss_groups_by_face(mold: Mold) -> tuple[NDArray[np.int_], tuple[str, ...]]:
    """One loss group per block: each channel's group (the face its tip sits behind) and the labels."""
    faces = [tc.face for tc in mold.thermocouples.channels]
    labels = tuple(dict.fromkeys(faces))
    return np.array([labels.index(f) for f in faces], dtype=int), tuple(f"{f} block" for f in labels)


@dataclass
class CommissionResult:
    """Everything steps (c)-(f) produced."""

    rom: ReducedOrderModel
    fit: GreyBoxFit
    validation: ValidationTable
    zones: list[ZoneTuning]
    train: list[Segment]
    held: list[Segment]
    paths: dict[str, Path] = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)


def commission_from_data(segments: Sequence[Segment], prior: ReducedOrderModel, mold: Mold, *,
                         levels_c: NDArray[np.float64], levels_se_c: NDArray[np.float64] | None,
                         fitted: NDArray[np.bool_], out_dir: str | Path, source: str,
                         electrical_ratio: NDArray[np.float64] | None = None, ambient_c: float | None = None,
                         checks: CheckReport | None = None, run_info: dict | None = None,
                         horizon: int = DEFAULT_HORIZON, holdout_fraction: float = HOLDOUT_FRACTION,
                         seed: int = 0, prior_path: str | Path | None = None) -> CommissionResult:
    """Fit, validate, tune and write the artifacts (module docstring).

    Parameters
    ----------
    segments : the data set (Ts samples).
    prior : the FE-derived ROM.
    mold : the mold definition (fingerprint, heaters, sensors).
    levels_c, levels_se_c : each channel's reading at zero rise and its error, C.
    fitted : channels used as outputs.
    out_dir : output folder.
    source : what the data are ("rtmd commission", "records run 3, 4").
    electrical_ratio : per heater the measured real / rated power (current check; NaN: not measured):
        the fit's inputs become rho d, and the ROM carries the ratios (``extra.heater_power_ratio``).
    ambient_c : the ambient if known, C.
    checks : step (a)'s tables (for the report).
    run_info : budget, plant hours, hottest reading, guard cuts, design, wall time (for provenance).
    horizon, holdout_fraction : fit horizon (steps) and held-out fraction.
    seed : data seed recorded in the ROM.
    prior_path : the prior's file, whose surface map beside it is re-tied to the result (None: the
        prior is a shipped ROM; its map is found in the package).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train, held = split_holdout(segments, holdout_fraction, min_samples=MIN_HELDOUT_PERIODS)
    if not held:
        raise ValueError(f"the data ({sum(s.n_samples for s in segments)} periods) are too short to hold out "
                         f"{holdout_fraction:.0%} for validation (at least {MIN_HELDOUT_PERIODS} periods)")
    power_extra: dict[str, dict[str, float]] = {}
    gain_sigma = np.full(len(mold.heater_ids), GAIN_PRIOR_SIGMA)
    if electrical_ratio is not None:
        # the fit works in rated-power-equivalent duties rho d, as the daemon plans and observes (heater
        # power from the currents): the gains are then the heaters' thermal coupling only, and the
        # measured ratios travel with the ROM (the daemon starts from them) instead of being counted
        # twice, once in a gain and again in the daemon's own rho
        rho = effective_ratios(electrical_ratio)
        train = [rated_equivalent(s, rho) for s in train]
        held = [rated_equivalent(s, rho) for s in held]
        measured = np.isfinite(np.asarray(electrical_ratio, dtype=float))
        gain_sigma[measured] = COUPLING_PRIOR_SIGMA
        power_extra = {HEATER_POWER_RATIO_KEY: {h: float(r) for h, r, m in zip(mold.heater_ids, rho, measured,
                                                                                strict=True) if m}}
    groups, labels = loss_groups_by_face(mold)
    fit = fit_greybox(prior, train, fitted=fitted, levels_c=levels_c, levels_se_c=levels_se_c,
                      ambient_c=ambient_c, horizon=horizon, loss_groups=groups, loss_labels=labels,
                      gain_prior_sigma=gain_sigma)
    ids_y, ids_u = list(mold.sensor_ids), list(mold.heater_ids)
    refined = fit.params.model(prior.arx)
    models = [
        ModelUnderTest("shipped", prior.arx, np.full(len(ids_y), float(mold.ambient_c))),
        ModelUnderTest("shipped+ambient", prior.arx, np.full(len(ids_y), fit.ambient_c)),
        ModelUnderTest("commissioned", refined, fit.params.levels_c),
    ]
    validation = validate_models(models, held, channel_ids=ids_y, fitted=fit.fitted)
    digest = data_digest(segments)
    provenance = {
        "source": source, "mold_name": mold.name, "mold_fingerprint": mold.fingerprint(),
        "date": _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat(),
        "data_sha256": digest, "n_segments": len(segments),
        "n_periods": int(sum(s.n_samples for s in segments)), "Ts_s": prior.Ts_s,
        "plant_hours": float(sum(s.n_samples for s in segments) * prior.Ts_s / 3600.0),
        "train_periods": int(sum(s.n_samples for s in train)), "heldout_periods": int(sum(s.n_samples for s in held)),
        "prior_rom": {"created": prior.created, "data_seed": prior.data_seed, "ambient_ref_c": prior.ambient_ref_c,
                      "arrays_sha256": prior.metadata()["arrays_sha256"]},
        "run": run_info or {},
    }
    fit_summary = fit.summary(ids_y, ids_u)
    metrics = {"commissioning": {"fit": fit_summary, "validation": validation.as_dict()}}
    rom = commissioned_rom(prior, fit, mold_fingerprint=mold.fingerprint(), data_seed=seed, metrics=metrics,
                           extra={"commissioning": provenance, "mold_name": mold.name,
                                  "checks": None if checks is None else checks.as_dict(), **power_extra})
    npz, js = rom.save(out / ROM_NAME)
    paths = {"rom_npz": npz, "rom_json": js}
    field_path = _write_field_map(prior, rom, out / ROM_NAME, mold, train, held, fit.params.levels_c, prior_path)
    if field_path is not None:
        paths["field"] = field_path
    zones = tune_zones(mold, rom)
    tunings = {"zones": [z.as_dict() for z in zones], "pid_gains": pid_gains_per_heater(mold, zones),
               "rom": str(js.name),
               "note": "[controller.settings] pid_gains = [Kc duty/K, tau_I s, tau_D s] per heater"}
    tpath = out / TUNINGS_FILE
    write_text_atomic(tpath, json.dumps(tunings, indent=2))
    result = CommissionResult(rom=rom, fit=fit, validation=validation, zones=zones, train=train, held=held,
                              paths={**paths, "tunings": tpath}, provenance=provenance)
    from rtmd.commissioning.report import write_report

    md, png = write_report(out, result, mold=mold, prior=prior, checks=checks,
                           electrical_ratio=electrical_ratio)
    result.paths.update({"report": md, "figure": png})
    return result


def _write_field_map(prior: ReducedOrderModel, rom: ReducedOrderModel, rom_path: Path, mold: Mold,
                     train: Sequence[Segment], held: Sequence[Segment], levels_c: NDArray[np.float64],
                     prior_path: str | Path | None = None) -> Path | None:
    """The cavity surface map of the commissioned ROM beside it (issue 17): the prior's map re-tied
    (:func:`rtmd.model.field.retie_field_map`: the state keeps its meaning), then calibrated where the
    run's thermocouples disagree with it (:func:`rtmd.model.field_identification.calibrate_field_map`,
    kept only if the held-out part agrees better); None when the prior has no map. Returns the map's
    path without suffix."""
    from rtmd.commissioning.greybox import arx_states
    from rtmd.model.field import field_map_for, field_map_path_for, retie_field_map
    from rtmd.model.field_identification import calibrate_field_map

    fmap = field_map_for(prior, prior_path)  # the map beside the prior's file, else the shipped one if it is its
    if fmap is None:
        return None
    fmap = retie_field_map(fmap, prior, rom)

    def stack(segs: Sequence[Segment]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        parts = [arx_states(s, levels_c, rom.r, rom.s) for s in segs]
        return np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])

    fmap = calibrate_field_map(fmap, mold, stack(train), stack(held))
    path = field_map_path_for(rom_path)
    fmap.save(path)
    return path
