"""``groundstation mock``: run the mock drone (CRTP over UDP, CPX over TCP) until Ctrl-C."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Any

from groundstation.mock.faults import FaultPlan, FaultSpecError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "mock",
        help="run a simulated Crazyflie + GAP9 deck that cflib and CPX clients can talk to",
        description=(
            "Run the mock drone: a CRTP server on UDP (cflib URI udp://HOST:PORT) and a "
            "NINA-like CPX server on TCP, flying a simulated Crazyflie in a semantic map. "
            "Prints where it listens and a status line every second; Ctrl-C stops it."
        ),
    )
    parser.add_argument("--map", metavar="FILE", help="semantic map .npz (default: the lab map)")
    flight = parser.add_mutually_exclusive_group()
    flight.add_argument("--pattern", metavar="NAME", help="fly by itself: hover, square or tour")
    flight.add_argument(
        "--trajectory", metavar="FILE", help="fly by itself along a trajectory file"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument(
        "--udp-port", type=int, default=19850, help="CRTP/UDP port (0 = any free port)"
    )
    parser.add_argument("--cpx-port", type=int, default=5000, help="CPX/TCP port (0 = any free)")
    parser.add_argument("--no-cpx", action="store_true", help="do not run the CPX server")
    parser.add_argument(
        "--stream",
        choices=("streamer", "aideck"),
        default="streamer",
        help="CPX image stream: our timestamped streamer (default) or the stock AI-deck 0xBC",
    )
    parser.add_argument(
        "--faults",
        metavar="SPEC",
        default=None,
        help="faults, e.g. 'crtp.loss=0.05,cpx.stall=3@10' (see docs/mock.md)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed of the simulation")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument(
        "--status-interval", type=float, default=1.0, help="seconds between status lines"
    )
    parser.set_defaults(func=run)


def _out(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    try:
        plan = FaultPlan.parse(args.faults)
    except FaultSpecError as exc:
        sys.stderr.write(f"groundstation mock: --faults: {exc}\n")
        return 2
    # Imported here so `groundstation --help` stays fast.
    from groundstation.mock.drone import MockDrone, MockDroneConfig

    config = MockDroneConfig(
        host=args.host,
        udp_port=args.udp_port,
        cpx_port=None if args.no_cpx else args.cpx_port,
        map_path=args.map,
        pattern=args.pattern,
        trajectory=args.trajectory,
        faults=plan,
        seed=args.seed,
        stream=args.stream,
    )
    try:
        drone = MockDrone(config)
    except (OSError, ValueError) as exc:
        sys.stderr.write(f"groundstation mock: {exc}\n")
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    previous = signal.signal(signal.SIGINT, on_signal)
    previous_term = signal.signal(signal.SIGTERM, on_signal)
    try:
        try:
            drone.start()
        except OSError as exc:
            sys.stderr.write(f"groundstation mock: cannot listen: {exc}\n")
            return 2
        _out(f"mock drone: CRTP {drone.crtp_uri}  (cflib URI)")
        if drone.cpx_address is not None:
            host, port = drone.cpx_address
            _out(f"mock drone: CPX  tcp://{host}:{port}  ({args.stream} stream)")
        _out(f"mock drone: map {drone.map_name}  seed {args.seed}  mode {drone.mode}")
        if plan.rules:
            _out(f"mock drone: faults {plan}")
        t_start = time.monotonic()
        while not stop.is_set():
            stop.wait(args.status_interval)
            if stop.is_set():
                break
            _out(drone.status_line())
            if args.duration is not None and time.monotonic() - t_start >= args.duration:
                break
    finally:
        drone.stop()
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, previous_term)
    _out("mock drone: stopped")
    return 0
