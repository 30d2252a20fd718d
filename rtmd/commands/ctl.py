"""``rtmd ctl``: talk to the running daemon over its Unix socket.

``status | start RECIPE | release | pause | resume | abort | manual DUTIES | auto | reset | ambient C |
ack CODE | shelve CODE --for-s N``: a readable answer on stdout (``--json``: the daemon's JSON answer,
for scripts). CODE is an active alarm's code (``spread_warning``, every source of it) or key
(``deviation_warning:T5``); ``ack`` records that the operator saw it (not a reset), ``shelve`` hides a
warning from the metrics and alerts for N plant seconds. The daemon is found by
:func:`rtmd.daemon.locate.find_daemon` (``--socket``, ``--config``, ``--mold NAME``, ``$RTMD_CONFIG``,
``/etc/rtmd/rtmd.toml``).
DUTIES is one duty for every heater (``0.3``), one comma-separated duty per heater of the mold, or
``U1=0.3,U5=0.2`` (unnamed heaters 0); duties are fractions 0..1. The heaters are the running
daemon's mold's (``ctl manual`` asks the daemon's ``status`` for them first).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["register", "run", "parse_duties", "describe", "socket_path", "add_daemon_arguments"]

def parse_duties(text: str, heater_ids: Sequence[str]) -> list[float]:
    """Parse a DUTIES argument into one duty (0..1) per heater of ``heater_ids`` (the mold's, in actuator
    order); ValueError naming the bad part."""
    n = len(heater_ids)
    if n == 0:
        raise ValueError("DUTIES: the daemon's mold names no heater")
    text = text.strip()
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise ValueError("DUTIES is empty")
    if "=" in text:
        index = {h.upper(): i for i, h in enumerate(heater_ids)}
        out = [0.0] * n
        for p in parts:
            key, _, val = p.partition("=")
            key = key.strip().upper()
            if key not in index:
                raise ValueError(f"DUTIES: {p!r}: heater must be one of {heater_ids[0]}..{heater_ids[-1]}")
            out[index[key]] = _duty(val, p)
        return out
    if len(parts) == 1:
        return [_duty(parts[0], parts[0])] * n
    if len(parts) != n:
        raise ValueError(f"DUTIES: expected 1 or {n} values, got {len(parts)}")
    return [_duty(p, p) for p in parts]


def _duty(val: str, where: str) -> float:
    try:
        d = float(val)
    except ValueError:
        raise ValueError(f"DUTIES: {where!r} is not a number") from None
    if not 0.0 <= d <= 1.0:
        raise ValueError(f"DUTIES: {where!r} outside 0..1 (duties are fractions, not percent)")
    return d


def add_daemon_arguments(p: argparse.ArgumentParser, *, path_flag: str, path_help: str) -> None:
    """The options that find the daemon (``rtmd.daemon.locate``): ``--config``, ``--mold`` and the explicit path."""
    p.add_argument("--config", type=Path, default=None,
                   help="the daemon's config file (default: $RTMD_CONFIG, else /etc/rtmd/rtmd.toml)")
    p.add_argument("--mold", default=None, metavar="NAME",
                   help="the daemon of the template unit rtmd@NAME (/etc/rtmd/NAME.toml)")
    p.add_argument(path_flag, type=Path, default=None, help=path_help)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``ctl`` subcommand."""
    from rtmd.daemon.control_socket import COMMANDS

    p = sub.add_parser("ctl", help="operator commands to the running daemon",
                       description="Send one operator command to the running daemon. The daemon is found from "
                                   "--socket, --config, --mold NAME, $RTMD_CONFIG or /etc/rtmd/rtmd.toml, in "
                                   "that order. Exit status 0 done, 1 refused by the daemon, 3 daemon not "
                                   "reachable, 2 bad argument or config.")
    add_daemon_arguments(p, path_flag="--socket", path_help="the operator socket itself (overrides the config)")
    p.add_argument("--json", action="store_true", help="print the daemon's JSON answer (for scripts)")
    p.add_argument("cmd", choices=list(COMMANDS))
    p.add_argument("arg", nargs="?", help="RECIPE for start, DUTIES for manual, C for ambient, CODE for ack and shelve")
    p.add_argument("--for-s", type=float, default=None, metavar="N", help="shelve: how long, plant seconds")
    p.set_defaults(func=run)


