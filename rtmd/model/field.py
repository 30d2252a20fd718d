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

The fit is :mod:`rtmd.model.field_identification` (it runs the plant; this module does not import it,
so a controller can load a map without the simulator).

On disk: ``<name>.npz`` (C, node points, areas, faces) and ``<name>.json`` (the SHA-256 of the
ROM's arrays it belongs to, node grid, fit figures, provenance), the shipped one
``rtmd/data/reference_field`` next to the shipped ROM. Loading refuses a map made for another ROM.

Units: rises K, temperatures C, positions mm, areas m2, duties 0..1.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.model.rom import ReducedOrderModel, RomError, rom_paths
from rtmd.model.statespace import AugmentedModel

__all__ = [
    "FIELD_FORMAT_VERSION",
    "REFERENCE_FIELD_NAME",
    "FieldMap",
    "load_field_map",
    "model_digest",
    "reference_field_map",
    "FIELD_SUFFIX",
    "field_map_path_for",
    "field_map_for",
    "retie_field_map",
    "reference_field_path",
    "rom_digest",
]

#: Version of the field artifact's layout.
FIELD_FORMAT_VERSION = 1
#: Base name of the shipped field map in ``rtmd/data`` (beside ``reference_rom``).
REFERENCE_FIELD_NAME = "reference_field"
_ARRAYS = ("C", "points_mm", "area_m2", "face")


def rom_digest(rom: ReducedOrderModel) -> str:
    """The SHA-256 of the ROM's arrays (its ``arrays_sha256``): what a field map is tied to."""
    return str(rom.metadata()["arrays_sha256"])


def model_digest(model: AugmentedModel) -> str:
    """SHA-256 of an augmented model's A_m, B_m, C_m (little-endian float64, with shapes).

    What a controller holding only the :class:`AugmentedModel` checks a field map against.
    """
    h = hashlib.sha256()
    for name in ("A_m", "B_m", "C_m"):
        a = np.ascontiguousarray(np.asarray(getattr(model, name), dtype="<f8"))
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class FieldMap:
    """The output map of the cavity surface field over a ROM's state.

    Attributes
    ----------
    C : (n_nodes, n_x) rises of the nodes per unit of the ROM state X (K per K, K per duty).
    points_mm, area_m2, face, shape : the nodes (:class:`~rtmd.plant.surface.CavitySurface`).
    rom_sha256 : the ROM's ``arrays_sha256`` this map belongs to.
    model_sha256 : :func:`model_digest` of the ROM's augmented model (the controller's check).
    metrics : fit figures (ridge table, train / held-out errors), JSON-serializable.
    extra : provenance (plant, designs, seeds, package version, creation time).
    """

    C: NDArray[np.float64]
    points_mm: NDArray[np.float64]
    area_m2: NDArray[np.float64]
    face: NDArray[np.int64]
    shape: tuple[int, int]
    rom_sha256: str
    model_sha256: str = ""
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
        npz, js = rom_paths(path)
        npz.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format_version": FIELD_FORMAT_VERSION, "rom_sha256": self.rom_sha256,
                "model_sha256": self.model_sha256,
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


def load_field_map(path: str | Path, rom: ReducedOrderModel | None = None, *,
                   model: AugmentedModel | None = None) -> FieldMap:
    """Load a field map and check it belongs to ``rom`` and/or ``model``; RomError says what is wrong."""
    npz, js = rom_paths(path)
    try:
        meta = json.loads(js.read_text())
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in _ARRAYS}
    except (OSError, ValueError, KeyError) as err:
        raise RomError(f"field map {npz.with_suffix('')}: cannot read ({err})") from None
    if meta.get("format_version") != FIELD_FORMAT_VERSION:
        raise RomError(f"field map {js}: format_version {meta.get('format_version')!r}, "
                       f"expected {FIELD_FORMAT_VERSION}")
    if rom is None and model is None:
        raise ValueError("load_field_map needs the ROM or its augmented model to check the map against")
    if rom is not None and meta.get("rom_sha256") != rom_digest(rom):
        raise RomError(f"field map {js} was fitted for another ROM (rom_sha256 {meta.get('rom_sha256')!r})")
    if model is not None and meta.get("model_sha256") != model_digest(model):
        raise RomError(f"field map {js} was fitted for another ROM (model_sha256 {meta.get('model_sha256')!r})")
    shape = meta.get("shape")
    if not (isinstance(shape, list) and len(shape) == 2):
        raise RomError(f"field map {js}: 'shape' must be [nx, ny]")
    fm = FieldMap(C=arrays["C"].astype(float), points_mm=arrays["points_mm"].astype(float),
                  area_m2=arrays["area_m2"].astype(float), face=arrays["face"].astype(np.int64),
                  shape=(int(shape[0]), int(shape[1])), rom_sha256=str(meta["rom_sha256"]),
                  model_sha256=str(meta.get("model_sha256", "")),
                  metrics=dict(meta.get("metrics") or {}), extra=dict(meta.get("extra") or {}))
    if rom is not None and fm.n_states != rom.statespace.n_states:
        raise RomError(f"field map {js}: {fm.n_states} state columns, the ROM has {rom.statespace.n_states}")
    return fm


