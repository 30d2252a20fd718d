"""``rtmd run --config FILE [--time-scale S]``: the daemon (systemd Type=notify service)."""
from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser("run", help="run the control daemon")
    p.add_argument("--config", type=Path, required=True, help="daemon configuration TOML")
    p.add_argument("--time-scale", type=float, default=None,
                   help="plant seconds per wall second (benches; default service.time_scale)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load and check the configuration, then run the daemon until SIGTERM (exit 0)."""
    from rtmd.daemon.config import load_config
    from rtmd.daemon.logging import configure_logging
    from rtmd.daemon.service import Daemon

    cfg = load_config(args.config)
    configure_logging(cfg.logging.level)

    async def main() -> int:
        daemon = Daemon(cfg, time_scale=args.time_scale)
        return await daemon.run()

    return asyncio.run(main())
