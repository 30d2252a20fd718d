"""``rtmd demo``: the README's main job on the embedded simulated mold.

Until the closed loop lands, an open-loop heat-up of the reference mold at full
power for one hour, with a progress bar, a CSV and a plot.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from rtmd.commands import plant as plant_cmd

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser("demo", help="run the main job on the simulated reference mold")
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Open-loop heat-up of the reference mold at full power (3600 s)."""
    ns = argparse.Namespace(duty=1.0, duty_file=None, duration=3600.0, resolution="test",
                            convection="variable", mold=None, out=args.out, seed=0)
    return plant_cmd.run(ns)
