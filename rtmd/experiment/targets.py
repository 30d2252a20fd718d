"""What issue 5 asks the closed-loop results to show, checked against the figures of the runs.

Each check is computed from the runs (true temperatures over the fitted sensors,
as the issue states them) and reports the figures it compared, so the results
page says by how much a target is met or missed. A check whose runs are missing
is reported as not evaluated rather than passed.

Temperatures C.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rtmd.core.indicators import INDICATOR_KEYS
from rtmd.experiment.harness import RunResult
from rtmd.experiment.reproducibility import REPRODUCIBILITY_TOL_C, ReproducibilitySpread
from rtmd.experiment.robustness import RobustnessVerdict
from rtmd.experiment.scenarios import PAPER_FIGURES, RTM_BAND_C

__all__ = ["TargetCheck", "check_targets", "S2_FINAL_HOLD_BAND_C", "S2_MIN_CURE"]

#: S2: largest deviation allowed in the final hold, C (the issue).
S2_FINAL_HOLD_BAND_C = 2.0
#: S2: degree of cure required at t_f (the issue).
S2_MIN_CURE = 0.9
_SHORT = dict(zip(INDICATOR_KEYS, ("avg,stat", "ref,stat", "avg,global", "ref,global"), strict=True))


@dataclass(frozen=True)
class TargetCheck:
    """One target: what, whether it holds (None: its runs are missing), and the figures compared."""

    name: str
    passed: bool | None
    detail: str


def _nominal(results: Sequence[RunResult], scenario: str, controller: str) -> RunResult | None:
    for r in results:
        if r.scenario == scenario and r.controller == controller and r.overrides.nominal \
                and not r.controller_settings:
            return r
    return None


def _vs_paper(r: RunResult | None, scenario: str, name: str) -> TargetCheck:
    if r is None:
        return TargetCheck(name, None, f"no nominal {scenario} symmetric run")
    paper = PAPER_FIGURES[(scenario, "symmetric")]
    parts, ok = [], True
    for k, p in zip(INDICATOR_KEYS, paper, strict=True):
        v = getattr(r.from_truth, k)
        ok &= v <= p
        parts.append(f"{_SHORT[k]} {v:.2f} vs {p:.2f} ({v - p:+.2f})")
    return TargetCheck(name, ok, "; ".join(parts))


def _budget_note(v: RobustnessVerdict) -> str:
    """", ramp infeasible: ..." when the heaters cannot follow the ramp into the hold, else ""."""
    b = v.ramp_budget
    if b is None or b.feasible:
        return ""
    return (f"; ramp infeasible: {b.rate_c_per_min:g} C/min to {b.hold_c:g} C needs {b.needed_w / 1e3:.2f} kW, "
            f"the heaters give {b.available_w / 1e3:.2f} kW")


def check_targets(results: Sequence[RunResult], *, robustness: Sequence[RobustnessVerdict] = (),
                  reproducibility: ReproducibilitySpread | None = None) -> list[TargetCheck]:
    """The issue's "must show" list evaluated on ``results`` (nominal runs), robustness and reproducibility."""
    checks: list[TargetCheck] = []
    sym1 = _nominal(results, "S1", "symmetric")
    checks.append(_vs_paper(sym1, "S1", "S1, T1..T14 true: symmetric MPC at or below the paper's symmetric MPC"))
    pid1 = _nominal(results, "S1", "pid")
    name = "S1, T1..T14 true: symmetric MPC below the PID on every indicator"
    if sym1 is None or pid1 is None:
        checks.append(TargetCheck(name, None, "needs the nominal S1 symmetric and PID runs"))
    else:
        parts, ok = [], True
        for k in INDICATOR_KEYS:
            a, b = getattr(sym1.from_truth, k), getattr(pid1.from_truth, k)
            ok &= a < b
            parts.append(f"{_SHORT[k]} {a:.2f} vs PID {b:.2f}")
        checks.append(TargetCheck(name, ok, "; ".join(parts)))
    ext1, std1 = _nominal(results, "S1", "extended"), _nominal(results, "S1", "standard")
    name = "S1, T1..T14 true: symmetric <= extended <= standard on both RMSE_avg indicators"
    if sym1 is None or ext1 is None or std1 is None:
        checks.append(TargetCheck(name, None, "needs the nominal S1 symmetric, extended and standard runs"))
    else:
        parts, ok = [], True
        for k in ("rmse_avg_stat_c", "rmse_avg_global_c"):
            a, b, c = (getattr(x.from_truth, k) for x in (sym1, ext1, std1))
            ok &= a <= b <= c
            parts.append(f"{_SHORT[k]} {a:.2f} / {b:.2f} / {c:.2f}")
        checks.append(TargetCheck(name, ok, "; ".join(parts)))
    sym2 = _nominal(results, "S2", "symmetric")
    checks.append(_vs_paper(sym2, "S2", "S2, T1..T6 true: symmetric MPC at or below the paper's molding figures"))
    name = f"S2: symmetric MPC within {S2_FINAL_HOLD_BAND_C:g} C of the reference in the final hold"
    if sym2 is None:
        checks.append(TargetCheck(name, None, "no nominal S2 symmetric run"))
    else:
        v, vr = sym2.final_hold_max_dev_true_c, sym2.final_hold_max_dev_readings_c
        checks.append(TargetCheck(name, v <= S2_FINAL_HOLD_BAND_C,
                                  f"max |T - T_ref| {v:.2f} C true, {vr:.2f} C readings, "
                                  f"hold {sym2.final_hold_s[0]:.0f}..{sym2.final_hold_s[1]:.0f} s; "
                                  f"{sym2.settled_max_dev_true_c:.2f} C true once Np Ts into the hold"))
    name = f"S2: degree of cure >= {S2_MIN_CURE:g} at t_f"
    if sym2 is None:
        checks.append(TargetCheck(name, None, "no nominal S2 symmetric run"))
    else:
        checks.append(TargetCheck(name, sym2.degree_of_cure >= S2_MIN_CURE,
                                  f"degree of cure {sym2.degree_of_cure:.3f} at t = {sym2.window_s[1]:.0f} s"))
    if robustness:
        worst = max(robustness, key=lambda v: v.final_hold_max_dev_c)
        checks.append(TargetCheck(
            f"robustness: symmetric MPC within {RTM_BAND_C:g} C in the final hold in every case",
            all(v.within_band for v in robustness),
            f"worst {worst.final_hold_max_dev_c:.2f} C ({worst.case}, {worst.scenario}; "
            f"{worst.settled_max_dev_c:.2f} C once Np Ts into the hold, heaters at full on the ramp "
            f"{worst.ramp_saturation:.0%}); {sum(v.within_band for v in robustness)}/{len(robustness)} within; "
            "outside: " + (", ".join(f"{v.case} {v.scenario} {v.final_hold_max_dev_c:.2f} C "
                                      f"({v.settled_max_dev_c:.2f} settled{_budget_note(v)})" for v in robustness
                                      if not v.within_band) or "none")))
        compared = [v for v in robustness if v.below_pid is not None]
        fails = [f"{v.case} {v.scenario} ({v.avg_global_c:.2f} vs {v.pid_avg_global_c:.2f})"
                 for v in compared if not v.below_pid]
        checks.append(TargetCheck(
            "robustness: symmetric MPC below the PID on RMSE_avg,global in every case",
            (not fails) if compared else None,
            (f"{len(compared) - len(fails)}/{len(compared)} below" + (f"; not: {', '.join(fails)}" if fails else ""))
            if compared else "no PID runs"))
    else:
        checks.append(TargetCheck("robustness", None, "not run"))
    if reproducibility is not None:
        checks.append(TargetCheck(
            f"standard MPC reproducible across solver settings within {REPRODUCIBILITY_TOL_C:g} C",
            reproducibility.within_tolerance,
            "largest difference " + "; ".join(f"{_SHORT.get(k, 'max dev')} {v:.4f}"
                                              for k, v in reproducibility.per_indicator_c.items())))
    else:
        checks.append(TargetCheck("reproducibility across solver settings", None, "not run"))
    return checks
