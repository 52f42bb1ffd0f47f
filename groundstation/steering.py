"""Steering with safety (DESIGN 7): takeoff, land, goto, velocity, stop, emergency.

:class:`SteeringController` turns operator commands into commander packets and hands every
one to a ``send(raw_crtp) -> bool`` callable (``RadioLink.send``, so each packet is also
captured on ``/raw/crtp/tx``). What it guarantees, whoever the operator is (CLI, teleop,
Zenoh):

* **Streaming.** While a velocity command is active, a world-frame velocity setpoint goes
  out from the controller's own thread at ``stream_hz`` (20 Hz by default; the firmware
  levels out after 500 ms and locks after 2 s without one).
* **Velocity ends safely.** A velocity command ends after its ``for_s``, or when its
  source goes silent (no re-send of the command, the heartbeat) for ``source_timeout_s``
  (1 s). The drone then *holds*: notify-setpoint-stop, then a high-level go_to to the
  position the state estimate reports. The high-level commander is used for holding (not
  streamed position setpoints) because once it holds a point it needs no further packets:
  if the ground station dies right after, the drone keeps hovering instead of levelling
  out and locking (falling) two seconds later. A source registered with
  ``on_silence="land"`` (the Zenoh command server's default) is treated as the operator:
  its silence lands the drone instead.
* **Operator loss lands.** :meth:`SteeringController.operator_lost` (the CLI calls it on
  exit, SIGINT, SIGHUP, terminal loss) stops any stream and lands with the high-level
  commander (which, like holding, then needs no link).
* **Geofence.** With a :class:`Geofence` and a map alignment, goto targets outside the
  map's bounds, in or near occupied cells, or whose straight path crosses one, are refused
  with a reason. A streaming velocity that would carry the drone out of the fence within
  ``lookahead_s`` is ended (the drone holds).
* **Emergency stop** goes out at once from the caller's thread, before any lock the stream
  thread may hold, and latches: afterwards only another emergency stop is accepted.

Frames: the firmware flies in its odometry frame (x, y, z in metres from where it booted,
yaw in radians); goto takes odometry coordinates by default or ``frame="map"``, converted
with the :class:`Alignment` (map = R(theta) * odom + t). The geofence works in the map
frame, so it needs an alignment (fixed from a known start pose, or updated from the model's
pose); without one, goto targets cannot be checked and are refused.

Every command returns a :class:`CommandResult`; ``on_command(command, reason)`` (optional)
is told about every packet batch that went out and why, for logs and recordings.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from protocol.commander import (
    EmergencyStop,
    HlGoTo,
    HlLand,
    HlTakeoff,
    NotifySetpointStop,
    StopSetpoint,
    VelocityWorldSetpoint,
)
from protocol.crtp import CrtpMessage

log = logging.getLogger(__name__)

# cflib sends every packet with both link bits set; the tx capture then matches ours.
_LINK_BITS = 3
_LINK_DOWN = "the link did not take the command (not connected?)"


@dataclass(frozen=True, slots=True)
class Odometry:
    """The drone's state estimate in its odometry frame: metres, radians, host time (s)."""

    t: float  # time.monotonic() seconds (or the controller's clock) of the sample
    x: float
    y: float
    z: float
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


class OdometryTracker:
    """A core-loop sink keeping the latest ``stateEstimate.*`` log sample as
    :class:`Odometry` (the firmware logs angles in degrees; converted to radians).

    ``latest()`` is the state source a :class:`SteeringController` wants."""

    NAMES = ("x", "y", "z", "roll", "pitch", "yaw")

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._values: dict[str, float] = {}
        self._latest: Odometry | None = None

    def on_raw(self, pkt: object) -> None:
        pass

    def on_message(self, msg: object) -> None:
        payload = getattr(msg, "payload", None)
        names = getattr(payload, "names", None)
        if not names or not any(n.startswith("stateEstimate.") for n in names):
            return
        with self._lock:
            for name, value in zip(names, payload.values, strict=False):
                if name.startswith("stateEstimate."):
                    self._values[name[len("stateEstimate.") :]] = float(value)
            v = self._values
            if not all(k in v for k in ("x", "y", "z")):
                return
            self._latest = Odometry(
                self._clock(),
                v["x"],
                v["y"],
                v["z"],
                math.radians(v.get("roll", 0.0)),
                math.radians(v.get("pitch", 0.0)),
                math.radians(v.get("yaw", 0.0)),
            )

    def close(self) -> None:
        pass

    def latest(self) -> Odometry | None:
        with self._lock:
            return self._latest


