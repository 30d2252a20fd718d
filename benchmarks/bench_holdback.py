"""Ramp holdback on the robustness cases the plain ramps miss: weak heaters and a failed cartridge.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_holdback.py --band 2.0 [--scenario S1 S2]

For each case (``power=-10%`` and ``failed=U3``, symmetric MPC, nominal ROM and controller, the
plant perturbed as ``rtmd experiment S1 --controller symmetric --plant ...`` does) it plays the
scenario's recipe twice: as shipped (plain ramps) and with ``holdback_band_c = BAND`` on every
ramp (:meth:`rtmd.recipe.Recipe.with_holdback`). Printed per run: the final hold's start (plant s
from the recipe start), its delay against the plain run, the max |T - T_ref| over the fitted
sensors from the hold start to t_f (true temperatures, as the robustness table of docs/results.md;
and the readings), and after Np Ts into the hold. A Markdown table goes to stdout.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rtmd.experiment.harness import BenchSettings, run_closed_loop
from rtmd.experiment.overrides import parse_plant_overrides
from rtmd.experiment.scenarios import get_scenario

#: The robustness cases the plain ramps end outside the 3 C band on (docs/results.md).
CASES = (("heater power -10 %", "power=-10%"), ("cartridge U3 failed open", "failed=U3"))
#: Holdback band used unless --band says otherwise, C (below the 3 C RTM band with a margin for the
#: sensors the holdback does not watch: the non-control thermocouples of S1).
DEFAULT_BAND_C = 2.0


def main(argv: list[str] | None = None) -> int:
    """Run the cases, print one Markdown row per run."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--band", type=float, default=DEFAULT_BAND_C, help="holdback band, C")
    ap.add_argument("--scenario", nargs="+", default=["S1"], choices=["S1", "S2"])
    ap.add_argument("--resolution", default="test", choices=["coarse", "test", "paper"])
    args = ap.parse_args(argv)
    bench = BenchSettings(resolution=args.resolution)
    print(f"holdback band {args.band:g} C, symmetric MPC, resolution {args.resolution}\n")
    print("| case | scenario | ramps | hold start, s | delay, s | max dev from hold start (true), C "
          "| (readings), C | after Np Ts, C | RMSE_avg,global (true), C |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, item in CASES:
        overrides = parse_plant_overrides([item])
        for name in args.scenario:
            sc = get_scenario(name)
            plain_start = None
            for ramps, recipe in (("plain", sc.load_recipe()),
                                  (f"holdback {args.band:g} C", sc.load_recipe().with_holdback(args.band))):
                r = run_closed_loop(replace(sc, recipe=recipe), "symmetric", overrides=overrides, bench=bench)
                t0 = float(r.samples.t_s[0])
                start = r.final_hold_s[0] - t0
                plain_start = start if plain_start is None else plain_start
                rmse = r.from_truth.rmse_avg_global_c
                print(f"| {label} | {name} | {ramps} | {start:.0f} | {start - plain_start:.0f} | "
                      f"{r.final_hold_max_dev_true_c:.2f} | {r.final_hold_max_dev_readings_c:.2f} | "
                      f"{r.settled_max_dev_true_c:.2f} | {rmse:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
