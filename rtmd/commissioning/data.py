"""The commissioning data set: readings and duties every Ts, in segments, with a content hash.

A :class:`Segment` is an uninterrupted stretch of samples: readings at samples
0..N (C, NaN where a channel did not answer) and the duties applied over each
interval [k Ts, (k+1) Ts) (time-weighted means of what was written, 0..1). A
run stopped and resumed gives two segments (the mold cooled in between; each
is simulated from its own first samples). ``phase`` names what each interval
was for ("rest", "currents", "pulses", "excitation").

:func:`save_segments` / :func:`load_segments` store them in one ``.npz`` (no
pickles); :func:`data_digest` is the SHA-256 the ROM's provenance names.
Units: C, duty 0..1, s.
"""
from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.core.atomic import atomic_open

__all__ = ["Segment", "save_segments", "load_segments", "data_digest", "split_holdout"]


@dataclass(frozen=True)
class Segment:
    """One uninterrupted stretch of Ts samples.

    Attributes
    ----------
    t_s : (N+1,) plant times of the samples, s.
    readings_c : (N+1, n_y) readings, C (NaN: not answering).
    duties : (N, n_u) mean duties over each interval, 0..1.
    phase : (N,) what each interval was for.
    at_rest : the mold was at rest (at ambient throughout) at sample 0: the initial rise is zero
        and each reading there is its channel's level (ambient + offset).
    """

    t_s: NDArray[np.float64]
    readings_c: NDArray[np.float64]
    duties: NDArray[np.float64]
    phase: tuple[str, ...] = ()
    at_rest: bool = False

    def __post_init__(self) -> None:
        n = self.duties.shape[0]
        if self.readings_c.shape[0] != n + 1 or self.t_s.shape != (n + 1,):
            raise ValueError(f"Segment: {n} duty rows need {n + 1} readings and times, got "
                             f"{self.readings_c.shape[0]} and {self.t_s.shape}")
        if self.phase and len(self.phase) != n:
            raise ValueError(f"Segment: {len(self.phase)} phase labels for {n} intervals")

    @property
    def n_samples(self) -> int:
        """Number of intervals N."""
        return int(self.duties.shape[0])

    def slice(self, start: int, stop: int) -> Segment:
        """Intervals start..stop-1 (samples start..stop)."""
        return Segment(t_s=self.t_s[start:stop + 1], readings_c=self.readings_c[start:stop + 1],
                       duties=self.duties[start:stop],
                       phase=tuple(self.phase[start:stop]) if self.phase else (),
                       at_rest=self.at_rest and start == 0)


def split_holdout(segments: Sequence[Segment], fraction: float, *, min_samples: int
                  ) -> tuple[list[Segment], list[Segment]]:
    """(training, held-out): the last ``fraction`` of the intervals of the run, taken from its end.

    The held-out part is cut from the last segment(s) so that it is the end of the run (a later
    stretch the fit never saw); pieces shorter than ``min_samples`` stay in training.
    """
    total = sum(s.n_samples for s in segments)
    want = int(round(fraction * total))
    train: list[Segment] = []
    held: list[Segment] = []
    left = want
    for seg in reversed(segments):
        if left <= 0:
            train.insert(0, seg)
            continue
        take = min(left, seg.n_samples)
        if take >= seg.n_samples:
            held.insert(0, seg)
        else:
            cut = seg.n_samples - take
            if cut >= min_samples:
                train.insert(0, seg.slice(0, cut))
            if take >= min_samples:
                held.insert(0, seg.slice(cut, seg.n_samples))
        left -= take
    return train, held


def save_segments(path: str | Path, segments: Sequence[Segment]) -> Path:
    """Write the segments to ``path`` (.npz) atomically."""
    p = Path(path)
    arrays: dict[str, Any] = {"n_segments": np.array(len(segments))}
    for k, s in enumerate(segments):
        arrays[f"t_s_{k}"] = s.t_s
        arrays[f"readings_c_{k}"] = s.readings_c
        arrays[f"duties_{k}"] = s.duties
        arrays[f"phase_{k}"] = np.array(list(s.phase), dtype="U16")
        arrays[f"at_rest_{k}"] = np.array(bool(s.at_rest))
    with atomic_open(p, "wb") as fh:
        np.savez(fh, **arrays)
    return p


def load_segments(path: str | Path) -> list[Segment]:
    """Read segments written by :func:`save_segments`.

    Raises
    ------
    ValueError
        The file is not a segment file or is inconsistent (names the file).
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            n = int(z["n_segments"])
            out = [Segment(t_s=np.asarray(z[f"t_s_{k}"], float), readings_c=np.asarray(z[f"readings_c_{k}"], float),
                           duties=np.asarray(z[f"duties_{k}"], float),
                           phase=tuple(str(v) for v in z[f"phase_{k}"]), at_rest=bool(z[f"at_rest_{k}"]))
                   for k in range(n)]
    except (KeyError, OSError, ValueError, EOFError) as err:
        raise ValueError(f"commissioning data {p} is unreadable or inconsistent: {err}") from None
    return out


def data_digest(segments: Sequence[Segment]) -> str:
    """SHA-256 over every segment's times, readings and duties (little-endian float64, NaN as stored)."""
    h = hashlib.sha256()
    for s in segments:
        for a in (s.t_s, s.readings_c, s.duties):
            arr = np.ascontiguousarray(np.asarray(a, dtype="<f8"))
            h.update(str(arr.shape).encode())
            h.update(arr.tobytes())
    return h.hexdigest()
