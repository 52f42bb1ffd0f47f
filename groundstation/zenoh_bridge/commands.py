"""Flight commands over Zenoh: ``cf/<name>/cmd/<command>`` in, ``cf/<name>/cmd/reply`` out.

Each command is a JSON object (an empty payload counts as ``{}``); omitted fields get the
defaults below. The server validates it, hands it to the :class:`SteeringController` and
answers every one, accepted or not, on ``cf/<name>/cmd/reply`` with
``{"command", "accepted", "reason", "t"}`` (plus the request's ``"id"`` if it had one).

=========  ==================================================================================
takeoff    ``{"height": 0.5, "duration": height / 0.25 m/s (>= 1 s)}``
land       ``{"duration": z / 0.25 m/s (>= 1 s)}``
goto       ``{"x", "y"`` (required), ``"z": current, "yaw": current, "duration": distance /
           0.3 m/s (>= 1 s), "relative": false, "frame": "odom" | "map"}``
velocity   ``{"vx": 0, "vy": 0, "vz": 0, "yaw_rate": 0, "for": null, "body": false}``
           m/s, rad/s. Without ``for`` it runs while the sender re-sends it (heartbeat);
           more than 1 s without a re-send ends it: by default the drone then *lands*
           (the remote operator is gone; ``silence="hold"`` makes it hold instead).
stop       ``{}``: end velocity/goto, hold position
emergency  ``{}``: motors off now (latched)
=========  ==================================================================================
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable

import zenoh

from groundstation.steering import CommandResult, SteeringController
from groundstation.zenoh_bridge.config import key_prefix

log = logging.getLogger(__name__)

COMMANDS = ("takeoff", "land", "goto", "velocity", "stop", "emergency")
_FIELDS: dict[str, tuple[str, ...]] = {
    "takeoff": ("height", "duration"),
    "land": ("duration",),
    "goto": ("x", "y", "z", "yaw", "duration", "relative", "frame"),
    "velocity": ("vx", "vy", "vz", "yaw_rate", "for", "body"),
    "stop": (),
    "emergency": (),
}
MAX_PAYLOAD = 4096
# Fields where null means "use the default" (the others must be numbers when present).
_NULLABLE = frozenset(("for", "z", "yaw", "duration", "height"))


class CommandError(ValueError):
    """A command that cannot be passed on (bad JSON, unknown field, wrong type)."""


def parse_command(command: str, payload: bytes) -> dict[str, object]:
    """The JSON object of a command, checked for known fields and their types."""
    if command not in _FIELDS:
        raise CommandError(f"unknown command {command!r} (known: {', '.join(COMMANDS)})")
    if len(payload) > MAX_PAYLOAD:
        raise CommandError(f"payload over {MAX_PAYLOAD} bytes")
    text = payload.decode("utf-8", errors="replace").strip()
    try:
        body = json.loads(text) if text else {}
    except json.JSONDecodeError as exc:
        raise CommandError(f"invalid JSON: {exc.msg}") from None
    except RecursionError:
        raise CommandError("JSON nested too deeply") from None
    if not isinstance(body, dict):
        raise CommandError("payload must be a JSON object")
    unknown = sorted(set(body) - set(_FIELDS[command]) - {"id"})
    if unknown:
        raise CommandError(f"unknown field(s) for {command}: {', '.join(unknown)}")
    for key, value in body.items():
        if key in ("id",):
            continue
        if key in ("relative", "body"):
            if not isinstance(value, bool):
                raise CommandError(f"{key} must be true or false")
        elif key == "frame":
            if value not in ("odom", "map"):
                raise CommandError('frame must be "odom" or "map"')
        elif value is None and key in _NULLABLE:
            continue
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise CommandError(f"{key} must be a number")
        else:
            try:
                body[key] = float(value)
            except OverflowError:
                raise CommandError(f"{key} is out of range") from None
    if command == "goto" and not ({"x", "y"} <= set(body)):
        raise CommandError("goto needs x and y")
    return body


def dispatch(steering: SteeringController, command: str, body: dict[str, object],
             *, source: str = "zenoh", on_silence: str = "land") -> CommandResult:  # fmt: skip
    """Apply one parsed command to the controller."""
    g = body.get
    if command == "takeoff":
        return steering.takeoff(g("height"), g("duration"))  # type: ignore[arg-type]
    if command == "land":
        return steering.land(g("duration"), reason="land command over zenoh")  # type: ignore[arg-type]
    if command == "goto":
        return steering.goto(
            float(g("x")), float(g("y")), g("z"), g("yaw"), g("duration"),  # type: ignore[arg-type]
            relative=bool(g("relative", False)), frame=str(g("frame", "odom")),
        )  # fmt: skip
    if command == "velocity":
        return steering.velocity(
            float(g("vx", 0.0)), float(g("vy", 0.0)), float(g("vz", 0.0)),  # type: ignore[arg-type]
            float(g("yaw_rate", 0.0)), g("for"), source=source,  # type: ignore[arg-type]
            body=bool(g("body", False)), on_silence=on_silence,
        )  # fmt: skip
    if command == "stop":
        return steering.stop("stop command over zenoh")
    if command == "emergency":
        return steering.emergency("emergency command over zenoh")
    raise CommandError(f"unknown command {command!r}")


class ZenohCommandServer:
    """Subscribes to ``cf/<name>/cmd/**`` and steers with every command it gets."""

    def __init__(self, session: zenoh.Session, steering: SteeringController, name: str = "cf",
                 *, silence: str = "land",
                 on_reply: Callable[[dict[str, object]], None] | None = None) -> None:  # fmt: skip
        if silence not in ("land", "hold"):
            raise ValueError("silence must be 'land' or 'hold'")
        self.session = session
        self.steering = steering
        self.prefix = key_prefix(name)
        self.silence = silence
        self._on_reply = on_reply
        self._epoch_offset = time.time() - time.monotonic()
        self._lock = threading.Lock()
        self.received = 0
        self.refused = 0
        self.last_heard: float | None = None  # time.monotonic() of the last command
        self._reply = session.declare_publisher(
            f"{self.prefix}/cmd/reply", encoding=zenoh.Encoding.APPLICATION_JSON
        )
        self._sub = session.declare_subscriber(f"{self.prefix}/cmd/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        command = key[len(self.prefix) + len("/cmd/") :]
        if command == "reply" or not key.startswith(self.prefix + "/cmd/"):
            return  # our own answers (and anything not under cmd/)
        payload = sample.payload.to_bytes() if sample.payload is not None else b""
        self.handle(command, payload)

    def handle(self, command: str, payload: bytes) -> dict[str, object]:
        """Parse, apply and answer one command (also callable without Zenoh)."""
        with self._lock:
            self.received += 1
            self.last_heard = time.monotonic()
        request_id: object = None
        try:
            body = parse_command(command, payload)
            request_id = body.get("id")
            result = dispatch(self.steering, command, body, on_silence=self.silence)
        except CommandError as exc:
            result = CommandResult(command, False, str(exc))
        except Exception as exc:  # noqa: BLE001 - a bad command must not kill the subscriber
            log.exception("zenoh command %s failed", command)
            result = CommandResult(command, False, f"internal error: {exc}")
        if not result.accepted:
            with self._lock:
                self.refused += 1
        reply: dict[str, object] = {**result.as_dict(), "command": command,
                                    "t": time.monotonic() + self._epoch_offset}  # fmt: skip
        if request_id is not None:
            reply["id"] = request_id
        try:
            self._reply.put(json.dumps(reply, default=str).encode())
        except Exception:  # noqa: BLE001
            log.exception("zenoh reply failed")
        if self._on_reply is not None:
            self._on_reply(reply)
        return reply

    def close(self) -> None:
        for obj in (self._sub, self._reply):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001
                pass
