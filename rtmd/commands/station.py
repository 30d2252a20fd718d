"""``rtmd station``: run the simulated I/O station as a Modbus TCP or RTU server or a CAN node (HIL bench).

Example::

    rtmd station --modbus-tcp 127.0.0.1:15020 --time-scale 200 --scenario S1 --record out/true.csv
    rtmd station --modbus-tcp 127.0.0.1:15020 --pipelined            # answers pipelined reads (pipeline_reads)
    rtmd station --modbus-rtu /dev/ttyUSB1 --time-scale 1 --scenario S1     # RS-485, 19200 8E1
    rtmd station --can udp_multicast:239.74.163.2 --time-scale 200 --scenario S2

The station's physics runs ``--time-scale`` plant seconds per wall second;
its watchdog counts plant seconds. The process prints one ``ready`` line
once it serves, then runs until SIGINT/SIGTERM or ``--duration`` plant seconds.

Fault injection (reliability matrix, ``rtmd/reliability/``): ``--control-socket PATH`` serves the
station's fault API and its own view of its outputs as JSON lines on a Unix socket
(:mod:`rtmd.reliability.fault_channel`); ``--plant-state FILE`` resumes the plant from a state
saved with ``numpy.save(FILE, plant.get_state(), allow_pickle=True)`` (``.npy``);
``--initial-watchdog-s 0`` starts with the watchdog disabled until the daemon arms it (the
daemon's process takes seconds to start: many plant minutes at a high time scale).
``--can virtual:NAME`` only reaches buses in the same process: between
processes use socketcan (``vcan0``) or ``udp_multicast``.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
from pathlib import Path
from typing import Any

import numpy as np

from rtmd.drivers.sim import SCENARIOS, ModelClock, build_station_model
from rtmd.drivers.true_record import TRUE_RECORD_PERIOD_S, TrueTemperatureRecorder

__all__ = ["register", "run", "parse_host_port", "parse_can", "parse_rtu_line"]

#: Wall period of the task that advances the station's clock, s.
CLOCK_TICK_WALL_S = 0.005
#: Wall period of the check for --duration, s.
DURATION_POLL_S = 0.05


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); a clear error otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--modbus-tcp expects HOST:PORT (e.g. 127.0.0.1:15020), got {text!r}")
    return host, int(port)


def parse_rtu_line(text: str | None) -> dict[str, Any]:
    """``BAUD:8E1`` (data bits, parity N/E/O, stop bits) -> the server's line keywords; None: io-map.md's 19200 8E1."""
    from rtmd.drivers.modbus import RTU_BAUDRATE, RTU_BYTESIZE, RTU_PARITY, RTU_STOPBITS

    if text is None:
        return dict(baudrate=RTU_BAUDRATE, bytesize=RTU_BYTESIZE, parity=RTU_PARITY, stopbits=RTU_STOPBITS)
    baud, sep, frame = text.partition(":")
    if (not sep or not baud.isdigit() or int(baud) <= 0 or len(frame) != 3 or frame[0] not in "78"
            or frame[1].upper() not in "NEO" or frame[2] not in "12"):
        raise ValueError(f"--rtu-line expects BAUD:<data bits><parity N/E/O><stop bits> (e.g. 19200:8E1), got {text!r}")
    return dict(baudrate=int(baud), bytesize=int(frame[0]), parity=frame[1].upper(), stopbits=int(frame[2]))


def parse_can(text: str) -> tuple[str, str]:
    """``INTERFACE:CHANNEL`` -> (interface, channel), e.g. ``socketcan:vcan0``."""
    interface, sep, channel = text.partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"--can expects INTERFACE:CHANNEL (e.g. socketcan:vcan0), got {text!r}")
    return interface, channel


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``station`` subcommand."""
    p = sub.add_parser("station", help="run the simulated I/O station (Modbus TCP or RTU server, or CAN node)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--modbus-tcp", metavar="HOST:PORT", help="serve Modbus TCP (unit id 1) here")
    where.add_argument("--modbus-rtu", metavar="DEVICE", help="serve Modbus RTU (unit id 1) on this serial device")
    p.add_argument("--rtu-line", metavar="BAUD:8E1", default=None,
                   help="RTU line settings, e.g. 19200:8E1 (the default) or 19200:8N1 (a pty pair)")
    where.add_argument("--can", metavar="INTERFACE:CHANNEL", help="join this python-can bus as node 1")
    p.add_argument("--pipelined", action="store_true",
                   help="Modbus TCP: queue and answer every request of a TCP segment, as a station that "
                        "accepts pipelined requests does (for a daemon with station.pipeline_reads)")
    p.add_argument("--time-scale", type=float, default=1.0, help="plant seconds per wall second (S)")
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default="S1", help="plant set-up of scenarios.md")
    p.add_argument("--resolution", default="test", help="plant grid: coarse, test or paper")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--plant-cycles-per-step", type=int, default=1,
                   help="2 s PWM cycles per plant step (more: cheaper, coarser; for very high time scales)")
    p.add_argument("--record", type=Path, default=None, help="CSV of the true temperatures every 10 plant s")
    p.add_argument("--duration", type=float, default=None, help="stop after this many plant seconds")
    p.add_argument("--control-socket", type=Path, default=None,
                   help="serve the fault-injection channel (JSON lines) on this Unix socket")
    p.add_argument("--plant-state", type=Path, default=None,
                   help="resume the plant from this saved state (.npy of ThermalPlant.get_state())")
    p.add_argument("--initial-watchdog-s", type=int, default=None,
                   help="watchdog timeout until the daemon arms it, s (0: disabled; default: the power-on 10 s)")
    p.set_defaults(func=run)


