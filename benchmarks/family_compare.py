"""Two family runs of one controller side by side: issue 17's "+0.05 C" rule and its surface targets.

Usage::

    .venv/bin/python benchmarks/family_compare.py WITH.json WITHOUT.json [--controller symmetric]
        [--markdown]

``WITH.json`` and ``WITHOUT.json`` are the ``--json`` files of two ``rtmd experiment robustness``
runs (for example the default, which weighs the cavity surface field, and ``--no-field-cost``).
For every plant and scenario that both hold for ``--controller`` and the same ROM label, it
prints the four sensor indicators from the true temperatures (T1..T14 in S1, T1..T6 in S2) of
the first run and their change against the second, the final-hold max |T - T_ref|, and the
first run's true surface figures against issue 17's targets (S1: RMS <= 0.24 C and max-min
<= 1.0 C at t_f, RMS <= 0.45 C over [t_i, t_f], max-min <= 3 C on the ramp into the final hold;
S2: RMS <= 0.3 C at t_f; both: the estimate's error <= 0.25 C RMS in the holds). The last lines
count how many rows meet each target and the worst change of a sensor indicator.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

#: issue 17's rule: no sensor indicator worse than this against the variant without the field, C.
SENSOR_RULE_C = 0.05
#: issue 17's targets on the true surface, C.
S1_SPREAD_TF_C = 0.24
S1_RANGE_TF_C = 1.0
S1_SPREAD_WINDOW_C = 0.45
S1_RANGE_RAMP_C = 3.0
S2_SPREAD_TF_C = 0.3
ESTIMATE_ERROR_C = 0.25
INDICATORS = ("rmse_avg_stat_c", "rmse_ref_stat_c", "rmse_avg_global_c", "rmse_ref_global_c")


def _runs(path: Path, controller: str) -> dict[tuple[str, str, str], dict[str, Any]]:
    """The robustness rows of one ``--json`` file for ``controller``, by (case, scenario, ROM label)."""
    doc = json.loads(path.read_text())
    rows = doc.get("robustness")
    if not isinstance(rows, list):
        raise SystemExit(f"{path}: no 'robustness' list (not the --json of rtmd experiment robustness)")
    return {(r["case"], r["scenario"], r["rom"]): r for r in rows if r["controller"] == controller}


def _targets(r: dict[str, Any]) -> dict[str, bool]:
    """Which of issue 17's targets the run ``r`` meets (true field), by name."""
    s = r["surface_true"]
    err = r.get("field_error_holds_rms_c")
    out = {"estimate error": err is not None and math.isfinite(err) and err <= ESTIMATE_ERROR_C}
    if r["scenario"] == "S1":
        out.update({"S1 RMS t_f": s["spread_stat_c"] <= S1_SPREAD_TF_C,
                    "S1 max-min t_f": s["range_stat_c"] <= S1_RANGE_TF_C,
                    "S1 RMS window": s["spread_global_c"] <= S1_SPREAD_WINDOW_C,
                    "S1 max-min ramp": s["range_max_ramp_c"] <= S1_RANGE_RAMP_C})
    else:
        out["S2 RMS t_f"] = s["spread_stat_c"] <= S2_SPREAD_TF_C
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the comparison; 0."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("with_json", type=Path)
    ap.add_argument("without_json", type=Path)
    ap.add_argument("--controller", default="symmetric")
    args = ap.parse_args(argv)
    a, b = _runs(args.with_json, args.controller), _runs(args.without_json, args.controller)
    keys = [k for k in a if k in b]
    if not keys:
        raise SystemExit(f"no plant/scenario/ROM of {args.controller} in both files")
    print("| case | scenario | avg,stat | ref,stat | avg,global | ref,global | max dev final hold | "
          "surface RMS t_f | surface RMS [t_i,t_f] | max-min t_f | max-min ramp | estimate error holds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    worst = -math.inf
    met: dict[str, list[bool]] = {}
    for k in keys:
        ra, rb = a[k], b[k]
        ta, tb = ra["from_true_temperatures"], rb["from_true_temperatures"]
        cells = []
        for name in INDICATORS:
            d = ta[name] - tb[name]
            worst = max(worst, d)
            cells.append(f"{ta[name]:.2f} ({d:+.2f})")
        s = ra["surface_true"]
        print(f"| {k[0]} | {k[1]} | " + " | ".join(cells) +
              f" | {ra['final_hold_max_abs_deviation_true_c']:.2f}"
              f" ({ra['final_hold_max_abs_deviation_true_c'] - rb['final_hold_max_abs_deviation_true_c']:+.2f})"
              f" | {s['spread_stat_c']:.2f} | {s['spread_global_c']:.2f} | {s['range_stat_c']:.2f}"
              f" | {s['range_max_ramp_c']:.2f} | {ra['field_error_holds_rms_c']:.2f} |")
        for name, ok in _targets(ra).items():
            met.setdefault(name, []).append(ok)
    print()
    print(f"worst change of a sensor indicator against the second run: {worst:+.3f} C "
          f"({'within' if worst <= SENSOR_RULE_C else 'beyond'} issue 17's +{SENSOR_RULE_C} C)")
    for name, oks in met.items():
        print(f"{name}: {sum(oks)} of {len(oks)} met")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
