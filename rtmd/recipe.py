"""Cure recipes: TOML temperature profiles and the state machine that plays them.

A recipe is a list of segments, played in order from the recipe's start
(recipe time 0):

- ``ramp``: from the reference the previous segment ended at (the mold's
  temperature for the first ramp) to ``target_c``, either at
  ``rate_c_per_min`` (C/min, magnitude; the direction follows the target) or
  over ``duration_s`` seconds.
- ``hold``: keep the reference for ``duration_s`` seconds, or until the
  absolute recipe time ``until_s``. With ``soak_band_c`` (duration holds only)
  the hold is a *guaranteed soak*: its timer counts only while every valid
  control sensor is within the band of the reference.
  With a holdback band (``holdback_band_c`` on the ramp, or the recipe's
  ``holdback_band_c`` for every ramp that sets none; ``0`` on a ramp turns it
  off) the ramp is a *guaranteed ramp*: its reference never runs more than the
  band ahead of the slowest valid thermocouple it is given (heating: the
  coldest, cooling: the warmest; the daemon gives every healthy thermocouple
  of the mold, monitoring ones included); while that one lags by more than
  the band the reference waits. The wait has no time limit (as a Watlow-class
  guaranteed ramp): a thermocouple that cannot come within the band of the
  target stops the recipe at that ramp, visible as ``held_back``. All zones
  thus reach the target within the band of it together (even heat-up), and
  the ramp ends late rather than off. A holdback ramp ends at an advance whose
  readings show the slowest thermocouple within the band of the target (the
  next segment starts then), not earlier in the interval: the segment after
  it starts up to one control period later than after a plain ramp, even when
  the ramp is followed.
- ``bakeout``: soft start of stored cartridges: every heater at ``duty``
  (0..1) for ``duration_s`` seconds, the controller bypassed; the reference
  stays where the segment started (no deviation is judged against it).
- ``wait_for_operator``: keep the reference until :meth:`RecipeRunner.release`.
- ``end``: the recipe is finished; ``action = "heaters_off"`` (every heater
  off) or ``"hold"`` (keep controlling at the last reference).

Any segment may carry an ``event`` name, reported when the segment starts
(S2 uses ``resin_injection`` on the injection hold). An optional
``[indicators]`` table names the fitted sensors and the segment whose start is
t_i of the paper's indicators (Eqs. RMSE_eq1..4); t_f is when the recipe
reaches its ``end`` segment.

Recipe time excludes operator pauses (:meth:`RecipeRunner.pause`): a paused
recipe freezes its reference and its timers. All times are seconds of the
caller's clock (plant seconds in the daemon), temperatures C.

Pure: no I/O besides :func:`load_recipe` reading a file.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import ErrorDetails

from rtmd.core.indicators import IndicatorWindow
from rtmd.core.validation import ROOT, error_reason, format_validation_error, key_text

__all__ = [
    "RecipeError",
    "RampSegment",
    "HoldSegment",
    "WaitSegment",
    "BakeoutSegment",
    "EndSegment",
    "Segment",
    "Recipe",
    "RecipeState",
    "RecipeEvent",
    "RecipeRunner",
    "PlannedSegment",
    "plan_recipe",
    "load_recipe",
    "shipped_recipes",
    "RECIPE_TEMP_MIN_C",
    "RECIPE_TEMP_MAX_C",
    "BAKEOUT_DUTY_MAX",
]

#: Range a recipe target may take, C (the thermocouple measuring range of the I/O contract).
RECIPE_TEMP_MIN_C = -50.0
RECIPE_TEMP_MAX_C = 400.0
#: Highest duty a bake-out segment may ask for (a soft start is low power by definition).
BAKEOUT_DUTY_MAX = 0.5
#: Seconds per minute, for ramp rates given in C/min.
SECONDS_PER_MINUTE = 60.0
#: Version of the :meth:`RecipeRunner.get_state` layout.
STATE_VERSION = 1
#: Package folder of the shipped recipes.
_DATA_PACKAGE = "rtmd.data"
_RECIPE_FOLDER = "recipes"


class RecipeError(ValueError):
    """A recipe is malformed, or a runner was used out of order; the message names the key."""


class _Frozen(BaseModel):
    # finite numbers only: a ramp rate (or a duration, a time) of inf is refused with its key
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class _SegmentBase(_Frozen):
    name: str | None = Field(default=None, min_length=1)
    event: str | None = Field(default=None, min_length=1)


class RampSegment(_SegmentBase):
    """Ramp to ``target_c`` (C) at ``rate_c_per_min`` (C/min, > 0) or over ``duration_s`` (s, > 0)."""

    kind: Literal["ramp"]
    target_c: float = Field(ge=RECIPE_TEMP_MIN_C, le=RECIPE_TEMP_MAX_C)
    rate_c_per_min: float | None = Field(default=None, gt=0)
    duration_s: float | None = Field(default=None, gt=0)
    #: Holdback band, C (>= 0): the reference stays within it of the slowest valid control sensor;
    #: None: the recipe's ``holdback_band_c``; 0: no holdback on this ramp.
    holdback_band_c: float | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _one_of(self) -> RampSegment:
        if (self.rate_c_per_min is None) == (self.duration_s is None):
            raise ValueError("a ramp needs exactly one of rate_c_per_min or duration_s")
        return self


class HoldSegment(_SegmentBase):
    """Hold the reference for ``duration_s`` (s) or until recipe time ``until_s`` (s).

    ``soak_band_c`` (C, > 0, with ``duration_s`` only): the timer counts only
    while all valid control sensors are within +-band of the reference.
    """

    kind: Literal["hold"]
    duration_s: float | None = Field(default=None, ge=0)
    until_s: float | None = Field(default=None, ge=0)
    soak_band_c: float | None = Field(default=None, gt=0)

    @model_validator(mode="after")
    def _one_of(self) -> HoldSegment:
        if (self.duration_s is None) == (self.until_s is None):
            raise ValueError("a hold needs exactly one of duration_s or until_s")
        if self.soak_band_c is not None and self.until_s is not None:
            raise ValueError("soak_band_c needs a duration_s hold (an until_s hold ends at a fixed time)")
        return self


class BakeoutSegment(_SegmentBase):
    """Soft start: every heater at ``duty`` (0 < duty <= :data:`BAKEOUT_DUTY_MAX`) for ``duration_s`` (s, > 0)."""

    kind: Literal["bakeout"]
    duty: float = Field(gt=0, le=BAKEOUT_DUTY_MAX)
    duration_s: float = Field(gt=0)


class WaitSegment(_SegmentBase):
    """Hold the reference until the operator releases it."""

    kind: Literal["wait_for_operator"]


class EndSegment(_SegmentBase):
    """End of the recipe: ``heaters_off`` (all heaters off) or ``hold`` (keep the last reference)."""

    kind: Literal["end"]
    action: Literal["heaters_off", "hold"] = "heaters_off"


Segment = Annotated[RampSegment | HoldSegment | BakeoutSegment | WaitSegment | EndSegment,
                    Field(discriminator="kind")]


class Recipe(_Frozen):
    """A validated recipe: a name, its segments (the last one is ``end``) and optional indicators.

    ``holdback_band_c`` (C, > 0): the holdback band of every ramp that does not set its own.
    """

    name: str = Field(min_length=1)
    description: str = ""
    holdback_band_c: float | None = Field(default=None, gt=0)
    segments: tuple[Segment, ...] = Field(min_length=1)
    indicators: IndicatorWindow | None = None

    @model_validator(mode="after")
    def _check(self) -> Recipe:
        kinds = [s.kind for s in self.segments]
        if kinds[-1] != "end":
            raise ValueError(f"segments[{len(kinds) - 1}].kind: the last segment must be 'end', got {kinds[-1]!r}")
        if "end" in kinds[:-1]:
            raise ValueError(f"segments[{kinds.index('end')}].kind: 'end' is only allowed as the last segment")
        names = self.segment_names
        for i, n in enumerate(names):
            if names.index(n) != i:
                raise ValueError(f"segments[{i}].name: duplicate segment name {n!r}")
        if self.indicators is not None:
            _ = self.indicator_segment_index  # raises on an unknown segment
        return self

    @property
    def segment_names(self) -> list[str]:
        """Names of the segments (``"<kind> <index>"`` where none is given)."""
        return [s.name if s.name is not None else f"{s.kind} {i}" for i, s in enumerate(self.segments)]

    @property
    def indicator_segment_index(self) -> int | None:
        """Index of the segment starting the indicator window, or None without indicators."""
        if self.indicators is None:
            return None
        ref = self.indicators.from_segment
        if isinstance(ref, int):
            if not 0 <= ref < len(self.segments):
                raise ValueError(f"indicators.from_segment: no segment index {ref}")
            return ref
        try:
            return self.segment_names.index(ref)
        except ValueError:
            raise ValueError(f"indicators.from_segment: no segment named {ref!r}") from None

    def holdback_band(self, index: int) -> float | None:
        """The holdback band of segment ``index``, C, or None (not a ramp, or no holdback)."""
        seg = self.segments[index]
        if not isinstance(seg, RampSegment):
            return None
        band = seg.holdback_band_c if seg.holdback_band_c is not None else self.holdback_band_c
        return band if band else None

    def with_holdback(self, band_c: float) -> Recipe:
        """This recipe with ``holdback_band_c = band_c`` (C) for every ramp that sets none."""
        return Recipe.from_dict({**self.model_dump(mode="json"), "holdback_band_c": band_c},
                                source=f"recipe {self.name} with holdback {band_c:g} C")

    def with_bakeout(self, duty: float, duration_s: float) -> Recipe:
        """This recipe preceded by a ``bakeout`` segment at ``duty`` (0..1) for ``duration_s`` (s).

        The indicator window keeps its segment (an index is shifted by one), and the absolute times
        of ``until_s`` holds move by ``duration_s``: the recipe plays as it did, after the bake-out.
        """
        data = self.model_dump(mode="json")
        names = self.segment_names
        for seg in data["segments"]:
            if seg.get("until_s") is not None:
                seg["until_s"] += duration_s
        data["segments"] = [{"kind": "bakeout", "name": _unique("bake-out", names), "duty": duty,
                             "duration_s": duration_s}, *data["segments"]]
        if isinstance(data.get("indicators"), dict) and isinstance(data["indicators"]["from_segment"], int):
            data["indicators"]["from_segment"] += 1
        return Recipe.from_dict(data, source=f"recipe {self.name} with a bake-out")

    def fingerprint(self) -> str:
        """SHA-256 of the canonical JSON of the recipe (ties a checkpoint to its recipe).

        The optional keys added later (holdback bands) are left out while unset, so a recipe that does
        not use them keeps the fingerprint it had before they existed.
        """
        blob = json.dumps(_prune_unset(self.model_dump(mode="json")), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "<dict>") -> Recipe:
        """Validate a parsed recipe; raise :class:`RecipeError` naming each bad key."""
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            raise RecipeError(format_validation_error(err, f"invalid recipe {source}:", describe=_describe)) from None

    @classmethod
    def from_toml(cls, text: str, *, source: str = "<string>") -> Recipe:
        """Parse and validate recipe TOML text."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise RecipeError(f"invalid recipe {source}: TOML syntax: {err}") from None
        return cls.from_dict(data, source=source)


