"""The core-loop sink that records a session: every raw packet, plus decoded channels for
viewing in Foxglove (DESIGN 4; channel list in docs/recording.md).

Raw packets alone make a session replayable; the decoded channels are derived from them
(and from the model), so a replay re-creates them exactly.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.detector_stage import GroundDetections
from groundstation.messages import (
    ConsoleLine,
    Decoded,
    HilDivergence,
    ModelParticles,
    ModelPose,
    OnboardPose,
    Status,
)
from groundstation.packets import RawPacket
from groundstation.recording.recorder import DIVERGENCE_TOPIC, STATUS_TOPIC, McapRecorder
from groundstation.recording.schemas import Box
from onboard_model.map import CLASS_NAMES
from protocol import aideck, spi, streamer
from protocol.log import LogData

# ToF geometry (MCL_config.h): the per-zone angles and the sensors' mounting (x, y, yaw).
ZONE_ANGLES = np.array(
    [
        0.3926991,
        0.28049934,
        0.16829962,
        0.05609987,
        -0.05609987,
        -0.16829962,
        -0.28049934,
        -0.3926991,
    ]
)
MOUNTS = {
    "front": (0.015, 0.0, 0.0),
    "right": (0.0, -0.015, -1.570796),
    "back": (-0.015, 0.0, 3.141592),
    "left": (0.0, 0.015, 1.570796),
}
STATE = tuple(f"stateEstimate.{v}" for v in ("x", "y", "z", "roll", "pitch", "yaw"))


def tof_points(ranges_mm: tuple[int, ...] | np.ndarray) -> np.ndarray:
    """The 88 ranges of a TOF_MEASUREMENT frame as body-frame points (k, 3) in metres,
    zero ranges (no return) dropped. Depth is along each sensor's axis (VL53L5CX zones)."""
    d = np.asarray(ranges_mm, dtype=np.float64) / 1000.0
    tan = np.tan(ZONE_ANGLES)
    pts = []
    # front: 8x8, row v looks up at angles[7 - v], column h sideways at angles[h]
    v, h = np.divmod(np.arange(64), 8)
    front = np.stack([d[:64], tan[h] * d[:64], tan[7 - v] * d[:64]], axis=1)
    pts.append(_mount(front, MOUNTS["front"]))
    for k, name in enumerate(("right", "back", "left")):
        dd = d[64 + 8 * k : 72 + 8 * k]
        pts.append(_mount(np.stack([dd, tan * dd, np.zeros(8)], axis=1), MOUNTS[name]))
    allp = np.concatenate(pts)
    return allp[np.concatenate([d[:64], d[64:]]) > 0]


def _mount(p: np.ndarray, mount: tuple[float, float, float]) -> np.ndarray:
    ox, oy, yaw = mount
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack(
        [c * p[:, 0] - s * p[:, 1] + ox, s * p[:, 0] + c * p[:, 1] + oy, p[:, 2]], axis=1
    )


# The ground detector's boxes, next to the onboard ones on /cf/detections and in the same
# coordinates (256x256 network-input pixels) so the two compare one to one.
GROUND_DETECTIONS_TOPIC = "/cf/detections/ground"


class RecordingSink:
    """Feeds a :class:`McapRecorder` from the core loop."""

    def __init__(
        self,
        recorder: McapRecorder,
        *,
        decoded: bool = True,
        class_names: tuple[str, ...] = CLASS_NAMES,
    ) -> None:
        self.recorder = recorder
        self.decoded = decoded
        self.class_names = class_names

    def on_raw(self, pkt: RawPacket) -> None:
        self.recorder.write_raw(pkt)

    def close(self) -> None:
        self.recorder.close()

    def on_message(self, msg: Decoded) -> None:
        if not self.decoded:
            return
        p = msg.payload
        t = msg.t_host_ns
        rec = self.recorder
        if isinstance(p, LogData):
            values = p.as_dict()
            if all(k in values for k in STATE):
                x, y, z, roll, pitch, yaw = (float(values[k]) for k in STATE)
                roll, pitch, yaw = (math.radians(a) for a in (roll, pitch, yaw))
                rec.write_odometry(t, x, y, z, roll, pitch, yaw)
                rec.write_tf(t, "odom", "base_link", x, y, z, roll=roll, pitch=pitch, yaw=yaw)
            else:
                rec.write_json(f"/cf/log/{p.block_id}", t, {"tick_ms": msg.tick_ms, **values})
        elif isinstance(p, spi.TofMeasurementFrame):
            rec.write_tof_points(t, tof_points(p.ranges_mm).astype(np.float32))
        elif isinstance(p, spi.ResultsFrame | streamer.ResultsBuffer):
            frame = p.frame if isinstance(p, streamer.ResultsBuffer) else p
            rec.write_detections(t, [self._box(b) for b in frame.boxes if any(b.as_tuple())])
        elif isinstance(p, GroundDetections):
            # at the image's host time: every inferred image, also those with no box
            boxes = [
                Box(d.x1, d.y1, d.x2, d.y2, p.class_name(d.class_id), float(d.confidence))
                for d in p.detections
            ]
            rec.write_detections(t, boxes, topic=GROUND_DETECTIONS_TOPIC)
        elif isinstance(p, streamer.ImageBuffer):
            self._image(t, p)
        elif isinstance(p, aideck.AideckImage):
            h = p.header
            if h.format == aideck.AideckFormat.JPEG:
                rec.write_image(t, p.data, format="jpeg")
            else:
                rec.write_image(t, p.data, encoding="bayer_bggr8", width=h.width, height=h.height)
        elif isinstance(p, ModelPose):
            rec.write_pose("/model/pose", t, p.x, p.y, p.yaw)
        elif isinstance(p, OnboardPose):
            rec.write_pose("/cf/onboard/pose", t, p.x, p.y, p.yaw)
        elif isinstance(p, ModelParticles):
            a = np.asarray(p.particles)
            rec.write_particles(t, a[:, 0], a[:, 1], a[:, 2], a[:, 3])
        elif isinstance(p, HilDivergence):
            rec.write_json(DIVERGENCE_TOPIC, t, p)
        elif isinstance(p, ConsoleLine):
            rec.write_json("/cf/console", t, {"source": p.source, "text": p.text})
        elif isinstance(p, Status):
            rec.write_json(STATUS_TOPIC, t, p.counters)

    def _box(self, b: spi.Box) -> Box:
        px = b.to_px()
        x1, y1, x2, y2 = px.corners()
        cid = b.class_id
        label = self.class_names[cid] if 0 <= cid < len(self.class_names) else str(cid)
        return Box(x1, y1, x2, y2, label, px.confidence)

    def _image(self, t: int, img: streamer.ImageBuffer) -> None:
        if img.format == streamer.ImageFormat.JPEG:
            self.recorder.write_image(t, img.pixels, format="jpeg")
        elif img.format == streamer.ImageFormat.RGB888:
            self.recorder.write_image(
                t, img.pixels, encoding="rgb8", width=img.width, height=img.height
            )
        elif img.bpp == 1:
            self.recorder.write_image(
                t, img.pixels, encoding="bayer_bggr8", width=img.width, height=img.height
            )
        else:  # 10 bits in 16: Foxglove shows it as 16-bit mono (the mosaic is visible)
            self.recorder.write_image(
                t, img.pixels, encoding="mono16", width=img.width, height=img.height
            )
