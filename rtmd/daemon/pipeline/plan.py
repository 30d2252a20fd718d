"""Plan: the recipe's reference, then the duties the mode asks for (the controller's in auto).

:func:`advance_recipe` moves the recipe on with the usable readings (the soak judges the control
sensors, the holdback every healthy thermocouple). :func:`duties_without_controller` gives the
duties of every case that needs no solve (a finished recipe, a bake-out, manual, off) or says the
controller must run; :func:`control_inputs` is what the controller then gets. :func:`settle`
handles an operator command or a trip that came in while the cycle computed.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from rtmd.control.base import ControlInputs, ControlResult
from rtmd.daemon.modes import CONTROL_MODES, Mode
from rtmd.estimation.estimate import ObserverEstimate
from rtmd.recipe import RecipeRunner, RecipeState

__all__ = ["DutySource", "Plan", "advance_recipe", "control_inputs", "duties_without_controller", "settle",
           "source_of"]


class DutySource(StrEnum):
    """Where a cycle's duties come from (the limit stage applies the rate and power limits to the controller's)."""

    CONTROLLER = "controller"
    BAKEOUT = "bakeout"
    MANUAL = "manual"
    HOLD = "hold"  #: the duties in force, held (manual -> auto during the solve: bumpless)
    OFF = "off"


@dataclass(frozen=True)
class Plan:
    """The duties the cycle means to apply, before the limits.

    Attributes
    ----------
    duties : (n_heaters,) duties 0..1 (the controller's raw output for ``CONTROLLER``).
    source : where they come from.
    recipe_state : the recipe after this cycle's advance (None: no run, or not in a run mode).
    result : the controller's result (None: it did not run).
    """

    duties: NDArray[np.float64]
    source: DutySource
    recipe_state: RecipeState | None = None
    result: ControlResult | None = None

    @property
    def recipe_ended_off(self) -> bool:
        """The recipe reached its end with ``action = "heaters_off"`` (in auto: the run ends)."""
        st = self.recipe_state
        return st is not None and st.finished and st.heaters_off


def source_of(mode: Mode) -> str:
    """Which duties a mode applies: ``controller`` (auto, paused), ``manual`` or ``off``."""
    return "controller" if mode in CONTROL_MODES else "manual" if mode is Mode.MANUAL else "off"


def advance_recipe(runner: RecipeRunner, t_s: float, readings_c: NDArray[np.float64], usable: NDArray[np.bool_],
                   control_idx: NDArray[np.int_]) -> RecipeState:
    """Advance the recipe to ``t_s`` with the usable readings (NaN elsewhere), C."""
    healthy = np.where(usable, readings_c, np.nan)
    return runner.advance(t_s, healthy[control_idx], holdback_readings_c=healthy)


def duties_without_controller(mode: Mode, state: RecipeState | None, manual_duties: NDArray[np.float64] | None,
                              umax: NDArray[np.float64]) -> Plan | None:
    """The plan of a cycle that needs no solve, or None when the controller must run.

    In auto (or paused) with a run: heaters off once the recipe finished with ``heaters_off``, the
    bake-out duty on every heater not excluded (``umax`` > 0) during a bake-out, else the
    controller. In manual: the operator's duties. Otherwise (idle, no run, a fault): off.
    """
    n = len(umax)
    if mode in CONTROL_MODES and state is not None:
        if state.finished and state.heaters_off:
            return Plan(np.zeros(n), DutySource.OFF, state)
        if state.bakeout_duty is not None:
            return Plan(np.where(umax > 0, state.bakeout_duty, 0.0), DutySource.BAKEOUT, state)
        return None
    if mode is Mode.MANUAL and manual_duties is not None:
        return Plan(np.array(manual_duties, dtype=float), DutySource.MANUAL, state)
    return Plan(np.zeros(n), DutySource.OFF, state)


def control_inputs(estimate: ObserverEstimate, readings_c: NDArray[np.float64], usable: NDArray[np.bool_],
                   reference_c: NDArray[np.float64], u_prev: NDArray[np.float64],
                   umax: NDArray[np.float64], *,
                   intersample_reference_c: NDArray[np.float64] | None = None) -> ControlInputs:
    """What the controller gets: the posterior, the usable readings (NaN elsewhere, C), the reference over
    the horizon (C; ``intersample_reference_c``: also between the instants, for the MPC's corner cost),
    the duties in force and the per-heater bound (0..1)."""
    return ControlInputs(estimate=estimate, readings_c=np.where(usable, readings_c, np.nan), valid=usable,
                         reference_c=reference_c, u_prev=np.array(u_prev, dtype=float),
                         umax=np.array(umax, dtype=float), intersample_reference_c=intersample_reference_c)


def settle(plan: Plan, source_at_start: str, mode_now: Mode, manual_duties: NDArray[np.float64] | None,
           u_prev: NDArray[np.float64]) -> Plan:
    """The plan again when an operator command or a trip changed the mode's duty source during the cycle.

    Unchanged source: ``plan``. Now manual: the operator's duties. Now auto or paused (from manual):
    the duties in force, held (bumpless). Anything else (idle, a fault): off.
    """
    now = source_of(mode_now)
    if now == source_at_start:
        return plan
    if now == "manual" and manual_duties is not None:
        return Plan(np.array(manual_duties, dtype=float), DutySource.MANUAL, plan.recipe_state, plan.result)
    if now == "controller":
        return Plan(np.array(u_prev, dtype=float), DutySource.HOLD, plan.recipe_state, plan.result)
    return Plan(np.zeros(len(u_prev)), DutySource.OFF, plan.recipe_state, plan.result)
