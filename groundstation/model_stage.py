"""The onboard model in the loop, and the HIL comparison (DESIGN 6; issue "bridge").

:class:`ModelStage` is a core-loop processor. It runs the bit-exact MCL's live driver on the
frames the drone's STM32 exchanged with its GAP9, in the order the app-channel bridge
forwarded them, and emits :class:`~groundstation.messages.ModelPose` (and particles at a lower
rate).

Fusion order (the contract shared with the mock's "GAP9", ``groundstation/mock/sim/gap9.py``):

1. every TOF_MEASUREMENT frame is applied when it appears in the stream (``on_tof``);
2. a RESULTS frame carries the int8 boxes from which the GAP9 built the detection row it
   fused, and the pose it had right after that fuse + resample. The GAP9 fused them after
   the last TOF frame it had received and before the next one; the bridge app forwards a
   RESULTS frame *before* the TOF frame of the SPI exchange that carried it, so the fuse is
   applied exactly where the RESULTS frame appears in the stream, with the detection row
   rebuilt from the boxes (``onboard_model.mcl.detection_rows_from_results``);
3. the pose in that RESULTS frame is then compared with the model's prediction: equal bit
   patterns mean the model reproduced the drone (:class:`~groundstation.messages.HilDivergence`).

With ``ModelConfig.fuse_results=False`` (``--detector ground``) the fuse inputs come from
:mod:`groundstation.detector_stage` (PicoYOLO on the camera images, through
:meth:`ModelStage.fuse_detections`); RESULTS poses are then only compared, their boxes not
fused.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass

import numpy as np

from groundstation.messages import Decoded, HilDivergence, ModelParticles, ModelPose, OnboardPose
from onboard_model.mcl import OnboardMcl, detection_rows_from_results
from protocol import spi

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ModelConfig:
    particle_num: int = 4096
    seed: int = 13
    profile: str = "intended"
    particles_every: int = 15  # emit the particle cloud every N model updates (1 s at 15 Hz)
    fuse_results: bool = True  # fuse the RESULTS boxes (onboard detector) at their position

    def as_metadata(self) -> dict[str, str]:
        return {k: str(v) for k, v in self.__dict__.items()}


def _bits(v: float) -> int:
    return struct.unpack("<I", struct.pack("<f", v))[0]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def occupied_boxes(boxes: tuple[spi.Box, ...] | np.ndarray) -> np.ndarray:
    """The RESULTS rows that hold a box: (k, 6) int8. An all-zero row is an unused slot (a
    kept box always has a confidence value >= 25: the GAP9 keeps scores > 153 of 255)."""
    arr = np.array(
        [b.as_tuple() if isinstance(b, spi.Box) else tuple(b) for b in boxes], dtype=np.int8
    ).reshape(-1, 6)
    return arr[np.any(arr != 0, axis=1)]


class ModelStage:
    """Core-loop processor: TOF frames and RESULTS -> model pose, particles, HIL divergence."""

    def __init__(self, mcl: OnboardMcl, config: ModelConfig | None = None) -> None:
        self.mcl = mcl
        self.config = config or ModelConfig()
        self.updates = 0
        self.results_seen = 0
        self.first_divergent_frame: int | None = None
        self.max_divergence_m = 0.0
        self.bit_exact_results = 0
        self.last_pose: ModelPose | None = None  # for status lines (read from other threads)

    @classmethod
    def create(cls, semantic_map=None, config: ModelConfig | None = None) -> ModelStage:
        config = config or ModelConfig()
        mcl = OnboardMcl(semantic_map, config.particle_num, config.seed, config.profile)
        return cls(mcl, config)

    def on_message(self, msg: Decoded) -> list[Decoded]:
        payload = msg.payload
        if isinstance(payload, spi.TofMeasurementFrame):
            events = self.mcl.on_tof(
                payload.tick_ms, payload.odometry.as_tuple(), payload.ranges_mm
            )
            return self._emit(msg, events, payload.tick_ms)
        # A RESULTS frame reaches the ground twice: on the app channel, in its place among
        # the TOF frames (what the fuse order needs), and again on the NINA stream with the
        # GAP9's time. Only the first is fused and compared; fusing both would apply every
        # detection row twice.
        if isinstance(payload, spi.ResultsFrame):
            return self._results(msg, payload)
        return []

    def fuse_detections(self, msg: Decoded, rows: np.ndarray, t_ms: float) -> list[Decoded]:
        """Fuse a detection row from another source (the ground detector)."""
        return self._emit(msg, self.mcl.on_detections(t_ms, rows), None)

    def _results(self, msg: Decoded, frame: spi.ResultsFrame) -> list[Decoded]:
        out = [
            Decoded(
                msg.t_host_ns,
                msg.link,
                OnboardPose(frame.pose.x, frame.pose.y, frame.pose.yaw, "results"),
                via="hil",
            )
        ]
        if self.config.fuse_results:
            rows = detection_rows_from_results(occupied_boxes(frame.boxes), self.config.profile)
            out += self._emit(msg, self.mcl.on_detections(0.0, rows), None)
        index = self.results_seen
        self.results_seen += 1
        mx, my, myaw = self.mcl.prediction
        onboard = (frame.pose.x, frame.pose.y, frame.pose.yaw)
        exact = all(_bits(a) == _bits(b) for a, b in zip((mx, my, myaw), onboard, strict=True))
        dx, dy = frame.pose.x - mx, frame.pose.y - my
        self.max_divergence_m = max(self.max_divergence_m, math.hypot(dx, dy))
        if exact:
            self.bit_exact_results += 1
        elif self.first_divergent_frame is None:
            self.first_divergent_frame = index
            log.warning(
                "HIL: onboard pose diverges from the model at RESULTS frame %d (%.3f m)",
                index,
                math.hypot(dx, dy),
            )
        div = HilDivergence(
            index, dx, dy, _wrap(frame.pose.yaw - myaw), exact, self.first_divergent_frame
        )
        out.append(Decoded(msg.t_host_ns, msg.link, div, via="hil"))
        return out

    def _emit(self, msg: Decoded, events, tick_ms: int | None) -> list[Decoded]:
        preds = [e for e in events if e.prediction is not None]
        if not preds:
            return []
        last = preds[-1]
        self.updates += 1
        x, y, yaw = last.prediction
        self.last_pose = ModelPose(x, y, yaw, last.kind, tick_ms)
        out = [
            Decoded(
                msg.t_host_ns,
                msg.link,
                ModelPose(x, y, yaw, last.kind, tick_ms),
                msg.t_device_host_ns,
                msg.tick_ms,
                "model",
            )
        ]
        if self.config.particles_every and self.updates % self.config.particles_every == 0:
            out.append(
                Decoded(
                    msg.t_host_ns,
                    msg.link,
                    ModelParticles(np.array(self.mcl.particles)),
                    via="model",
                )
            )
        return out

    def summary(self) -> dict[str, object]:
        return {
            "model_updates": self.updates,
            "results_frames": self.results_seen,
            "bit_exact_results": self.bit_exact_results,
            "first_divergent_frame": self.first_divergent_frame,
            "max_divergence_m": self.max_divergence_m,
            "profile": self.config.profile,
        }
