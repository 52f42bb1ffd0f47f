"""Deterministic simulator of the mock drone (no sockets, no threads, no wall clock).

Entry point: :class:`Simulation` (``advance_to(t)`` / ``step(dt)`` → events, ``apply(cmd)``
→ result code, ``state_estimate()``, ``supervisor_info``, ``vbat``, clocks). Commands are the
dataclasses of :mod:`.commands`; events those of :mod:`.events`. See docs/mock-simulator.md.
"""

from . import commands
from .camera import Camera, CameraConfig
from .clocks import ClockConfig, Clocks, DeviceClock
from .events import (
    CameraEvent,
    ResultsEvent,
    SimEvent,
    StateEstimate,
    TimestampEvent,
    TofEvent,
    TrueState,
)
from .gap9 import Gap9, Gap9Config, mcl_available, pack_boxes, unpack_boxes
from .patterns import HoverPattern, TrajectoryPattern, WaypointLoop, make_pattern
from .simulation import BatteryConfig, SimConfig, Simulation, default_start
from .tof import TofConfig, TofModel, cast_rays
from .vehicle import OdometryConfig, SupervisorBit, Vehicle, VehicleConfig

__all__ = [
    "BatteryConfig",
    "Camera",
    "CameraConfig",
    "CameraEvent",
    "ClockConfig",
    "Clocks",
    "DeviceClock",
    "Gap9",
    "Gap9Config",
    "HoverPattern",
    "OdometryConfig",
    "ResultsEvent",
    "SimConfig",
    "SimEvent",
    "Simulation",
    "StateEstimate",
    "SupervisorBit",
    "TimestampEvent",
    "TofConfig",
    "TofEvent",
    "TofModel",
    "TrajectoryPattern",
    "TrueState",
    "Vehicle",
    "VehicleConfig",
    "WaypointLoop",
    "cast_rays",
    "commands",
    "default_start",
    "make_pattern",
    "mcl_available",
    "pack_boxes",
    "unpack_boxes",
]