#: Keys added after the first checkpoints were written; dropped from the fingerprint while None.
_LATER_OPTIONAL_KEYS = frozenset({"holdback_band_c"})


def _prune_unset(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _prune_unset(v) for k, v in data.items() if not (k in _LATER_OPTIONAL_KEYS and v is None)}
    if isinstance(data, list):
        return [_prune_unset(v) for v in data]
    return data


def _unique(name: str, taken: list[str]) -> str:
    out, k = name, 1
    while out in taken:
        k += 1
        out = f"{name} {k}"
    return out


#: Characters that break a line (str.splitlines) or are control characters.
_LINE_BREAKING = re.compile("[\x00-\x1f\x7f\x85\u2028\u2029]")


def _describe(e: ErrorDetails) -> tuple[str, str]:
    """Key path and reason of one error: list indices as ``segments[2]``, with the segment's kind."""
    parts: list[str] = []
    loc = list(e["loc"])
    k = 0
    while k < len(loc):
        p = loc[k]
        if isinstance(p, int):
            parts[-1] = f"{parts[-1]}[{p}]" if parts else f"[{p}]"
            # the discriminated union inserts the segment kind after the index
            if k + 1 < len(loc) and loc[k + 1] in ("ramp", "hold", "bakeout", "wait_for_operator", "end"):
                parts[-1] += f" ({loc[k + 1]})"
                k += 1
        else:
            parts.append(key_text(p))
        k += 1
    # an input value quoted in the message (a discriminator tag) may hold line breaks: escape them
    return ".".join(parts) or ROOT, _LINE_BREAKING.sub(lambda m: repr(m.group())[1:-1], error_reason(e))


