"""``rtmd check-config FILE``: validate a daemon configuration (mold, ROM, controller, recipes) without starting."""
from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``check-config`` subcommand."""
    p = sub.add_parser("check-config", help="validate a daemon configuration file without starting")
    p.add_argument("file", type=Path, help="daemon configuration TOML")
    p.add_argument("--time-scale", type=float, default=None, help="also check this time scale")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate keys, ranges, the mold, the ROM against the mold and Ts, the controller, the time scale,
    and the configured recipes (``service.autostart_recipe``, every file of ``recipes.directory``)
    against the mold's and the safety layer's limits (:mod:`rtmd.limits`)."""
    from rtmd.daemon.config import load_config
    from rtmd.daemon.service import build_components, check_configured_recipes, check_time_scale

    cfg = load_config(args.file)
    comp = build_components(cfg)
    check_time_scale(cfg, args.time_scale if args.time_scale is not None else cfg.service.time_scale)
    recipes = check_configured_recipes(cfg, comp.mold)
    print(f"{args.file}: ok (station {cfg.station.backend}, controller {cfg.controller.variant}, "
          f"mold {comp.mold.name}, ROM Ts {comp.rom.Ts_s:g} s, records {cfg.records.path}"
          + (f", recipes {', '.join(recipes)}" if recipes else "") + ")")
    return 0
