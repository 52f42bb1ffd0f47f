"""Commands the simulated Crazyflie accepts, already decoded, in physical units.

The servers decode CRTP packets (commander, generic setpoints, meta, high-level commander,
supervisor) into these dataclasses and pass them to :meth:`Simulation.apply`, which returns
the firmware's result code (0 ok, :data:`EBUSY` when the supervisor refuses, ...). Units are
the *meaning* of the packet, not its bytes: the legacy setpoint types 1, 2 and 5 carry a
negated yaw rate on the wire, so the decoder negates it before building the dataclass.

Angles: generic setpoints use degrees (position yaw absolute, yaw rates deg/s, positive
counter-clockwise seen from above); the high-level commander uses radians, as on the wire.
"""

from __future__ import annotations

from dataclasses import dataclass

EBUSY = 16
ENOEXEC = 8


@dataclass(frozen=True)
class StopSetpoint:
    """Generic type 0: all modes disabled, thrust 0, motors stop (the drone drops)."""


@dataclass(frozen=True)
class RpytSetpoint:
    """Legacy commander (port 3). Only thrust 0 is modelled (= stop, e.g. cflib close_link);
    with thrust the drone holds its height level (attitude flight is not simulated)."""

    roll_deg: float
    pitch_deg: float
    yawrate_deg: float
    thrust: int


@dataclass(frozen=True)
class VelocityWorldSetpoint:
    """Generic types 1/8: world-frame velocity (odometry frame), yaw rate in deg/s."""

    vx: float
    vy: float
    vz: float
    yawrate_deg: float


@dataclass(frozen=True)
class HoverSetpoint:
    """Generic types 5/10: body-frame vx, vy (m/s), yaw rate (deg/s), absolute height z (m)."""

    vx: float
    vy: float
    yawrate_deg: float
    z: float


@dataclass(frozen=True)
class PositionSetpoint:
    """Generic type 7: absolute position (odometry frame, m) and absolute yaw in degrees."""

    x: float
    y: float
    z: float
    yaw_deg: float


@dataclass(frozen=True)
class ZDistanceSetpoint:
    """Generic types 2/9: roll, pitch (deg, absolute attitude), yaw rate (deg/s), height z."""

    roll_deg: float
    pitch_deg: float
    yawrate_deg: float
    z: float


@dataclass(frozen=True)
class NotifySetpointsStop:
    """Meta command 0: relax the setpoint priority so high-level commands work again."""

    remain_valid_ms: int = 0


@dataclass(frozen=True)
class HlTakeoff:
    """HL TAKEOFF_2: climb to absolute ``height`` over ``duration_s``."""

    height: float
    duration_s: float
    yaw_rad: float = 0.0
    use_current_yaw: bool = True
    group_mask: int = 0


@dataclass(frozen=True)
class HlLand:
    """HL LAND_2: descend to absolute ``height`` over ``duration_s``, then motors off."""

    height: float
    duration_s: float
    yaw_rad: float = 0.0
    use_current_yaw: bool = True
    group_mask: int = 0


@dataclass(frozen=True)
class HlGoTo:
    """HL GO_TO_2: fly to (x, y, z, yaw) (absolute or relative to the current setpoint
    position) over ``duration_s``; ``linear`` is accepted and ignored (always smooth)."""

    x: float
    y: float
    z: float
    yaw_rad: float
    duration_s: float
    relative: bool = False
    linear: bool = False
    group_mask: int = 0


@dataclass(frozen=True)
class HlStop:
    """HL STOP: the planner goes idle and emits null setpoints (motors off)."""

    group_mask: int = 0


@dataclass(frozen=True)
class Arm:
    """Supervisor 0x01 arm/disarm. Reply fields: ``vehicle.last_arm_result``."""

    do_arm: bool


@dataclass(frozen=True)
class Recover:
    """Supervisor 0x02: leave the crashed state (not a lock) once on the floor."""


@dataclass(frozen=True)
class EmergencyStop:
    """Supervisor 0x03: motors off, locked until reboot (latching)."""


@dataclass(frozen=True)
class EmergencyStopWatchdog:
    """Supervisor 0x04: from the first one on, must repeat within 1000 ms or motors stop."""


@dataclass(frozen=True)
class Reboot:
    """A reboot (malformed setpoint assert, or a requested reset): STM32 tick restarts at 0,
    odometry restarts at (0, 0, 0), locks and emergency latches clear, the drone is on the
    floor with motors off."""

    reason: str = ""


Setpoint = (
    StopSetpoint
    | RpytSetpoint
    | VelocityWorldSetpoint
    | HoverSetpoint
    | PositionSetpoint
    | ZDistanceSetpoint
)
HighLevelCommand = HlTakeoff | HlLand | HlGoTo | HlStop
SupervisorCommand = Arm | Recover | EmergencyStop | EmergencyStopWatchdog
Command = Setpoint | NotifySetpointsStop | HighLevelCommand | SupervisorCommand | Reboot