def load_recipe(source: str | Path) -> Recipe:
    """Load a recipe from a TOML file, or a shipped recipe by name (``"S1"``, ``"S2"``).

    Raises
    ------
    RecipeError
        If the file cannot be parsed or a segment key is missing, out of range or inconsistent.
    FileNotFoundError
        If ``source`` is neither a file nor a shipped recipe name.
    """
    path = Path(source)
    if path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            raise RecipeError(f"invalid recipe {path}: not UTF-8 text (byte {err.start})") from None
        return Recipe.from_toml(text, source=str(path))
    shipped = resources.files(_DATA_PACKAGE).joinpath(_RECIPE_FOLDER, f"{source}.toml")
    if shipped.is_file():
        return Recipe.from_toml(shipped.read_text(), source=f"shipped recipe {source}")
    raise FileNotFoundError(f"no recipe file {str(source)!r} and no shipped recipe of that name "
                            f"(shipped: {', '.join(shipped_recipes())})")


def shipped_recipes() -> list[str]:
    """Names of the recipes shipped in ``rtmd/data/recipes``."""
    root = resources.files(_DATA_PACKAGE).joinpath(_RECIPE_FOLDER)
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def _ramp_duration_s(seg: RampSegment, from_c: float) -> float:
    """How long a ramp from ``from_c`` (C) takes, s: the span at its rate, or its duration."""
    if seg.rate_c_per_min is not None:
        return abs(seg.target_c - from_c) / seg.rate_c_per_min * SECONDS_PER_MINUTE
    assert seg.duration_s is not None  # a ramp gives its rate or its duration (RampSegment's check)
    return float(seg.duration_s)


