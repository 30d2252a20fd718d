"""The mold definition: geometry, heaters, thermocouples, losses, cavity content, resin.

The reference mold of ``shared/spec/reference-mold.md`` ships as
``rtmd/data/reference_mold.toml``. :func:`load_mold` reads a definition file
into typed, validated, immutable objects; a malformed or inconsistent
definition (a heater outside the steel, a mirror pair that is not mirrored, a
negative power, ...) raises :class:`MoldDefinitionError` naming the field.

Lengths in the file are mm; the objects expose them in mm too (``*_mm``) and
the plant converts to SI. Temperatures in C, powers in W.

``[limits]`` holds what the mold itself tolerates (its highest temperature and
fastest ramp); the safety over-temperature limit and every recipe are checked
against them (:mod:`rtmd.limits`). They are not part of the thermal model, so
:meth:`Mold.fingerprint` (which ties a ROM to its mold) leaves them out.
"""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails

from rtmd.core.validation import error_reason, format_validation_error, key_path

__all__ = [
    "MoldDefinitionError",
    "Steel",
    "Box",
    "Insulation",
    "ConvectionLaw",
    "Convection",
    "Heater",
    "Thermocouple",
    "ThermocoupleSet",
    "CavityContent",
    "Resin",
    "MoldLimits",
    "Mold",
    "load_mold",
    "reference_mold",
    "REFERENCE_MOLD_FILE",
]

REFERENCE_MOLD_FILE = "reference_mold.toml"
#: Geometric tolerance when checking mirror positions and containment, mm.
GEOMETRY_TOL_MM = 1e-6