async def _serve(args: argparse.Namespace) -> int:
    if args.pipelined and not args.modbus_tcp:
        raise ValueError("--pipelined serves Modbus TCP only (--modbus-tcp): RTU and CAN carry one request at a time")
    plant_state = None
    if args.plant_state is not None:
        try:
            plant_state = np.load(args.plant_state, allow_pickle=True).item()
        except (OSError, ValueError) as exc:
            raise ValueError(f"--plant-state {args.plant_state}: cannot read a saved plant state: {exc}") from exc
    model = build_station_model(args.scenario, resolution=args.resolution, seed=args.seed,
                                plant_cycles_per_step=args.plant_cycles_per_step, plant_state=plant_state)
    recorder = TrueTemperatureRecorder(args.record, model, period_s=TRUE_RECORD_PERIOD_S) if args.record else None
    # one plant step now, before the clock runs: the first step factorizes the conduction matrix
    # (about 0.5 s of wall time), which would look like a stalled station at a high time scale
    model.advance(model.plant_cycles_per_step * model.timing.pwm_cycle_s)
    model.reset_watchdog()
    if args.initial_watchdog_s is not None:
        model.set_watchdog_timeout(args.initial_watchdog_s)
    channel = None
    if args.control_socket is not None:
        from rtmd.reliability.fault_channel import FaultChannelServer, HeaterOutputTracker
        tracker = HeaterOutputTracker()
        model.tick_listeners.append(tracker)
        channel = FaultChannelServer(args.control_socket, model, tracker)
    clock = ModelClock(model, time_scale=args.time_scale, tick_wall_s=CLOCK_TICK_WALL_S)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    server = node = bus = None
    try:
        if args.modbus_tcp:
            from rtmd.drivers.modbus_server import StationModbusServer
            host, port = parse_host_port(args.modbus_tcp)
            server = StationModbusServer(model, host=host, port=port, pipelined=args.pipelined)
            try:
                await server.start()
            except (OSError, RuntimeError) as exc:
                raise OSError(f"cannot listen on {host}:{port}: {exc}") from exc
            where = f"modbus-tcp {host}:{port}" + (" (pipelined)" if args.pipelined else "")
        elif args.modbus_rtu:
            from rtmd.drivers.modbus_server import StationModbusServer
            server = StationModbusServer(model, serial_port=args.modbus_rtu, **parse_rtu_line(args.rtu_line))
            try:
                await server.start()
            except (OSError, RuntimeError) as exc:
                raise OSError(f"cannot serve Modbus RTU on {args.modbus_rtu}: {exc}") from exc
            where = f"modbus-rtu {server.address}"
        else:
            import can

            from rtmd.drivers.can_node import StationCanNode
            interface, can_channel = parse_can(args.can)
            try:
                bus = can.Bus(interface=interface, channel=can_channel, ignore_config=True)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise OSError(f"cannot open CAN bus {interface}:{can_channel}: {exc}") from exc
            node = StationCanNode(model, bus)
            node.start(loop)
            clock.on_advance.append(node.pump)
            where = f"can {interface}:{can_channel}"
        if channel is not None:
            await channel.start()
        clock.start()
        print(f"ready: simulated station on {where}, scenario {args.scenario}, time scale {args.time_scale:g}",
              flush=True)
        while not stop.is_set():
            if args.duration is not None and model.time_s >= args.duration:
                break
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(stop.wait(), DURATION_POLL_S)
    finally:
        await clock.stop()
        if channel is not None:
            await channel.stop()
        if server is not None:
            await server.stop()
        if node is not None:
            node.stop()
        if bus is not None:
            bus.shutdown()
        if recorder is not None:
            recorder.close()
    print(f"stopped at plant time {model.time_s:.1f} s"
          + (f", {recorder.rows} rows in {args.record}" if recorder else ""), flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the station until stopped."""
    if not args.time_scale > 0:
        raise ValueError(f"--time-scale must be > 0, got {args.time_scale}")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0 plant seconds, got {args.duration}")
    if args.rtu_line is not None and not args.modbus_rtu:
        raise ValueError("--rtu-line is for --modbus-rtu only")
    if args.modbus_tcp:
        parse_host_port(args.modbus_tcp)
    elif args.modbus_rtu:
        parse_rtu_line(args.rtu_line)
    else:
        parse_can(args.can)
    return asyncio.run(_serve(args))

