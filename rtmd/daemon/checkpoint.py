"""Checkpoint of a running control loop, written atomically every cycle, and the resume decision.

A checkpoint holds what a restarted daemon needs to continue bumplessly: the
run and cycle number, the plant time, the mode, the last duties applied, the
recipe position (:meth:`rtmd.recipe.RecipeRunner.get_state`), the observer's
and the controller's state, and whether the loop was in a fault. It is JSON
(short numpy arrays as lists; float arrays and float lists of at least
:data:`PACK_MIN_FLOATS` values, such as the observer's covariance, packed
exactly as base64 of their float64 bytes; files with them as plain lists are
read as well) written to a temporary file in the same folder,
fsynced and renamed over the old one: a reader sees the old or the new
checkpoint, never half of one.

On start the daemon resumes only a checkpoint that is younger than
``resume_within_wall_s`` (wall clock), not of a faulted loop, of the same
mold and controller: otherwise it starts in a safe idle state (heaters off)
and says why (:func:`resume_decision`).
"""
from __future__ import annotations

import base64
import binascii
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.core.atomic import write_text_atomic

__all__ = ["Checkpoint", "write_checkpoint", "read_checkpoint", "resume_decision", "ResumeDecision",
           "CHECKPOINT_VERSION", "CheckpointError", "CheckpointWriteError", "set_aside_checkpoint",
           "check_checkpoint_writable", "REJECTED_SUFFIX", "CHECKPOINT_MODES"]

#: Layout version of the checkpoint file.
CHECKPOINT_VERSION = 1
#: A rejected checkpoint is renamed to ``<name><REJECTED_SUFFIX><UTC time>`` (kept for inspection).
REJECTED_SUFFIX = ".rejected-"
#: strftime format of the UTC time in a rejected checkpoint's name.
REJECTED_TIME_FORMAT = "%Y%m%dT%H%M%SZ"
#: The loop modes a checkpoint may hold.
CHECKPOINT_MODES = ("idle", "auto", "manual", "paused", "fault")


class CheckpointError(ValueError):
    """A checkpoint file is unreadable or of another layout."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (disk full, folder unwritable, ...); the old one is left as it was.

    Attributes
    ----------
    path : the checkpoint file.
    cause : the OS error as raised.
    """

    def __init__(self, path: Path, cause: OSError) -> None:
        self.path, self.cause = path, cause
        self.message = f"checkpoint {path}: cannot write: {type(cause).__name__}: {cause.strerror or cause}"
        super().__init__(cause.errno, self.message)

    def __str__(self) -> str:
        return self.message


