"""``rtmd plant``: run the high-fidelity plant open loop, write a CSV of the readings and a plot."""
from __future__ import annotations

import argparse
from pathlib import Path

from rtmd.extras import require_extra
from rtmd.mold import load_mold

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``plant`` subcommand."""
    p = sub.add_parser("plant", help="run the thermal plant open loop (CSV + PNG)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--duty", type=float, default=None, help="constant duty 0..1 on every heater (default 1.0)")
    src.add_argument("--duty-file", type=Path, help="CSV time_s,U1..U20 of piecewise-constant duties")
    p.add_argument("--duration", type=float, default=3600.0, help="plant seconds to simulate")
    p.add_argument("--resolution", default="test", help="coarse, test or paper")
    p.add_argument("--convection", choices=["variable", "nominal"], default="variable")
    p.add_argument("--mold", type=Path, default=None, help="mold definition TOML (default: reference mold)")
    p.add_argument("--out", type=Path, default=Path("out/plant"), help="output prefix (CSV and PNG)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the plant open loop as the arguments say."""
    # imported here: building the CLI parser (every rtmd command, the daemon's too) needs none of them
    from rtmd.plant.openloop import DutySchedule, load_duty_schedule, run_open_loop
    from rtmd.plant.thermal import PlantSettings, ThermalPlant
    from rtmd.plots import plot_tracking

    Progress = require_extra("rich.progress", "rtmd plant").Progress
    mold = load_mold(args.mold)
    plant = ThermalPlant(mold, PlantSettings(resolution=args.resolution, convection=args.convection, seed=args.seed))
    if args.duty_file is not None:
        schedule = load_duty_schedule(args.duty_file, len(mold.heaters))
    else:
        duty = 1.0 if args.duty is None else args.duty
        if not 0.0 <= duty <= 1.0:
            raise ValueError(f"--duty must be within 0..1, got {duty}")
        schedule = DutySchedule.constant(duty, len(mold.heaters))
    with Progress() as bar:
        task = bar.add_task("plant open loop", total=args.duration)
        res = run_open_loop(plant, schedule, args.duration, progress=lambda t: bar.update(task, completed=t))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    csv_path = args.out.with_suffix(".csv")
    png_path = args.out.with_suffix(".png")
    res.write_csv(csv_path)
    plot_tracking(png_path, res.times_s, res.readings_c, res.sensor_ids, power_w=res.power_w,
                  title=f"open loop, {args.resolution} resolution, {args.convection} convection")
    final = res.readings_c[-1]
    print(f"{args.duration:.0f} s: readings {final.min():.1f}..{final.max():.1f} C, "
          f"energy in {plant.ledger.electrical_j / 3.6e6:.2f} kWh")
    print(f"wrote {csv_path} and {png_path}")
    return 0
