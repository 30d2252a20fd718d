"""Step (b): the identification profile inside [ambient, max-c] within the budget, and its guard.

:func:`plan_excitation` scales a staircase like
:data:`~rtmd.model.excitation.IDENTIFICATION_DESIGN`'s (up, down, up to the
top, down) into [ambient, max_c - :data:`LEVEL_MARGIN_C`], with 2 C/min
ramps, and holds each level as long as the budget left after the check allows
(whole control periods), dropping the last levels when a hold would be shorter
than :data:`MIN_HOLD_PERIODS`. On top, every heater gets its own
multi-level pseudo-random perturbation (:func:`~rtmd.model.excitation.perturbation_sequence`,
the shipped ROM's design).

:class:`ExcitationController` is :func:`~rtmd.model.excitation.run_excitation`'s
law against a station: a common-mode PI on the mean control reading plus the
perturbation, with conditional integration; its state is saved for a resume.

:class:`TemperatureGuard` runs on every supervision read: when the hottest
reading comes within :data:`GUARD_CUT_MARGIN_C` of max_c every duty is cut to
0, and duties come back only below max_c - :data:`GUARD_RESUME_MARGIN_C`.
The mold heats at most ~2.4 C/min (reference-mold.md), so a 1 s read sees a
reading at most 0.04 C further; the margin covers the heat already in the
steel between a cartridge and the sensor.

Units: C, s, duty 0..1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from rtmd.model.excitation import IDENTIFICATION_DESIGN, ExcitationDesign, perturbation_sequence

__all__ = [
    "plan_excitation",
    "ExcitationController",
    "TemperatureGuard",
    "LEVEL_FRACTIONS",
    "LEVEL_MARGIN_C",
    "MIN_HOLD_PERIODS",
    "GUARD_CUT_MARGIN_C",
    "GUARD_RESUME_MARGIN_C",
]

#: Levels as fractions of [ambient, top]: up, down, up to the top, down (IDENTIFICATION_DESIGN's shape).
LEVEL_FRACTIONS = (0.4, 0.7, 0.5, 1.0, 0.75)
#: The top level lies this far below max_c, C (room for the perturbation and the PI's overshoot).
LEVEL_MARGIN_C = 15.0
#: A level is held at least this many control periods, or it is dropped.
MIN_HOLD_PERIODS = 3
#: The guard cuts every duty when a reading is within this of max_c, C.
GUARD_CUT_MARGIN_C = 6.0
#: ... and gives them back below max_c minus this, C.
GUARD_RESUME_MARGIN_C = 10.0


def plan_excitation(*, budget_s: float, ambient_c: float, max_c: float, Ts_s: float,
                    base: ExcitationDesign = IDENTIFICATION_DESIGN) -> ExcitationDesign:
    """The excitation design that fits ``budget_s`` of plant time from ``ambient_c`` below ``max_c``.

    Raises
    ------
    ValueError
        When not even the first level can be reached and held within the budget, or max_c is too
        close to ambient for a level.
    """
    top = max_c - LEVEL_MARGIN_C
    if top <= ambient_c + 10.0:
        raise ValueError(f"max-c {max_c:g} C leaves no room for an excitation above ambient {ambient_c:.1f} C "
                         f"(the top level is {LEVEL_MARGIN_C:g} C below max-c)")
    levels = [ambient_c + f * (top - ambient_c) for f in LEVEL_FRACTIONS]
    rate = base.ramp_c_per_s
    for n in range(len(levels), 0, -1):
        lv = levels[:n]
        ramp_s = 0.0
        cur = ambient_c
        for level in lv:
            ramp_s += math.ceil(abs(level - cur) / (rate * Ts_s)) * Ts_s
            cur = level
        hold = math.floor((budget_s - ramp_s) / n / Ts_s) * Ts_s
        if hold >= MIN_HOLD_PERIODS * Ts_s:
            return replace(base, levels_c=tuple(round(v, 1) for v in lv), hold_s=float(hold), Ts_s=float(Ts_s))
    raise ValueError(f"a budget of {budget_s / 3600:.2f} h after the check cannot ramp to "
                     f"{levels[0]:.0f} C and hold it {MIN_HOLD_PERIODS} periods of {Ts_s:g} s")


@dataclass
class ExcitationController:
    """Common-mode PI on the mean control reading plus the per-heater perturbation (run_excitation's law).

    Parameters
    ----------
    design : the excitation design. reference_c : (N,) the level reference per period, C.
    perturbation : (N, n_u) the perturbation per period, duty.
    integral : the PI's integral state, K s. k : next period index.
    """

    design: ExcitationDesign
    reference_c: NDArray[np.float64]
    perturbation: NDArray[np.float64]
    integral: float = 0.0
    k: int = 0

    @classmethod
    def build(cls, design: ExcitationDesign, *, start_c: float, n_inputs: int, seed: int) -> ExcitationController:
        """A controller for ``design`` from the temperature ``start_c`` with the perturbation of ``seed``."""
        ref = design.reference_c(start_c)
        pert = perturbation_sequence(design, ref.size, n_inputs, np.random.default_rng(seed))
        return cls(design=design, reference_c=ref, perturbation=pert)

    @property
    def n_periods(self) -> int:
        """Number of periods of the profile."""
        return int(self.reference_c.size)

    @property
    def done(self) -> bool:
        """Whether every period has been run."""
        return self.k >= self.n_periods

    def next_duties(self, mean_control_c: float) -> NDArray[np.float64]:
        """Duties for the next period from the mean control reading now, C (advances the period)."""
        d = self.design
        err = float(self.reference_c[self.k] - mean_control_c)
        base_unclipped = d.kp_per_k * err + d.ki_per_k_s * self.integral
        base = min(max(base_unclipped, 0.0), d.max_base_duty)
        if base == base_unclipped:
            self.integral += err * d.Ts_s
        u = np.clip(base + self.perturbation[self.k], 0.0, 1.0)
        self.k += 1
        return u

    def get_state(self) -> dict:
        """JSON-serializable state (the arrays are rebuilt from design, start and seed)."""
        return {"integral": self.integral, "k": self.k}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`."""
        self.integral = float(state["integral"])
        self.k = int(state["k"])


@dataclass
class TemperatureGuard:
    """Cuts every duty when a reading nears ``max_c`` (module docstring); latched until it cools."""

    max_c: float
    cut: bool = False
    cuts: int = 0
    hottest_c: float = -math.inf

    def update(self, readings_c: NDArray[np.float64]) -> bool:
        """Feed one read's readings (NaN ignored); return True while duties must be 0."""
        r = np.asarray(readings_c, dtype=float)
        hot = float(np.nanmax(r)) if np.any(np.isfinite(r)) else -math.inf
        self.hottest_c = max(self.hottest_c, hot)
        if not self.cut and hot >= self.max_c - GUARD_CUT_MARGIN_C:
            self.cut = True
            self.cuts += 1
        elif self.cut and hot < self.max_c - GUARD_RESUME_MARGIN_C:
            self.cut = False
        return self.cut
