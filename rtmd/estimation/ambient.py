"""Ambient temperature of the operating point (issue 16, item 1): where it comes from, and a start at rest.

The ROM and the observer work in rises above ambient, so the ambient is the
observer's operating point. It is taken from, in this order:

1. the operator: ``[model] ambient_c`` in the configuration, or ``ctl ambient C`` at run time;
2. an ambient channel of the station, if it has one (the fieldbus contract of
   ``io-map.md`` has no ambient register, so the reference station has none);
3. an estimate at a cold start: a mold that has been at rest sits at ambient, so
   when the fitted readings are close together (within :data:`REST_BAND_C`, which
   leaves room for calibration offsets of +-0.5 C and the noise) and in the
   range a shop's air can have (:data:`REST_RANGE_C`), their median is the ambient;
4. otherwise the last known value (the checkpoint's), with a warning;
5. otherwise the mold definition's ``ambient_c``, with a warning.

:func:`rest_check` is the pure test of 3: it also tells the observer whether
the start is at rest (then the spread of the readings is taken as calibration
offsets, not heat: :meth:`~rtmd.estimation.observer.PerturbationObserver.initialize`).
A uniform mold is at rest: one cooling down or heating has gradients of several
K between its faces and its centre. Temperatures C.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["RestCheck", "rest_check", "REST_BAND_C", "REST_RANGE_C", "MIN_REST_CHANNELS", "AMBIENT_SOURCES"]

#: Largest spread (max - min) of the fitted readings of a mold at rest, C: two thermocouples offset by
#: +-0.5 C each, plus 3 sigma of the 0.1 C noise on each and the 0.1 C reporting step.
REST_BAND_C = 2 * 0.5 + 2 * 3 * 0.1 + 0.1
#: Range an ambient estimated from the readings may have, C (a heated shop's air; outside it the
#: mold is not at ambient but uniform at some other temperature, e.g. soaked in a hold).
REST_RANGE_C = (5.0, 40.0)
#: Fewest valid readings a rest estimate needs (one sensor cannot show a spread).
MIN_REST_CHANNELS = 3
#: The sources an ambient value can come from, in order of precedence.
AMBIENT_SOURCES = ("operator", "config", "channel", "rest_estimate", "checkpoint", "mold")


@dataclass(frozen=True)
class RestCheck:
    """Whether the mold is at rest, and the ambient its readings say.

    Attributes
    ----------
    at_rest : the readings are close together, and around ``ambient_c`` if one was given.
    estimate_c : median of the valid readings, C (NaN without any).
    spread_c : max - min of the valid readings, C (NaN without any).
    reason : why not at rest ("" when at rest).
    """

    at_rest: bool
    estimate_c: float
    spread_c: float
    reason: str


def rest_check(readings_c: ArrayLike, valid: ArrayLike, *, ambient_c: float | None = None,
               band_c: float = REST_BAND_C, range_c: tuple[float, float] = REST_RANGE_C) -> RestCheck:
    """Is a mold with these readings at rest (at ambient)?

    Parameters
    ----------
    readings_c : (n,) readings of the fitted channels, C; or (k, n) for k successive reads (then the
        readings must also be steady: every channel within ``band_c`` / 2 over the reads).
    valid : (n,) boolean mask of the usable readings.
    ambient_c : a known ambient (operator, config), C: the readings must sit around it; None: the
        median is the estimate and must lie in ``range_c``.
    band_c : largest spread of the readings at rest, C.
    range_c : (low, high) plausible ambient, C.
    """
    z = np.atleast_2d(np.asarray(readings_c, dtype=float))
    ok = np.asarray(valid, dtype=bool) & np.all(np.isfinite(z), axis=0)
    if ok.shape != (z.shape[1],):
        raise ValueError(f"rest_check: valid must have {z.shape[1]} entries, got {ok.shape}")
    if ok.sum() < MIN_REST_CHANNELS:
        return RestCheck(False, float("nan"), float("nan"),
                         f"only {int(ok.sum())} valid readings (at least {MIN_REST_CHANNELS} are needed)")
    last = z[-1, ok]
    est = float(np.median(last))
    spread = float(last.max() - last.min())
    if spread > band_c:
        return RestCheck(False, est, spread, f"readings spread over {spread:.2f} C (> {band_c:.2f} C at rest)")
    drift = float(np.max(z[:, ok].max(axis=0) - z[:, ok].min(axis=0)))
    if z.shape[0] > 1 and drift > band_c / 2:
        return RestCheck(False, est, spread, f"readings moved {drift:.2f} C over the reads (not steady)")
    if ambient_c is not None:
        if abs(est - ambient_c) > band_c / 2:
            return RestCheck(False, est, spread, f"readings at {est:.2f} C, not at the ambient {ambient_c:.2f} C")
    elif not (range_c[0] <= est <= range_c[1]):
        return RestCheck(False, est, spread, f"readings at {est:.2f} C, outside the ambient range "
                                             f"{range_c[0]:g}..{range_c[1]:g} C (uniform but not at ambient)")
    return RestCheck(True, est, spread, "")
