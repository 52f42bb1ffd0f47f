"""``groundstation steer``: fly the drone with one or more commands from the shell.

    groundstation steer --uri udp://127.0.0.1:19850 takeoff goto 0.5 0 0.5 land
    groundstation steer --uri URI takeoff --height 0.6
    groundstation steer --uri URI velocity 0.2 0 0 0 --for 2

Commands run in order, each waiting for its planned end. cflib's ``close_link`` sends a
zero-thrust setpoint, which stops the motors, so steer never leaves a flying drone behind:
if the drone is airborne after the last command, steer keeps the link and holds until
Ctrl-C (or SIGHUP/SIGTERM), then lands and waits for the landing before it exits. Ctrl-C
during any command lands too.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from groundstation.core import CoreLoop
from groundstation.links.radio import RadioLink
from groundstation.steering import (
    Alignment,
    CommandResult,
    Geofence,
    Mode,
    OdometryTracker,
    SteeringController,
)

log = logging.getLogger(__name__)

# command word -> (required numbers, optional numbers, flags taking a value, boolean flags)
_GRAMMAR: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "takeoff": ((), (), ("--height", "--duration"), ()),
    "land": ((), (), ("--duration",), ()),
    "goto": (("x", "y", "z"), ("yaw",), ("--duration",), ("--relative", "--map-frame")),
    "velocity": (("vx", "vy", "vz", "yaw_rate"), (), ("--for",), ("--body",)),
    "stop": ((), (), (), ()),
    "emergency": ((), (), (), ()),
    "hold": ((), (), ("--for",), ()),
}


@dataclass
class Step:
    command: str
    values: dict[str, float] = field(default_factory=dict)
    flags: dict[str, float] = field(default_factory=dict)
    switches: set[str] = field(default_factory=set)


def parse_steps(tokens: list[str]) -> list[Step]:
    """Commands and their arguments from the words after the options."""
    steps: list[Step] = []
    i = 0
    while i < len(tokens):
        word = tokens[i]
        if word == "then":
            i += 1
            continue
        if word not in _GRAMMAR:
            raise ValueError(f"unknown command {word!r} (commands: {', '.join(_GRAMMAR)})")
        required, optional, valued, switches = _GRAMMAR[word]
        step = Step(word)
        i += 1
        names = list(required + optional)
        while i < len(tokens) and tokens[i] not in _GRAMMAR and tokens[i] != "then":
            tok = tokens[i]
            if tok in valued:
                if i + 1 >= len(tokens):
                    raise ValueError(f"{word}: {tok} needs a value")
                step.flags[tok] = _number(tokens[i + 1], f"{word} {tok}")
                i += 2
            elif tok in switches:
                step.switches.add(tok)
                i += 1
            elif tok.startswith("--") and not _is_number(tok):
                raise ValueError(f"{word}: unknown option {tok}")
            elif names:
                step.values[names.pop(0)] = _number(tok, word)
                i += 1
            else:
                raise ValueError(f"{word}: unexpected argument {tok!r}")
        missing = [n for n in required if n not in step.values]
        if missing:
            raise ValueError(f"{word} needs {' '.join(n.upper() for n in required)}")
        steps.append(step)
    if not steps:
        raise ValueError("no command given")
    return steps


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _number(tok: str, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise ValueError(f"{what.strip()}: {tok!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what.strip()}: {tok!r} is not finite")
    return v


def add_steering_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--uri", required=True, help="cflib URI (radio://0/80/2M/E7E7E7E7E7, udp://…)")
    p.add_argument("--connect-timeout", type=float, default=15.0, help="seconds (default 15)")
    p.add_argument("--map", metavar="FILE", help="semantic map .npz for the geofence (default lab)")
    p.add_argument("--start", nargs=3, type=float, metavar=("X", "Y", "YAW"),
                   help="map pose where the drone booted (its odometry origin); turns the "
                        "geofence on")  # fmt: skip
    p.add_argument("--margin", type=float, default=0.2, help="geofence margin, m (default 0.2)")


@dataclass
class SteeringSession:
    """A radio link, a core loop feeding an odometry tracker, and a controller."""

    link: RadioLink
    core: CoreLoop
    tracker: OdometryTracker
    steering: SteeringController

    def close(self) -> None:
        self.steering.close()
        self.link.stop()
        self.core.stop(timeout=2.0)


def open_steering(args: argparse.Namespace,
                  on_command: Callable[[str, str], None] | None = None) -> SteeringSession:  # fmt: skip
    fence = None
    alignment = None
    if args.start is not None:
        from onboard_model.map import SemanticMap

        m = SemanticMap.from_npz(args.map) if args.map else SemanticMap.lab()
        fence = Geofence(m, margin_m=args.margin)
        alignment = Alignment.from_start_pose(*args.start)
    tracker = OdometryTracker()
    core = CoreLoop(sinks=[tracker])
    core.start()
    link = RadioLink(args.uri, core.push, connect_timeout=args.connect_timeout, reconnect=False)
    link.start()
    if not link.wait_connected(args.connect_timeout + 1.0):
        link.stop()
        core.stop(timeout=1.0)
        raise ConnectionError(
            f"could not connect to {args.uri}: {link.stats.last_error or 'timeout'}"
        )
    steering = SteeringController(link.send, tracker.latest, geofence=fence, alignment=alignment,
                                  on_command=on_command).start()  # fmt: skip
    return SteeringSession(link, core, tracker, steering)


def run_step(ctl: SteeringController, step: Step) -> CommandResult:
    v, f, s = step.values, step.flags, step.switches
    if step.command == "takeoff":
        return ctl.takeoff(f.get("--height"), f.get("--duration"))
    if step.command == "land":
        return ctl.land(f.get("--duration"), reason="steer land")
    if step.command == "goto":
        return ctl.goto(v["x"], v["y"], v["z"], v.get("yaw"), f.get("--duration"),
                        relative="--relative" in s,
                        frame="map" if "--map-frame" in s else "odom")  # fmt: skip
    if step.command == "velocity":
        return ctl.velocity(v["vx"], v["vy"], v["vz"], v["yaw_rate"], f.get("--for"),
                            source="steer", body="--body" in s)  # fmt: skip
    if step.command == "stop":
        return ctl.stop("steer stop")
    if step.command == "emergency":
        return ctl.emergency("steer emergency")
    if step.command == "hold":
        seconds = f.get("--for", 1.0)
        return CommandResult("hold", True, f"wait {seconds:.1f} s", ctl.now() + seconds)
    raise ValueError(step.command)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "steer",
        help="fly: takeoff, land, goto X Y Z [YAW], velocity VX VY VZ YAWRATE, stop, emergency",
        description=(
            "Send flight commands to the drone, in order: takeoff [--height M] [--duration S] | "
            "land [--duration S] | goto X Y Z [YAW] [--duration S] [--relative] [--map-frame] | "
            "velocity VX VY VZ YAWRATE [--for S] [--body] | hold [--for S] | stop | emergency. "
            "Units: m, m/s, rad, rad/s; odometry frame unless --map-frame. If the drone is "
            "still flying after the last command, steer holds until Ctrl-C and then lands."
        ),
        epilog="example: groundstation steer --uri udp://127.0.0.1:19850 takeoff goto 0.5 0 0.5 land",
    )
    add_steering_options(p)
    p.add_argument("commands", nargs=argparse.REMAINDER, metavar="COMMAND ...")
    p.set_defaults(func=run)


class _Interrupted(Exception):
    pass


def _raise_interrupt(signum: int, frame: object) -> None:
    raise _Interrupted(signal.Signals(signum).name)


def _out(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def _wait(ctl: SteeringController, result: CommandResult) -> None:
    if result.done_at is None:
        if ctl.mode == Mode.VELOCITY:  # open-ended velocity: keep it alive until Ctrl-C
            while ctl.mode == Mode.VELOCITY:
                ctl.heartbeat("steer")
                time.sleep(0.1)
        return
    while ctl.now() < result.done_at or ctl.mode in (Mode.TAKING_OFF, Mode.LANDING):
        time.sleep(0.05)


def run(args: argparse.Namespace) -> int:
    try:
        steps = parse_steps(list(args.commands))
    except ValueError as exc:
        sys.stderr.write(f"steer: {exc}\n")
        return 2
    old = {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGHUP, signal.SIGTERM)}
    try:
        session = open_steering(args, on_command=lambda c, r: log.info("%s: %s", c, r))
    except ConnectionError as exc:
        sys.stderr.write(f"steer: {exc}\n")
        return 1
    ctl = session.steering
    status = 0
    try:
        try:
            for step in steps:
                result = run_step(ctl, step)
                _out(f"{result.command}: {'ok' if result.accepted else 'REFUSED'}: {result.reason}")
                if not result.accepted:
                    status = 1
                    break
                _wait(ctl, result)
            if ctl.airborne() and ctl.mode != Mode.EMERGENCY:
                _out("flying: holding; Ctrl-C lands")
                while True:
                    time.sleep(0.5)
        except (KeyboardInterrupt, _Interrupted) as exc:
            reason = f"steer interrupted ({exc or 'SIGINT'})"
            result = ctl.operator_lost(reason)
            if result.accepted:
                _out(f"land: {result.reason}")
                try:
                    ctl.wait_until_done(result, timeout=15.0)
                except (KeyboardInterrupt, _Interrupted):
                    _out("second interrupt: leaving without waiting for the landing")
            status = 130 if status == 0 else status
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    return status
