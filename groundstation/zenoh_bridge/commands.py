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
        # Replies are control traffic: never dropped under congestion (zenoh's default for
        # a put), and ahead of images and particles in the queues.
        self._reply = session.declare_publisher(
            f"{self.prefix}/cmd/reply",
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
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


class ZenohBridge:
    """Everything Zenoh-side of a live session on one zenoh session: the publisher, the
    odometry tracker (the steering's state source), the map aligner, the steering
    controller and the command server. For ``groundstation run``:

        bridge = ZenohBridge(config_from_args(args), lambda raw: session.radio.send(raw),
                             name=args.name, semantic_map=session.map,
                             connected=lambda: session.radio.stats.connected)
        session = Session(cfg, sinks=[*bridge.sinks])   # the lambda binds late
        session.start(); bridge.start()
        ...
        bridge.close()      # lands if flying and waits for it: BEFORE the radio closes
        session.stop()      # (cflib's close_link sends a zero-thrust setpoint)

    The geofence is on when ``semantic_map`` is given; its alignment comes from
    ``start_pose`` (map x, y, yaw where the drone booted) or, without one, from the model
    once it has converged (:class:`~groundstation.steering.MapAligner`).
    """

    def __init__(self, config: zenoh.Config, send: Callable[[bytes], bool], *,
                 name: str = "cf", connected: Callable[[], bool] | None = None,
                 semantic_map: object | None = None,
                 start_pose: tuple[float, float, float] | None = None,
                 margin_m: float = 0.2, silence: str = "land",
                 on_command: Callable[[str, str], None] | None = None) -> None:  # fmt: skip
        from groundstation.steering import Alignment, Geofence, MapAligner, OdometryTracker
        from groundstation.zenoh_bridge.publisher import ZenohPublisher

        self.name = name
        self.silence = silence
        self.session = zenoh.open(config)
        self.odometry = OdometryTracker()
        fence = None if semantic_map is None else Geofence(semantic_map, margin_m=margin_m)
        alignment = None if start_pose is None else Alignment.from_start_pose(*start_pose)
        self.steering = SteeringController(send, self.odometry.latest, geofence=fence,
                                           alignment=alignment, on_command=on_command)  # fmt: skip
        self.aligner = (
            MapAligner(self.steering, self.odometry.latest)
            if fence is not None and start_pose is None
            else None
        )
        self.publisher = ZenohPublisher(self.session, name, connected=connected)
        self.commands: ZenohCommandServer | None = None
        self._closed = False

    @property
    def sinks(self) -> list[object]:
        """Core-loop sinks, in the order they should see each message."""
        out: list[object] = [self.odometry]
        if self.aligner is not None:
            out.append(self.aligner)
        out.append(self.publisher)
        return out

    def start(self) -> ZenohBridge:
        self.steering.start()
        if self.commands is None:
            self.commands = ZenohCommandServer(self.session, self.steering, self.name,
                                               silence=self.silence)  # fmt: skip
        return self

    def close(self, *, land: bool = True, timeout: float = 15.0) -> CommandResult | None:
        """Stops taking commands, lands the drone if it may be flying (and waits up to
        ``timeout`` for it), then closes the zenoh session. Returns the land result
        (None if it did not land or was already closed)."""
        if self._closed:
            return None
        self._closed = True
        if self.commands is not None:
            self.commands.close()
            self.commands = None
        result = None
        if land:
            result = self.steering.operator_lost("bridge stopping")
            if result.accepted:
                self.steering.wait_until_done(result, timeout)
        self.steering.close()
        self.publisher.close()
        self.session.close()
        return result
