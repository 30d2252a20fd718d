"""Fitting the ROM's surface field map (issue 17): the plant's surface regressed on the ROM state.

See :mod:`rtmd.model.field` for the map and the method: C_f is a ridge least-squares regression of
the plant's true cavity surface field on the ROM state X_t built from the true tip temperatures and
the duties over the ROM's own identification excitation; the ridge weight is the one among
:data:`FIELD_RIDGE_CANDIDATES` with the smallest held-out error with the noisy readings in the state.

Units: rises K, temperatures C, duties 0..1.
"""
from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from rtmd import __version__
from rtmd.model.excitation import (
    IDENTIFICATION_DESIGN,
    VALIDATION_DESIGN,
    IdentificationData,
    run_excitation,
)
from rtmd.model.field import FieldMap, model_digest, rom_digest
from rtmd.model.rom import ReducedOrderModel
from rtmd.mold import Mold
from rtmd.plant.surface import FACES, CavitySurface, cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

__all__ = ["FIELD_RIDGE_CANDIDATES", "HELDOUT_SEED_OFFSET", "CALIBRATION_LENGTH_MM", "CALIBRATION_NULL_WEIGHT",
           "CALIBRATION_MAX_GAIN", "calibrate_field_map", "thermocouple_weights", "field_regressors",
           "fit_field_map", "identify_field"]

#: Ridge weights tried (relative to unit-RMS regressors and per sample); the held-out error picks one.
FIELD_RIDGE_CANDIDATES: tuple[float, ...] = (1e-8, 1e-7, 1e-6, 1e-5)
#: Seed offset of the held-out excitation (as the ROM's identification).
HELDOUT_SEED_OFFSET = 1
#: Reach of one thermocouple's calibration over its face, mm (Gaussian kernel; about their spacing).
CALIBRATION_LENGTH_MM = 80.0
#: Kernel weight of "no correction" at every node: far from the thermocouples (their kernels summing
#: to much less than it) the correction fades to none.
CALIBRATION_NULL_WEIGHT = 0.5
#: Relative ridge on each thermocouple's gain: a gain its data do not pin stays near 0.
CALIBRATION_RIDGE = 1e-3
#: Largest relative correction of a thermocouple's rise (beyond it: a fault, not a calibration).
CALIBRATION_MAX_GAIN = 0.2
#: Nodes a thermocouple's map value is interpolated from (inverse distance, same face).
_TC_NODES = 4


def field_regressors(data: IdentificationData, r: int, s: int, *, truth: bool = True
                     ) -> tuple[NDArray[np.float64], int]:
    """The ROM state X_t (rows) of a data set and the first sample index it starts at.

    X_t = [Y_t; ...; Y_{t-r+1}; U_{t-1}; ...; U_{t-s}] (Eq. ROM_ss_eq) with Y the rises above the
    data's ambient of the true tip temperatures (``truth``) or of the readings, for t >= max(r-1, s).
    """
    Y = (data.y_true_c if truth else data.y_c) - data.ambient_c
    U = data.u
    k0 = max(r - 1, s)
    rows = [np.concatenate([Y[t - i] for i in range(r)] + [U[t - i] for i in range(1, s + 1)])
            for t in range(k0, Y.shape[0])]
    return np.asarray(rows), k0


def _ridge(X: NDArray[np.float64], F: NDArray[np.float64], lam: float) -> NDArray[np.float64]:
    """C (n_out x n_x) minimising ||X C' - F||^2 + lam N ||D C'||^2 with D the column RMS scaling."""
    sc = np.sqrt(np.mean(X * X, axis=0))
    sc[sc == 0] = 1.0
    n = X.shape[1]
    A = np.vstack([X / sc, np.sqrt(lam * X.shape[0]) * np.eye(n)])
    B = np.vstack([F, np.zeros((n, F.shape[1]))])
    W = sla.lstsq(A, B)[0]
    return np.asarray((W / sc[:, None]).T, dtype=np.float64)


def _rms(e: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(e * e)))