class MoldDefinitionError(ValueError):
    """A mold definition file is malformed or inconsistent; the message names the field."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


def _interval(v: tuple[float, float], name: str) -> tuple[float, float]:
    if not v[0] < v[1]:
        raise ValueError(f"{name} must be an increasing interval [lo, hi], got {list(v)}")
    return v


class Steel(_Frozen):
    """Steel blocks and their properties (kg/m3, J/(kg K), W/(m K), mm)."""

    density_kg_m3: float = Field(gt=0)
    specific_heat_j_kgk: float = Field(gt=0)
    conductivity_w_mk: float = Field(gt=0)
    conductivity_range_w_mk: tuple[float, float]
    x_mm: tuple[float, float]
    y_mm: tuple[float, float]
    upper_block_z_mm: tuple[float, float]
    lower_block_z_mm: tuple[float, float]
    spacer_z_mm: tuple[float, float]

    @model_validator(mode="after")
    def _check(self) -> Steel:
        for name in ("x_mm", "y_mm", "upper_block_z_mm", "lower_block_z_mm", "spacer_z_mm"):
            _interval(getattr(self, name), name)
        lo, hi = self.conductivity_range_w_mk
        if not lo <= self.conductivity_w_mk <= hi:
            raise ValueError(
                f"conductivity_w_mk {self.conductivity_w_mk} outside conductivity_range_w_mk {[lo, hi]}"
            )
        if not (
            math.isclose(self.lower_block_z_mm[1], self.spacer_z_mm[0])
            and math.isclose(self.spacer_z_mm[1], self.upper_block_z_mm[0])
        ):
            raise ValueError("lower block, spacer and upper block must stack without gaps along z")
        return self

    @property
    def z_mm(self) -> tuple[float, float]:
        """Overall z extent of the steel stack, mm."""
        return (self.lower_block_z_mm[0], self.upper_block_z_mm[1])


class Box(_Frozen):
    """An axis-aligned box, mm."""

    x_mm: tuple[float, float]
    y_mm: tuple[float, float]
    z_mm: tuple[float, float]

    @model_validator(mode="after")
    def _check(self) -> Box:
        for name in ("x_mm", "y_mm", "z_mm"):
            _interval(getattr(self, name), name)
        return self


class Insulation(_Frozen):
    """An insulation panel: thickness (mm) and conductivity (W/(m K))."""

    thickness_mm: float = Field(gt=0)
    conductivity_w_mk: float = Field(gt=0)

    @property
    def resistance_m2k_w(self) -> float:
        """Areal thermal resistance t/k, m2 K/W."""
        return self.thickness_mm * 1e-3 / self.conductivity_w_mk


class ConvectionLaw(_Frozen):
    """An effective convection law h(dT) in W/(m2 K), dT in K.

    ``power``: h = a (dT - b)^c; ``exponential``: h = a (b - exp(-c dT)).
    """

    law: Literal["power", "exponential"]
    a: float
    b: float
    c: float


class Convection(_Frozen):
    """Convection laws of the three face groups, the clamp on dT and the nominal h."""

    nominal_h_w_m2k: float = Field(gt=0)
    dT_range_k: tuple[float, float]
    upper: ConvectionLaw
    lower: ConvectionLaw
    lateral: ConvectionLaw

    @model_validator(mode="after")
    def _check(self) -> Convection:
        _interval(self.dT_range_k, "dT_range_k")
        lo, hi = self.dT_range_k
        for name in ("upper", "lower", "lateral"):
            law: ConvectionLaw = getattr(self, name)
            for dt in (lo, hi):
                h = _eval_law(law, dt)
                if not (math.isfinite(h) and h > 0):
                    raise ValueError(f"convection.{name}: h({dt} K) = {h} is not a positive number")
        return self


def _eval_law(law: ConvectionLaw, dT: float) -> float:
    if law.law == "power":
        base = dT - law.b
        return law.a * base**law.c if base > 0 else float("nan")
    return law.a * (law.b - math.exp(-law.c * dT))


class Heater(_Frozen):
    """One heater: a cartridge bore (along y at fixed x, z) or a belt on a lateral face."""

    id: str
    kind: Literal["cartridge", "belt"]
    rated_w: float = Field(gt=0)
    mirror: str
    x_mm: float | None = None
    z_mm: float | None = None
    y_mm: tuple[float, float] | None = None
    face: Literal["x-", "x+", "y-", "y+"] | None = None

    @model_validator(mode="after")
    def _check(self) -> Heater:
        if self.kind == "cartridge":
            if self.x_mm is None or self.z_mm is None or self.y_mm is None:
                raise ValueError("a cartridge needs x_mm, z_mm and y_mm (bore extent)")
            if self.face is not None:
                raise ValueError("a cartridge has no face")
            _interval(self.y_mm, "y_mm")
        else:
            if self.face is None:
                raise ValueError("a belt needs face (x-, x+, y-, y+)")
            if self.x_mm is not None or self.z_mm is not None or self.y_mm is not None:
                raise ValueError("a belt covers a whole face: give face only, no x_mm/y_mm/z_mm")
        return self


#: The two cavity faces, in the order the surface nodes index them (``face`` 0 is the upper face).
CAVITY_FACES: tuple[str, ...] = ("upper", "lower")


class Thermocouple(_Frozen):
    """One thermocouple channel: role, face of the cavity, (x, y) position in mm."""

    id: str
    role: Literal["control", "auxiliary"]
    face: Literal["upper", "lower"]
    x_mm: float
    y_mm: float


class ThermocoupleSet(_Frozen):
    """All thermocouple channels and the sensor model (depth mm, lag s, noise C, step C)."""

    depth_mm: float = Field(gt=0)
    lag_s: float = Field(ge=0)
    noise_sigma_c: float = Field(ge=0)
    resolution_c: float = Field(ge=0)
    channels: tuple[Thermocouple, ...]


class EmptyCavity(_Frozen):
    """Empty cavity: an air gap of the given conductance across its height, W/(m2 K)."""

    gap_conductance_w_m2k: float = Field(gt=0)


class Material(_Frozen):
    """A solid cavity content: k W/(m K), density kg/m3, specific heat J/(kg K)."""

    conductivity_w_mk: float = Field(gt=0)
    density_kg_m3: float = Field(gt=0)
    specific_heat_j_kgk: float = Field(gt=0)
    fibre_volume_fraction: float | None = Field(default=None, gt=0, lt=1)


class CavityContent(_Frozen):
    """The cavity's three states: empty, dry preform, impregnated panel."""

    empty: EmptyCavity
    dry_preform: Material
    panel: Material


class Resin(_Frozen):
    """Kamal-Sourour kinetics and the resin's heat of reaction and injection."""

    A1_per_s: float = Field(gt=0)
    E1_j_mol: float = Field(gt=0)
    A2_per_s: float = Field(gt=0)
    E2_j_mol: float = Field(gt=0)
    m: float = Field(gt=0)
    n: float = Field(gt=0)
    total_heat_j_kg: float = Field(gt=0)
    density_kg_m3: float = Field(gt=0)
    volume_fraction: float = Field(gt=0, lt=1)
    injection_temperature_c: float
    fill_time_s: float = Field(gt=0)


