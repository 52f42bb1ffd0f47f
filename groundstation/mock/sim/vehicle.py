"""Kinematics of the simulated Crazyflie and the firmware logic that decides what it flies.

Not a rigid-body simulation: the vehicle is a point with yaw whose velocity follows a
commanded velocity with a first-order lag. What matters for the ground station is that the
*decisions* follow the firmware (docs/crazyflie-protocol-facts.md §4):

* Commander arbitration: a setpoint is accepted if its priority is >= the current one
  (HIGHLEVEL 1, CRTP 2). Every CRTP setpoint therefore stops the high-level (HL) planner and
  locks it out until ``NotifySetpointsStop`` relaxes the priority to LOWEST.
* HL planner: takeoff / land / go_to are smooth 7th-order polynomials over their duration;
  after a takeoff or go_to it keeps holding the final point (no watchdog trip); when idle
  (boot, stop, after a landing) it emits null setpoints, i.e. motors off.
* Supervisor: auto-arm (CF2.1), arm/disarm, emergency stop (latches until reboot), the
  emergency-stop watchdog (1000 ms once started), the setpoint watchdog while flying
  (no setpoint for 500 ms: level out, keep the z setpoint; 2000 ms: locked, motors off,
  reboot required), crash into a wall as a state (``is_crashed``), recoverable on the floor.
* On the floor with motors off until something steers it; motors off in the air means a
  fall to the floor.

The controller closes its loops on the *state estimate* (odometry frame), as the firmware
does, so a position setpoint is reached in the odometry frame while the true pose drifts.
The odometry model lives in :class:`Odometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np

from onboard_model.map import SemanticMap

from . import commands as c

GRAVITY = 9.81
PRIORITY_DISABLE = 0
PRIORITY_LOWEST = 1
PRIORITY_HIGHLEVEL = 1
PRIORITY_CRTP = 2
WDT_LEVEL_OUT_S = 0.5
WDT_SHUTDOWN_S = 2.0
Z_NOISE_TAU_S = 0.2
ESTOP_WATCHDOG_S = 1.0


class SupervisorBit(IntEnum):
    """Bit numbers of the firmware's ``supervisor.info`` (u16)."""

    CAN_BE_ARMED = 0
    IS_ARMED = 1
    AUTO_ARM = 2
    CAN_FLY = 3
    IS_FLYING = 4
    IS_TUMBLED = 5
    IS_LOCKED = 6
    IS_CRASHED = 7
    HL_ACTIVE = 8
    HL_TRAJ_FINISHED = 9
    HL_DISABLED = 10
    DECK_FAULT = 11


@dataclass(frozen=True)
class VehicleConfig:
    """Dynamics and safety knobs (defaults resemble a Crazyflie 2.1 with a flow deck)."""

    velocity_tau_s: float = 0.12  # first-order lag of the velocity response
    drag_tau_s: float = 1.0  # horizontal speed decay when levelled out / falling
    max_accel: float = 6.0  # m/s^2, horizontal
    max_speed: float = 2.0  # m/s, horizontal command limit
    max_vz: float = 1.0  # m/s
    position_gain: float = 2.0  # 1/s, P gain of the position loops (xy and z)
    yaw_gain: float = 3.0  # 1/s, P gain of the absolute-yaw loop
    max_yawrate_deg: float = 200.0
    radius_m: float = 0.05  # collision radius against non-free map cells
    ceiling_m: float = 2.6