def fit_field_map(rom: ReducedOrderModel, surface: CavitySurface,
                  train: tuple[IdentificationData, NDArray[np.float64]],
                  heldout: tuple[IdentificationData, NDArray[np.float64]], *,
                  ridges: Sequence[float] = FIELD_RIDGE_CANDIDATES,
                  extra: dict[str, Any] | None = None) -> FieldMap:
    """Fit C_f on ``train`` (data, surface field C per sample), choose the ridge on ``heldout``.

    The held-out error is with the readings in the state (noise included); the train and held-out
    errors with the true state are reported beside it (``metrics``). Raises ValueError on shapes.
    """
    r, s = rom.r, rom.s
    fits = []
    X, k0 = field_regressors(train[0], r, s)
    F = np.asarray(train[1], dtype=float)[k0:] - train[0].ambient_c
    Xh, kh = field_regressors(heldout[0], r, s)
    Xh_noisy, _ = field_regressors(heldout[0], r, s, truth=False)
    Fh = np.asarray(heldout[1], dtype=float)[kh:] - heldout[0].ambient_c
    if F.shape != (X.shape[0], surface.n_nodes) or Fh.shape != (Xh.shape[0], surface.n_nodes):
        raise ValueError(f"field samples {F.shape}/{Fh.shape} do not match the data ({X.shape[0]}/{Xh.shape[0]} "
                         f"states) and the surface ({surface.n_nodes} nodes)")
    if X.shape[1] != rom.statespace.n_states:
        raise ValueError(f"ROM state has {rom.statespace.n_states} entries, the regressors {X.shape[1]}")
    for lam in ridges:
        C = _ridge(X, F, float(lam))
        fits.append((_rms(Xh_noisy @ C.T - Fh), float(lam), C,
                     {"ridge": float(lam), "train_rms_k": _rms(X @ C.T - F),
                      "heldout_rms_k": _rms(Xh @ C.T - Fh),
                      "heldout_max_k": float(np.max(np.abs(Xh @ C.T - Fh))),
                      "heldout_readings_rms_k": _rms(Xh_noisy @ C.T - Fh)}))
    best = min(fits, key=lambda f: f[0])
    metrics = {"ridge": best[1], "table": [f[3] for f in fits],
               "n_train_samples": int(X.shape[0]), "n_heldout_samples": int(Xh.shape[0])}
    return FieldMap(C=best[2], points_mm=surface.points_mm.copy(), area_m2=surface.area_m2.copy(),
                    face=surface.face.copy(), shape=surface.shape, rom_sha256=rom_digest(rom),
                    model_sha256=model_digest(rom.augmented()),
                    metrics=metrics, extra=dict(extra or {}))


def identify_field(rom: ReducedOrderModel, mold: Mold, *, resolution: str | None = None,
                   progress: Callable[[str, int, int], None] | None = None) -> FieldMap:
    """Re-run the ROM's identification and held-out excitations recording the surface, fit C_f.

    The plant is the ROM's (nominal convection, its resolution, ``extra["resolution"]`` unless
    given) with the ROM's seeds, so the excitation is the one the ROM was identified on.
    """
    res = str(resolution or rom.extra.get("resolution") or "test")
    runs = []
    for name, design, seed in (("identification", IDENTIFICATION_DESIGN, rom.data_seed),
                               ("held-out", VALIDATION_DESIGN, rom.data_seed + HELDOUT_SEED_OFFSET)):
        plant = ThermalPlant(mold, PlantSettings(resolution=res, convection="nominal", seed=seed))
        surf = cavity_surface(plant.grid, mold)
        fields: list[NDArray[np.float64]] = []

        def record(p: ThermalPlant, cells: NDArray[np.int64] = surf.cells,
                   out: list[NDArray[np.float64]] = fields) -> None:
            out.append(p.T[cells].copy())

        def step(k: int, n: int, label: str = name) -> None:
            if progress is not None:
                progress(label, k, n)

        data = run_excitation(plant, design, seed=seed, on_sample=record, progress=step)
        runs.append((data, np.asarray(fields)))
    extra = {"plant": {"resolution": res, "convection": "nominal"}, "designs": ["identification", "held-out"],
             "seeds": [rom.data_seed, rom.data_seed + HELDOUT_SEED_OFFSET], "mold_fingerprint": mold.fingerprint(),
             "package_version": __version__,
             "created": _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()}
    return fit_field_map(rom, surf, runs[0], runs[1], extra=extra)


def thermocouple_weights(fmap: FieldMap, mold: Mold) -> NDArray[np.float64]:
    """(n_channels, n_nodes) weights giving the map's value at each thermocouple: inverse-distance over
    the :data:`_TC_NODES` nearest nodes of its face (the nodes lie at the thermocouples' depth)."""
    W = np.zeros((len(mold.thermocouples.channels), fmap.n_nodes))
    for i, tc in enumerate(mold.thermocouples.channels):
        on_face = np.flatnonzero(fmap.face == FACES.index(tc.face))
        d = np.hypot(fmap.points_mm[on_face, 0] - tc.x_mm, fmap.points_mm[on_face, 1] - tc.y_mm)
        near = np.argsort(d)[:_TC_NODES]
        inv = 1.0 / np.maximum(d[near], 1e-6)
        W[i, on_face[near]] = inv / inv.sum()
    return W


