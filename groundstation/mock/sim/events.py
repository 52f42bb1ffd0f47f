"""What the simulator emits, stamped with true time and the device stamps.

Every event has ``t``: the true time (s) at which the message *leaves* its device (device
stamp time plus the configured jitter), and ``t_stamp``: the true time its device stamp
refers to. :meth:`Simulation.advance_to` returns events sorted by ``t``. Arrays are
read-only numpy arrays in the dtypes of the wire format, so a server packs them directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class StateEstimate:
    """The STM32's state estimate, as the firmware's ``stateEstimate`` log group reports it.

    Odometry frame (starts at (0, 0, 0) at boot), metres and m/s; roll, pitch, yaw in
    **degrees** like the firmware's log variables (pitch with the legacy sign: positive
    nose up).
    """

    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    vx: float
    vy: float
    vz: float


@dataclass(frozen=True, eq=False)
class TrueState:
    """Ground truth in the map frame: position (m), yaw (rad), velocity (m/s)."""

    x: float
    y: float
    z: float
    yaw: float
    vx: float
    vy: float
    vz: float
    roll_deg: float
    pitch_deg: float


@dataclass(frozen=True, eq=False)
class ResultsEvent:
    """A RESULTS frame the GAP9 produced after fusing camera image ``frame_id``.

    ``boxes``: int8 (5, 6), rows (x, y, w, h, confidence, class) exactly as DESIGN 2.1 lays
    them out (x, y the box centre; x, y, w, h in units of 4.14939484 px of the 256-px network
    input; confidence value = round(conf * 127)); unused rows are zero. ``pose``: float32
    (x, y, yaw) of the onboard estimate after fusing (zeros when the MCL is off).
    ``t`` is when the GAP9 has it ready (the CPX streamer sends it then, with ``t_gap9_us``);
    the STM32 receives it inside the next TOF_MEASUREMENT exchange (see ``TofEvent.results``).
    """

    t: float
    t_stamp: float
    t_gap9_us: int
    frame_id: int
    boxes: np.ndarray
    pose: np.ndarray
    detections: np.ndarray  # float32 (n, 6) class, x1, y1, x2, y2, conf (before int8 packing)


@dataclass(frozen=True, eq=False)
class TimestampEvent:
    """A TIMESTAMP frame (STM32 -> GAP9, every 10 ms of STM32 time).

    ``t_gap9_us`` is the GAP9's clock when it received the frame (a TIME_SYNC pair).
    """

    t: float
    t_stamp: float
    tick_ms: int
    t_gap9_us: int


@dataclass(frozen=True, eq=False)
class TofEvent:
    """A TOF_MEASUREMENT frame (STM32 -> GAP9, 15 Hz).

    ``estimate``: float32 (6,) x, y, z, roll, pitch, yaw of the state estimate as the STM32
    copies it into the frame (angles in the unit of ``SimConfig.frame_angle_unit``: radians by
    default, degrees optionally, like the firmware's ``stateEstimate`` variables). ``ranges_mm``:
    uint16 (88,) front 8x8 row-major, then right, back, left middle rows; 0 = no return.
    ``results``: the RESULTS frame the GAP9 answered inside this exchange, if any.
    ``true_pose``: (x, y, z, yaw rad) in the map frame when the ranges were taken.
    """

    t: float
    t_stamp: float
    tick_ms: int
    estimate: np.ndarray
    ranges_mm: np.ndarray
    results: ResultsEvent | None
    true_pose: tuple[float, float, float, float]


@dataclass(frozen=True, eq=False)
class CameraEvent:
    """One camera image of the GAP9 (5 Hz by default) and the detections computed from it.

    ``pixels``: ``width * height`` uint16 little-endian words (Bayer BGGR, 10 bits used) when
    ``image_format == 0`` (bpp 2), or a JPEG file when ``image_format == 1`` (bpp 1).
    ``t_gap9_us`` is the end of exposure on the GAP9 clock; ``sync_tick_ms`` and
    ``sync_t_gap9_us`` the newest TIMESTAMP the GAP9 had received then (DESIGN 2.3).
    ``detections``: float32 (n, 6) class, x1, y1, x2, y2, confidence in the 256x192 image.
    """

    t: float
    t_stamp: float
    frame_id: int
    t_gap9_us: int
    sync_tick_ms: int
    sync_t_gap9_us: int
    width: int
    height: int
    bpp: int
    image_format: int
    pixels: bytes
    detections: np.ndarray
    true_pose: tuple[float, float, float, float]


SimEvent = TimestampEvent | TofEvent | CameraEvent | ResultsEvent
