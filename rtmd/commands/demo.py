"""``rtmd demo``: the README's main job on the embedded simulated mold.

S1 of the paper (empty mold: 2 C/min to 120 C, hold, 2 C/min to 180 C, hold to
20000 s) with the symmetric actuation MPC, in closed loop through the daemon's
control loop against the simulated station and the plant at test resolution,
with a progress bar; prints the paper-style table of indicators (the paper's
figures beside) and writes the run's CSV and figures under ``--out``. The full
comparison (four controllers, S2, robustness) is ``rtmd experiment all``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run", "DEMO_SCENARIO", "DEMO_CONTROLLER"]

#: What the demo runs.
DEMO_SCENARIO = "S1"
DEMO_CONTROLLER = "symmetric"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser("demo", help="S1 with the symmetric MPC on the simulated reference mold (about 30 s)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="CSV and figures (default out/demo)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run S1 with the symmetric MPC at test resolution and print the table."""
    from rtmd.commands import experiment

    ns = argparse.Namespace(target=DEMO_SCENARIO, controller=DEMO_CONTROLLER, plant=[], scenario=None,
                            resolution="test", seed=0, json=None, report=None, out=args.out, no_figures=False)
    return experiment.run(ns)