@dataclass(frozen=True)
class PlannedSegment:
    """One segment as the recipe plays it from a start temperature, without pauses.

    Attributes
    ----------
    index, name, kind : the segment (``name`` as :attr:`Recipe.segment_names` gives it).
    start_s, end_s : recipe time the segment starts and ends, s; ``end_s`` is None for the ``end``
        segment. A wait for the operator is planned as released at once (``open_ended``); a
        guaranteed soak as in band all along (``end_s`` is then its earliest end).
    from_c, to_c : reference at the start and at the end of the segment, C.
    rate_c_per_min : a ramp's rate, C/min, signed (negative when it cools); None for other kinds.
    open_ended : a wait for the operator (its real length is the operator's).
    """

    index: int
    name: str
    kind: str
    start_s: float
    end_s: float | None
    from_c: float
    to_c: float
    rate_c_per_min: float | None = None
    open_ended: bool = False


def plan_recipe(recipe: Recipe, start_temp_c: float) -> list[PlannedSegment]:
    """The segment timeline of ``recipe`` started at recipe time 0 from ``start_temp_c`` (C).

    Pure arithmetic over the segments, as :class:`RecipeRunner` plays them: a ramp takes its span at
    its rate (or its duration), a hold or a bake-out its duration (or until its absolute ``until_s``),
    a wait for the operator is taken as released at once, a soak as in band, a holdback ramp as followed.
    """
    if not math.isfinite(start_temp_c):
        raise RecipeError(f"start_temp_c must be a finite temperature, got {start_temp_c!r}")
    out: list[PlannedSegment] = []
    ref, clock = float(start_temp_c), 0.0
    for i, (seg, name) in enumerate(zip(recipe.segments, recipe.segment_names, strict=True)):
        if isinstance(seg, RampSegment):
            dur = _ramp_duration_s(seg, ref)
            rate = (seg.target_c - ref) / dur * SECONDS_PER_MINUTE if dur > 0 else 0.0
            out.append(PlannedSegment(i, name, seg.kind, clock, clock + dur, ref, seg.target_c, rate))
            ref, clock = seg.target_c, clock + dur
        elif isinstance(seg, HoldSegment):
            if seg.duration_s is not None:
                end = clock + float(seg.duration_s)
            else:
                assert seg.until_s is not None  # a hold gives its duration or its end (HoldSegment's check)
                end = max(clock, float(seg.until_s))
            out.append(PlannedSegment(i, name, seg.kind, clock, end, ref, ref))
            clock = end
        elif isinstance(seg, BakeoutSegment):
            out.append(PlannedSegment(i, name, seg.kind, clock, clock + float(seg.duration_s), ref, ref))
            clock += float(seg.duration_s)
        elif isinstance(seg, WaitSegment):
            out.append(PlannedSegment(i, name, seg.kind, clock, clock, ref, ref, open_ended=True))
        else:
            out.append(PlannedSegment(i, name, seg.kind, clock, None, ref, ref))
    return out


@dataclass(frozen=True)
class RecipeEvent:
    """Something that happened in the recipe: a segment start (``segment_start``) or a segment's event."""

    name: str
    t_s: float
    segment_index: int