#: Exit status when the daemon refuses the command.
EXIT_REFUSED = 1
#: Exit status when the daemon cannot be reached (not running, or no permission on its socket).
EXIT_UNREACHABLE = 3


def socket_path(args: argparse.Namespace) -> Path:
    """The operator socket the arguments name (``rtmd.daemon.locate.find_daemon``)."""
    from rtmd.daemon.locate import find_daemon

    found = find_daemon(socket=args.socket, config=args.config, mold=args.mold)
    if found.socket is None:
        raise ValueError(f"no operator socket from {found.source}")
    return found.socket


def run(args: argparse.Namespace) -> int:
    """Send the command and print the answer; exit 1 if the daemon refuses, 3 if it cannot be reached."""
    from rtmd.daemon.control_socket import ControlError, DaemonUnreachable, send_command

    extra: dict = {}
    if args.for_s is not None and args.cmd != "shelve":
        raise ValueError("--for-s is only for ctl shelve")
    if args.cmd == "start":
        if not args.arg:
            raise ValueError("ctl start needs a RECIPE (name of a shipped recipe or a TOML file)")
        extra["recipe"] = args.arg
    elif args.cmd == "manual":
        if not args.arg:
            raise ValueError("ctl manual needs DUTIES")
        extra["duties"] = args.arg  # parsed below, against the heaters of the daemon's mold
    elif args.cmd in ("ack", "shelve"):
        if not args.arg:
            raise ValueError(f"ctl {args.cmd} needs a CODE (an active alarm's code or key, see ctl status)")
        extra["code"] = args.arg
        if args.cmd == "shelve":
            if args.for_s is None:
                raise ValueError("ctl shelve needs --for-s N (plant seconds)")
            extra["for_s"] = args.for_s
    elif args.cmd == "ambient":
        try:
            extra["ambient_c"] = float(args.arg)
        except (TypeError, ValueError):
            raise ValueError(f"ctl ambient needs a temperature in C, got {args.arg!r}") from None
    elif args.arg:
        raise ValueError(f"ctl {args.cmd} takes no argument")
    path = socket_path(args)
    try:
        if args.cmd == "manual":
            heaters = list(send_command(path, "status").get("duties") or {})
            extra["duties"] = parse_duties(extra["duties"], heaters)
        result = send_command(path, args.cmd, **extra)
    except DaemonUnreachable as err:
        print(f"rtmd ctl {args.cmd}: {err}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except ControlError as err:
        if args.json:
            print(json.dumps({"ok": False, "error": str(err)}))
        else:
            print(f"rtmd ctl {args.cmd}: refused: {err}", file=sys.stderr)
        return EXIT_REFUSED
    if args.json:
        print(json.dumps(result, indent=2 if args.cmd == "status" else None))
    elif args.cmd == "status":
        _print_status(result)
    else:
        print(describe(args.cmd, result))
    return 0


def _fmt_duties(duties: list[float]) -> str:
    if duties and all(d == duties[0] for d in duties):
        return f"every heater at {duties[0]:.2f}"
    return " ".join(f"U{i + 1}={d:.2f}" for i, d in enumerate(duties) if d) or "every heater at 0.00"


def describe(cmd: str, r: dict) -> str:
    """One readable line for the answer of a command other than ``status`` (what the daemon did)."""
    r = r or {}
    if cmd == "start":
        start = f" from {r['start_temp_c']:.1f} C" if isinstance(r.get("start_temp_c"), (int, float)) else ""
        return f"started run {r.get('run_id', '?')}: recipe {r.get('recipe', '?')}{start}"
    if cmd == "release":
        at = r.get("released_at_s")
        return "released the hold" + (f" at plant time {at:.0f} s" if isinstance(at, (int, float)) else "")
    if cmd == "pause":
        return "paused: the recipe's reference and timers are frozen (rtmd ctl resume continues)"
    if cmd == "resume":
        return "resumed: the recipe goes on from where it was paused"
    if cmd == "abort":
        run = r.get("aborted_run")
        return ("nothing to abort: no run was open; heaters off" if run is None
                else f"aborted run {run}: heaters off, run closed as aborted")
    if cmd == "manual":
        return f"manual: {_fmt_duties(list(r.get('duties') or []))} (rtmd ctl auto hands back to the controller)"
    if cmd == "auto":
        return f"mode {r.get('mode', '?')}: the controller is in charge (bumpless from the applied duties)"
    if cmd == "reset":
        cleared = r.get("cleared") or []
        return (f"reset: cleared {', '.join(cleared)}" if cleared else "reset: no latched alarm to clear") \
            + f"; mode {r.get('mode', '?')}"
    items = ", ".join(f"{k} {v}" for k, v in r.items())
    return f"{cmd}: done" + (f" ({items})" if items else "")


def _print_status(s: dict) -> None:
    def f(v: object) -> str:
        return "-" if v is None else f"{v:.1f}" if isinstance(v, float) else str(v)

    print(f"mode {s['mode']}  alive {s['alive']}  t {f(s['t_s'])} s  run {f(s['run_id'])}  cycle {s['cycle']}")
    station = s.get("station") or {}
    if station.get("waiting"):
        tries = (f"{station['attempts']} tries, {station['waited_wall_s']:.0f} s" if station.get("attempts")
                 else "first try")
        print(f"WAITING FOR THE STATION {station.get('address', '?')} ({tries}; heaters off, nothing written)"
              + (f": {station['last_error']}" if station.get("last_error") else ""))
    if s.get("fault_reason"):
        print(f"fault: {s['fault_reason']}")
    print(f"recipe {f(s['recipe'])}  segment {f(s['segment'])}  reference {f(s['reference_c'])} C"
          + ("  WAITING FOR OPERATOR (rtmd ctl release)" if s.get("waiting_for_operator") else "")
          + ("  PAUSED" if s.get("paused") else "")
          + ("  HELD BACK (a zone lags the ramp by more than the holdback band)" if s.get("held_back") else "")
          + (f"  BAKE-OUT at duty {s['bakeout_duty']:.2f}" if s.get("bakeout_duty") is not None else ""))
    print("readings  " + " ".join(f"{k}={f(v)}" for k, v in s["readings_c"].items()))
    print("duties    " + " ".join(f"{k}={v:.2f}" for k, v in s["duties"].items()) + f"  ({s['power_w']:.0f} W)")
    if s.get("saturated_heaters"):
        print(f"saturated {', '.join(s['saturated_heaters'])} at full duty ({s['saturated']:.0%} of the heaters): "
              "the mold may not follow the reference")
    if "ambient_c" in s:
        print(f"ambient   {f(s['ambient_c'])} C ({s.get('ambient_source')})"
              + (f"  WARNING: {s['ambient_note']}" if s.get("ambient_note") else ""))
    if s.get("sensor_bias_c"):
        print("offsets   " + " ".join(f"{k}={v:+.2f}" for k, v in s["sensor_bias_c"].items())
              + "  C (estimated calibration offsets, reading - true)")
    off_rating = {k: v for k, v in (s.get("heater_power_ratio") or {}).items() if v != 1.0}
    if off_rating:
        print("heaters   " + " ".join(f"{k}={v:.1%}" for k, v in off_rating.items())
              + " of rated power (from their currents; planned for)")
    h = s.get("model_health") or {}
    if h:
        print(f"model     NIS {f(h.get('nis'))} ({h.get('nis_dof')} readings), window NIS "
              f"{f(h.get('nis_ratio'))}x, whiteness {f(h.get('whiteness_ratio'))}x of the thresholds")
    if s.get("cavity_surface"):
        print(f"surface   {s['cavity_surface']['line']}")
    acked, shelved = s.get("acknowledged_alarms") or {}, s.get("shelved_alarms") or {}

    def mark(k: str) -> str:
        return ((f"  [acknowledged t={acked[k]:.0f} s]" if k in acked else "")
                + (f"  [shelved until t={shelved[k]:.0f} s]" if k in shelved else ""))

    print("alarms    " + ("\n          ".join(f"{k}: {v}{mark(k)}" for k, v in s["alarms"].items()) or "none"))
    if s.get("masked_sensors") or s.get("excluded_heaters"):
        print(f"masked    {', '.join(s.get('masked_sensors') or []) or 'none'}  (failed thermocouples, not used)")
        print(f"excluded  {', '.join(s.get('excluded_heaters') or []) or 'none'}  (open heaters, Umax = 0)")