def _to_json(obj: Any) -> Any:
    """``obj`` as JSON-ready data: arrays with their dtype and shape, non-finite floats spelled out.

    An integer, boolean or all-finite float array is its ``tolist()`` as it is (one C call, no walk
    over its elements: the observer's covariance is thousands of them, every cycle); a dataclass
    is its fields (as :func:`dataclasses.asdict`, without its deep copy).
    """
    if isinstance(obj, np.ndarray):
        data = obj.tolist()
        if not (obj.dtype.kind in "biu" or (obj.dtype.kind == "f" and np.isfinite(obj).all())):
            data = [_to_json(v) for v in data]
        return {"__ndarray__": data, "dtype": str(obj.dtype), "shape": obj.shape}
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_json(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _to_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_json(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"__float__": repr(obj)}
    return obj


def _plain(obj: Any) -> Any:
    """``json.dumps``'s hook for what it cannot write itself, when every float is finite (else ValueError)."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"array of dtype {obj.dtype}")
        if obj.dtype.kind == "f" and not np.isfinite(obj).all():
            raise ValueError("non-finite value in an array")
        return {"__ndarray__": obj.tolist(), "dtype": str(obj.dtype), "shape": obj.shape}
    if isinstance(obj, np.generic):
        return obj.item()
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in fields(obj)}
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


#: Fewest floats an array or a list of floats must hold to be written packed (binary, base64).
PACK_MIN_FLOATS = 64


def _b64_f64(a: NDArray[np.float64]) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype="<f8").tobytes()).decode("ascii")


def _exactly_symmetric(a: NDArray[np.float64]) -> bool:
    """``a`` is square and equal to its transpose bit for bit (NaN never is: it would not round-trip)."""
    return a.ndim == 2 and a.shape[0] == a.shape[1] and bool(np.array_equal(a, a.T))


def _unpack_symmetric(upper: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The (n, n) matrix whose upper triangle, row by row, is ``upper`` (mirrored below the diagonal)."""
    if upper.size != n * (n + 1) // 2:
        raise ValueError(f"a symmetric array of {n} x {n} needs {n * (n + 1) // 2} values, got {upper.size}")
    a = np.empty((n, n))
    a[np.triu_indices(n)] = upper
    lower = np.tril_indices(n, -1)
    a[lower] = a.T[lower]
    return a


def _only_floats(obj: list[Any] | tuple[Any, ...], depth: int) -> bool:
    """Every leaf of the ``depth``-deep nested sequence ``obj`` is a Python float (row by row, in C)."""
    if depth == 1:
        return set(map(type, obj)) == {float}
    return all(isinstance(row, (list, tuple)) and _only_floats(row, depth - 1) for row in obj)


def _pack_float_list(obj: list[Any] | tuple[Any, ...]) -> dict[str, Any] | None:
    """A rectangular (nested) list holding Python floats only, packed; None for anything else.

    numpy reads the list once (a ragged one is refused); a list it reads as float64 is packed only
    when every leaf was a float already, so an int or a bool among them is never turned into one.
    """
    try:
        a = np.asarray(obj)
    except ValueError:  # ragged
        return None
    if a.dtype != np.float64 or a.size < PACK_MIN_FLOATS or not _only_floats(obj, a.ndim):
        return None
    return {"__f64__": _b64_f64(a), "shape": list(a.shape), "list": True}


#: Leaf types :func:`_pack` passes through as they are (exact types: a numpy scalar or a subclass is not one).
_SCALARS: frozenset[type] = frozenset({str, int, float, bool, type(None)})


def _pack(obj: Any) -> Any:
    """``obj`` with its float arrays and long float lists packed: ``{"__f64__": base64 of the little-endian
    float64 bytes, "shape": [...]}`` (``"list": true`` when it was a list; ``"symmetric": true`` when a
    square array equal to its transpose bit for bit is stored as its upper triangle, row by row). Exact
    (every bit, NaN and infinities too) and written in one pass; the observer's covariance is thousands
    of floats, every cycle."""
    if type(obj) in _SCALARS:   # most leaves: nothing to pack, and no dataclass test for each
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype == np.float64 and obj.size >= PACK_MIN_FLOATS:
            if _exactly_symmetric(obj):   # a covariance: its upper triangle, row by row, holds all of it
                return {"__f64__": _b64_f64(obj[np.triu_indices(obj.shape[0])]), "shape": list(obj.shape),
                        "symmetric": True}
            return {"__f64__": _b64_f64(obj), "shape": list(obj.shape)}
        return obj
    if isinstance(obj, dict):
        return {k: _pack(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        if len(obj) and isinstance(obj[0], (float, list)):
            packed = _pack_float_list(obj)
            if packed is not None:
                return packed
        if all(type(v) in _SCALARS for v in obj):
            return list(obj)
        return [_pack(v) for v in obj]
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _pack(getattr(obj, f.name)) for f in fields(obj)}
    return obj


def checkpoint_json(cp: Checkpoint) -> str:
    """The checkpoint file's text: compact JSON of ``cp``, its long float arrays and lists packed (:func:`_pack`).

    Written by the C encoder in one pass when every float left unpacked is finite (the usual case);
    otherwise element by element, spelling a non-finite float out (``{"__float__": "nan"}``).
    """
    packed = _pack(cp)
    try:
        return json.dumps(packed, separators=(",", ":"), allow_nan=False, default=_plain)
    except (ValueError, TypeError):
        return json.dumps(_to_json(packed), separators=(",", ":"))


def _from_json(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__f64__" in obj:
            a = np.frombuffer(base64.b64decode(obj["__f64__"], validate=True), dtype="<f8").astype(np.float64)
            shape = [int(n) for n in obj["shape"]]
            if obj.get("symmetric"):
                if len(shape) != 2 or shape[0] != shape[1]:
                    raise ValueError(f"a symmetric array must be square, its shape is {shape}")
                a = _unpack_symmetric(a, shape[0])
            else:
                a = a.reshape(shape)
            return a.tolist() if obj.get("list") else a
        if "__ndarray__" in obj:
            flat = np.array(_from_json(obj["__ndarray__"]), dtype=obj["dtype"])
            return flat.reshape(obj["shape"])
        if "__float__" in obj:
            return float(obj["__float__"])
        return {k: _from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_json(v) for v in obj]
    return obj


@dataclass
class Checkpoint:
    """The loop's state after a cycle.

    Attributes
    ----------
    run_id : the records run id, or None when idle.
    cycle : the last completed cycle number.
    t_s : plant time of that cycle, s.
    mode : ``auto``, ``manual``, ``idle``.
    duties : (20,) last duties applied, 0..1.
    faulted : the loop was latched in a fault when written.
    fault_reason : why, if faulted.
    recipe : recipe name, or None.
    recipe_state : :meth:`RecipeRunner.get_state`, or None.
    recipe_definition : the recipe itself (``Recipe.model_dump``), so a resume does not depend on its file.
    observer_state, controller_state : each core's own state dict, or None.
    manual_duties : duties held in manual mode, or None.
    mold_fingerprint, controller : what the state belongs to.
    wall : wall time written (UNIX s).
    """

    run_id: int | None
    cycle: int
    t_s: float
    mode: str
    duties: list[float]
    faulted: bool = False
    fault_reason: str | None = None
    recipe: str | None = None
    recipe_state: dict[str, Any] | None = None
    recipe_definition: dict[str, Any] | None = None
    observer_state: dict[str, Any] | None = None
    controller_state: dict[str, Any] | None = None
    manual_duties: list[float] | None = None
    mold_fingerprint: str | None = None
    controller: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    wall: float = field(default_factory=time.time)
    version: int = CHECKPOINT_VERSION


def write_checkpoint(path: str | Path, cp: Checkpoint) -> None:
    """Write ``cp`` to ``path`` atomically (temporary file, fsync, rename, fsync of the folder).

    Raises
    ------
    CheckpointWriteError
        Any OS error on the way (the file at ``path`` is then the old checkpoint, untouched, and
        no temporary file is left behind).
    """
    path = Path(path)
    blob = checkpoint_json(cp)
    try:
        write_text_atomic(path, blob)
    except OSError as err:
        raise CheckpointWriteError(path, err) from err


def read_checkpoint(path: str | Path) -> Checkpoint | None:
    """Read a checkpoint; None if there is none.

    Raises
    ------
    CheckpointError
        If the file exists but is not a checkpoint of this layout.

    The file must be a JSON object of this layout: every field of :class:`Checkpoint` of its type
    (``[]``, ``"hello"``, a string ``t_s``, a missing or an unknown key are each refused, naming the
    key), so a checkpoint that was read is safe to use.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as err:
        why = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        raise CheckpointError(f"checkpoint {path}: unreadable ({why})") from None
    try:
        raw = json.loads(text)
    except (ValueError, RecursionError) as err:
        raise CheckpointError(f"checkpoint {path}: unreadable ({err})") from None
    if not isinstance(raw, dict):
        raise CheckpointError(f"checkpoint {path}: not a JSON object (a JSON {_json_kind(raw)})")
    if raw.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path}: layout version {raw.get('version')!r}, "
                              f"expected {CHECKPOINT_VERSION}")
    try:
        data = _from_json(raw)
    except (KeyError, TypeError, ValueError, RecursionError, binascii.Error) as err:
        raise CheckpointError(f"checkpoint {path}: a numpy array in it is malformed "
                              f"({type(err).__name__}: {err})") from None
    problems = _shape_problems(data)
    if problems:
        raise CheckpointError(f"checkpoint {path}: wrong shape: " + "; ".join(problems))
    return Checkpoint(**data)


def _json_kind(v: Any) -> str:
    return {list: "array", str: "string", bool: "boolean", int: "number", float: "number"}.get(
        type(v), "null" if v is None else type(v).__name__)


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_dict_or_none(v: Any) -> bool:
    return v is None or isinstance(v, dict)


def _is_str_or_none(v: Any) -> bool:
    return v is None or isinstance(v, str)


def _is_duties(v: Any) -> bool:
    return isinstance(v, list) and all(_is_real(d) for d in v)


#: Each field of a checkpoint and what it must be (checked by :func:`read_checkpoint`).
_FIELD_CHECKS: dict[str, tuple[Any, str]] = {
    "run_id": (lambda v: v is None or _is_int(v), "an integer or null"),
    "cycle": (_is_int, "an integer"),
    "t_s": (_is_real, "a finite number (plant s)"),
    "mode": (lambda v: v in CHECKPOINT_MODES, "one of " + ", ".join(CHECKPOINT_MODES)),
    "duties": (_is_duties, "a list of finite duties"),
    "faulted": (lambda v: isinstance(v, bool), "true or false"),
    "fault_reason": (_is_str_or_none, "a string or null"),
    "recipe": (_is_str_or_none, "a string or null"),
    "recipe_state": (_is_dict_or_none, "an object or null"),
    "recipe_definition": (_is_dict_or_none, "an object or null"),
    "observer_state": (_is_dict_or_none, "an object or null"),
    "controller_state": (_is_dict_or_none, "an object or null"),
    "manual_duties": (lambda v: v is None or _is_duties(v), "a list of finite duties or null"),
    "mold_fingerprint": (_is_str_or_none, "a string or null"),
    "controller": (_is_str_or_none, "a string or null"),
    "extra": (lambda v: isinstance(v, dict), "an object"),
    "wall": (_is_real, "a finite number (UNIX s)"),
    "version": (_is_int, "an integer"),
}
#: Fields a checkpoint must have (the others have defaults).
_REQUIRED_FIELDS = ("run_id", "cycle", "t_s", "mode", "duties")


def _shape_problems(data: dict[str, Any]) -> list[str]:
    """What is wrong with a decoded checkpoint object, one text per key (empty: a checkpoint)."""
    out = [f"missing key {k!r}" for k in _REQUIRED_FIELDS if k not in data]
    out += [f"unknown key {k!r}" for k in data if k not in _FIELD_CHECKS]
    for k, (ok, what) in _FIELD_CHECKS.items():
        if k in data and not ok(data[k]):
            out.append(f"{k} must be {what}, got {_short(data[k])}")
    return out


def _short(v: Any, limit: int = 40) -> str:
    text = repr(v)
    return text if len(text) <= limit else text[:limit] + "..."


def set_aside_checkpoint(path: str | Path, now_wall: float) -> Path:
    """Rename a rejected checkpoint to ``<name>.rejected-<UTC time>`` beside it; return the new path.

    The next start then finds no checkpoint (starts idle) instead of the same bad file again;
    the file is kept for inspection. A name already taken gets ``-1``, ``-2``, ... appended.

    Raises
    ------
    OSError
        If the file cannot be renamed (the caller reports it; the first checkpoint write replaces it).
    """
    path = Path(path)
    stamp = time.strftime(REJECTED_TIME_FORMAT, time.gmtime(now_wall))
    target = path.with_name(f"{path.name}{REJECTED_SUFFIX}{stamp}")
    n = 0
    while target.exists():
        n += 1
        target = path.with_name(f"{path.name}{REJECTED_SUFFIX}{stamp}-{n}")
    os.rename(path, target)
    return target


def check_checkpoint_writable(path: str | Path) -> None:
    """Make sure a checkpoint can be written at ``path``: its folder exists (created) and takes a file.

    Raises
    ------
    CheckpointWriteError
        Naming the file and the OS error (checked at start, so a daemon that could not checkpoint
        its first cycle does not start).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=path.parent)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise CheckpointWriteError(path, err) from err


@dataclass(frozen=True)
class ResumeDecision:
    """Whether to resume a checkpoint, and the reason either way."""

    resume: bool
    reason: str


def resume_decision(cp: Checkpoint | None, *, now_wall: float, resume_within_wall_s: float,
                    mold_fingerprint: str | None, controller: str) -> ResumeDecision:
    """Decide whether the checkpoint ``cp`` may be resumed bumplessly.

    Resumes only an active run (auto or manual), younger than ``resume_within_wall_s``, not faulted,
    of the same mold and controller.
    """
    if cp is None:
        return ResumeDecision(False, "no checkpoint: starting idle")
    age = now_wall - cp.wall
    if cp.faulted:
        return ResumeDecision(False, f"the previous run ended in a fault ({cp.fault_reason}): starting idle, "
                                     "heaters off; clear with 'rtmd ctl reset'")
    if cp.mode not in ("auto", "manual", "paused") or cp.run_id is None:
        return ResumeDecision(False, f"the checkpoint holds no active run (mode {cp.mode}): starting idle")
    if age > resume_within_wall_s or age < 0:
        return ResumeDecision(False, f"checkpoint is {age:.0f} s old (resume within {resume_within_wall_s:.0f} s): "
                                     "starting idle, heaters off")
    if mold_fingerprint is not None and cp.mold_fingerprint not in (None, mold_fingerprint):
        return ResumeDecision(False, "checkpoint was written for another mold definition: starting idle")
    if cp.controller not in (None, controller):
        return ResumeDecision(False, f"checkpoint was written by controller {cp.controller!r}, "
                                     f"configured {controller!r}: starting idle")
    return ResumeDecision(True, f"resuming run {cp.run_id} at cycle {cp.cycle + 1} "
                                f"(checkpoint {age:.0f} s old, mode {cp.mode})")