@dataclass(frozen=True)
class RecipeState:
    """Where the recipe stands after :meth:`RecipeRunner.advance`.

    Attributes
    ----------
    t_s : caller time of this state, s.
    recipe_time_s : recipe time (since start, pauses excluded), s.
    segment_index, segment_name, segment_kind : the current segment.
    reference_c : the reference now, C.
    finished : the recipe reached its ``end`` segment.
    heaters_off : finished with ``action = "heaters_off"``: every heater must be off.
    waiting_for_operator : in a wait-for-operator hold that was not released yet.
    paused : the operator paused the recipe.
    segment_elapsed_s : effective time spent in the segment (a soak counts in-band time only, a
        holdback ramp the time its reference moved), s.
    events : the events since the previous advance, in order.
    held_back : a holdback ramp whose reference waited at this advance (the slowest control sensor
        lags by more than the band).
    bakeout_duty : in a ``bakeout`` segment, the duty every heater gets (0..1); else None.
    """

    t_s: float
    recipe_time_s: float
    segment_index: int
    segment_name: str
    segment_kind: str
    reference_c: float
    finished: bool
    heaters_off: bool
    waiting_for_operator: bool
    paused: bool
    segment_elapsed_s: float
    events: tuple[RecipeEvent, ...] = ()
    held_back: bool = False
    bakeout_duty: float | None = None


@dataclass
class _Cursor:
    """The mutable position inside the recipe (copied to project the reference ahead)."""

    index: int
    progress_s: float     # effective time in the current segment
    clock_s: float        # recipe time
    released: bool        # the current wait segment was released


