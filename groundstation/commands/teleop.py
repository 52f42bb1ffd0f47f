"""``groundstation teleop``: fly from the keyboard in a terminal (curses).

Keys: arrows or W/A/S/D move (body frame: forward, back, left, right), R/F up/down, Q/E yaw
left/right, T take off, L land, Space stop (hold), Esc emergency stop, X quit (lands).

Every movement key sends a velocity command that lasts ``--key-time`` seconds (0.7 s: longer
than a terminal's usual auto-repeat delay), so a held key flies on and a released key ends
in a hold: a dead-man's switch. Losing the operator lands the drone: quitting, Ctrl-C,
SIGHUP (the terminal went away), SIGTERM, or stdin closing.
"""

from __future__ import annotations

import argparse
import curses
import math
import signal
import sys
import time
from typing import Any

from groundstation.commands.steer import add_steering_options, open_steering
from groundstation.steering import Mode, SteeringController

ESC = 27
# key -> (forward, left, up) unit directions and yaw sign
_MOVES: dict[int, tuple[float, float, float, float]] = {
    curses.KEY_UP: (1, 0, 0, 0), ord("w"): (1, 0, 0, 0),
    curses.KEY_DOWN: (-1, 0, 0, 0), ord("s"): (-1, 0, 0, 0),
    curses.KEY_LEFT: (0, 1, 0, 0), ord("a"): (0, 1, 0, 0),
    curses.KEY_RIGHT: (0, -1, 0, 0), ord("d"): (0, -1, 0, 0),
    ord("r"): (0, 0, 1, 0), ord("f"): (0, 0, -1, 0),
    ord("q"): (0, 0, 0, 1), ord("e"): (0, 0, 0, -1),
}  # fmt: skip
HELP = "arrows/WASD move  R/F up/down  Q/E yaw  T takeoff  L land  Space stop  Esc E-STOP  X quit"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "teleop",
        help="keyboard flight in the terminal (arrows/WASD, R/F, Q/E, T, L, Space, Esc)",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_steering_options(p)
    p.add_argument("--speed", type=float, default=0.3, help="horizontal speed, m/s (default 0.3)")
    p.add_argument("--vz", type=float, default=0.2, help="vertical speed, m/s (default 0.2)")
    p.add_argument("--yaw-rate", type=float, default=45.0, help="yaw rate, deg/s (default 45)")
    p.add_argument("--height", type=float, default=0.5, help="takeoff height, m (default 0.5)")
    p.add_argument("--key-time", type=float, default=0.7,
                   help="seconds one key press keeps moving (default 0.7)")  # fmt: skip
    p.set_defaults(func=run)


class _Lost(Exception):
    pass


def _on_signal(signum: int, frame: object) -> None:
    raise _Lost(signal.Signals(signum).name)


def handle_key(ctl: SteeringController, key: int, args: argparse.Namespace) -> str | None:
    """Apply one key; returns a message for the screen, or None for unknown keys.
    Raises _Lost for quit."""
    if key in (ord("x"), ord("X")):
        raise _Lost("quit")
    if key == ESC:
        return ctl.emergency("teleop Esc").reason
    lower = key + 32 if ord("A") <= key <= ord("Z") else key
    if lower == ord("t"):
        r = ctl.takeoff(args.height)
    elif lower == ord("l"):
        r = ctl.land(reason="teleop land")
    elif key == ord(" "):
        r = ctl.stop("teleop space")
    elif lower in _MOVES or key in _MOVES:
        fwd, left, up, yaw = _MOVES.get(key, _MOVES.get(lower))  # type: ignore[misc]
        r = ctl.velocity(fwd * args.speed, left * args.speed, up * args.vz,
                         yaw * math.radians(args.yaw_rate), args.key_time,
                         source="teleop", body=True)  # fmt: skip
    else:
        return None
    return ("" if r.accepted else "REFUSED: ") + r.reason


def _state_line(ctl: SteeringController, session: Any) -> str:
    odo = ctl.odometry()
    pos = (
        "x=?      y=?      z=?     yaw=?"
        if odo is None
        else f"x={odo.x:+6.2f} y={odo.y:+6.2f} z={odo.z:5.2f} yaw={math.degrees(odo.yaw):+6.1f}°"
    )
    link = "link up" if session.link.stats.connected else "LINK DOWN"
    return f"{ctl.mode.value:<10} {pos}  {link}  tx={ctl.sent_packets}"


def _loop(screen: Any, session: Any, args: argparse.Namespace) -> str:
    ctl = session.steering
    curses.curs_set(0)
    screen.nodelay(True)
    screen.keypad(True)
    if hasattr(curses, "set_escdelay"):
        curses.set_escdelay(25)  # Esc is the emergency stop: no 1 s wait for a sequence
    message = "ready"
    while True:
        try:
            key = screen.getch()
        except curses.error:
            key = -1
        if key != -1:
            try:
                msg = handle_key(ctl, key, args)
            except _Lost as exc:
                return str(exc)
            if msg is not None:
                message = msg
        try:
            screen.erase()
            screen.addstr(0, 0, "groundstation teleop  " + args.uri)
            screen.addstr(1, 0, HELP[: max(0, curses.COLS - 1)])
            screen.addstr(3, 0, _state_line(ctl, session)[: max(0, curses.COLS - 1)])
            screen.addstr(4, 0, message[: max(0, curses.COLS - 1)])
            screen.refresh()
        except curses.error:
            pass  # a tiny terminal: keep flying safely, skip drawing
        if not sys.stdin.isatty():
            return "terminal lost"
        time.sleep(0.02)


def run(args: argparse.Namespace) -> int:
    if not sys.stdin.isatty() or not sys.stdout.isatty():
        sys.stderr.write("teleop: needs an interactive terminal\n")
        return 2
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGHUP, signal.SIGTERM)}
    try:
        session = open_steering(args)
    except ConnectionError as exc:
        sys.stderr.write(f"teleop: {exc}\n")
        return 1
    ctl = session.steering
    reason = "quit"
    try:
        try:
            reason = curses.wrapper(_loop, session, args)
        except (KeyboardInterrupt, _Lost) as exc:
            reason = f"teleop interrupted ({exc or 'SIGINT'})"
        except Exception as exc:  # noqa: BLE001 - the terminal broke: the operator is lost
            reason = f"teleop terminal error: {exc}"
        result = ctl.operator_lost(reason)
        try:
            sys.stdout.write(f"{reason}: {result.reason}\n")
            sys.stdout.flush()
        except OSError:
            pass  # the terminal is gone; landing matters, not the message
        if result.accepted:
            try:
                ctl.wait_until_done(result, timeout=15.0)
            except (KeyboardInterrupt, _Lost):
                pass
        return 0 if ctl.mode != Mode.EMERGENCY else 1
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
