"""The composed simulator: one drone (vehicle, odometry, ToF, camera, clocks, GAP9) in a map.

Deterministic: everything random comes from RNGs seeded by ``SimConfig.seed``, and time only
moves when the caller says so (:meth:`Simulation.advance_to` / :meth:`Simulation.step`).
Physics runs on a fixed 1 ms grid of true time; a command applies at the current
``Simulation.t``. A server thread typically does, in a loop::

    events = sim.advance_to(time.monotonic() - t_start)
    for ev in events: ...send...             # TimestampEvent, TofEvent, CameraEvent, ResultsEvent
    sim.apply(decoded_command)               # returns the firmware's result code
    sim.state_estimate(); sim.supervisor_info; sim.vbat; sim.stm32_tick_ms()

Construct with ``Simulation(map=None, config=None)`` (default: the lab map, ``SimConfig()``).

Schedules (all configurable): TIMESTAMP every 10 ms of STM32 time, TOF_MEASUREMENT at 15 Hz of
STM32 time, camera exposures at 5 Hz of GAP9 time with the detections (and the GAP9's RESULTS)
ready ``camera.latency_s`` later.
"""

from __future__ import annotations

import heapq
import itertools
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from onboard_model.map import SemanticMap

from . import commands as c
from .camera import Camera, CameraConfig
from .clocks import ClockConfig, Clocks
from .events import (
    CameraEvent,
    ResultsEvent,
    SimEvent,
    StateEstimate,
    TimestampEvent,
    TofEvent,
    TrueState,
)
from .gap9 import Gap9, Gap9Config
from .patterns import LAB_START, Pattern, TrajectoryPattern, make_pattern
from .tof import TofConfig, TofModel
from .vehicle import OdometryConfig, Vehicle, VehicleConfig

# order of simultaneous happenings: the GAP9 takes a ToF frame before a camera result
_ORDER_TIMESTAMP, _ORDER_TOF, _ORDER_EXPOSURE, _ORDER_CAMERA_READY = range(4)
FRAME_SIZE = 210


@dataclass(frozen=True)
class BatteryConfig:
    v_full: float = 4.15
    v_empty: float = 3.3
    flight_s: float = 420.0  # motors-on time from full to empty
    sag_v: float = 0.25  # voltage drop while the motors run


