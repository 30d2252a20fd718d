"""Fitting the ROM's surface field map (issue 17): the plant's surface regressed on the ROM state.

See :mod:`rtmd.model.field` for the map and the method: C_f is a ridge least-squares regression of
the plant's true cavity surface field on the ROM state X_t built from the true tip temperatures and
the duties over the ROM's own identification excitation; the ridge weight is the one among
:data:`FIELD_RIDGE_CANDIDATES` with the smallest held-out error with the noisy readings in the state.

Units: rises K, temperatures C, duties 0..1.
"""
from __future__ import annotations

import datetime as _dt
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
from rtmd.plant.surface import CavitySurface, cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

__all__ = ["FIELD_RIDGE_CANDIDATES", "HELDOUT_SEED_OFFSET", "field_regressors", "fit_field_map", "identify_field"]

#: Ridge weights tried (relative to unit-RMS regressors and per sample); the held-out error picks one.
FIELD_RIDGE_CANDIDATES: tuple[float, ...] = (1e-8, 1e-7, 1e-6, 1e-5)
#: Seed offset of the held-out excitation (as the ROM's identification).
HELDOUT_SEED_OFFSET = 1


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