@dataclass(frozen=True, slots=True)
class Alignment:
    """The odometry frame placed in the map: ``map = R(theta) @ odom + (tx, ty)``."""

    tx: float
    ty: float
    theta: float

    @classmethod
    def from_start_pose(cls, x: float, y: float, yaw: float) -> Alignment:
        """The drone booted (odometry origin) at map pose (x, y, yaw)."""
        return cls(x, y, yaw)

    @classmethod
    def from_poses(
        cls, map_pose: tuple[float, float, float], odom_pose: tuple[float, float, float]
    ) -> Alignment:
        """The alignment making ``odom_pose`` (x, y, yaw) coincide with ``map_pose``."""
        theta = _wrap(map_pose[2] - odom_pose[2])
        c, s = math.cos(theta), math.sin(theta)
        tx = map_pose[0] - (c * odom_pose[0] - s * odom_pose[1])
        ty = map_pose[1] - (s * odom_pose[0] + c * odom_pose[1])
        return cls(tx, ty, theta)

    def to_map(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return c * x - s * y + self.tx, s * x + c * y + self.ty

    def to_odom(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        dx, dy = x - self.tx, y - self.ty
        return c * dx + s * dy, -s * dx + c * dy


class MapAligner:
    """A core-loop sink that places the odometry frame in the map from the model's pose.

    Early model poses are guesses (the particles start spread over the whole map), and a
    wrong alignment would move the geofence, so the controller's alignment is only set
    while the last particle set's weighted spread (RMS distance to its mean) is under
    ``max_spread_m``; until then it stays as it was (None: goto is refused when fenced).
    """

    def __init__(self, controller: SteeringController, odometry: Callable[[], Odometry | None],
                 max_spread_m: float = 0.3) -> None:  # fmt: skip
        self.controller = controller
        self._odometry = odometry
        self.max_spread_m = float(max_spread_m)
        self.spread_m: float | None = None
        self.updates = 0

    def on_raw(self, pkt: object) -> None:
        pass

    def on_message(self, msg: object) -> None:
        from groundstation.messages import ModelParticles, ModelPose

        p = getattr(msg, "payload", None)
        if isinstance(p, ModelParticles):
            self.spread_m = particle_spread(p.particles)
        elif isinstance(p, ModelPose):
            if self.spread_m is None or self.spread_m > self.max_spread_m:
                return
            odo = self._odometry()
            if odo is None or not all(math.isfinite(v) for v in (p.x, p.y, p.yaw)):
                return
            self.controller.alignment = Alignment.from_poses((p.x, p.y, p.yaw),
                                                             (odo.x, odo.y, odo.yaw))  # fmt: skip
            self.updates += 1

    def close(self) -> None:
        pass


def particle_spread(particles: object) -> float:
    """Weighted RMS distance of (N, 4) particles (x, y, yaw, w) to their weighted mean."""
    a = np.asarray(particles, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] < 4:
        return math.inf
    w = np.clip(a[:, 3], 0.0, None)
    if not np.isfinite(w).all() or w.sum() <= 0:
        w = np.ones(len(a))
    w = w / w.sum()
    mx, my = float(w @ a[:, 0]), float(w @ a[:, 1])
    return float(math.sqrt(w @ ((a[:, 0] - mx) ** 2 + (a[:, 1] - my) ** 2)))


class Geofence:
    """Where the drone may go, in the map frame: inside the map's bounds shrunk by
    ``margin_m``, on free cells with no occupied cell within ``margin_m``, between
    ``z_min`` and ``z_max`` metres."""

    def __init__(self, semantic_map: object, margin_m: float = 0.2,
                 z_min: float = 0.0, z_max: float = 2.0) -> None:  # fmt: skip
        if margin_m < 0 or not z_min < z_max:
            raise ValueError("geofence: margin must be >= 0 and z_min < z_max")
        self.map = semantic_map
        self.margin_m = float(margin_m)
        self.z_min = float(z_min)
        self.z_max = float(z_max)
        res = float(semantic_map.resolution)
        # A disc of sample offsets at cell spacing: the clearance test.
        n = int(math.ceil(self.margin_m / res))
        ox, oy = np.meshgrid(np.arange(-n, n + 1) * res, np.arange(-n, n + 1) * res)
        inside = ox**2 + oy**2 <= self.margin_m**2 + 1e-12
        self._ox = ox[inside]
        self._oy = oy[inside]

    def check(self, x: float, y: float, z: float | None = None) -> str | None:
        """None if (x, y, z) is allowed, else why not."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return "target is not a finite position"
        if z is not None and not self.z_min <= z <= self.z_max:
            return f"height {z:.2f} m outside [{self.z_min:.2f}, {self.z_max:.2f}] m"
        x0, y0, x1, y1 = self.map.bounds
        m = self.margin_m
        if not (x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m):
            return (
                f"({x:.2f}, {y:.2f}) is outside the map bounds "
                f"[{x0 + m:.2f}, {x1 - m:.2f}] x [{y0 + m:.2f}, {y1 - m:.2f}] m (margin {m} m)"
            )
        if not bool(self.map.is_free(x, y)):
            return f"({x:.2f}, {y:.2f}) is inside an obstacle or wall"
        if not bool(np.all(self.map.is_free(x + self._ox, y + self._oy))):
            return f"({x:.2f}, {y:.2f}) is within {m} m of an obstacle or wall"
        return None

    def segment_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Whether every cell the straight segment a -> b crosses is free (no margin)."""
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        steps = max(1, int(math.ceil(length / (0.5 * float(self.map.resolution)))))
        f = np.arange(1, steps + 1) / steps
        return bool(np.all(self.map.is_free(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))))

    def check_path(self, a: tuple[float, float], b: tuple[float, float]) -> str | None:
        """None if the straight segment a -> b keeps clear, else why not.

        Within ``margin_m`` of the start only free cells are required, not the clearance:
        a drone that drifted close to a wall must still be allowed to fly away from it."""
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        steps = max(1, int(math.ceil(length / (0.5 * float(self.map.resolution)))))
        for k in range(1, steps + 1):
            f = k / steps
            px, py = a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
            if f * length <= self.margin_m:
                why = None if bool(self.map.is_free(px, py)) else "an obstacle or wall"
            else:
                why = self.check(px, py)
            if why is not None:
                return f"the straight path to the target passes ({px:.2f}, {py:.2f}): {why}"
        return None


class Mode(StrEnum):
    LANDED = "landed"  # as far as we know on the ground, motors idle
    TAKING_OFF = "taking_off"
    HOLDING = "holding"  # high-level commander flying to / holding a point
    VELOCITY = "velocity"  # streaming velocity setpoints
    LANDING = "landing"
    EMERGENCY = "emergency"  # motors stopped, latched until the drone reboots


@dataclass(frozen=True, slots=True)
class CommandResult:
    command: str
    accepted: bool
    reason: str = ""
    done_at: float | None = None  # controller clock time the command should be complete

    def as_dict(self) -> dict[str, object]:
        return {"command": self.command, "accepted": self.accepted, "reason": self.reason}


@dataclass
class _Velocity:
    vx: float
    vy: float
    vz: float
    yaw_rate: float  # rad/s
    body: bool
    source: str
    on_silence: str  # "hold" | "land"
    until: float | None  # end of its ``for``; None: runs on heartbeats
    last_heard: float


class SteeringController:
    def __init__(
        self,
        send: Callable[[bytes], bool],
        state: Callable[[], Odometry | None] = lambda: None,
        *,
        geofence: Geofence | None = None,
        alignment: Alignment | None = None,
        on_command: Callable[[str, str], None] | None = None,
        stream_hz: float = 20.0,
        source_timeout_s: float = 1.0,
        max_speed: float = 1.0,
        max_vz: float = 0.5,
        max_yaw_rate: float = math.radians(90.0),
        cruise_speed: float = 0.3,
        land_speed: float = 0.25,
        default_height: float = 0.5,
        hold_duration_s: float = 0.8,
        lookahead_s: float = 0.5,
        state_max_age_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if stream_hz < 10.0:
            raise ValueError("stream_hz must be >= 10 (the firmware levels out at 500 ms)")
        self._send = send
        self._state = state
        self.geofence = geofence
        self._alignment = alignment
        self._on_command = on_command
        self.stream_hz = float(stream_hz)
        self.source_timeout_s = float(source_timeout_s)
        self.max_speed = float(max_speed)
        self.max_vz = float(max_vz)
        self.max_yaw_rate = float(max_yaw_rate)
        self.cruise_speed = float(cruise_speed)
        self.land_speed = float(land_speed)
        self.default_height = float(default_height)
        self.hold_duration_s = float(hold_duration_s)
        self.lookahead_s = float(lookahead_s)
        self.state_max_age_s = float(state_max_age_s)
        self._clock = clock
        self._lock = threading.RLock()
        self._estop = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mode = Mode.LANDED
        self._mode_until: float | None = None  # when TAKING_OFF / LANDING should be done
        self._velocity: _Velocity | None = None
        self._target: tuple[float, float, float, float] | None = None  # odom x, y, z, yaw
        self.last_reason = ""
        self.sent_packets = 0
        self.send_failures = 0

    # lifecycle ------------------------------------------------------------------------------
    def start(self) -> SteeringController:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="steering", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stops the stream thread (does not land: call :meth:`operator_lost` for that)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def __enter__(self) -> SteeringController:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # state ------------------------------------------------------------------------------
    def now(self) -> float:
        """The controller's clock (what ``CommandResult.done_at`` is measured on)."""
        return self._clock()

    @property
    def mode(self) -> Mode:
        with self._lock:
            self._update_mode(self._clock())
            return self._mode

    @property
    def alignment(self) -> Alignment | None:
        return self._alignment

    @alignment.setter
    def alignment(self, value: Alignment | None) -> None:
        self._alignment = value

    def odometry(self) -> Odometry | None:
        """The state source's latest sample if fresh enough, else None."""
        odo = self._state()
        if odo is None or self._clock() - odo.t > self.state_max_age_s:
            return None
        return odo

    def airborne(self) -> bool:
        """Whether the drone may be in the air: by what we commanded, or by its height."""
        with self._lock:
            self._update_mode(self._clock())
            if self._mode in (Mode.TAKING_OFF, Mode.HOLDING, Mode.VELOCITY, Mode.LANDING):
                return True
            if self._mode == Mode.EMERGENCY:
                return False
        odo = self.odometry()
        return odo is not None and odo.z > 0.05

    def status(self) -> dict[str, object]:
        odo = self.odometry()
        with self._lock:
            v = self._velocity
            return {
                "mode": str(self.mode),
                "velocity": None
                if v is None
                else {
                    "vx": v.vx,
                    "vy": v.vy,
                    "vz": v.vz,
                    "yaw_rate": v.yaw_rate,
                    "source": v.source,
                },  # fmt: skip
                "target": self._target,
                "odometry": None
                if odo is None
                else {"x": odo.x, "y": odo.y, "z": odo.z, "yaw": odo.yaw},
                "last_reason": self.last_reason,
                "sent_packets": self.sent_packets,
                "send_failures": self.send_failures,
            }

    # commands ---------------------------------------------------------------------------
    def takeoff(self, height: float | None = None, duration: float | None = None) -> CommandResult:
        name = "takeoff"
        height = self.default_height if height is None else height
        if (bad := _finite(height=height, duration=duration)) is not None:
            return self._refuse(name, bad)
        with self._lock:
            if (r := self._common_refusal(name)) is not None:
                return r
            if self.airborne():
                return self._refuse(name, "already flying (use goto to change height)")
            zmin = 0.1
            zmax = self.geofence.z_max if self.geofence else 2.0
            if not zmin <= height <= zmax:
                return self._refuse(name, f"height {height} m outside [{zmin}, {zmax}] m")
            if self.geofence is not None and self._alignment is not None:
                odo = self.odometry()
                if odo is not None:
                    mx, my = self._alignment.to_map(odo.x, odo.y)
                    if (why := self.geofence.check(mx, my)) is not None:
                        return self._refuse(name, f"takeoff position refused: {why}")
            if duration is None:
                duration = max(1.0, height / self.land_speed)
            if duration <= 0:
                return self._refuse(name, "duration must be > 0 s")
            now = self._clock()
            reason = f"takeoff to {height:.2f} m in {duration:.1f} s"
            if not self._emit(name, reason, HlTakeoff(height, duration, use_current_yaw=True)):
                return self._refuse(name, _LINK_DOWN)
            self._velocity = None
            odo = self.odometry()
            x, y, yaw = (odo.x, odo.y, odo.yaw) if odo else (0.0, 0.0, 0.0)
            self._target = (x, y, height, yaw)
            self._set_mode(Mode.TAKING_OFF, now + duration)
            return CommandResult(name, True, reason, now + duration)

    def land(self, duration: float | None = None, reason: str = "") -> CommandResult:
        name = "land"
        if (bad := _finite(duration=duration)) is not None:
            return self._refuse(name, bad)
        with self._lock:
            if (r := self._common_refusal(name)) is not None:
                return r
            if not self.airborne():
                return self._refuse(name, "not flying")
            return self._land(name, duration, reason or "land requested")

    def goto(self, x: float, y: float, z: float | None = None, yaw: float | None = None,
             duration: float | None = None, relative: bool = False,
             frame: str = "odom") -> CommandResult:  # fmt: skip
        name = "goto"
        if (bad := _finite(x=x, y=y, z=z, yaw=yaw, duration=duration)) is not None:
            return self._refuse(name, bad)
        if frame not in ("odom", "map"):
            return self._refuse(name, f"frame must be 'odom' or 'map', got {frame!r}")
        if frame == "map" and relative:
            return self._refuse(name, "a relative goto is in the odometry frame; drop 'frame'")
        with self._lock:
            if (r := self._common_refusal(name)) is not None:
                return r
            if not self.airborne() or self._mode == Mode.LANDING:
                return self._refuse(name, "not flying (take off first)")
            odo = self.odometry()
            if odo is None:
                return self._refuse(name, "no fresh state estimate: cannot plan a goto")
            ref = self._target if self._mode == Mode.HOLDING and self._target else None
            cur = (odo.x, odo.y, odo.z, odo.yaw)
            base = ref or cur
            if relative:
                tx, ty = base[0] + x, base[1] + y
                tz = base[2] + (z or 0.0)
                tyaw = base[3] + (yaw or 0.0)
            else:
                if frame == "map":
                    if self._alignment is None:
                        return self._refuse(name, "no map alignment: cannot fly to map coordinates")
                    tx, ty = self._alignment.to_odom(x, y)
                    yaw = None if yaw is None else yaw - self._alignment.theta
                else:
                    tx, ty = x, y
                tz = base[2] if z is None else z
                tyaw = base[3] if yaw is None else yaw
            if self.geofence is not None:
                if self._alignment is None:
                    return self._refuse(name, "geofence: the drone's place in the map is unknown")
                mt = self._alignment.to_map(tx, ty)
                why = self.geofence.check(mt[0], mt[1], tz)
                if why is None:
                    why = self.geofence.check_path(self._alignment.to_map(cur[0], cur[1]), mt)
                if why is not None:
                    return self._refuse(name, f"geofence: {why}")
            elif not 0.0 <= tz <= 3.0:
                return self._refuse(name, f"height {tz:.2f} m outside [0, 3] m")
            dist = math.dist((cur[0], cur[1], cur[2]), (tx, ty, tz))
            if duration is None:
                duration = max(1.0, dist / self.cruise_speed)
            if duration <= 0:
                return self._refuse(name, "duration must be > 0 s")
            if dist / duration > self.max_speed:
                return self._refuse(
                    name,
                    f"{dist:.2f} m in {duration:.2f} s exceeds the speed limit "
                    f"{self.max_speed} m/s",
                )
            now = self._clock()
            reason = f"goto ({tx:.2f}, {ty:.2f}, {tz:.2f}) yaw {tyaw:.2f} in {duration:.1f} s"
            msgs: list[CrtpMessage] = []
            if self._mode == Mode.VELOCITY:
                msgs.append(NotifySetpointStop())
            msgs.append(HlGoTo(tx, ty, tz, tyaw, duration))
            if not self._emit(name, reason, *msgs):
                return self._refuse(name, _LINK_DOWN)
            self._velocity = None
            self._target = (tx, ty, tz, tyaw)
            self._set_mode(Mode.HOLDING, None)
            return CommandResult(name, True, reason, now + duration)

    def velocity(self, vx: float, vy: float, vz: float = 0.0, yaw_rate: float = 0.0,
                 for_s: float | None = None, *, source: str = "local", body: bool = False,
                 on_silence: str = "hold") -> CommandResult:  # fmt: skip
        """Stream (vx, vy, vz) m/s and ``yaw_rate`` rad/s (world/odometry frame, or the
        body frame with ``body=True``) for ``for_s`` seconds, or, without ``for_s``, until
        ``source`` stops re-sending it for ``source_timeout_s``. A new velocity command
        replaces the running one."""
        name = "velocity"
        if (bad := _finite(vx=vx, vy=vy, vz=vz, yaw_rate=yaw_rate, for_s=for_s)) is not None:
            return self._refuse(name, bad)
        if on_silence not in ("hold", "land"):
            return self._refuse(name, f"on_silence must be 'hold' or 'land', got {on_silence!r}")
        if for_s is not None and for_s <= 0:
            return self._refuse(name, "'for' must be > 0 s")
        if math.hypot(vx, vy) > self.max_speed + 1e-9:
            return self._refuse(name, f"horizontal speed over the limit {self.max_speed} m/s")
        if abs(vz) > self.max_vz + 1e-9:
            return self._refuse(name, f"vertical speed over the limit {self.max_vz} m/s")
        if abs(yaw_rate) > self.max_yaw_rate + 1e-9:
            return self._refuse(name, f"yaw rate over the limit {self.max_yaw_rate:.2f} rad/s")
        with self._lock:
            if (r := self._common_refusal(name)) is not None:
                return r
            self._update_mode(self._clock())
            if not self.airborne() or self._mode in (Mode.LANDING, Mode.TAKING_OFF):
                what = "taking off" if self._mode == Mode.TAKING_OFF else "not flying"
                return self._refuse(name, f"{what}: velocity needs a hovering drone")
            if self.odometry() is None:
                # Without a state estimate there is nothing to hold at when it ends.
                return self._refuse(name, "no fresh state estimate: cannot hold afterwards")
            now = self._clock()
            v = _Velocity(vx, vy, vz, yaw_rate, body, source, on_silence,
                          None if for_s is None else now + for_s, now)  # fmt: skip
            self._velocity = v
            self._target = None
            self._set_mode(Mode.VELOCITY, None)
            self._stream_once(now)  # the first setpoint now, not on the next tick
            reason = f"velocity ({vx:.2f}, {vy:.2f}, {vz:.2f}) m/s yaw rate {yaw_rate:.2f} rad/s"
            reason += f" for {for_s:.2f} s" if for_s is not None else " while heard"
            self.last_reason = reason
            return CommandResult(name, True, reason, v.until)

    def heartbeat(self, source: str = "local") -> bool:
        """The operator ``source`` is still there: keeps its velocity command alive."""
        with self._lock:
            v = self._velocity
            if v is None or v.source != source:
                return False
            v.last_heard = self._clock()
            return True

    def stop(self, reason: str = "stop requested") -> CommandResult:
        """Ends any velocity command or goto and holds the current position."""
        name = "stop"
        with self._lock:
            if (r := self._common_refusal(name)) is not None:
                return r
            if not self.airborne():
                return self._refuse(name, "not flying")
            if self._mode == Mode.LANDING:
                return self._refuse(name, "landing: not interrupted")
            return self._hold(name, reason)

    def emergency(self, reason: str = "emergency stop requested") -> CommandResult:
        """Motors off now (the drone falls); latched until the drone reboots."""
        # First the packets, from this thread, without waiting for the lock: the stream
        # thread checks the event before every send, so nothing follows the stop.
        self._estop.set()
        ok = self._send_raw(EmergencyStop().to_packet(_LINK_BITS).encode())
        ok = self._send_raw(StopSetpoint().to_packet(_LINK_BITS).encode()) and ok
        self._notify("emergency", reason)
        with self._lock:
            self._velocity = None
            self._target = None
            self._set_mode(Mode.EMERGENCY, None)
            self.last_reason = reason
        if not ok:
            return CommandResult("emergency", False, f"{reason}; the link did not take it")
        return CommandResult("emergency", True, reason)

    def operator_lost(self, reason: str = "operator lost") -> CommandResult:
        """Lands if the drone may be flying; does nothing otherwise."""
        name = "land"
        with self._lock:
            if self._mode == Mode.EMERGENCY:
                return self._refuse(name, "emergency stop latched")
            if not self.airborne():
                return CommandResult(name, False, f"{reason}: not flying, nothing to do")
            if self._mode == Mode.LANDING:
                return CommandResult(name, True, f"{reason}: already landing", self._mode_until)
            return self._land(name, None, reason)

    def wait_until_done(self, result: CommandResult, timeout: float = 30.0) -> bool:
        """Sleep until the command's planned end (and the mode settles), at most ``timeout``."""
        if not result.accepted:
            return False
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            now = self._clock()
            if result.done_at is None or now >= result.done_at:
                mode = self.mode
                if mode not in (Mode.TAKING_OFF, Mode.LANDING):
                    return True
            time.sleep(0.02)
        return False

    # internals ----------------------------------------------------------------------------
    def _common_refusal(self, name: str) -> CommandResult | None:
        if self._estop.is_set() or self._mode == Mode.EMERGENCY:
            return self._refuse(name, "emergency stop latched (reboot the drone)")
        return None

    def _refuse(self, name: str, reason: str) -> CommandResult:
        log.info("steering: %s refused: %s", name, reason)
        return CommandResult(name, False, reason)

    def _set_mode(self, mode: Mode, until: float | None) -> None:
        if mode != self._mode:
            log.info("steering: %s -> %s", self._mode, mode)
        self._mode = mode
        self._mode_until = until

    def _update_mode(self, now: float) -> None:
        if self._mode_until is None or now < self._mode_until:
            return
        if self._mode == Mode.TAKING_OFF:
            self._set_mode(Mode.HOLDING, None)
        elif self._mode == Mode.LANDING:
            self._target = None
            self._set_mode(Mode.LANDED, None)

    def _land(self, name: str, duration: float | None, reason: str) -> CommandResult:
        odo = self.odometry()
        z = odo.z if odo is not None else self.default_height
        if duration is None:
            duration = max(1.0, z / self.land_speed)
        if duration <= 0:
            return self._refuse(name, "duration must be > 0 s")
        msgs: list[CrtpMessage] = []
        if self._mode == Mode.VELOCITY:
            msgs.append(NotifySetpointStop())
        msgs.append(HlLand(0.0, duration, use_current_yaw=True))
        self._velocity = None  # streaming stops whatever the link says: it cannot help now
        now = self._clock()
        full = f"{reason}: land in {duration:.1f} s"
        ok = self._emit(name, full, *msgs)
        self._set_mode(Mode.LANDING, now + duration + 0.5)
        if not ok:
            return CommandResult(name, False, f"{full}; {_LINK_DOWN}")
        return CommandResult(name, True, full, now + duration + 0.5)

    def _hold(self, name: str, reason: str) -> CommandResult:
        odo = self.odometry()
        msgs: list[CrtpMessage] = []
        if self._mode == Mode.VELOCITY:
            msgs.append(NotifySetpointStop())
        if odo is not None:
            target = (odo.x, odo.y, max(odo.z, 0.1), odo.yaw)
            msgs.append(HlGoTo(*target, self.hold_duration_s))
        else:
            # No estimate: the planner's own current point is the best we have.
            target = None
            msgs.append(HlGoTo(0.0, 0.0, 0.0, 0.0, self.hold_duration_s, relative=True))
        self._velocity = None
        full = f"{reason}: hold position"
        ok = self._emit(name, full, *msgs)
        self._target = target
        self._set_mode(Mode.HOLDING, None)
        now = self._clock()
        if not ok:
            return CommandResult(name, False, f"{full}; {_LINK_DOWN}")
        return CommandResult(name, True, full, now + self.hold_duration_s)

    def _emit(self, command: str, reason: str, *msgs: CrtpMessage) -> bool:
        ok = True
        for m in msgs:
            if self._estop.is_set() and not isinstance(m, EmergencyStop | StopSetpoint):
                return False
            ok = self._send_raw(m.to_packet(_LINK_BITS).encode()) and ok
        self.last_reason = reason
        self._notify(command, reason)
        if not ok:
            log.warning("steering: %s: the link did not take every packet", command)
        return ok

    def _send_raw(self, raw: bytes) -> bool:
        try:
            ok = bool(self._send(raw))
        except Exception:  # noqa: BLE001 - a broken link must not kill the safety thread
            log.exception("steering: send failed")
            ok = False
        self.sent_packets += 1
        if not ok:
            self.send_failures += 1
        return ok

    def _notify(self, command: str, reason: str) -> None:
        log.info("steering: %s: %s", command, reason)
        if self._on_command is not None:
            try:
                self._on_command(command, reason)
            except Exception:  # noqa: BLE001
                log.exception("steering: on_command callback failed")

    def _stream_once(self, now: float) -> None:
        v = self._velocity
        if v is None or self._estop.is_set():
            return
        vx, vy = v.vx, v.vy
        if v.body:
            odo = self.odometry()
            yaw = odo.yaw if odo else 0.0
            c, s = math.cos(yaw), math.sin(yaw)
            vx, vy = c * v.vx - s * v.vy, s * v.vx + c * v.vy
        sp = VelocityWorldSetpoint(vx, vy, v.vz, math.degrees(v.yaw_rate))
        self._send_raw(sp.to_packet(_LINK_BITS).encode())

    def _tick(self, now: float) -> None:
        with self._lock:
            self._update_mode(now)
            v = self._velocity
            if self._mode != Mode.VELOCITY or v is None:
                return
            if v.until is not None and now >= v.until:
                self._hold("velocity", "velocity command ran its time")
                return
            if v.until is None and now - v.last_heard > self.source_timeout_s:
                why = f"source {v.source!r} silent for over {self.source_timeout_s:.1f} s"
                if v.on_silence == "land":
                    self._land("land", None, f"operator lost ({why})")
                else:
                    self._hold("velocity", why)
                return
            if (why := self._fence_ahead(v)) is not None:
                self._hold("velocity", f"geofence: {why}")
                return
            self._stream_once(now)

    def _fence_ahead(self, v: _Velocity) -> str | None:
        if self.geofence is None or self._alignment is None:
            return None
        odo = self.odometry()
        if odo is None:
            return None
        vx, vy = v.vx, v.vy
        if v.body:
            c, s = math.cos(odo.yaw), math.sin(odo.yaw)
            vx, vy = c * v.vx - s * v.vy, s * v.vx + c * v.vy
        ax, ay = odo.x + vx * self.lookahead_s, odo.y + vy * self.lookahead_s
        az = odo.z + v.vz * self.lookahead_s
        fence = self.geofence
        mx, my = self._alignment.to_map(ax, ay)
        cx, cy = self._alignment.to_map(odo.x, odo.y)
        if not fence.segment_free((cx, cy), (mx, my)):
            return f"an obstacle or wall within {self.lookahead_s:.1f} s ahead"
        why = fence.check(mx, my, max(az, fence.z_min))
        if why is not None and fence.check(cx, cy) is not None:
            # Already inside the margin (drift, or a corrected alignment): moving on free
            # cells is allowed, or the drone could never be flown out again.
            return None
        return why

    def _run(self) -> None:
        period = 1.0 / self.stream_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            try:
                self._tick(self._clock())
            except Exception:  # noqa: BLE001 - keep streaming/timeouts alive
                log.exception("steering tick failed")
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (suspended): restart the schedule
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0:
                self._stop.wait(delay)


def _finite(**values: float | None) -> str | None:
    for name, value in values.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"{name} must be a number"
        if not math.isfinite(value):
            return f"{name} must be finite"
    return None


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