def _kernel(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gaussian kernel of :data:`CALIBRATION_LENGTH_MM` between points p (n, 2) and q (m, 2), mm."""
    d2 = ((p[:, None, :] - q[None, :, :]) ** 2).sum(axis=2)
    return np.asarray(np.exp(-0.5 * d2 / CALIBRATION_LENGTH_MM ** 2), dtype=np.float64)


def calibrate_field_map(fmap: FieldMap, mold: Mold, train: tuple[NDArray[np.float64], NDArray[np.float64]],
                        held: tuple[NDArray[np.float64], NDArray[np.float64]]) -> FieldMap:
    """The map calibrated where the measured thermocouples disagree with it (issue 17, item 1).

    ``train`` and ``held`` are (X, Y): ROM states (k, n_x) of a commissioning run and the channels'
    measured rises at the same samples (k, n_channels; NaN where not fitted), K. Each fitted
    thermocouple i gets a relative gain g_i, the least-squares (ridge :data:`CALIBRATION_RIDGE`)
    fit of its reading's rise against the map's there, y_i = (1 + g_i) w_i' C_f X, bounded to
    +-:data:`CALIBRATION_MAX_GAIN`; over its face the gains are interpolated with Gaussian kernels
    of :data:`CALIBRATION_LENGTH_MM` pulled to none, g(n) = sum_i k_in a_i / (:data:`CALIBRATION_NULL_WEIGHT`
    + sum_i k_in) with the a_i such that g is g_i at each thermocouple: the correction is the
    thermocouples' own there and fades to none far from every one; the map becomes diag(1 + g) C_f. The
    calibration is kept only if the held-out run's error at the thermocouples falls; either way the
    map's ``metrics["calibration"]`` says what was found (per channel: gain, held-out RMS before and
    after, K) and whether it was applied.

    Raises
    ------
    ValueError
        States or rises of the wrong shape.
    """
    ids = [t.id for t in mold.thermocouples.channels]
    W = thermocouple_weights(fmap, mold)
    Wc = W @ fmap.C  # (n_channels, n_x): the map at the thermocouples
    (Xt, Yt), (Xh, Yh) = train, held
    for X, Y, name in ((Xt, Yt, "train"), (Xh, Yh, "held")):
        if X.ndim != 2 or X.shape[1] != fmap.n_states or Y.shape != (X.shape[0], len(ids)):
            raise ValueError(f"calibrate_field_map: {name} states {X.shape} and rises {Y.shape} do not fit a map of "
                             f"{fmap.n_states} states and {len(ids)} channels")
    P, Ph = Xt @ Wc.T, Xh @ Wc.T
    fitted = np.asarray(np.isfinite(Yt).all(axis=0) & np.isfinite(Yh).all(axis=0), dtype=bool)
    gains = np.zeros(len(ids))
    for i in np.flatnonzero(fitted):
        p, y = P[:, i], Yt[:, i]
        gains[i] = float(np.clip((p @ (y - p)) / ((p @ p) * (1.0 + CALIBRATION_RIDGE) + 1e-12),
                                 -CALIBRATION_MAX_GAIN, CALIBRATION_MAX_GAIN))
    g_node = np.zeros(fmap.n_nodes)
    tcs = mold.thermocouples.channels
    for f, face in enumerate(FACES):
        idx = [i for i, tc in enumerate(tcs) if fitted[i] and tc.face == face]
        if not idx:
            continue
        xy = np.array([(tcs[i].x_mm, tcs[i].y_mm) for i in idx])
        on = np.flatnonzero(fmap.face == f)
        # kernel interpolation with a pull to none: at each thermocouple the correction is its own gain
        Kt = _kernel(xy, xy)
        a = np.linalg.solve(Kt / (CALIBRATION_NULL_WEIGHT + Kt.sum(axis=1))[:, None] + 1e-9 * np.eye(len(idx)),
                            gains[idx])
        Kn = _kernel(fmap.points_mm[on, :2], xy)
        g_node[on] = (Kn @ a) / (CALIBRATION_NULL_WEIGHT + Kn.sum(axis=1))
    scale = 1.0 + np.clip(g_node, -CALIBRATION_MAX_GAIN, CALIBRATION_MAX_GAIN)
    C_new = fmap.C * scale[:, None]
    Ph_new = Xh @ (W @ C_new).T

    def rms(e: NDArray[np.float64]) -> float:
        return float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan

    before = {ids[i]: rms(Yh[:, i] - Ph[:, i]) for i in np.flatnonzero(fitted)}
    after = {ids[i]: rms(Yh[:, i] - Ph_new[:, i]) for i in np.flatnonzero(fitted)}
    all_before = rms(Yh[:, fitted] - Ph[:, fitted])
    all_after = rms(Yh[:, fitted] - Ph_new[:, fitted])
    applied = bool(fitted.any() and all_after < all_before)
    report = {"applied": applied, "length_mm": CALIBRATION_LENGTH_MM, "null_weight": CALIBRATION_NULL_WEIGHT,
              "heldout_rms_k": {"before": all_before, "after": all_after},
              "channels": {ids[i]: {"gain": float(gains[i]), "heldout_rms_before_k": before[ids[i]],
                                    "heldout_rms_after_k": after[ids[i]]} for i in np.flatnonzero(fitted)},
              "largest_node_scale": float(np.max(np.abs(scale - 1.0)))}
    return FieldMap(C=C_new if applied else fmap.C.copy(), points_mm=fmap.points_mm, area_m2=fmap.area_m2,
                    face=fmap.face, shape=fmap.shape, rom_sha256=fmap.rom_sha256, model_sha256=fmap.model_sha256,
                    metrics={**fmap.metrics, "calibration": report}, extra=fmap.extra)