class MoldLimits(_Frozen):
    """What the mold tolerates: the highest temperature any of its parts may reach, C, and the
    fastest ramp a recipe may ask of it, C/min (heating or cooling). Finite numbers only."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    max_temperature_c: float = Field(gt=0)
    max_ramp_rate_c_per_min: float = Field(gt=0)


class Mold(_Frozen):
    """A complete, validated mold definition."""

    name: str
    ambient_c: float = Field(ge=-40, le=80)
    steel: Steel
    cavity: Box
    insulation: dict[Literal["top_bottom", "lateral"], Insulation]
    convection: Convection
    heaters: tuple[Heater, ...]
    thermocouples: ThermocoupleSet
    cavity_content: CavityContent
    resin: Resin
    limits: MoldLimits

    @model_validator(mode="after")
    def _check(self) -> Mold:
        st = self.steel
        if not self.limits.max_temperature_c > self.ambient_c:
            raise ValueError(f"limits.max_temperature_c {self.limits.max_temperature_c:g} C must be above "
                             f"ambient_c {self.ambient_c:g} C")
        for key in ("top_bottom", "lateral"):
            if key not in self.insulation:
                raise ValueError(f"insulation.{key} is missing")
        cav = self.cavity
        if not (
            st.x_mm[0] < cav.x_mm[0] and cav.x_mm[1] < st.x_mm[1]
            and st.y_mm[0] < cav.y_mm[0] and cav.y_mm[1] < st.y_mm[1]
        ):
            raise ValueError("cavity must lie strictly inside the steel in x and y")
        if not (math.isclose(cav.z_mm[0], st.spacer_z_mm[0]) and math.isclose(cav.z_mm[1], st.spacer_z_mm[1])):
            raise ValueError("cavity.z_mm must equal steel.spacer_z_mm (the spacer defines the cavity height)")
        ids = [h.id for h in self.heaters]
        if len(set(ids)) != len(ids):
            raise ValueError(f"heaters: duplicate ids {sorted({i for i in ids if ids.count(i) > 1})}")
        by_id = {h.id: h for h in self.heaters}
        for k, h in enumerate(self.heaters):
            where = f"heaters.{k} ({h.id})"
            if h.kind == "cartridge":
                assert h.x_mm is not None and h.z_mm is not None and h.y_mm is not None
                inside = (
                    st.x_mm[0] < h.x_mm < st.x_mm[1]
                    and (st.upper_block_z_mm[0] < h.z_mm < st.upper_block_z_mm[1]
                         or st.lower_block_z_mm[0] < h.z_mm < st.lower_block_z_mm[1])
                    and st.y_mm[0] <= h.y_mm[0] and h.y_mm[1] <= st.y_mm[1]
                )
                if not inside:
                    raise ValueError(f"{where}: cartridge bore lies outside the steel blocks")
            if h.mirror not in by_id:
                raise ValueError(f"{where}.mirror: unknown heater {h.mirror!r}")
            m = by_id[h.mirror]
            if m.mirror != h.id:
                raise ValueError(f"{where}.mirror: {h.mirror} names {m.mirror} as its partner, not {h.id}")
            if m.id == h.id:
                raise ValueError(f"{where}.mirror: a heater cannot be its own mirror partner")
            if m.kind != h.kind or not math.isclose(m.rated_w, h.rated_w):
                raise ValueError(f"{where}.mirror: partner {m.id} differs in kind or rated_w")
            if not _mirrored(h, m):
                raise ValueError(f"{where}.mirror: {h.id} and {m.id} are not mirror images through x=0 or y=0")
        tc_ids = [t.id for t in self.thermocouples.channels]
        if len(set(tc_ids)) != len(tc_ids):
            raise ValueError("thermocouples.channels: duplicate ids")
        for k, t in enumerate(self.thermocouples.channels):
            if not (cav.x_mm[0] <= t.x_mm <= cav.x_mm[1] and cav.y_mm[0] <= t.y_mm <= cav.y_mm[1]):
                raise ValueError(f"thermocouples.channels.{k} ({t.id}): position outside the cavity face")
        if not any(t.role == "control" for t in self.thermocouples.channels):
            raise ValueError("thermocouples.channels: at least one control channel is required")
        return self

    # ---- convenient views -------------------------------------------------
    @property
    def heater_ids(self) -> list[str]:
        """Heater ids in actuator order (U1..U20)."""
        return [h.id for h in self.heaters]

    @property
    def n_heaters(self) -> int:
        """Number of heaters (the actuators)."""
        return len(self.heaters)

    @property
    def n_sensors(self) -> int:
        """Number of thermocouple channels (control and auxiliary)."""
        return len(self.thermocouples.channels)

    @property
    def rated_power_w(self) -> list[float]:
        """Rated powers in actuator order, W."""
        return [h.rated_w for h in self.heaters]

    @property
    def sensor_ids(self) -> list[str]:
        """Thermocouple ids in channel order (T1..T14)."""
        return [t.id for t in self.thermocouples.channels]

    @property
    def control_indices(self) -> list[int]:
        """Indices (0-based) of the control thermocouples."""
        return [i for i, t in enumerate(self.thermocouples.channels) if t.role == "control"]

    @property
    def auxiliary_indices(self) -> list[int]:
        """Indices (0-based) of the auxiliary thermocouples (the virtual nodes)."""
        return [i for i, t in enumerate(self.thermocouples.channels) if t.role == "auxiliary"]

    @property
    def mirror_pairs(self) -> list[tuple[int, int]]:
        """Mirror pairs as (i, j) actuator indices with i < j (paper Eq. Sym_numeration)."""
        idx = {h.id: i for i, h in enumerate(self.heaters)}
        pairs = {(min(idx[h.id], idx[h.mirror]), max(idx[h.id], idx[h.mirror])) for h in self.heaters}
        return sorted(pairs)

    def fingerprint(self) -> str:
        """SHA-256 of the canonical JSON of the definition (ties a ROM to its mold).

        ``limits`` is left out: it bounds what the mold may be asked to do, not how it responds, so a
        ROM stays valid when a limit changes.
        """
        blob = json.dumps(self.model_dump(mode="json", exclude={"limits"}), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()

    def with_overrides(self, **changes: object) -> Mold:
        """A re-validated copy with top-level or dotted (``steel.conductivity_w_mk``) fields replaced."""
        data = self.model_dump(mode="python")
        for key, value in changes.items():
            node = data
            parts = key.replace("__", ".").split(".")
            for p in parts[:-1]:
                node = node[p]
            node[parts[-1]] = value
        return _validate(data, source="<overrides>")


def _mirrored(a: Heater, b: Heater) -> bool:
    tol = GEOMETRY_TOL_MM
    if a.kind == "belt":
        pairs = {("x-", "x+"), ("x+", "x-"), ("y-", "y+"), ("y+", "y-")}
        return (a.face, b.face) in pairs
    assert a.x_mm is not None and b.x_mm is not None and a.y_mm is not None and b.y_mm is not None
    same_z = abs((a.z_mm or 0) - (b.z_mm or 0)) < tol
    mirror_x = abs(a.x_mm + b.x_mm) < tol and abs(a.y_mm[0] - b.y_mm[0]) < tol and abs(a.y_mm[1] - b.y_mm[1]) < tol
    mirror_y = abs(a.x_mm - b.x_mm) < tol and abs(a.y_mm[0] + b.y_mm[1]) < tol and abs(a.y_mm[1] + b.y_mm[0]) < tol
    return same_z and (mirror_x or mirror_y) and not (abs(a.x_mm) < tol and mirror_x and a.id == b.id)


def _describe(error: ErrorDetails) -> tuple[str, str]:
    return key_path(error["loc"]), error_reason(error)  # a check of the whole mold: its reason alone


def _validate(data: dict, *, source: str) -> Mold:
    try:
        return Mold.model_validate(data)
    except ValidationError as err:
        raise MoldDefinitionError(format_validation_error(err, f"invalid mold definition {source}:",
                                                          describe=_describe)) from None


def load_mold(path: str | Path | None = None) -> Mold:
    """Load and validate a mold definition (TOML); ``None`` loads the shipped reference mold.

    Raises
    ------
    MoldDefinitionError
        If the file cannot be parsed or any field is missing, out of range or inconsistent.
    """
    if path is None:
        text = resources.files("rtmd.data").joinpath(REFERENCE_MOLD_FILE).read_text()
        source = f"rtmd/data/{REFERENCE_MOLD_FILE}"
    else:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise MoldDefinitionError(f"cannot read mold definition {p}: {err.strerror}") from None
        except UnicodeDecodeError as err:
            raise MoldDefinitionError(f"invalid mold definition {p}: not UTF-8 text (byte {err.start})") from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise MoldDefinitionError(f"invalid mold definition {source}: not valid TOML ({err})") from None
    # the TOML nests channels under [thermocouples]; pydantic handles the rest
    return _validate(data, source=source)


_REFERENCE: Mold | None = None


def reference_mold() -> Mold:
    """The shipped reference mold (cached)."""
    global _REFERENCE
    if _REFERENCE is None:
        _REFERENCE = load_mold()
    return _REFERENCE
