"""The dense virtual field (issue 17): the cavity surface as extra outputs of the ROM.

The ROM (Eq. ROM_ss_eq, :mod:`rtmd.model.rom`) keeps its own states, outputs and dynamics. Beside
it, an output map C_f (n_nodes x n_x) gives the rise above ambient of every cavity surface node
(:mod:`rtmd.plant.surface`: the steel layer behind both cavity faces, one node per plant cell)
from the ROM state X_t = [Y_t; ...; Y_{t-r+1}; U_{t-1}; ...; U_{t-s}]:

    F_t = C_f X_t   (K rise above ambient),

so the observer's X_m gives the field (C_f padded with zeros over the perturbation states; P acts
on the field through the dynamics, as on Y) and its covariance the field's uncertainty
(:mod:`rtmd.estimation.field`).

Fit. C_f is a ridge least-squares regression of the plant's true surface field on the ROM state
built from the plant's true temperatures at T1..T14 and the duties, over the ROM's own
identification excitation (:data:`~rtmd.model.excitation.IDENTIFICATION_DESIGN`, same plant and
seed as the ROM: the nominal-convection plant at the ROM's resolution), each regressor column
scaled to unit RMS; the ridge weight is chosen among :data:`FIELD_RIDGE_CANDIDATES` by the error
on the held-out excitation (:data:`~rtmd.model.excitation.VALIDATION_DESIGN`, seed + 1) with the
noisy READINGS in the state (the observer's state is an estimate, so a map that amplifies small
state errors is refused in favour of a smoother one).

On disk: ``<name>.npz`` (C, node points, areas, faces) and ``<name>.json`` (the SHA-256 of the
ROM's arrays it belongs to, node grid, fit figures, provenance), the shipped one
``rtmd/data/reference_field`` next to the shipped ROM. Loading refuses a map made for another ROM.

Units: rises K, temperatures C, positions mm, areas m2, duties 0..1.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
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
from rtmd.model.rom import ReducedOrderModel, RomError
from rtmd.mold import Mold
from rtmd.plant.surface import CavitySurface, cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

__all__ = [
    "FIELD_FORMAT_VERSION",
    "FIELD_RIDGE_CANDIDATES",
    "REFERENCE_FIELD_NAME",
    "FieldMap",
    "field_regressors",
    "fit_field_map",
    "identify_field",
    "load_field_map",
    "reference_field_map",
    "rom_digest",
]

#: Version of the field artifact's layout.
FIELD_FORMAT_VERSION = 1
#: Base name of the shipped field map in ``rtmd/data`` (beside ``reference_rom``).
REFERENCE_FIELD_NAME = "reference_field"
#: Ridge weights tried (relative to unit-RMS regressors and per sample); the held-out error picks one.
FIELD_RIDGE_CANDIDATES: tuple[float, ...] = (1e-8, 1e-7, 1e-6, 1e-5)
#: Seed offset of the held-out excitation (as the ROM's identification).
HELDOUT_SEED_OFFSET = 1
_ARRAYS = ("C", "points_mm", "area_m2", "face")


def rom_digest(rom: ReducedOrderModel) -> str:
    """The SHA-256 of the ROM's arrays (its ``arrays_sha256``): what a field map is tied to."""
    return str(rom.metadata()["arrays_sha256"])