def reference_field_path() -> Path:
    """Path (without suffix) of the shipped field map."""
    return Path(str(resources.files("rtmd.data").joinpath(REFERENCE_FIELD_NAME + ".npz"))).with_suffix("")


def reference_field_map(rom: ReducedOrderModel | None = None, *,
                        model: AugmentedModel | None = None) -> FieldMap | None:
    """The shipped field map if it belongs to ``rom`` / ``model`` (the shipped ROM), else None."""
    path = reference_field_path()
    if not path.with_suffix(".npz").is_file():
        return None
    try:
        return load_field_map(path, rom, model=model)
    except RomError:
        return None


#: A ROM's own field map lies beside it: ``<rom>`` + this suffix (``commissioned_rom_field.npz/json``).
FIELD_SUFFIX = "_field"


def field_map_path_for(rom_path: str | Path) -> Path:
    """Where the field map of the ROM at ``rom_path`` lies (without suffix): beside it, ``<name>_field``."""
    npz, _ = rom_paths(rom_path)
    return npz.with_name(npz.stem + FIELD_SUFFIX)


def field_map_for(rom: ReducedOrderModel, rom_path: str | Path | None = None) -> FieldMap | None:
    """The field map of ``rom``: its own beside ``rom_path`` if there is one, else the shipped map if it
    belongs to ``rom``, else None (the surface is then unknown).

    Raises
    ------
    RomError
        A map beside the ROM that cannot be read or belongs to another ROM (a wrong file is an error
        to fix, never silently replaced).
    """
    if rom_path is not None:
        own = field_map_path_for(rom_path)
        if own.with_suffix(".npz").is_file() or own.with_suffix(".json").is_file():
            return load_field_map(own, rom)
    return reference_field_map(rom)


def retie_field_map(fmap: FieldMap, prior: ReducedOrderModel, rom: ReducedOrderModel) -> FieldMap:
    """``fmap`` (a map of ``prior``) as the map of ``rom``, a ROM refined from ``prior`` (commissioning).

    The map reads the ROM state X = [Y_t..Y_{t-r+1}; U_{t-1}..U_{t-s}] (Eq. ROM_ss_eq): the channel
    rises and the duties, not the ARX coefficients. A ROM with the prior's orders, channels and
    heaters has a state of the same meaning, so the prior's regression of the surface on it holds for
    it as far as it held for the prior on this mold: the map is re-tied (digests of ``rom``), its
    coefficients unchanged, and says where it came from (``extra["derived_from"]``).

    Raises
    ------
    ValueError
        ``fmap`` is not ``prior``'s, or ``rom``'s state differs from ``prior``'s (orders, channels, heaters).
    """
    if fmap.rom_sha256 != rom_digest(prior):
        raise ValueError("retie_field_map: the map was not fitted for the prior ROM")
    a, b = prior.statespace, rom.statespace
    same = (prior.r == rom.r and prior.s == rom.s and list(a.output_ids) == list(b.output_ids)
            and list(a.input_ids) == list(b.input_ids) and a.n_states == b.n_states)
    if not same:
        raise ValueError(f"retie_field_map: the ROM's state (r {rom.r}, s {rom.s}, {len(b.output_ids)} channels, "
                         f"{len(b.input_ids)} heaters) is not the prior's (r {prior.r}, s {prior.s}, "
                         f"{len(a.output_ids)} channels, {len(a.input_ids)} heaters)")
    extra = {**fmap.extra, "derived_from": {"rom_sha256": fmap.rom_sha256, "model_sha256": fmap.model_sha256,
                                            "method": "prior's map re-tied: same state [Y lags; U lags]"}}
    return FieldMap(C=fmap.C.copy(), points_mm=fmap.points_mm.copy(), area_m2=fmap.area_m2.copy(),
                    face=fmap.face.copy(), shape=fmap.shape, rom_sha256=rom_digest(rom),
                    model_sha256=model_digest(rom.augmented()), metrics=dict(fmap.metrics), extra=extra)
