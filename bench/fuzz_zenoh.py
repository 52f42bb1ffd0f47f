"""Fuzz target for the Zenoh command path: any payload on ``cf/<name>/cmd/<command>`` is
parsed and dispatched to a SteeringController (fake link) and answered; nothing but a
refusal may come of a bad one.

The first input byte picks the command, the rest is the payload. A refusal counts as the
decode error of the harness; any exception is a failure.
"""

from __future__ import annotations

import json

from bench.fuzz import FuzzTarget
from groundstation.steering import Odometry, SteeringController
from groundstation.zenoh_bridge.commands import COMMANDS, CommandError, dispatch, parse_command
from protocol.commander import decode_request
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError


class Refused(DecodeError):
    """A command the server refused (what the harness counts as a decode error)."""


def _send(raw: bytes) -> bool:
    decode_request(CrtpPacket.decode(raw))  # every packet sent must be a valid command
    return True


def _handle(data: bytes) -> object:
    if not data:
        raise Refused("empty", field="command", offset=0)
    command = COMMANDS[data[0] % len(COMMANDS)]
    # A fresh controller in the air (z = 0.5) so every command is reachable.
    ctl = SteeringController(_send, lambda: Odometry(ctl.now(), 0.0, 0.0, 0.5))
    try:
        body = parse_command(command, data[1:])
        result = dispatch(ctl, command, body)
    except CommandError as exc:
        raise Refused(str(exc), field="payload", offset=1) from None
    if not result.accepted:
        raise Refused(result.reason, field="payload", offset=1)
    return result


def _seed(command: str, body: dict) -> bytes:
    return bytes([COMMANDS.index(command)]) + json.dumps(body).encode()


def targets() -> list[FuzzTarget]:
    seeds = [
        _seed("takeoff", {"height": 0.5, "duration": 2.0}),
        _seed("land", {"duration": 1.0}),
        _seed("goto", {"x": 0.5, "y": -0.2, "z": 0.6, "yaw": 0.1, "duration": 2.0}),
        _seed("goto", {"x": 0.1, "y": 0.0, "relative": True}),
        _seed("velocity", {"vx": 0.2, "vy": 0.0, "vz": 0.1, "yaw_rate": 0.3, "for": 1.0}),
        _seed("stop", {}),
        _seed("emergency", {}),
    ]
    return [FuzzTarget("zenoh.command", _handle, seeds, max_random_len=120)]