@dataclass(frozen=True)
class FieldMap:
    """The output map of the cavity surface field over a ROM's state.

    Attributes
    ----------
    C : (n_nodes, n_x) rises of the nodes per unit of the ROM state X (K per K, K per duty).
    points_mm, area_m2, face, shape : the nodes (:class:`~rtmd.plant.surface.CavitySurface`).
    rom_sha256 : the ROM's ``arrays_sha256`` this map belongs to.
    metrics : fit figures (ridge table, train / held-out errors), JSON-serializable.
    extra : provenance (plant, designs, seeds, package version, creation time).
    """

    C: NDArray[np.float64]
    points_mm: NDArray[np.float64]
    area_m2: NDArray[np.float64]
    face: NDArray[np.int64]
    shape: tuple[int, int]
    rom_sha256: str
    metrics: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.area_m2.size
        if self.C.ndim != 2 or self.C.shape[0] != n or self.points_mm.shape != (n, 3) or self.face.shape != (n,):
            raise ValueError(f"FieldMap: C {self.C.shape}, points {self.points_mm.shape}, areas {self.area_m2.shape} "
                             f"and faces {self.face.shape} disagree on the number of nodes")
        if not (np.all(np.isfinite(self.C)) and np.all(self.area_m2 > 0)):
            raise ValueError("FieldMap: C must be finite and every node area > 0")

    @property
    def n_nodes(self) -> int:
        """Number of surface nodes (both faces)."""
        return int(self.area_m2.size)

    @property
    def n_states(self) -> int:
        """Dimension of the ROM state X the map reads (without the perturbations)."""
        return int(self.C.shape[1])

    @property
    def weights(self) -> NDArray[np.float64]:
        """Area weights normalised to sum 1."""
        return np.asarray(self.area_m2 / self.area_m2.sum(), dtype=np.float64)

    def surface(self) -> CavitySurface:
        """The nodes as a :class:`CavitySurface` (no plant cells: ``cells`` is -1)."""
        return CavitySurface(points_mm=self.points_mm, area_m2=self.area_m2, face=self.face, shape=self.shape,
                             cells=np.full(self.n_nodes, -1, dtype=np.int64))

    def augmented(self, n_augmented: int) -> NDArray[np.float64]:
        """C_f over the augmented state X_m = [X; P] (zeros over P), (n_nodes, n_augmented)."""
        if n_augmented < self.n_states:
            raise ValueError(f"augmented state ({n_augmented}) is smaller than the map's ROM state ({self.n_states})")
        return np.hstack([self.C, np.zeros((self.n_nodes, n_augmented - self.n_states))])

    def rises_k(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Node rises (K) from a ROM state X or augmented X_m (its first n_x entries)."""
        v = np.asarray(x, dtype=float)
        if v.shape[0] < self.n_states:
            raise ValueError(f"state has {v.shape[0]} entries, the field map needs {self.n_states}")
        return np.asarray(self.C @ v[: self.n_states], dtype=np.float64)

    # ----------------------------------------------------------------- files
    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``<path>.npz`` and ``<path>.json`` (temporary files renamed into place, JSON last)."""
        npz, js = _paths(path)
        npz.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format_version": FIELD_FORMAT_VERSION, "rom_sha256": self.rom_sha256,
                "n_nodes": self.n_nodes, "n_states": self.n_states, "shape": list(self.shape),
                "units": {"C": "K rise per unit of ROM state", "points": "mm", "area": "m2"},
                "metrics": self.metrics, "extra": self.extra}
        tmp_npz = npz.with_name(npz.name + f".tmp{os.getpid()}")
        tmp_js = js.with_name(js.name + f".tmp{os.getpid()}")
        try:
            with tmp_npz.open("wb") as fh:
                np.savez(fh, C=self.C, points_mm=self.points_mm, area_m2=self.area_m2, face=self.face)
            tmp_js.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
            os.replace(tmp_npz, npz)
            os.replace(tmp_js, js)
        finally:
            for t in (tmp_npz, tmp_js):
                if t.exists():
                    t.unlink()
        return npz, js


def _paths(path: str | Path) -> tuple[Path, Path]:
    p = Path(path)
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def load_field_map(path: str | Path, rom: ReducedOrderModel) -> FieldMap:
    """Load a field map and check it belongs to ``rom``; RomError says what is wrong."""
    npz, js = _paths(path)
    try:
        meta = json.loads(js.read_text())
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in _ARRAYS}
    except (OSError, ValueError, KeyError) as err:
        raise RomError(f"field map {npz.with_suffix('')}: cannot read ({err})") from None
    if meta.get("format_version") != FIELD_FORMAT_VERSION:
        raise RomError(f"field map {js}: format_version {meta.get('format_version')!r}, "
                       f"expected {FIELD_FORMAT_VERSION}")
    if meta.get("rom_sha256") != rom_digest(rom):
        raise RomError(f"field map {js} was fitted for another ROM (rom_sha256 {meta.get('rom_sha256')!r})")
    shape = meta.get("shape")
    if not (isinstance(shape, list) and len(shape) == 2):
        raise RomError(f"field map {js}: 'shape' must be [nx, ny]")
    fm = FieldMap(C=arrays["C"].astype(float), points_mm=arrays["points_mm"].astype(float),
                  area_m2=arrays["area_m2"].astype(float), face=arrays["face"].astype(np.int64),
                  shape=(int(shape[0]), int(shape[1])), rom_sha256=str(meta["rom_sha256"]),
                  metrics=dict(meta.get("metrics") or {}), extra=dict(meta.get("extra") or {}))
    if fm.n_states != rom.statespace.n_states:
        raise RomError(f"field map {js}: {fm.n_states} state columns, the ROM has {rom.statespace.n_states}")
    return fm


def reference_field_map(rom: ReducedOrderModel) -> FieldMap | None:
    """The shipped field map if it belongs to ``rom`` (the shipped ROM), else None."""
    base = resources.files("rtmd.data").joinpath(REFERENCE_FIELD_NAME + ".npz")
    if not base.is_file():
        return None
    path = Path(str(base)).with_suffix("")
    try:
        return load_field_map(path, rom)
    except RomError:
        return None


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