class RecipeRunner:
    """Plays a :class:`Recipe` against a clock: ``start``, then ``advance`` each cycle.

    Parameters
    ----------
    recipe : the recipe to play.
    """

    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
        self._names = recipe.segment_names
        self._started = False
        self._cur = _Cursor(0, 0.0, 0.0, False)
        self._t0_s = 0.0
        self._last_t_s = 0.0
        self._start_temp_c = float("nan")
        self._seg_start_ref: list[float] = []
        self._seg_duration: list[float | None] = []
        self._seg_started_at: list[float | None] = []
        self._finished_at: float | None = None
        self._paused = False
        self._held_back = False
        self._pending_events: list[RecipeEvent] = []

    # ---- life cycle -------------------------------------------------------
    def start(self, t_s: float, start_temp_c: float) -> RecipeState:
        """Start the recipe at caller time ``t_s`` (s) from the mold's temperature ``start_temp_c`` (C).

        Returns the state at ``t_s`` with the start events (segments of zero length are crossed at once).
        """
        if not math.isfinite(start_temp_c):
            raise RecipeError(f"start_temp_c must be a finite temperature, got {start_temp_c!r}")
        if not math.isfinite(t_s):
            raise RecipeError(f"t_s must be finite, got {t_s!r}")
        self._start_temp_c = float(start_temp_c)
        self._plan()
        self._started = True
        self._t0_s = self._last_t_s = float(t_s)
        self._cur = _Cursor(0, 0.0, 0.0, False)
        self._seg_started_at = [None] * len(self.recipe.segments)
        self._finished_at = None
        self._paused = False
        self._pending_events = []
        events = self._enter(0, float(t_s))
        events += self._consume(self._cur, 0.0, assume_in_band=True, base_t=float(t_s), log=True)
        return self._state(float(t_s), tuple(events))

    def _plan(self) -> None:
        """Reference at each segment start and the fixed durations (from the start temperature)."""
        ref = self._start_temp_c
        self._seg_start_ref, self._seg_duration = [], []
        for seg in self.recipe.segments:
            self._seg_start_ref.append(ref)
            if isinstance(seg, RampSegment):
                self._seg_duration.append(_ramp_duration_s(seg, ref))
                ref = seg.target_c
            elif isinstance(seg, (HoldSegment, BakeoutSegment)) and seg.duration_s is not None:
                self._seg_duration.append(float(seg.duration_s))
            else:
                self._seg_duration.append(None)

    def _require_started(self) -> None:
        if not self._started:
            raise RecipeError("the recipe runner was not started (call start(t_s, start_temp_c) first)")

    def advance(self, t_s: float, readings_c: NDArray[np.float64] | None = None, *,
                holdback_readings_c: NDArray[np.float64] | None = None) -> RecipeState:
        """Move the recipe to caller time ``t_s`` (s) and return its state.

        Parameters
        ----------
        t_s : caller time, s; not earlier than the previous call.
        readings_c : control-sensor readings at ``t_s``, C (NaN = masked). A guaranteed-soak hold counts
            the interval since the previous call only if every finite reading is within the band (and at
            least one is finite); ``None`` means no readings: the soak timer does not count. A holdback
            ramp moves its reference over the interval at its rate but no further than the band beyond
            the slowest finite reading (never backwards); without a finite reading it waits.
        holdback_readings_c : the readings a holdback ramp watches, C (NaN = masked), when they are
            not ``readings_c``: the daemon gives every healthy thermocouple of the mold here (a zone
            only a monitoring thermocouple sees lags as well), the control sensors for the soak.
        """
        self._require_started()
        t_s = float(t_s)
        if t_s < self._last_t_s:
            raise RecipeError(f"advance: time went backwards ({t_s} s < {self._last_t_s} s)")
        dt = t_s - self._last_t_s
        events = self._pending_events
        self._pending_events = []
        if not self._paused:
            events += self._consume(self._cur, dt, readings_c=readings_c, base_t=self._last_t_s, log=True,
                                    holdback_readings_c=readings_c if holdback_readings_c is None
                                    else holdback_readings_c)
        self._last_t_s = t_s
        return self._state(t_s, tuple(events))

    def release(self, t_s: float | None = None) -> None:
        """Release a wait-for-operator hold; the next segment starts at ``t_s`` (default: the last advance).

        Raises
        ------
        RecipeError
            If the recipe is not waiting for the operator.
        """
        self._require_started()
        seg = self.recipe.segments[self._cur.index]
        if not isinstance(seg, WaitSegment) or self._cur.released:
            raise RecipeError(f"release: segment {self._cur.index} ({self._names[self._cur.index]}) "
                              "is not waiting for the operator")
        t_rel = self._last_t_s if t_s is None else float(t_s)
        if t_rel < self._last_t_s:
            raise RecipeError(f"release: time {t_rel} s is before the last advance ({self._last_t_s} s)")
        # play up to the release time (the wait only holds), then end the wait there
        if t_rel > self._last_t_s and not self._paused:
            self._cur.clock_s += t_rel - self._last_t_s
            self._cur.progress_s += t_rel - self._last_t_s
            self._last_t_s = t_rel
        self._cur.released = True
        self._pending_events.extend(
            self._consume(self._cur, 0.0, assume_in_band=True, base_t=self._last_t_s, log=True))

    def pause(self, t_s: float) -> None:
        """Freeze the recipe (reference and timers) from caller time ``t_s``."""
        if not self._paused:
            self._pending_events.extend(self._advance_events(t_s))
            self._paused = True

    def resume(self, t_s: float) -> None:
        """Unfreeze a paused recipe at caller time ``t_s``; the paused time does not count."""
        if self._paused:
            self._require_started()
            if t_s < self._last_t_s:
                raise RecipeError(f"resume: time went backwards ({t_s} s < {self._last_t_s} s)")
            self._last_t_s = float(t_s)
            self._paused = False

    def _advance_events(self, t_s: float) -> list[RecipeEvent]:
        st = self.advance(t_s)
        return list(st.events)

    # ---- projection ---------------------------------------------------------
    def reference_at(self, t_s: float) -> float:
        """The reference the recipe would give at caller time ``t_s`` >= the last advance, C.

        Assumes a soak stays in band, a wait-for-operator hold continues and a pause continues.
        """
        return float(self.reference_trajectory(self._last_t_s, 1, t_s - self._last_t_s)[0]) \
            if t_s > self._last_t_s else self._reference(self._cur)

    def reference_trajectory(self, t_s: float, n_steps: int, Ts_s: float) -> NDArray[np.float64]:
        """The reference at ``t_s + Ts_s, t_s + 2 Ts_s, ..., t_s + n_steps Ts_s``, C, shape (n_steps,).

        As far as it is known: a guaranteed soak is assumed to stay in band, a wait-for-operator hold to
        continue (the reference stays at the hold level) and a pause to continue.
        """
        self._require_started()
        if n_steps < 0 or not Ts_s > 0:
            raise RecipeError(f"reference_trajectory: need n_steps >= 0 and Ts_s > 0, got {n_steps}, {Ts_s}")
        t_s = float(t_s)
        if t_s < self._last_t_s:
            raise RecipeError(f"reference_trajectory: t_s {t_s} s is before the last advance ({self._last_t_s} s)")
        out = np.empty(n_steps)
        cur = copy.copy(self._cur)
        if self._paused:
            out.fill(self._reference(cur))
            return out
        prev = self._last_t_s
        for k in range(n_steps):
            tk = t_s + (k + 1) * Ts_s
            self._consume(cur, tk - prev, assume_in_band=True, base_t=prev, log=False)
            out[k] = self._reference(cur)
            prev = tk
        return out

    # ---- the segment machine ----------------------------------------------
    def _in_band(self, index: int, readings_c: NDArray[np.float64] | None, assume_in_band: bool) -> bool:
        """Whether a guaranteed soak at segment ``index`` counts (always True for other segments)."""
        seg = self.recipe.segments[index]
        if not isinstance(seg, HoldSegment) or seg.soak_band_c is None or assume_in_band:
            return True
        if readings_c is None:
            return False
        r = np.asarray(readings_c, dtype=float)
        r = r[np.isfinite(r)]
        if r.size == 0:
            return False
        return bool(np.all(np.abs(r - self._seg_start_ref[index]) <= seg.soak_band_c))

    def _holdback_cap_s(self, cur: _Cursor, readings_c: NDArray[np.float64] | None, assume_in_band: bool) -> float:
        """How far (effective s) a holdback ramp may progress: until its reference is the band beyond the
        slowest finite reading (heating: the coldest; cooling: the warmest). ``inf`` without holdback.

        The slowest sensor, not the mean: with the mean a cold zone could lag by more than the band, and
        the zones would not arrive together.
        """
        band = self.recipe.holdback_band(cur.index)
        if band is None or assume_in_band:
            return math.inf
        seg = self.recipe.segments[cur.index]
        assert isinstance(seg, RampSegment)
        start, dur = self._seg_start_ref[cur.index], self._seg_duration[cur.index]
        assert dur is not None
        r = None if readings_c is None else np.asarray(readings_c, dtype=float)
        r = None if r is None else r[np.isfinite(r)]
        if dur <= 0 or seg.target_c == start:
            return math.inf  # nothing to follow: a flat ramp (given by its duration) is a hold
        if r is None or r.size == 0:
            return cur.progress_s
        span = seg.target_c - start
        allowed_c = float(r.min()) + band if span > 0 else float(r.max()) - band
        return (allowed_c - start) / span * dur

    def _remaining(self, cur: _Cursor, in_band: bool) -> float:
        """Time (s) until the current segment ends, inf if it does not end by time alone."""
        seg = self.recipe.segments[cur.index]
        if isinstance(seg, (RampSegment, BakeoutSegment)):
            duration = self._seg_duration[cur.index]
            assert duration is not None  # planned when the segment started
            return max(0.0, duration - cur.progress_s)
        if isinstance(seg, HoldSegment):
            if seg.until_s is not None:
                return max(0.0, seg.until_s - cur.clock_s)
            if seg.soak_band_c is not None and not in_band:
                return math.inf
            assert seg.duration_s is not None  # neither until_s nor a soak band: a duration (HoldSegment's check)
            return max(0.0, seg.duration_s - cur.progress_s)
        if isinstance(seg, WaitSegment):
            return 0.0 if cur.released else math.inf
        return math.inf

    def _consume(self, cur: _Cursor, dt: float, *, readings_c: NDArray[np.float64] | None = None,
                 assume_in_band: bool = False, base_t: float, log: bool,
                 holdback_readings_c: NDArray[np.float64] | None = None) -> list[RecipeEvent]:
        """Play ``dt`` seconds from ``cur`` (mutated), crossing segment ends; return the events.

        A guaranteed soak counts its part of the interval if ``readings_c`` (taken at the end of the
        interval) are in its band, or always with ``assume_in_band`` (projection); a holdback ramp
        progresses up to its cap (:meth:`_holdback_cap_s`), the projection assumes it is followed.
        Sets ``self._held_back`` (when ``log``) to whether a holdback ramp waited.
        """
        events: list[RecipeEvent] = []
        left = dt
        t = base_t
        last = len(self.recipe.segments) - 1
        if log:
            self._held_back = False
        while True:
            in_band = self._in_band(cur.index, readings_c, assume_in_band)
            need = self._remaining(cur, in_band)
            cap = self._holdback_cap_s(cur, holdback_readings_c, assume_in_band)
            dur = self._seg_duration[cur.index]
            if cap < math.inf and need <= left and cur.index != last:
                # holdback: the readings that let the ramp reach its target are those at the end of the
                # interval, so the ramp ends there (the next segment starts with all zones in the band)
                assert dur is not None
                need = math.inf if cap < dur else left
            if cur.index == last or need > left:
                if in_band:
                    step = left if cap == math.inf else max(0.0, min(left, cap - cur.progress_s))
                    if log and step < left - 1e-9 and dt > 0:
                        self._held_back = True
                    cur.progress_s += step
                cur.clock_s += left
                return events
            left -= need
            cur.clock_s += need
            t += need
            cur.index += 1
            cur.progress_s = 0.0
            cur.released = False
            if log:
                events.extend(self._enter(cur.index, t))

    def _enter(self, index: int, t_s: float) -> list[RecipeEvent]:
        self._seg_started_at[index] = t_s
        seg = self.recipe.segments[index]
        events = [RecipeEvent("segment_start", t_s, index)]
        if seg.event is not None:
            events.append(RecipeEvent(seg.event, t_s, index))
        if isinstance(seg, EndSegment):
            self._finished_at = t_s
        return events

    def _reference(self, cur: _Cursor) -> float:
        seg = self.recipe.segments[cur.index]
        start = self._seg_start_ref[cur.index]
        if isinstance(seg, RampSegment):
            dur = self._seg_duration[cur.index]
            assert dur is not None
            if dur <= 0:
                return seg.target_c
            frac = min(1.0, cur.progress_s / dur)
            return start + (seg.target_c - start) * frac
        return start

    def _state(self, t_s: float, events: tuple[RecipeEvent, ...] = ()) -> RecipeState:
        cur = self._cur
        seg = self.recipe.segments[cur.index]
        finished = isinstance(seg, EndSegment)
        return RecipeState(
            t_s=t_s,
            recipe_time_s=cur.clock_s,
            segment_index=cur.index,
            segment_name=self._names[cur.index],
            segment_kind=seg.kind,
            reference_c=self._reference(cur),
            finished=finished,
            heaters_off=finished and isinstance(seg, EndSegment) and seg.action == "heaters_off",
            waiting_for_operator=isinstance(seg, WaitSegment) and not cur.released,
            paused=self._paused,
            segment_elapsed_s=cur.progress_s,
            events=events,
            held_back=self._held_back and not finished,
            bakeout_duty=seg.duty if isinstance(seg, BakeoutSegment) else None,
        )

    # ---- queries -------------------------------------------------------------
    @property
    def started(self) -> bool:
        """Whether :meth:`start` was called."""
        return self._started

    @property
    def state(self) -> RecipeState:
        """The state at the last advance (no events)."""
        self._require_started()
        return self._state(self._last_t_s)

    def segment_start_times(self) -> list[float | None]:
        """Caller time each segment started at, s (None for segments not reached)."""
        return list(self._seg_started_at)

    def indicator_window(self) -> tuple[float, float] | None:
        """(t_i, t_f) of the paper's indicators, caller time s, once the recipe has finished; else None."""
        idx = self.recipe.indicator_segment_index
        started = None if idx is None else self._seg_started_at[idx]
        if started is None or self._finished_at is None:
            return None
        return (float(started), float(self._finished_at))

    # ---- checkpoint ------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """A JSON-serialisable snapshot of the runner (restore with :meth:`set_state`)."""
        self._require_started()
        return {
            "version": STATE_VERSION,
            "recipe": self.recipe.name,
            "recipe_fingerprint": self.recipe.fingerprint(),
            "start_temp_c": self._start_temp_c,
            "t0_s": self._t0_s,
            "last_t_s": self._last_t_s,
            "index": self._cur.index,
            "progress_s": self._cur.progress_s,
            "clock_s": self._cur.clock_s,
            "released": self._cur.released,
            "paused": self._paused,
            "segment_started_at": list(self._seg_started_at),
            "finished_at": self._finished_at,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a snapshot of :meth:`get_state`; refuse one of another recipe or layout."""
        if state.get("version") != STATE_VERSION:
            raise RecipeError(f"recipe state version {state.get('version')!r} is not {STATE_VERSION}")
        if state.get("recipe_fingerprint") != self.recipe.fingerprint():
            raise RecipeError(f"recipe state is for recipe {state.get('recipe')!r} "
                              f"(another definition than {self.recipe.name!r})")
        try:
            index = int(state["index"])
            starts = list(state["segment_started_at"])
            if not 0 <= index < len(self.recipe.segments) or len(starts) != len(self.recipe.segments):
                raise RecipeError("recipe state: segment index or segment list does not fit the recipe")
            self._start_temp_c = float(state["start_temp_c"])
            self._plan()
            self._t0_s = float(state["t0_s"])
            self._last_t_s = float(state["last_t_s"])
            self._cur = _Cursor(index, float(state["progress_s"]), float(state["clock_s"]), bool(state["released"]))
            self._paused = bool(state["paused"])
            self._seg_started_at = [None if s is None else float(s) for s in starts]
            self._finished_at = None if state["finished_at"] is None else float(state["finished_at"])
        except KeyError as err:
            raise RecipeError(f"recipe state: missing key {err}") from None
        self._pending_events = []
        self._started = True