@dataclass(frozen=True)
class OdometryConfig:
    """How the STM32's state estimate drifts from the truth.

    Horizontal body-frame increments are scaled by (1 + forward_scale_error) and
    (1 + lateral_scale_error), yaw increments by (1 + yaw_scale_error), plus a yaw bias while
    flying and random-walk noise. z is measured (flow-deck ranger): truth plus white noise.
    """

    forward_scale_error: float = 0.02
    lateral_scale_error: float = -0.015
    yaw_scale_error: float = 0.01
    yaw_bias_rad_s: float = 0.001
    xy_noise_m_per_sqrt_s: float = 0.002
    yaw_noise_rad_per_sqrt_s: float = 0.001
    z_noise_m: float = 0.002

    @staticmethod
    def perfect() -> OdometryConfig:
        return OdometryConfig(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Odometry:
    """The STM32 state estimate: integrates true body-frame motion with errors.

    The odometry frame starts at (0, 0, 0) with yaw 0 at boot, wherever the drone really is.
    """

    def __init__(self, config: OdometryConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self.x = 0.0
        self.y = 0.0
        self.z = 0.0
        self.yaw = 0.0  # rad, unwrapped internally; reported wrapped
        self.vx = 0.0
        self.vy = 0.0
        self.vz = 0.0
        self._z_err = 0.0
        self._z_prev_true = 0.0

    def reset(self, z: float = 0.0) -> None:
        self.x = self.y = self.yaw = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.z = z
        self._z_err = 0.0
        self._z_prev_true = z

    def integrate(
        self,
        dt: float,
        d_forward: float,
        d_lateral: float,
        d_yaw: float,
        true_z: float,
        flying: bool,
    ) -> None:
        cfg = self.config
        df = d_forward * (1.0 + cfg.forward_scale_error)
        ds = d_lateral * (1.0 + cfg.lateral_scale_error)
        dyaw = d_yaw * (1.0 + cfg.yaw_scale_error)
        # the flow deck measures velocity: the estimate's velocity has the scale errors but
        # not the position random walk (which would be huge noise per 1 ms step)
        c0, s0 = math.cos(self.yaw), math.sin(self.yaw)
        vx_clean, vy_clean = c0 * df - s0 * ds, s0 * df + c0 * ds
        if flying:
            dyaw += cfg.yaw_bias_rad_s * dt
            s = math.sqrt(dt)
            df += cfg.xy_noise_m_per_sqrt_s * s * float(self._rng.standard_normal())
            ds += cfg.xy_noise_m_per_sqrt_s * s * float(self._rng.standard_normal())
            dyaw += cfg.yaw_noise_rad_per_sqrt_s * s * float(self._rng.standard_normal())
        # integrate at the mid-point heading, like a flow-deck estimator would
        mid = self.yaw + 0.5 * dyaw
        cm, sm = math.cos(mid), math.sin(mid)
        dx = cm * df - sm * ds
        dy = sm * df + cm * ds
        self.x += dx
        self.y += dy
        self.yaw += dyaw
        # the height error is slowly varying (a filtered ranger), not white per step
        if flying and cfg.z_noise_m > 0 and dt > 0:
            a = math.exp(-dt / Z_NOISE_TAU_S)
            self._z_err = a * self._z_err + cfg.z_noise_m * math.sqrt(1.0 - a * a) * float(
                self._rng.standard_normal()
            )
        elif not flying:
            self._z_err = 0.0
        z_new = max(0.0, true_z + self._z_err)
        if dt > 0:
            self.vx = vx_clean / dt
            self.vy = vy_clean / dt
            self.vz = (true_z - self._z_prev_true) / dt if flying else 0.0
        self._z_prev_true = true_z
        self.z = z_new

    # The controller works in this frame; these map a wanted odometry-frame motion to the
    # true motion that produces it (the inverse of integrate's scale errors).
    def true_velocity_for(
        self, vx_est: float, vy_est: float, true_yaw: float
    ) -> tuple[float, float]:
        cfg = self.config
        ce, se = math.cos(self.yaw), math.sin(self.yaw)
        f = ce * vx_est + se * vy_est
        s = -se * vx_est + ce * vy_est
        f /= 1.0 + cfg.forward_scale_error
        s /= 1.0 + cfg.lateral_scale_error
        ct, st = math.cos(true_yaw), math.sin(true_yaw)
        return ct * f - st * s, st * f + ct * s

    def true_yawrate_for(self, yawrate_est: float, flying: bool) -> float:
        cfg = self.config
        bias = cfg.yaw_bias_rad_s if flying else 0.0
        return (yawrate_est - bias) / (1.0 + cfg.yaw_scale_error)

    @property
    def yaw_wrapped(self) -> float:
        return wrap_pi(self.yaw)


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def _smooth7(tau: float) -> tuple[float, float, float]:
    """7th-order rest-to-rest step s(tau) and its first two derivatives (per unit tau)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    t4 = t3 * tau
    s = t4 * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t3)
    ds = t3 * (140.0 - 420.0 * tau + 420.0 * t2 - 140.0 * t3)
    dds = t2 * (420.0 - 1680.0 * tau + 2100.0 * t2 - 840.0 * t3)
    return s, ds, dds


@dataclass
class _Segment:
    t0: float
    duration: float
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    yaw0: float
    yaw1: float
    landing: bool

    def evaluate(self, t: float):
        d = max(self.duration, 1e-3)
        s, ds, dds = _smooth7((t - self.t0) / d)
        pos = tuple(a + (b - a) * s for a, b in zip(self.p0, self.p1, strict=True))
        vel = tuple((b - a) * ds / d for a, b in zip(self.p0, self.p1, strict=True))
        acc = tuple((b - a) * dds / (d * d) for a, b in zip(self.p0, self.p1, strict=True))
        yaw = self.yaw0 + (self.yaw1 - self.yaw0) * s
        yawrate = (self.yaw1 - self.yaw0) * ds / d
        return pos, vel, acc, yaw, yawrate

    def finished(self, t: float) -> bool:
        return t >= self.t0 + self.duration


@dataclass
class _Active:
    """The commander's current setpoint: what it is, when it came and at which priority."""

    setpoint: object  # a commands.* setpoint, or an _HlSetpoint, or None for a null setpoint
    stamp: float
    priority: int


@dataclass(frozen=True)
class _HlSetpoint:
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yawrate: float


class Vehicle:
    """The drone: true state, odometry, commander, HL planner and supervisor.

    ``step(t, dt)`` advances true time ``t`` → ``t + dt``. ``apply(cmd, t)`` applies a
    decoded command at true time ``t`` and returns the firmware's result code.
    Scripted flight: :meth:`start_script` makes the true pose follow a pattern; setpoints
    are then ignored except stop and emergency stop.
    """

    def __init__(
        self,
        semantic_map: SemanticMap,
        start: tuple[float, float, float],
        config: VehicleConfig | None = None,
        odometry: OdometryConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.map = semantic_map
        self.config = config or VehicleConfig()
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self.odometry = Odometry(odometry or OdometryConfig(), self._rng)
        r_cells = max(0, int(math.ceil(self.config.radius_m / semantic_map.resolution)))
        occupied = ((semantic_map.grid & 1) == 0).astype(np.uint8)
        if r_cells > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_cells + 1,) * 2)
            occupied = cv2.dilate(occupied, kernel)
        self._blocked = occupied.astype(bool)
        self.x, self.y, self.yaw = float(start[0]), float(start[1]), float(start[2])
        if self.collides(self.x, self.y):
            raise ValueError(f"start pose {start} is not in free space")
        self.z = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.yawrate = 0.0
        self.ax = self.ay = 0.0
        self.motors_on = False
        self.levelled_out = False
        self.is_armed = True  # CF2.1: auto-arm once pre-flight checks passed
        self.auto_arm = True
        self.is_locked = False
        self.is_crashed = False
        self.emergency = False
        self.estop_watchdog_last: float | None = None
        self.lock_reason = ""
        self.last_arm_result: tuple[bool, bool] = (True, True)
        self.last_recover_result: tuple[bool, bool] = (False, False)
        self.reboots = 0
        self._priority = PRIORITY_DISABLE
        self._active = _Active(None, 0.0, PRIORITY_DISABLE)
        self._segment: _Segment | None = None
        self._hl_hold: _HlSetpoint | None = None
        self._script = None
        self._script_t0 = 0.0
        self._script_stopped = False

    # ------------------------------------------------------------------ queries
    def collides(self, x: float, y: float) -> bool:
        """True if a drone centred at (x, y) touches a non-free cell (or leaves the map)."""
        m = self.map
        u = math.floor((x - m.origin_x) / m.resolution + 0.5)
        v = m.max_y - math.floor((y - m.origin_y) / m.resolution + 0.5)
        if u < 0 or v < 0 or u >= m.max_x or v >= m.max_y:
            return True
        return bool(self._blocked[v, u])

    @property
    def script(self):
        """The pattern being flown in scripted mode (None in setpoint mode)."""
        return self._script if self.scripted else None

    @property
    def scripted(self) -> bool:
        return self._script is not None and not self._script_stopped

    @property
    def hl_active(self) -> bool:
        return self._segment is not None or self._hl_hold is not None

    @property
    def can_fly(self) -> bool:
        return self.is_armed and not self.is_locked and not self.is_crashed

    @property
    def on_floor(self) -> bool:
        return self.z <= 1e-6

    def supervisor_info(self) -> int:
        """The firmware's ``supervisor.info`` bitfield (facts §4.6)."""
        bits = {
            SupervisorBit.CAN_BE_ARMED: not self.is_locked,
            SupervisorBit.IS_ARMED: self.is_armed,
            SupervisorBit.AUTO_ARM: self.auto_arm,
            SupervisorBit.CAN_FLY: self.can_fly,
            SupervisorBit.IS_FLYING: self.motors_on and not self.on_floor,
            SupervisorBit.IS_TUMBLED: False,
            SupervisorBit.IS_LOCKED: self.is_locked,
            SupervisorBit.IS_CRASHED: self.is_crashed,
            SupervisorBit.HL_ACTIVE: self.hl_active,
            SupervisorBit.HL_TRAJ_FINISHED: self._segment is None and self._hl_hold is not None,
            SupervisorBit.HL_DISABLED: self._priority > PRIORITY_HIGHLEVEL,
            SupervisorBit.DECK_FAULT: False,
        }
        return sum(1 << int(b) for b, on in bits.items() if on)

    def attitude_deg(self) -> tuple[float, float]:
        """(roll, pitch) the drone needs for its current acceleration; pitch positive nose up
        (legacy sign of the firmware's log), roll positive right side down."""
        if not self.motors_on or self.levelled_out or self.on_floor:
            return 0.0, 0.0
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        a_f = cy * self.ax + sy * self.ay
        a_l = -sy * self.ax + cy * self.ay
        pitch = -math.degrees(math.atan2(a_f, GRAVITY))
        roll = -math.degrees(math.atan2(a_l, GRAVITY))
        return roll, pitch

    def setpoint_age(self, t: float) -> float:
        return t - self._active.stamp

    # ------------------------------------------------------------------ commands
    def apply(self, cmd: c.Command, t: float) -> int:
        """Apply a decoded command at true time ``t``; returns the firmware result code."""
        if isinstance(cmd, c.Reboot):
            self.reboot(t)
            return 0
        if isinstance(cmd, c.EmergencyStop):
            self._lock("emergency stop", emergency=True)
            return 0
        if isinstance(cmd, c.EmergencyStopWatchdog):
            self.estop_watchdog_last = t
            return 0
        if isinstance(cmd, c.Arm):
            return self._arm(cmd.do_arm)
        if isinstance(cmd, c.Recover):
            return self._recover()
        if self.scripted:
            if isinstance(cmd, c.StopSetpoint) or (
                isinstance(cmd, c.RpytSetpoint) and cmd.thrust < 1000
            ):
                self._script_stopped = True
                self._submit(None, PRIORITY_CRTP, t)
                return 0
            return c.EBUSY if isinstance(cmd, c.HlTakeoff | c.HlLand | c.HlGoTo) else 0
        if isinstance(cmd, c.NotifySetpointsStop):
            self._priority = PRIORITY_LOWEST
            return 0
        if isinstance(cmd, c.HlTakeoff | c.HlLand | c.HlGoTo | c.HlStop):
            return self._high_level(cmd, t)
        if isinstance(cmd, c.RpytSetpoint):
            self._submit(None if cmd.thrust < 1000 else cmd, PRIORITY_CRTP, t)
            return 0
        if isinstance(cmd, c.StopSetpoint):
            self._submit(None, PRIORITY_CRTP, t)
            return 0
        if isinstance(
            cmd,
            c.VelocityWorldSetpoint | c.HoverSetpoint | c.PositionSetpoint | c.ZDistanceSetpoint,
        ):
            self._submit(cmd, PRIORITY_CRTP, t)
            return 0
        return c.ENOEXEC

    def _submit(self, setpoint, priority: int, t: float) -> bool:
        if priority < self._priority:
            return False
        self._priority = priority
        self._active = _Active(setpoint, t, priority)
        if priority > PRIORITY_HIGHLEVEL:
            # every CRTP setpoint stops the HL planner
            self._segment = None
            self._hl_hold = None
        return True

    def _high_level(self, cmd, t: float) -> int:
        if isinstance(cmd, c.HlStop):
            self._segment = None
            self._hl_hold = None
            return 0
        if not self.can_fly:
            return c.EBUSY
        cur_pos, cur_yaw = self._hl_reference(t)
        if isinstance(cmd, c.HlTakeoff | c.HlLand):
            yaw1 = cur_yaw if cmd.use_current_yaw else _unwrap_near(cmd.yaw_rad, cur_yaw)
            goal = (cur_pos[0], cur_pos[1], float(cmd.height))
            landing = isinstance(cmd, c.HlLand)
        else:
            if cmd.relative:
                goal = (cur_pos[0] + cmd.x, cur_pos[1] + cmd.y, cur_pos[2] + cmd.z)
                yaw1 = cur_yaw + cmd.yaw_rad
            else:
                goal = (float(cmd.x), float(cmd.y), float(cmd.z))
                yaw1 = _unwrap_near(cmd.yaw_rad, cur_yaw)
            landing = False
        self._segment = _Segment(
            t0=t,
            duration=max(float(cmd.duration_s), 0.0),
            p0=cur_pos,
            p1=goal,
            yaw0=cur_yaw,
            yaw1=yaw1,
            landing=landing,
        )
        self._hl_hold = None
        return 0

    def _hl_reference(self, t: float) -> tuple[tuple[float, float, float], float]:
        """Where the planner is now: its current setpoint if it flies, else the estimate."""
        if self._segment is not None:
            pos, _, _, yaw, _ = self._segment.evaluate(t)
            return pos, yaw
        if self._hl_hold is not None:
            return self._hl_hold.pos, self._hl_hold.yaw
        o = self.odometry
        return (o.x, o.y, o.z), o.yaw

    def _arm(self, do_arm: bool) -> int:
        if self.is_locked:
            self.last_arm_result = (False, self.is_armed)
            return 0
        self.is_armed = bool(do_arm)
        if not self.is_armed:
            self.motors_on = False
        self.last_arm_result = (True, self.is_armed)
        return 0

    def _recover(self) -> int:
        ok = self.is_crashed and self.on_floor and not self.is_locked
        if ok:
            self.is_crashed = False
        self.last_recover_result = (ok, not self.is_crashed)
        return 0

    def _lock(self, reason: str, emergency: bool = False) -> None:
        self.is_locked = True
        self.emergency = self.emergency or emergency
        self.lock_reason = reason
        self.motors_on = False
        self._segment = None
        self._hl_hold = None

    def reboot(self, t: float) -> None:
        """Firmware reset: latches clear, the drone is on the floor below where it was."""
        self.reboots += 1
        self.z = 0.0
        self.vx = self.vy = self.vz = self.yawrate = 0.0
        self.ax = self.ay = 0.0
        self.motors_on = False
        self.levelled_out = False
        self.is_locked = False
        self.is_crashed = False
        self.emergency = False
        self.lock_reason = ""
        self.estop_watchdog_last = None
        self.is_armed = self.auto_arm
        self._priority = PRIORITY_DISABLE
        self._active = _Active(None, t, PRIORITY_DISABLE)
        self._segment = None
        self._hl_hold = None
        self._script = None
        self.odometry.reset()

    def start_script(self, pattern, t: float) -> None:
        """Fly ``pattern`` (an object with ``pose_at(t) -> (x, y, z, yaw)``) from time t."""
        self._script = pattern
        self._script_t0 = t
        self._script_stopped = False

    # ------------------------------------------------------------------ dynamics
    def step(self, t: float, dt: float) -> None:
        """Advance from true time ``t`` by ``dt`` seconds."""
        t_end = t + dt
        self._supervise(t_end)
        if self.scripted and not self.is_locked:
            self._step_script(t_end, dt)
            return
        self._run_high_level(t_end)
        target = self._control(t_end)
        self._integrate(dt, target)

    def _supervise(self, t: float) -> None:
        if self.is_locked:
            return
        if self.estop_watchdog_last is not None and t - self.estop_watchdog_last > ESTOP_WATCHDOG_S:
            self._lock("emergency stop watchdog", emergency=True)
            return
        flying = self.motors_on and not self.on_floor
        if not flying or self.scripted:
            self.levelled_out = False
            return
        age = t - self._active.stamp
        if age > WDT_SHUTDOWN_S:
            self._lock("setpoint watchdog: no setpoint for 2 s")
        else:
            self.levelled_out = age > WDT_LEVEL_OUT_S

    def _run_high_level(self, t: float) -> None:
        if self._priority > PRIORITY_HIGHLEVEL:
            return
        if self._segment is not None:
            pos, vel, acc, yaw, yawrate = self._segment.evaluate(t)
            sp = _HlSetpoint(pos, vel, acc, yaw, yawrate)
            if self._segment.finished(t):
                landing = self._segment.landing
                self._segment = None
                if landing:
                    self._hl_hold = None
                    self._submit(None, PRIORITY_HIGHLEVEL, t)
                    return
                self._hl_hold = _HlSetpoint(pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw, 0.0)
                sp = self._hl_hold
            self._submit(sp, PRIORITY_HIGHLEVEL, t)
        elif self._hl_hold is not None:
            self._submit(self._hl_hold, PRIORITY_HIGHLEVEL, t)
        else:
            self._submit(None, PRIORITY_HIGHLEVEL, t)

    def _control(self, t: float):
        """Return (vx, vy, vz, yawrate) wanted in the odometry frame, or None = motors off."""
        if self.is_locked or not self.is_armed or self.is_crashed:
            return None
        sp = self._active.setpoint
        if sp is None:
            return None
        cfg = self.config
        o = self.odometry
        kp = cfg.position_gain
        tau = cfg.velocity_tau_s
        if isinstance(sp, _HlSetpoint):
            vx = sp.vel[0] + tau * sp.acc[0] + kp * (sp.pos[0] - o.x)
            vy = sp.vel[1] + tau * sp.acc[1] + kp * (sp.pos[1] - o.y)
            vz = sp.vel[2] + tau * sp.acc[2] + kp * (sp.pos[2] - o.z)
            yawrate = sp.yawrate + cfg.yaw_gain * (sp.yaw - o.yaw)
            xy_mode = "vel"
        elif isinstance(sp, c.VelocityWorldSetpoint):
            vx, vy, vz = sp.vx, sp.vy, sp.vz
            yawrate = math.radians(sp.yawrate_deg)
            xy_mode = "vel"
        elif isinstance(sp, c.HoverSetpoint):
            cy, sy = math.cos(o.yaw), math.sin(o.yaw)
            vx = cy * sp.vx - sy * sp.vy
            vy = sy * sp.vx + cy * sp.vy
            vz = kp * (sp.z - o.z)
            yawrate = math.radians(sp.yawrate_deg)
            xy_mode = "vel"
        elif isinstance(sp, c.PositionSetpoint):
            vx = kp * (sp.x - o.x)
            vy = kp * (sp.y - o.y)
            vz = kp * (sp.z - o.z)
            yaw_sp = _unwrap_near(math.radians(sp.yaw_deg), o.yaw)
            yawrate = cfg.yaw_gain * (yaw_sp - o.yaw)
            xy_mode = "vel"
        elif isinstance(sp, c.ZDistanceSetpoint):
            # absolute attitude: tilt gives a body-frame acceleration (pitch + = forward)
            vx = vy = 0.0
            vz = kp * (sp.z - o.z)
            yawrate = math.radians(sp.yawrate_deg)
            xy_mode = (
                "accel",
                GRAVITY * math.tan(math.radians(sp.pitch_deg)),
                -GRAVITY * math.tan(math.radians(sp.roll_deg)),
            )
        else:  # RpytSetpoint with thrust: not modelled, hold the height level
            vx = vy = vz = 0.0
            yawrate = 0.0
            xy_mode = "level"
        if self.levelled_out:
            # watchdog level-out: x/y disabled, attitude level, yaw rate 0, z setpoint kept
            xy_mode = "level"
            yawrate = 0.0
        speed = math.hypot(vx, vy)
        if speed > cfg.max_speed:
            vx *= cfg.max_speed / speed
            vy *= cfg.max_speed / speed
        vz = max(-cfg.max_vz, min(cfg.max_vz, vz))
        lim = math.radians(cfg.max_yawrate_deg)
        yawrate = max(-lim, min(lim, yawrate))
        return vx, vy, vz, yawrate, xy_mode

    def _integrate(self, dt: float, target) -> None:
        cfg = self.config
        o = self.odometry
        x0, y0, yaw0 = self.x, self.y, self.yaw
        if target is None:
            self.motors_on = False
        else:
            self.motors_on = True
        airborne = self.z > 1e-6
        if self.motors_on:
            vx_e, vy_e, vz_e, yawrate_e, xy_mode = target
            a = 1.0 - math.exp(-dt / cfg.velocity_tau_s)
            vz_t = vz_e  # the ranger measures true height, so z needs no frame change
            self.vz += (vz_t - self.vz) * a
            if isinstance(xy_mode, tuple):
                af, al = xy_mode[1], xy_mode[2]
                cy, sy = math.cos(self.yaw), math.sin(self.yaw)
                ax = cy * af - sy * al - self.vx / cfg.drag_tau_s
                ay = sy * af + cy * al - self.vy / cfg.drag_tau_s
            elif xy_mode == "level":
                ax = -self.vx / cfg.drag_tau_s
                ay = -self.vy / cfg.drag_tau_s
            else:
                tvx, tvy = o.true_velocity_for(vx_e, vy_e, self.yaw)
                ax = (tvx - self.vx) * a / dt
                ay = (tvy - self.vy) * a / dt
            amag = math.hypot(ax, ay)
            if amag > cfg.max_accel:
                ax *= cfg.max_accel / amag
                ay *= cfg.max_accel / amag
            if not airborne and self.vz <= 0.0:
                # on the floor: spinning motors do not slide the drone around
                self.vx = self.vy = self.vz = 0.0
                ax = ay = 0.0
                self.yawrate = 0.0
            else:
                self.vx += ax * dt
                self.vy += ay * dt
                self.yawrate = o.true_yawrate_for(yawrate_e, True)
            self.ax, self.ay = ax, ay
        else:
            self.ax = self.ay = 0.0
            self.yawrate = 0.0
            if airborne:
                self.vz -= GRAVITY * dt
                decay = math.exp(-dt / cfg.drag_tau_s)
                self.vx *= decay
                self.vy *= decay
            else:
                self.vx = self.vy = self.vz = 0.0
        nx = self.x + self.vx * dt
        ny = self.y + self.vy * dt
        nz = self.z + self.vz * dt
        if nz <= 0.0:
            nz = 0.0
            self.vz = 0.0
            if not self.motors_on:
                self.vx = self.vy = 0.0
        if nz > cfg.ceiling_m:
            nz = cfg.ceiling_m
            self.vz = min(self.vz, 0.0)
        self.yaw += self.yawrate * dt
        if (nx, ny) != (x0, y0) and self.collides(nx, ny):
            # a wall: stop dead, motors off, the drone drops; recover on the floor
            nx, ny = x0, y0
            self.vx = self.vy = 0.0
            self.is_crashed = True
            self.motors_on = False
            self._segment = None
            self._hl_hold = None
        self.x, self.y, self.z = nx, ny, nz
        self._feed_odometry(dt, x0, y0, yaw0)

    def _feed_odometry(self, dt: float, x0: float, y0: float, yaw0: float) -> None:
        dx, dy = self.x - x0, self.y - y0
        cy, sy = math.cos(yaw0), math.sin(yaw0)
        d_forward = cy * dx + sy * dy
        d_lateral = -sy * dx + cy * dy
        flying = self.motors_on and self.z > 1e-6
        self.odometry.integrate(dt, d_forward, d_lateral, self.yaw - yaw0, self.z, flying)

    def _step_script(self, t: float, dt: float) -> None:
        x0, y0, yaw0, z0 = self.x, self.y, self.yaw, self.z
        x, y, z, yaw = self._script.pose_at(t - self._script_t0)
        self.motors_on = True
        self.levelled_out = False
        yaw = _unwrap_near(yaw, yaw0)
        if dt > 0:
            nvx, nvy = (x - x0) / dt, (y - y0) / dt
            self.ax, self.ay = (nvx - self.vx) / dt, (nvy - self.vy) / dt
            self.vx, self.vy, self.vz = nvx, nvy, (z - z0) / dt
            self.yawrate = (yaw - yaw0) / dt
        if self.collides(x, y):
            self.is_crashed = True
            self.motors_on = False
            self._script_stopped = True
            self.vx = self.vy = 0.0
            self._feed_odometry(dt, x0, y0, yaw0)
            return
        self.x, self.y, self.z, self.yaw = x, y, z, yaw
        self._feed_odometry(dt, x0, y0, yaw0)


def _unwrap_near(angle: float, reference: float) -> float:
    """The angle equal to ``angle`` modulo 2 pi that is closest to ``reference``."""
    return reference + wrap_pi(angle - reference)
