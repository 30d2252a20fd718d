"""Reproducibility of the standard MPC across QP solver settings.

With 20 heaters for 6 control sensors many power splits fit the sensors about
equally well; a QP solved only to a residual tolerance would leave the split (and
so T7..T14 and the indicators) to the solver. The project's QP is strictly convex
(R > 0 on the increments) and every solve ends with an exact active-set refinement
(``ControllerSettings.refine_exact``), so the minimiser is unique and the solver
should not matter. :func:`run_reproducibility` runs the same scenario with each
:data:`SOLVER_VARIANTS` entry and :func:`reproducibility_spread` reports the
largest difference of each indicator (true temperatures) from the first run.

Temperatures C.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rtmd.core.indicators import INDICATOR_KEYS
from rtmd.experiment.harness import BenchSettings, ProgressCallback, RunResult, run_closed_loop

__all__ = [
    "SOLVER_VARIANTS",
    "REPRODUCIBILITY_TOL_C",
    "ReproducibilitySpread",
    "reproducibility_spread",
    "run_reproducibility",
]

#: Largest difference allowed between the runs' indicators, C (the issue).
REPRODUCIBILITY_TOL_C = 0.05
#: Solver settings compared (name -> ControllerSettings keys); the first is the production default.
SOLVER_VARIANTS: Mapping[str, dict[str, Any]] = {
    "OSQP (polish off, exact refinement)": {},
    "OSQP polish on": {"osqp_polishing": True},
    "Hildreth": {"solver": "hildreth"},
}


@dataclass(frozen=True)
class ReproducibilitySpread:
    """Largest |indicator - indicator of the first run| over the runs, per indicator, C."""

    per_indicator_c: dict[str, float]

    @property
    def worst_c(self) -> float:
        """The largest of them, C."""
        return max(self.per_indicator_c.values(), default=0.0)

    @property
    def within_tolerance(self) -> bool:
        """Whether every indicator agrees within :data:`REPRODUCIBILITY_TOL_C`."""
        return self.worst_c <= REPRODUCIBILITY_TOL_C


def reproducibility_spread(results: Sequence[RunResult]) -> ReproducibilitySpread:
    """Spread of the four indicators and the max deviation (true temperatures) against the first run."""
    if not results:
        raise ValueError("reproducibility_spread needs at least one run")
    keys = (*INDICATOR_KEYS, "max_abs_deviation_c")
    ref = results[0].from_truth
    return ReproducibilitySpread({k: max(abs(getattr(r.from_truth, k) - getattr(ref, k)) for r in results)
                                  for k in keys})


def run_reproducibility(*, scenario: str = "S1", controller: str = "standard",
                        variants: Mapping[str, dict[str, Any]] = SOLVER_VARIANTS,
                        bench: BenchSettings | None = None,
                        on_start: Callable[[str], ProgressCallback | None] | None = None,
                        known: Sequence[RunResult] = ()) -> list[tuple[str, RunResult]]:
    """Run ``scenario`` with ``controller`` once per solver variant; return (variant, result) pairs.

    A nominal run of ``known`` with the same scenario, controller and bench stands for the
    variant without settings (the production default) instead of being run again.
    """
    b = bench or BenchSettings()
    out = []
    for name, settings in variants.items():
        hit = next((r for r in known if not settings and not r.controller_settings and r.scenario == scenario
                    and r.controller == controller and r.overrides.nominal and r.bench == b), None)
        if hit is not None:
            out.append((name, hit))
            continue
        progress = on_start(name) if on_start is not None else None
        out.append((name, run_closed_loop(scenario, controller, controller_settings=settings, bench=bench,
                                          progress=progress)))
    return out