@dataclass(frozen=True)
class SimConfig:
    """Everything configurable about one simulated drone (all defaults are usable).

    ``start``: true start pose (x, y, yaw) in the map frame; default: the lab map's tour start,
    else the free cell farthest from any wall. ``pattern``: None (setpoint-driven, the
    default), ``"hover"``, ``"square"``, ``"tour"`` or a CSV trajectory path (scripted mode).
    ``frame_angle_unit``: unit of roll/pitch/yaw in the TOF_MEASUREMENT frame: ``"rad"`` (the
    default: what the MCL and its golden inputs read) or ``"deg"`` (what the published STM32
    app really copies: it reads the ``stateEstimate`` log variables, which are degrees).
    ``hil_timeout_s``: after a frame injected from the ground, the GAP9 ignores the STM32's
    own TIMESTAMP/TOF frames until no injection came for this long.
    """

    seed: int = 0
    map: SemanticMap | None = None
    start: tuple[float, float, float] | None = None
    pattern: str | None = None
    trajectory: Pattern | None = None  # a ready pattern object instead of a name
    physics_dt_s: float = 0.001
    timestamp_period_ms: int = 10
    tof_rate_hz: float = 15.0
    frame_angle_unit: str = "rad"
    hil_timeout_s: float = 0.5
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    tof: TofConfig = field(default_factory=TofConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    clocks: ClockConfig = field(default_factory=ClockConfig)
    gap9: Gap9Config = field(default_factory=Gap9Config)
    battery: BatteryConfig = field(default_factory=BatteryConfig)


class Simulation:
    """One simulated Crazyflie + GAP9 deck in a map, stepped by its caller."""

    def __init__(self, map: SemanticMap | None = None, config: SimConfig | None = None) -> None:
        self.config = cfg = config or SimConfig()
        if cfg.frame_angle_unit not in ("deg", "rad"):
            raise ValueError("frame_angle_unit must be 'deg' or 'rad'")
        if map is not None:
            self.map = map
        else:
            self.map = cfg.map if cfg.map is not None else SemanticMap.lab()
        seeds = np.random.SeedSequence(cfg.seed).spawn(5)
        self._rng_odometry, self._rng_tof, self._rng_camera, self._rng_clock, self._rng_v = (
            np.random.default_rng(s) for s in seeds
        )
        pattern = cfg.trajectory
        if pattern is None and cfg.pattern is not None:
            start_guess = cfg.start or default_start(self.map)
            pattern = make_pattern(cfg.pattern, self.map, start_guess)
        if cfg.start is not None:
            start = cfg.start
        elif pattern is not None:
            x, y, _, yaw = pattern.pose_at(0.0)
            start = (x, y, yaw)
        else:
            start = default_start(self.map)
        self.clocks = Clocks(cfg.clocks, self._rng_clock)
        self.vehicle = Vehicle(self.map, start, cfg.vehicle, cfg.odometry, self._rng_odometry)
        self.tof = TofModel(self.map, cfg.tof)
        self.camera = Camera(self.map, cfg.camera)
        self.gap9 = Gap9(self.map, cfg.gap9)
        self._dt_us = max(1, round(cfg.physics_dt_s * 1e6))
        self._t_us = 0
        self._flight_s = 0.0
        self._pending: list[tuple[float, int, SimEvent]] = []
        self._seq = itertools.count()
        self._frame_id = 0
        self._camera_ready: list[tuple[float, int, int, int, np.ndarray]] = []
        self._results_for_stm32: ResultsEvent | None = None
        self._last_injection_t: float | None = None
        self._reschedule_stm32()
        cam_period = 1.0 / cfg.camera.rate_hz if cfg.camera.rate_hz > 0 else math.inf
        self._cam_period_dev_s = cam_period
        g0 = self.clocks.gap9.seconds(0.0)
        self._next_cam_dev_s = (math.floor(g0 / cam_period) + 1) * cam_period
        if pattern is not None:
            self.vehicle.start_script(pattern, 0.0)

    # ------------------------------------------------------------------ time
    @property
    def t(self) -> float:
        """Current true time in seconds."""
        return self._t_us * 1e-6

    def step(self, dt: float) -> list[SimEvent]:
        """Advance by ``dt`` seconds; returns the events that left their device meanwhile."""
        return self.advance_to(self.t + dt)

    def advance_to(self, t: float) -> list[SimEvent]:
        """Advance to true time ``t`` (whole physics steps; never backwards) and return the
        events whose emission time is <= ``t``, sorted by emission time."""
        target_us = math.floor(t * 1e6 + 1e-3)
        while self._t_us + self._dt_us <= target_us:
            self._physics_step()
        out = []
        while self._pending and self._pending[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._pending)[2])
        return out

    def _emit(self, event: SimEvent) -> None:
        heapq.heappush(self._pending, (event.t, next(self._seq), event))

    def _reschedule_stm32(self) -> None:
        cfg = self.config
        now = self._t_us * 1e-6
        tick = self.clocks.stm32.tick_ms(now)
        period = cfg.timestamp_period_ms
        self._next_ts_tick = (tick // period + 1) * period
        self._tof_period_dev_s = 1.0 / cfg.tof_rate_hz if cfg.tof_rate_hz > 0 else math.inf
        s0 = self.clocks.stm32.seconds(now)
        self._next_tof_dev_s = (
            math.floor(s0 / self._tof_period_dev_s) + 1
        ) * self._tof_period_dev_s

    def _physics_step(self) -> None:
        t0 = self._t_us * 1e-6
        dt = self._dt_us * 1e-6
        self.vehicle.step(t0, dt)
        if self.vehicle.motors_on:
            self._flight_s += dt
        self._t_us += self._dt_us
        t1 = self._t_us * 1e-6
        due: list[tuple[float, int]] = []
        stm32, gap9 = self.clocks.stm32, self.clocks.gap9
        t_ts = stm32.true_time_of_tick(self._next_ts_tick)
        while t_ts <= t1 + 1e-12:
            due.append((t_ts, _ORDER_TIMESTAMP))
            self._next_ts_tick += self.config.timestamp_period_ms
            t_ts = stm32.true_time_of_tick(self._next_ts_tick)
        t_tof = stm32.true_time(self._next_tof_dev_s)
        while t_tof <= t1 + 1e-12:
            due.append((t_tof, _ORDER_TOF))
            self._next_tof_dev_s += self._tof_period_dev_s
            t_tof = stm32.true_time(self._next_tof_dev_s)
        t_cam = gap9.true_time(self._next_cam_dev_s)
        while t_cam <= t1 + 1e-12:
            due.append((t_cam, _ORDER_EXPOSURE))
            self._next_cam_dev_s += self._cam_period_dev_s
            t_cam = gap9.true_time(self._next_cam_dev_s)
        for item in self._camera_ready:
            if item[0] <= t1 + 1e-12:
                due.append((item[0], _ORDER_CAMERA_READY))
        if not due:
            return
        due.sort()
        for when, kind in due:
            if kind == _ORDER_TIMESTAMP:
                self._on_timestamp(when)
            elif kind == _ORDER_TOF:
                self._on_tof(when)
            elif kind == _ORDER_EXPOSURE:
                self._on_exposure(when)
            else:
                self._on_camera_ready(when)

    # ------------------------------------------------------------------ happenings
    def _hil_active(self, t: float) -> bool:
        return (
            self._last_injection_t is not None
            and t - self._last_injection_t <= self.config.hil_timeout_s
        )

    def _on_timestamp(self, t: float) -> None:
        tick = self.clocks.stm32.tick_ms(t)
        t_g = self.clocks.gap9.time_us(t)
        if not self._hil_active(t):
            self.gap9.on_timestamp(tick, t_g)
        self._emit(TimestampEvent(t + self.clocks.jitter_s("timestamp"), t, tick, t_g))

    def estimate_frame_floats(self) -> np.ndarray:
        """float32 (6,) x, y, z, roll, pitch, yaw as the STM32 copies them into a frame."""
        e = self.state_estimate()
        angles = (e.roll, e.pitch, e.yaw)
        if self.config.frame_angle_unit == "rad":
            angles = tuple(math.radians(a) for a in angles)
        return np.array([e.x, e.y, e.z, *angles], dtype=np.float32)

    def _on_tof(self, t: float) -> None:
        v = self.vehicle
        tick = self.clocks.stm32.tick_ms(t)
        ranges = self.tof.measure(v.x, v.y, v.z, v.yaw, self._rng_tof)
        ranges.setflags(write=False)
        est = self.estimate_frame_floats()
        est.setflags(write=False)
        if not self._hil_active(t):
            self.gap9.on_tof(tick, est, ranges)
        results, self._results_for_stm32 = self._results_for_stm32, None
        self._emit(
            TofEvent(
                t + self.clocks.jitter_s("tof"),
                t,
                tick,
                est,
                ranges,
                results,
                (v.x, v.y, v.z, v.yaw),
            )  # fmt: skip
        )

    def _on_exposure(self, t: float) -> None:
        v = self.vehicle
        cam = self.camera
        dets = cam.detect(v.x, v.y, v.z, v.yaw, self._rng_camera)
        dets.setflags(write=False)
        t_g = self.clocks.gap9.time_us(t)
        frame_id = self._frame_id
        self._frame_id += 1
        if cam.config.render:
            img = cam.render(v.x, v.y, v.z, v.yaw, dets)
            bpp, fmt, pixels = cam.encode(img)
            w, h = cam.config.width, cam.config.height
        else:
            bpp, fmt, pixels, w, h = 0, 0, b"", 0, 0
        sync_tick = self.gap9.sync_tick_ms if self.gap9.sync_tick_ms is not None else 0
        sync_us = self.gap9.sync_t_gap9_us if self.gap9.sync_t_gap9_us is not None else 0
        self._emit(
            CameraEvent(
                t + self.clocks.jitter_s("camera"),
                t,
                frame_id,
                t_g,
                sync_tick,
                sync_us,
                w,
                h,
                bpp,
                fmt,
                pixels,
                dets,
                (v.x, v.y, v.z, v.yaw),
            )  # fmt: skip
        )
        exposure_tick = self.gap9.exposure_tick_ms(t_g)
        self._camera_ready.append((t + cam.config.latency_s, frame_id, t_g, exposure_tick, dets))

    def _on_camera_ready(self, t: float) -> None:
        i = next(k for k, item in enumerate(self._camera_ready) if item[0] == t)
        _, frame_id, _, exposure_tick, dets = self._camera_ready.pop(i)
        boxes, pose = self.gap9.on_camera(exposure_tick, dets)
        boxes.setflags(write=False)
        pose.setflags(write=False)
        ev = ResultsEvent(
            t + self.clocks.jitter_s("results"), t, self.clocks.gap9.time_us(t), frame_id,
            boxes, pose, dets,
        )  # fmt: skip
        self._results_for_stm32 = ev
        self._emit(ev)

    # ------------------------------------------------------------------ inputs
    def apply(self, cmd: c.Command) -> int:
        """Apply a decoded command now (at ``self.t``); returns the firmware result code."""
        result = self.vehicle.apply(cmd, self.t)
        if isinstance(cmd, c.Reboot):
            self.clocks.stm32.restart(self.t, 0.0)
            self._reschedule_stm32()
            self._results_for_stm32 = None
        return result

    def start_pattern(self, name: str) -> None:
        """Switch to scripted flight now: ``hover``, ``square`` (both from where the drone
        is) or ``tour`` (from the lab tour's start), or a CSV trajectory path. The drone is
        put on the floor at the pattern's start pose first."""
        v = self.vehicle
        self._start_script(make_pattern(name, self.map, (v.x, v.y, v.yaw)))

    def start_trajectory(self, trajectory: str | Pattern) -> None:
        """Switch to scripted flight along a CSV trajectory file (t,x,y,z,yaw) or a pattern."""
        if isinstance(trajectory, str | bytes) or hasattr(trajectory, "__fspath__"):
            self._start_script(TrajectoryPattern.from_csv(trajectory))
        else:
            self._start_script(trajectory)

    def _start_script(self, pattern: Pattern) -> None:
        v = self.vehicle
        x, y, _, yaw = pattern.pose_at(0.0)
        if v.collides(x, y):
            raise ValueError(f"pattern starts in a non-free cell ({x:.2f}, {y:.2f})")
        v.x, v.y, v.yaw = x, y, yaw
        v.start_script(pattern, self.t)

    @property
    def scripted(self) -> bool:
        return self.vehicle.scripted

    @property
    def last_arm_result(self) -> tuple[bool, bool]:
        """(success, is_armed) of the last Arm command, for the supervisor reply."""
        return self.vehicle.last_arm_result

    @property
    def last_recover_result(self) -> tuple[bool, bool]:
        """(success, is_recovered) of the last Recover command."""
        return self.vehicle.last_recover_result

    def restart_gap9(self) -> None:
        """The deck reboots now: a fresh GAP9 (MCL initialised from its seed, no TIMESTAMP
        sync yet); camera results in flight and a RESULTS frame waiting for the next SPI
        exchange are lost with it. Exposures keep their schedule (the GAP9 clock runs on).

        A ground-side model created at the same moment then starts from the same state,
        which is what exact HIL against a live drone needs."""
        self.gap9 = Gap9(self.map, self.config.gap9)
        self._camera_ready.clear()
        self._results_for_stm32 = None

    def inject_frame(self, frame: bytes) -> bool:
        """HIL: a raw 210-byte GAP9 frame sent up by the ground reaches the GAP9 now.

        TIMESTAMP and TOF_MEASUREMENT frames are fed to the GAP9 (DESIGN 2.1 layout); anything
        else (wrong size or markers, other commands) is ignored and False returned. Checksums
        are not checked here: the GAP9 firmware's own check is the model's business.
        """
        if len(frame) != FRAME_SIZE or frame[0] != 0x53 or frame[FRAME_SIZE - 1] != 0x45:
            return False
        (tick,) = struct.unpack_from("<I", frame, 2)
        if frame[1] == 0:
            self.inject_timestamp(tick)
            return True
        if frame[1] == 1:
            est = np.frombuffer(frame, dtype="<f4", count=6, offset=6).astype(np.float32)
            ranges = np.frombuffer(frame, dtype="<u2", count=88, offset=30).astype(np.uint16)
            self.inject_tof(tick, est, ranges)
            return True
        return False

    def inject_timestamp(self, tick_ms: int) -> None:
        """HIL: a TIMESTAMP frame from the ground reaches the GAP9 now."""
        self._last_injection_t = self.t
        self.gap9.on_timestamp(int(tick_ms), self.clocks.gap9.time_us(self.t))

    def inject_tof(self, tick_ms: int, estimate6, ranges_mm) -> None:
        """HIL: a TOF_MEASUREMENT frame from the ground reaches the GAP9 now (instead of the
        STM32's own frames, until ``hil_timeout_s`` without injection)."""
        self._last_injection_t = self.t
        est = np.asarray(estimate6, dtype=np.float32).reshape(6)
        rng = np.asarray(ranges_mm, dtype=np.uint16).reshape(88)
        self.gap9.on_tof(int(tick_ms), est, rng)

    def step_clock(self, device: str, delta_s: float) -> None:
        """Fault: step the ``"stm32"`` or ``"gap9"`` clock by ``delta_s`` from now on."""
        clock = {"stm32": self.clocks.stm32, "gap9": self.clocks.gap9}[device]
        clock.step(self.t, delta_s)
        if device == "stm32":
            self._reschedule_stm32()
        else:
            g = clock.seconds(self.t)
            p = self._cam_period_dev_s
            self._next_cam_dev_s = (math.floor(g / p) + 1) * p

    # ------------------------------------------------------------------ outputs
    def state_estimate(self) -> StateEstimate:
        v = self.vehicle
        o = v.odometry
        roll, pitch = v.attitude_deg()
        return StateEstimate(
            o.x, o.y, o.z, roll, pitch, math.degrees(o.yaw_wrapped), o.vx, o.vy, o.vz
        )

    def true_state(self) -> TrueState:
        v = self.vehicle
        roll, pitch = v.attitude_deg()
        return TrueState(v.x, v.y, v.z, v.yaw, v.vx, v.vy, v.vz, roll, pitch)

    @property
    def supervisor_info(self) -> int:
        return self.vehicle.supervisor_info()

    @property
    def vbat(self) -> float:
        b = self.config.battery
        frac = min(1.0, self._flight_s / b.flight_s) if b.flight_s > 0 else 0.0
        v = b.v_full - (b.v_full - b.v_empty) * frac
        if self.vehicle.motors_on:
            v -= b.sag_v
        return v

    def stm32_tick_ms(self, t: float | None = None) -> int:
        return self.clocks.stm32.tick_ms(self.t if t is None else t)

    def gap9_time_us(self, t: float | None = None) -> int:
        return self.clocks.gap9.time_us(self.t if t is None else t)


def default_start(semantic_map: SemanticMap) -> tuple[float, float, float]:
    """The lab map's tour start, else the free cell with the largest EDT value."""
    if semantic_map.name == "lab":
        return LAB_START
    edt = np.where((semantic_map.grid & 1) != 0, semantic_map.edt.astype(np.int32), -1)
    v, u = np.unravel_index(int(np.argmax(edt)), edt.shape)
    x, y = semantic_map.cell_to_world(u, v)
    return float(x), float(y), 0.0
