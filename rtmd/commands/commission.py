"""``rtmd commission --config FILE --out DIR [--budget-h H] [--max-c C] [--time-scale S] [--resume]``.

Commissions the mold behind the configuration's station (issue 16, item 4):
(a) heater and thermocouple check, (b) excitation inside [ambient, max-c]
within the budget, then (c) the grey-box refinement of the ROM, (d) held-out
validation, (e) zone PID tunings and (f) the artifacts and the report in DIR
(:mod:`rtmd.commissioning`). It drives the station through the same driver
(``open_station`` with ``[station]``) and the same interlocks (``[safety]``,
supervised every ``service.supervision_period_s``) as ``rtmd run``, at the time
scale of ``--time-scale`` or ``service.time_scale``.

SIGTERM or SIGINT: heaters off (read back), progress saved in DIR; ``--resume``
continues it. Exit status: 0 complete, 3 wiring fault, 4 trip or bus lost, 5 stopped
(resumable), 2 bad input.
"""
from __future__ import annotations

import argparse
import asyncio
import signal
from pathlib import Path

__all__ = ["register", "run", "EXIT_WIRING_FAULT", "EXIT_TRIPPED", "EXIT_STOPPED"]

#: Exit statuses.
EXIT_WIRING_FAULT = 3
EXIT_TRIPPED = 4
EXIT_STOPPED = 5
_EXIT = {"complete": 0, "wiring fault": EXIT_WIRING_FAULT, "tripped": EXIT_TRIPPED, "bus lost": EXIT_TRIPPED,
         "stopped": EXIT_STOPPED}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``commission`` subcommand."""
    from rtmd.commissioning.runner import DEFAULT_BUDGET_H, DEFAULT_MAX_C

    p = sub.add_parser("commission", help="commission the mold: check, excitation, ROM refinement, PID tunings")
    p.add_argument("--config", type=Path, required=True, help="daemon configuration TOML (station, safety, model)")
    p.add_argument("--out", type=Path, required=True, help="output folder (progress, ROM, report)")
    p.add_argument("--budget-h", type=float, default=DEFAULT_BUDGET_H,
                   help=f"plant hours of the experiment, heat-up included (default {DEFAULT_BUDGET_H:g})")
    p.add_argument("--max-c", type=float, default=DEFAULT_MAX_C,
                   help=f"no reading may exceed this, C (default {DEFAULT_MAX_C:g})")
    p.add_argument("--ambient-c", type=float, default=None,
                   help="the shop's ambient if known, C (default: estimated at rest)")
    p.add_argument("--time-scale", type=float, default=None,
                   help="plant seconds per wall second (benches; default service.time_scale)")
    p.add_argument("--seed", type=int, default=1, help="seed of the per-heater perturbation")
    p.add_argument("--resume", action="store_true", help="continue a stopped commissioning in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load the configuration, run the commissioning, print the outcome; the exit status says how it ended."""
    from rtmd.commands.run import _process_environment

    _process_environment()
    from rtmd.commissioning.runner import HOUR_S, CommissionSettings, ScaledClock, commission
    from rtmd.daemon.config import load_config, safety_settings_for
    from rtmd.daemon.service import check_time_scale
    from rtmd.drivers.station import open_station
    from rtmd.model.rom import RomError, load_rom_or_reference
    from rtmd.mold import load_mold

    if not (args.budget_h > 0):
        raise ValueError(f"--budget-h must be > 0 plant hours, got {args.budget_h}")
    cfg = load_config(args.config)
    scale = float(args.time_scale if args.time_scale is not None else cfg.service.time_scale)
    check_time_scale(cfg, scale)
    try:
        mold = load_mold(cfg.mold.path)
    except (ValueError, OSError) as err:
        raise ValueError(f"mold.path: {err}") from None
    prior_path = cfg.model.rom_artifact_path()
    try:
        prior = load_rom_or_reference(prior_path, mold=mold, Ts_s=cfg.model.Ts_s)
    except (RomError, OSError) as err:
        raise ValueError(f"model.rom_path: {err}") from None
    sup = cfg.service.supervision_period_s
    safety = safety_settings_for(cfg.safety, sup, time_scale=scale)
    settings = CommissionSettings(budget_s=args.budget_h * HOUR_S, max_c=args.max_c, Ts_s=cfg.model.Ts_s,
                                  supervision_s=sup, bus_loss_timeout_s=cfg.station.bus_loss_timeout_s,
                                  seed=args.seed, ambient_c=args.ambient_c,
                                  unfitted=tuple(cfg.safety.unfitted_channels),
                                  current_window_s=safety.current_window_s, supply_v=safety.supply_voltage_v)
    options = dict(cfg.station.options)
    options.setdefault("watchdog_timeout_s", cfg.station.watchdog_timeout_s)
    if cfg.station.backend == "sim":
        options.setdefault("time_scale", scale)
    try:
        station = open_station(cfg.station.backend, **options)
    except TypeError as err:
        raise ValueError(f"station.options: {err}") from None

    async def main() -> int:
        stop = asyncio.Event()
        aio = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                aio.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        outcome, result = await commission(station=station, mold=mold, prior=prior, safety=safety,
                                           settings=settings, out_dir=args.out, clock=ScaledClock(scale),
                                           stop=stop, resume=args.resume, prior_path=prior_path)
        off = outcome.heaters_off
        print(f"commissioning {outcome.status}{': ' + outcome.reason if outcome.reason else ''}")
        print(f"plant hours {outcome.plant_s / HOUR_S:.2f} of {args.budget_h:g}, hottest reading "
              f"{outcome.hottest_c:.1f} C (max-c {args.max_c:g}), guard cuts {outcome.guard_cuts}, "
              f"wall {outcome.wall_s:.0f} s; heaters off confirmed: {off.get('confirmed')} "
              f"(enable {off.get('enabled')}, max current {off.get('max_current_a')} A)")
        if outcome.checks is not None and outcome.status == "wiring fault":
            print(outcome.checks.markdown())
        if result is not None:
            f = result.fit
            print(f"ambient {f.ambient_c:.2f} +- {f.ambient_se_c:.2f} C; losses "
                  + ", ".join(f"{lab} x {1 + lam:.3f}"
                              for lab, lam in zip(f.params.loss_labels, f.params.loss, strict=True))
                  + "; "
                  f"validation free-run RMS shipped {result.validation.free_run_overall_k[0]:.3f} K, "
                  f"commissioned {result.validation.free_run_overall_k[-1]:.3f} K")
            for k, p in result.paths.items():
                print(f"wrote {k}: {p}")
        if not off.get("confirmed"):
            print("WARNING: the heaters-off read-back did not confirm every heater off; check the station")
            return EXIT_TRIPPED
        return _EXIT.get(outcome.status, EXIT_TRIPPED)

    return asyncio.run(main())
