"""The reduced-order model as an artifact: ARX state space + perturbation structure + provenance.

A :class:`ReducedOrderModel` is what identification produces and what the
observer and the controllers load. On disk it is two files side by side:

- ``<name>.npz``: the arrays (A, B, C, Bp of Eq. ROM_ss_eq_pert, the ARX
  coefficients a and b of Eq. ARX_eq, the perturbation pattern), no pickles;
- ``<name>.json``: the metadata (mold fingerprint, Ts, orders, ambient
  reference, data seed, fit metrics, package version, creation time) and the
  SHA-256 of the arrays.

Both are written to temporary files and renamed into place, the JSON last, so
a reader sees either the old pair, or a new pair, or a mismatch that
:func:`load_rom` refuses. Loading refuses another mold's fingerprint, another
Ts, a truncated or tampered file, with a :class:`RomError` saying which.

How the perturbation P enters (B_p)
-----------------------------------
The paper's P (Eq. ROM_ss_eq_pert) is the convection heat the nominal
(h = 15 W/(m2 K)) model gets wrong. Here P is a vector of n_p heat powers in W
(positive = heat the nominal model does not know of, e.g. less loss than
h = 15 says, or the exotherm), each spread over one group of heaters that sit
where that heat goes in or out. So B_p = B Pi, with Pi[i, j] = 1 / (n_j
rated_W_i) for heater i in group j (duty per W): P_j watts act like P_j extra
watts shared equally by the heaters of group j.

The groups are chosen from the identified model (:func:`select_perturbation_pattern`):
the heaters are cut into physical atoms (each block's cartridges on either side
of x = 0, each lateral belt) and, among the partitions of the atoms into
n_measured connected groups of one kind (cartridges that share a block or a
side of x = 0; belts on perpendicular faces, i.e. meeting at a corner), the one
whose static gain from P to the measured sensors has the smallest condition
number is taken: the P directions the sensors see most distinctly. Why:

- offset-free and detectable: n_p = n_measured and the static gain from P to
  the measured outputs is square and non-singular, so the augmented system
  (Eq. ROM_ss_eq_ext) is detectable and the observer's steady-state innovation
  is zero: an MPC built on it is offset-free at the sensors;
- well conditioned: the one-face-per-group choice (upper cartridges, lower
  cartridges, each belt; :func:`perturbation_pattern`) keeps a direction,
  cartridges against the y belts, that the central sensors barely see
  (condition number ~4e3), so its estimate converges over days of plant time
  and is fitted to noise; the selected groups avoid it;
- physical: P enters through the plant's own heat paths (B), and each group is
  a contiguous heated region, so the estimated perturbation moves the virtual
  nodes (T7..T14) the way real heat gained or lost there does, which is what
  lets the observer estimate them from T1..T6 alone;
- units: W, so the observer's random-walk covariance is stated in W^2 per step.

If no such partition exists (fewer atoms than sensors, or too few sensors to
keep cartridges and belts apart), the face groups of :func:`perturbation_pattern`
are used (merged until n_p <= n_measured).
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from rtmd import __version__
from rtmd.core.atomic import atomic_open
from rtmd.model.arx import ArxModel, arx_state_matrices
from rtmd.model.statespace import AugmentedModel, StateSpace
from rtmd.mold import Mold

__all__ = [
    "RomError",
    "ReducedOrderModel",
    "perturbation_pattern",
    "perturbation_atoms",
    "HeaterAtom",
    "select_perturbation_pattern",
    "perturbation_gain_condition",
    "build_statespace",
    "load_rom",
    "load_rom_or_reference",
    "reference_rom",
    "rom_paths",
    "ROM_FORMAT_VERSION",
    "REFERENCE_ROM_NAME",
    "BUILTIN_ROMS",
    "builtin_rom_path",
    "TS_MATCH_TOL_S",
    "MAX_PARTITION_ATOMS",
    "SENSOR_OFFSETS_KEY",
    "HEATER_POWER_RATIO_KEY",
]

#: Version of the on-disk layout; bumped when the arrays or required keys change.
ROM_FORMAT_VERSION = 1
#: Base name of the shipped ROM in ``rtmd/data``.
REFERENCE_ROM_NAME = "reference_rom"
#: The ROMs shipped in ``rtmd/data`` by name (``[model] rom``): the paper's identification (constant
#: h = 15 W/(m2 K), the default) and the one on the mold's convection laws linearised at 150 C
#: (``rtmd identify --convection linearised``).
BUILTIN_ROMS: dict[str, str] = {"paper": REFERENCE_ROM_NAME, "linearised": "reference_rom_linearised"}
#: Two sample times closer than this are the same, s.
TS_MATCH_TOL_S = 1e-9
#: Largest number of heater atoms whose partitions :func:`select_perturbation_pattern` enumerates
#: (Bell-number growth: 12 atoms into 6 groups is ~1.3e6 partitions).
MAX_PARTITION_ATOMS = 11
#: Arrays stored in the .npz (all required).
_ARRAY_NAMES = ("A", "B", "C", "Bp", "arx_a", "arx_b", "perturbation_pattern")
#: Key of the per-channel calibration offsets a commissioning run stores ({channel id: C}).
SENSOR_OFFSETS_KEY = "sensor_offsets_c"
#: Key of the per-heater real / rated power a commissioning run measured from the currents ({heater id: ratio}).
HEATER_POWER_RATIO_KEY = "heater_power_ratio"
#: Metadata keys a ROM file must carry.
_REQUIRED_KEYS = ("format_version", "arrays_sha256", "mold_fingerprint", "Ts_s", "r", "s", "n_p",
                  "ambient_ref_c", "data_seed", "output_ids", "input_ids", "perturbation_labels",
                  "package_version", "created")
#: JSON type of each metadata key (numbers: int or float; bool is never a number here).
_KEY_TYPES: dict[str, tuple[type, ...]] = {
    "format_version": (int,), "arrays_sha256": (str,), "mold_fingerprint": (str,), "Ts_s": (int, float),
    "r": (int,), "s": (int,), "n_p": (int,), "ambient_ref_c": (int, float), "data_seed": (int,),
    "output_ids": (list,), "input_ids": (list,), "perturbation_labels": (list,), "package_version": (str,),
    "created": (str,), "metrics": (dict, type(None)), "extra": (dict, type(None)),
}


class RomError(ValueError):
    """A ROM file cannot be used (missing, truncated, tampered, other mold or Ts); the message says why."""


def perturbation_pattern(mold: Mold, *, n_measured: int | None = None) -> tuple[NDArray[np.float64], list[str]]:
    """Pi (n_u x n_p, duty per W) and group labels of the one-face-per-group perturbations.

    Groups: cartridges of the upper block, cartridges of the lower block, one per
    lateral belt (see the module docstring; the identification uses
    :func:`select_perturbation_pattern`, this is its fallback). Merged until n_p <= ``n_measured``
    (default: the mold's number of control sensors).
    """
    limit = len(mold.control_indices) if n_measured is None else int(n_measured)
    if limit < 1:
        raise ValueError("perturbation_pattern: need at least one measured sensor")
    upper = [i for i, h in enumerate(mold.heaters) if h.kind == "cartridge" and (h.z_mm or 0.0) > 0]
    lower = [i for i, h in enumerate(mold.heaters) if h.kind == "cartridge" and (h.z_mm or 0.0) <= 0]
    belts = [(i, h.face) for i, h in enumerate(mold.heaters) if h.kind == "belt"]
    candidates: list[list[tuple[str, list[int]]]] = [
        [("upper cartridges", upper), ("lower cartridges", lower)]
        + [(f"belt {mold.heaters[i].id} ({face})", [i]) for i, face in belts],
        [("upper cartridges", upper), ("lower cartridges", lower), ("all belts", [i for i, _ in belts])],
        [("all heaters", list(range(len(mold.heaters))))],
    ]
    rated = np.asarray(mold.rated_power_w, dtype=float)
    for groups in candidates:
        groups = [(name, idx) for name, idx in groups if idx]
        if len(groups) <= limit:
            Pi = np.zeros((rated.size, len(groups)))
            for j, (_, idx) in enumerate(groups):
                Pi[idx, j] = 1.0 / (len(idx) * rated[idx])
            return Pi, [name for name, _ in groups]
    raise AssertionError("unreachable: the last candidate has one group")  # pragma: no cover


@dataclass(frozen=True)
class HeaterAtom:
    """A physical heater region that is never split: heater indices, kind and where it sits."""

    label: str
    heaters: tuple[int, ...]
    kind: str            # "cartridge" or "belt"
    block: str = ""      # cartridges: "upper" / "lower"
    side: str = ""       # cartridges: "x<0" / "x>0"
    axis: str = ""       # belts: "x" or "y" (the face normal)
    face: str = ""       # belts: "x-", "x+", "y-", "y+"
    ids: tuple[str, ...] = ()


def perturbation_atoms(mold: Mold) -> list[HeaterAtom]:
    """The heater atoms P groups are built from: each block's cartridges on either side of x = 0, each belt."""
    atoms: list[HeaterAtom] = []
    for block, upper in (("upper", True), ("lower", False)):
        for side, left in (("x<0", True), ("x>0", False)):
            idx = tuple(i for i, h in enumerate(mold.heaters) if h.kind == "cartridge"
                        and ((h.z_mm or 0.0) > 0) == upper and ((h.x_mm or 0.0) < 0) == left)
            if idx:
                atoms.append(HeaterAtom(f"{block} cartridges {side}", idx, "cartridge", block=block, side=side,
                                   ids=tuple(mold.heaters[i].id for i in idx)))
    for i, h in enumerate(mold.heaters):
        if h.kind == "belt":
            face = str(h.face)
            atoms.append(HeaterAtom(f"belt {h.id} ({face})", (i,), "belt", axis=face[0], face=face, ids=(h.id,)))
    return atoms


def _adjacent(a: HeaterAtom, b: HeaterAtom) -> bool:
    """Two atoms may share a group: cartridges of one block or one side of x = 0; belts meeting at a corner."""
    if a.kind != b.kind:
        return False
    if a.kind == "cartridge":
        return a.block == b.block or a.side == b.side
    return a.axis != b.axis


def _connected(group: list[int], atoms: list[HeaterAtom]) -> bool:
    seen, todo = {group[0]}, [group[0]]
    while todo:
        k = todo.pop()
        for j in group:
            if j not in seen and _adjacent(atoms[k], atoms[j]):
                seen.add(j)
                todo.append(j)
    return len(seen) == len(group)


def _partitions(items: list[int], k: int) -> Iterator[list[list[int]]]:
    """All partitions of ``items`` into exactly ``k`` non-empty blocks (lists of lists)."""
    if not items:
        if k == 0:
            yield []
        return
    if k == 0 or len(items) < k:
        return
    first, rest = items[0], items[1:]
    for p in _partitions(rest, k - 1):
        yield [[first]] + p
    for p in _partitions(rest, k):
        for i in range(len(p)):
            yield p[:i] + [[first] + p[i]] + p[i + 1:]


def _group_label(group: list[int], atoms: list[HeaterAtom]) -> str:
    members = [atoms[j] for j in group]
    if len(members) == 1:
        return members[0].label
    if len(members) == sum(a.kind == members[0].kind for a in atoms):
        return f"all {members[0].kind}s"
    if members[0].kind == "belt":
        return (f"belts {'+'.join(i for m in members for i in m.ids)} "
                f"({', '.join(m.face for m in members)})")
    blocks, sides = {m.block for m in members}, {m.side for m in members}
    if len(blocks) == 1 and len(members) == 2:
        return f"{members[0].block} cartridges"
    if len(sides) == 1 and len(members) == 2:
        return f"cartridges {members[0].side}"
    return "cartridges " + " + ".join(f"{m.block} {m.side}" for m in members)


def _pattern_of(groups: list[list[int]], rated: NDArray[np.float64]) -> NDArray[np.float64]:
    Pi = np.zeros((rated.size, len(groups)))
    for j, idx in enumerate(groups):
        Pi[idx, j] = 1.0 / (len(idx) * rated[idx])
    return Pi


def select_perturbation_pattern(mold: Mold, gain_k_per_duty: NDArray[np.float64]
                                ) -> tuple[NDArray[np.float64], list[str], float]:
    """Pi (n_u x n_p, duty per W), group labels and condition number: the best-seen P groups.

    Parameters
    ----------
    mold : the mold (heaters, control sensors).
    gain_k_per_duty : (n_measured, n_u) static gain of the identified model from the duties to the
        measured outputs, K per unit duty (C (I - A)^-1 B, rows of the measured sensors).

    Returns
    -------
    (Pi, labels, condition number of ``gain_k_per_duty @ Pi``)

    Notes
    -----
    Among the partitions of :func:`perturbation_atoms` into n_measured connected groups of one
    kind (module docstring), the one with the smallest condition number of the static gain from P
    (W) to the measured outputs. Without such a partition: :func:`perturbation_pattern`.
    """
    G = np.asarray(gain_k_per_duty, dtype=float)
    rated = np.asarray(mold.rated_power_w, dtype=float)
    if G.ndim != 2 or G.shape[1] != rated.size or G.shape[0] < 1 or not np.all(np.isfinite(G)):
        raise ValueError(f"select_perturbation_pattern: gain must be a finite (n_measured, {rated.size}) "
                         f"array, got shape {G.shape}")
    atoms = perturbation_atoms(mold)
    k = G.shape[0]
    best: tuple[float, list[list[int]]] | None = None
    if k <= len(atoms) <= MAX_PARTITION_ATOMS:
        for part in _partitions(list(range(len(atoms))), k):
            if not all(_connected(g, atoms) for g in part):
                continue
            groups = [[i for j in g for i in atoms[j].heaters] for g in part]
            cond = float(np.linalg.cond(G @ _pattern_of(groups, rated)))
            if np.isfinite(cond) and (best is None or cond < best[0]):
                best = (cond, part)
    if best is None:
        Pi, labels = perturbation_pattern(mold, n_measured=k)
        Gp = G @ Pi
        cond = float(np.linalg.cond(Gp)) if Gp.shape[0] >= Gp.shape[1] else float("inf")
        return Pi, labels, cond
    part = sorted(best[1], key=lambda g: min(i for j in g for i in atoms[j].heaters))
    groups = [sorted(i for j in g for i in atoms[j].heaters) for g in part]
    return _pattern_of(groups, rated), [_group_label(g, atoms) for g in part], best[0]


def perturbation_gain_condition(ss: StateSpace, measured: Sequence[int]) -> float:
    """Condition number of the static gain from P to the measured outputs (inf if singular or not square)."""
    n = ss.n_states
    Gp = ss.C[list(measured)] @ sla.solve(np.eye(n) - ss.A, ss.Bp)
    if Gp.shape[0] < Gp.shape[1]:
        return float("inf")
    return float(np.linalg.cond(Gp))


def build_statespace(arx: ArxModel, pattern: NDArray[np.float64], *, Ts_s: float,
                     output_ids: Sequence[str], input_ids: Sequence[str]) -> StateSpace:
    """StateSpace of Eq. ROM_ss_eq_pert from an ARX model and a perturbation pattern Pi (B_p = B Pi)."""
    A, B, C = arx_state_matrices(arx)
    return StateSpace(A=A, B=B, C=C, Bp=B @ pattern, Ts_s=float(Ts_s),
                      output_ids=tuple(output_ids), input_ids=tuple(input_ids))


@dataclass(frozen=True)
class ReducedOrderModel:
    """An identified ROM of one mold: the state space, its ARX origin and its provenance.

    Attributes
    ----------
    statespace : A, B, C, Bp (Eq. ROM_ss_eq_pert); outputs rises above ambient in K, inputs duty 0..1, P in W.
    arx : the ARX coefficients it was built from (Eq. ARX_eq).
    pattern : Pi (n_u x n_p, duty per W), B_p = B Pi.
    perturbation_labels : what each P_j is (heater group).
    mold_fingerprint : ``Mold.fingerprint()`` of the mold identified.
    ambient_ref_c : ambient of the identification run, C (the model itself is in rises).
    data_seed : seed of the excitation data set.
    metrics : fit figures (order table, validation errors), JSON-serializable.
    package_version, created : rtmd version and UTC ISO time of creation.
    extra : further JSON-serializable provenance (data set summary, resolution, ...).
    """

    statespace: StateSpace
    arx: ArxModel
    pattern: NDArray[np.float64]
    perturbation_labels: tuple[str, ...]
    mold_fingerprint: str
    ambient_ref_c: float
    data_seed: int
    metrics: dict[str, Any] = field(default_factory=dict)
    package_version: str = __version__
    created: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def Ts_s(self) -> float:
        """Sample time, s."""
        return self.statespace.Ts_s

    @property
    def r(self) -> int:
        """ARX output order."""
        return self.arx.r

    @property
    def s(self) -> int:
        """ARX input order."""
        return self.arx.s

    @property
    def n_p(self) -> int:
        """Number of perturbation states."""
        return self.statespace.n_perturbations

    def sensor_offsets(self, channel_ids: Sequence[str]) -> list[float] | None:
        """Calibration offsets (reading - true, C) of ``channel_ids`` from a commissioning run, or None.

        Read from ``extra["sensor_offsets_c"]`` ({channel id: offset C}; the artifact's top-level
        ``sensor_offsets_c`` lands there on load). A channel the map does not name gets 0.

        Raises
        ------
        ValueError
            The map is not {known channel id: finite number}.
        """
        table = self._id_table(SENSOR_OFFSETS_KEY, "channel", "offset C", self.statespace.output_ids)
        if table is None:
            return None
        out = []
        for ch in channel_ids:
            v = table.get(ch, 0.0)
            if not _finite_number(v):
                raise ValueError(f"ROM {SENSOR_OFFSETS_KEY}[{ch!r}] must be a finite number of C, got {v!r}")
            out.append(float(v))
        return out

    def heater_power_ratios(self, heater_ids: Sequence[str]) -> list[float] | None:
        """Real / rated power of ``heater_ids`` measured from the currents at commissioning, or None.

        A commissioned ROM's inputs are rated-power-equivalent duties (rho d): its gains are the
        heaters' thermal coupling only, and the daemon starts its own estimate of rho from these
        (:class:`rtmd.estimation.heater_power.HeaterPowerEstimator`). Read from
        ``extra["heater_power_ratio"]``; a heater it does not name gets NaN (not measured).

        Raises
        ------
        ValueError
            The map is not {known heater id: finite positive number}.
        """
        table = self._id_table(HEATER_POWER_RATIO_KEY, "heater", "ratio", self.statespace.input_ids)
        if table is None:
            return None
        out = []
        for h in heater_ids:
            v = table.get(h, math.nan)
            if h in table and not (_finite_number(v) and v > 0):
                raise ValueError(f"ROM {HEATER_POWER_RATIO_KEY}[{h!r}] must be a positive finite ratio, got {v!r}")
            out.append(float(v))
        return out

    def _id_table(self, key: str, what: str, unit: str, ids: Sequence[str]) -> dict[str, Any] | None:
        """``extra[key]`` as {id: value} whose ids are all in ``ids``, or None when absent; ValueError else."""
        raw = self.extra.get(key)
        if raw is None:
            return None
        if not isinstance(raw, dict):
            raise ValueError(f"ROM {key} must be a table {{{what}: {unit}}}, got {type(raw).__name__}")
        unknown = sorted(set(raw) - set(ids))
        if unknown:
            raise ValueError(f"ROM {key} names unknown {what}(s) {unknown}; the ROM has {list(ids)}")
        return raw

    def augmented(self) -> AugmentedModel:
        """The model with the perturbations as states (Eq. ROM_ss_eq_ext), with provenance in ``meta``."""
        aug = self.statespace.augmented()
        aug.meta.update({
            "mold_fingerprint": self.mold_fingerprint, "r": self.r, "s": self.s, "n_p": self.n_p,
            "ambient_ref_c": self.ambient_ref_c, "perturbation_labels": list(self.perturbation_labels),
            "perturbation_units": "W",
        })
        return aug

    # ----------------------------------------------------------------- files
    def _arrays(self) -> dict[str, NDArray[np.float64]]:
        ss = self.statespace
        return {"A": ss.A, "B": ss.B, "C": ss.C, "Bp": ss.Bp, "arx_a": self.arx.a, "arx_b": self.arx.b,
                "perturbation_pattern": self.pattern}

    def metadata(self) -> dict[str, Any]:
        """The JSON metadata written next to the arrays (includes their SHA-256)."""
        arrays = self._arrays()
        ss = self.statespace
        return {
            "format_version": ROM_FORMAT_VERSION,
            "arrays_sha256": _arrays_digest(arrays),
            "mold_fingerprint": self.mold_fingerprint,
            "Ts_s": ss.Ts_s, "r": self.r, "s": self.s, "n_p": self.n_p,
            "n_states": ss.n_states, "n_augmented_states": ss.n_states + self.n_p,
            "ambient_ref_c": self.ambient_ref_c, "data_seed": self.data_seed,
            "output_ids": list(ss.output_ids), "input_ids": list(ss.input_ids),
            "perturbation_labels": list(self.perturbation_labels), "perturbation_units": "W",
            "units": {"outputs": "K rise above ambient", "inputs": "duty 0..1", "Ts": "s"},
            "metrics": self.metrics, "package_version": self.package_version,
            "created": self.created or _now_iso(), "extra": self.extra,
        }

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``<path>.npz`` and ``<path>.json`` atomically (a ``.npz``/``.json`` suffix is dropped).

        Returns
        -------
        (npz path, json path)
        """
        npz_path, json_path = rom_paths(path)
        meta = self.metadata()
        # nested: the JSON replaces its file only once the arrays are written, and either error leaves both
        with atomic_open(npz_path, "wb") as npz, atomic_open(json_path, "w") as js:
            arrays: dict[str, Any] = self._arrays()  # numpy's stub of savez takes **kwargs as allow_pickle
            np.savez(npz, **arrays)
            json.dump(meta, js, indent=2, sort_keys=True)
            js.write("\n")
        return npz_path, json_path


def _finite_number(v: Any) -> bool:
    """A real, finite number (not a bool)."""
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def _arrays_digest(arrays: dict[str, NDArray[np.float64]]) -> str:
    """SHA-256 over name, dtype, shape and little-endian bytes of each array, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[name], dtype="<f8"))
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def rom_paths(path: str | Path) -> tuple[Path, Path]:
    """The (.npz, .json) pair for a ROM path given with or without either suffix."""
    p = Path(path)
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def load_rom(path: str | Path, *, mold: Mold | None = None, Ts_s: float | None = None) -> ReducedOrderModel:
    """Load a ROM saved by :meth:`ReducedOrderModel.save`, refusing anything it cannot vouch for.

    Parameters
    ----------
    path : ROM path with or without ``.npz``/``.json``.
    mold : if given, the ROM must have been identified for this mold (fingerprint).
    Ts_s : if given, the ROM's sample time must equal it, s.

    Raises
    ------
    RomError
        Missing or unreadable file, bad JSON, missing keys, unknown format,
        truncated arrays, SHA-256 mismatch (tampered or half-written),
        inconsistent shapes, another mold or another Ts.
    """
    npz_path, json_path = rom_paths(path)
    for p in (npz_path, json_path):
        if not p.is_file():
            raise RomError(f"ROM file {p} does not exist")
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RomError(f"ROM metadata {json_path} is not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise RomError(f"ROM metadata {json_path} must be a JSON object")
    missing = [k for k in _REQUIRED_KEYS if k not in meta]
    if missing:
        raise RomError(f"ROM metadata {json_path} lacks {', '.join(missing)}")
    if meta["format_version"] != ROM_FORMAT_VERSION:
        raise RomError(f"ROM {json_path}: format version {meta['format_version']!r}, this rtmd reads "
                       f"{ROM_FORMAT_VERSION}")
    for key, types in _KEY_TYPES.items():
        if key in meta and (isinstance(meta[key], bool) or not isinstance(meta[key], types)):
            raise RomError(f"ROM metadata {json_path}: {key} must be "
                           f"{' or '.join(t.__name__ for t in types)}, got {type(meta[key]).__name__}")
    for key in ("output_ids", "input_ids", "perturbation_labels"):
        if not all(isinstance(v, str) for v in meta[key]):
            raise RomError(f"ROM metadata {json_path}: {key} must be a list of strings")
    if not math.isfinite(meta["Ts_s"]) or meta["Ts_s"] <= 0:
        raise RomError(f"ROM metadata {json_path}: Ts_s must be a positive number of seconds, got {meta['Ts_s']}")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            missing_arr = [n for n in _ARRAY_NAMES if n not in z.files]
            if missing_arr:
                raise RomError(f"ROM arrays {npz_path} lack {', '.join(missing_arr)}")
            arrays = {n: np.array(z[n], dtype=float) for n in _ARRAY_NAMES}
    except RomError:
        raise
    except Exception as err:  # zipfile.BadZipFile, EOFError, ValueError, OSError on a truncated file
        raise RomError(f"ROM arrays {npz_path} are unreadable (truncated or corrupt: {err})") from None
    digest = _arrays_digest(arrays)
    if digest != meta["arrays_sha256"]:
        raise RomError(f"ROM arrays {npz_path} do not match the SHA-256 recorded in {json_path} "
                       f"(tampered with, or a half-written pair)")
    if mold is not None and meta["mold_fingerprint"] != mold.fingerprint():
        raise RomError(f"ROM {json_path} was identified for another mold definition (fingerprint "
                       f"{str(meta['mold_fingerprint'])[:12]}..., this mold {mold.fingerprint()[:12]}...)")
    if Ts_s is not None and abs(float(meta["Ts_s"]) - float(Ts_s)) > TS_MATCH_TOL_S:
        raise RomError(f"ROM {json_path} has Ts = {meta['Ts_s']} s, the controller uses Ts = {Ts_s} s")
    try:
        arx = ArxModel(a=arrays["arx_a"], b=arrays["arx_b"])
        ss = StateSpace(A=arrays["A"], B=arrays["B"], C=arrays["C"], Bp=arrays["Bp"], Ts_s=float(meta["Ts_s"]),
                        output_ids=tuple(meta["output_ids"]), input_ids=tuple(meta["input_ids"]))
        if (arx.r, arx.s, ss.n_perturbations) != (meta["r"], meta["s"], meta["n_p"]):
            raise ValueError(f"orders r={arx.r}, s={arx.s}, n_p={ss.n_perturbations} differ from the metadata "
                             f"r={meta['r']}, s={meta['s']}, n_p={meta['n_p']}")
        A, B, C = arx_state_matrices(arx)
        if not (np.array_equal(A, ss.A) and np.array_equal(B, ss.B) and np.array_equal(C, ss.C)):
            raise ValueError("A, B, C are not the state-space form of the stored ARX coefficients")
        if arrays["perturbation_pattern"].shape != (ss.B.shape[1], ss.n_perturbations):
            raise ValueError("perturbation pattern shape does not match B and Bp")
        if len(meta["perturbation_labels"]) != ss.n_perturbations:
            raise ValueError("perturbation_labels does not have n_p entries")
    except ValueError as err:
        raise RomError(f"ROM {npz_path} is inconsistent: {err}") from None
    return ReducedOrderModel(
        statespace=ss, arx=arx, pattern=arrays["perturbation_pattern"],
        perturbation_labels=tuple(meta["perturbation_labels"]), mold_fingerprint=str(meta["mold_fingerprint"]),
        ambient_ref_c=float(meta["ambient_ref_c"]), data_seed=int(meta["data_seed"]),
        metrics=dict(meta.get("metrics") or {}), package_version=str(meta["package_version"]),
        created=str(meta["created"]),
        extra={**({SENSOR_OFFSETS_KEY: meta[SENSOR_OFFSETS_KEY]} if SENSOR_OFFSETS_KEY in meta else {}),
               **dict(meta.get("extra") or {})},
    )


def builtin_rom_path(name: str) -> Path:
    """Path (without suffix) of a ROM shipped in ``rtmd/data``: ``"paper"`` (the paper's constant
    h = 15 W/(m2 K), the default) or ``"linearised"`` (the mold's convection laws frozen at 150 C;
    docs/rom.md). Its cavity surface map, where it has one, lies beside it (``<path>_field``).

    Raises
    ------
    ValueError
        An unknown name.
    """
    if name not in BUILTIN_ROMS:
        raise ValueError(f"unknown built-in ROM {name!r}: one of {sorted(BUILTIN_ROMS)}")
    return Path(str(resources.files("rtmd.data").joinpath(BUILTIN_ROMS[name])))


def reference_rom(*, Ts_s: float | None = None) -> ReducedOrderModel:
    """The ROM of the reference mold shipped in ``rtmd/data`` (checked against ``reference_mold()``)."""
    from rtmd.mold import reference_mold

    base = resources.files("rtmd.data").joinpath(REFERENCE_ROM_NAME + ".npz")
    with resources.as_file(base) as npz:
        return load_rom(npz, mold=reference_mold(), Ts_s=Ts_s)


def load_rom_or_reference(path: str | Path | None, *, mold: Mold | None = None,
                          Ts_s: float | None = None) -> ReducedOrderModel:
    """The ROM at ``path`` (:func:`load_rom`, checked against ``mold`` and ``Ts_s``), or the paper's
    shipped ROM (:func:`reference_rom`) when ``path`` is None, as ``[model] rom_artifact_path()`` names it."""
    return reference_rom(Ts_s=Ts_s) if path is None else load_rom(path, mold=mold, Ts_s=Ts_s)
