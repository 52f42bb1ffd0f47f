"""The mock's "GAP9": what the deck does with the frames it sees, and its RESULTS.

It receives every frame the STM32 sends over SPI (TIMESTAMP every 10 ms, TOF_MEASUREMENT at
15 Hz), takes camera images, detects objects (the simulator's detections stand in for
PicoYOLO) and, with the MCL on, runs the onboard model's live driver
(``onboard_model.mcl.OnboardMcl``) on those inputs. After each camera result it answers a
RESULTS frame: up to 5 boxes as int8 and the pose estimate.

Order of fusion (a contract the ground-side model follows to reproduce the GAP9):

1. Frames are applied in the order the GAP9 receives them, each at once:
   ``on_tof(tick_ms, estimate6, ranges_mm)`` for every TOF_MEASUREMENT frame.
2. The detections of image k (exposure ending at GAP9 time ``t_exp``) become ready at
   ``t_exp + latency`` and are fused then, i.e. **after every TOF_MEASUREMENT frame received
   at or before that moment** (a frame received at the same instant goes first), with
   ``on_detections(t_ms, rows)`` where ``t_ms`` is the exposure time on the STM32 tick
   scale, ``sync_tick + (t_exp - sync_t_gap9_us) / 1000`` rounded down, from the newest
   TIMESTAMP frame received before the exposure ended (``t_ms = 0`` before the first).
   ``rows`` are what the RESULTS frame's boxes decode to: the detections (highest confidence
   first) quantised to the network's int8 boxes, the first 5, turned into fuse slots by
   ``onboard_model.mcl.detection_rows_from_results(boxes, profile)`` (the firmware's
   postprocess; its ``deployed`` profile keeps the published (x - w/2, y - w/2, w, h) slots).
   So a ground-side model fed the RESULTS boxes fuses exactly the same rows.
3. The RESULTS frame of image k carries the boxes of image k and the pose after step 2. The
   STM32 receives it inside the next TOF_MEASUREMENT exchange.

The estimate6 floats are passed to the model exactly as the frame carries them (see
``SimConfig.frame_angle_unit``); interpreting them is the model's profile's business.

Options: MCL on or off (off: boxes only, pose zeros), particle count, seed, profile
``intended`` / ``deployed``, and a perturbation for HIL divergence tests (another seed, or an
offset added to the odometry the model sees).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from onboard_model.map import SemanticMap

log = logging.getLogger(__name__)

MAX_BOXES = 5
BOX_UNIT_PX = 4.14939484  # RESULTS box units (px of the 256-px network input)
CONFIDENCE_UNIT = 0.00787402


@dataclass(frozen=True)
class Gap9Config:
    mcl: bool = True
    particle_num: int = 4096
    seed: int = 13
    profile: str = "intended"  # or "deployed"
    perturbed: bool = False  # run the MCL with perturb_seed instead of seed
    perturb_seed: int | None = None  # default: seed + 1
    perturb_odometry_m: float = 0.0  # added to x and y of the odometry the MCL sees
    # True: fuse what the RESULTS boxes decode to (int8 network boxes, first 5), as the GAP9
    # does from its network output, so the ground can reproduce it; False: the float boxes
    quantize_detections: bool = True

    @property
    def effective_seed(self) -> int:
        if not self.perturbed:
            return self.seed
        return self.perturb_seed if self.perturb_seed is not None else self.seed + 1


def mcl_available() -> bool:
    """True if ``onboard_model.mcl.OnboardMcl`` can be imported."""
    try:
        from onboard_model.mcl import OnboardMcl  # noqa: F401
    except ImportError:
        return False
    return True


def pack_boxes(detections: np.ndarray, max_boxes: int = MAX_BOXES) -> np.ndarray:
    """The RESULTS box block: int8 (5, 6) rows (x, y, w, h, confidence, class), x, y the
    centre, x..h in 4.14939484-px units, confidence value round(conf / 0.00787402);
    detections are taken in the given order (highest confidence first); unused rows 0."""
    out = np.zeros((max_boxes, 6), dtype=np.int8)
    rows = np.asarray(detections, dtype=np.float64).reshape(-1, 6)[:max_boxes]
    for i, (cls, x1, y1, x2, y2, conf) in enumerate(rows):
        vals = (
            0.5 * (x1 + x2) / BOX_UNIT_PX,
            0.5 * (y1 + y2) / BOX_UNIT_PX,
            (x2 - x1) / BOX_UNIT_PX,
            (y2 - y1) / BOX_UNIT_PX,
            conf / CONFIDENCE_UNIT,
            cls,
        )
        out[i] = np.clip(np.round(vals), -128, 127).astype(np.int8)
    return out


def unpack_boxes(boxes: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_boxes` for the non-empty rows: float32 (n, 6) class, x1, y1,
    x2, y2, confidence (quantised)."""
    rows = []
    for x, y, w, h, conf, cls in np.asarray(boxes, dtype=np.float64).reshape(-1, 6):
        if conf == 0 and w == 0 and h == 0:
            continue
        cx, cy, ww, hh = (a * BOX_UNIT_PX for a in (x, y, w, h))
        rows.append(
            [cls, cx - ww / 2, cy - hh / 2, cx + ww / 2, cy + hh / 2, conf * CONFIDENCE_UNIT]
        )
    return np.array(rows, dtype=np.float32).reshape(-1, 6)


class Gap9:
    """Frame-by-frame behaviour of the deck. Deterministic given its inputs and config."""

    def __init__(self, semantic_map: SemanticMap, config: Gap9Config | None = None) -> None:
        self.map = semantic_map
        self.config = config or Gap9Config()
        self.sync_tick_ms: int | None = None
        self.sync_t_gap9_us: int | None = None
        self.tof_frames = 0
        self.camera_results = 0
        self.mcl_events = 0
        self._pose = np.zeros(3, dtype=np.float32)
        self._mcl = None
        self._rows_from_results = None
        if self.config.mcl:
            try:
                from onboard_model.mcl import OnboardMcl
            except ImportError:
                log.warning("onboard_model.mcl not importable: the GAP9 runs without MCL")
            else:
                try:
                    from onboard_model.mcl import detection_rows_from_results
                except ImportError:  # an older model: decode the boxes as corners
                    detection_rows_from_results = None
                self._rows_from_results = detection_rows_from_results
                self._mcl = OnboardMcl(
                    map=semantic_map,
                    particle_num=self.config.particle_num,
                    seed=self.config.effective_seed,
                    profile=self.config.profile,
                )
                self._pose = self._prediction()

    @property
    def mcl_running(self) -> bool:
        return self._mcl is not None

    @property
    def pose(self) -> np.ndarray:
        """float32 (x, y, yaw): the MCL's current prediction (zeros without MCL)."""
        return self._pose.copy()

    def on_timestamp(self, tick_ms: int, t_gap9_us: int) -> None:
        self.sync_tick_ms = int(tick_ms)
        self.sync_t_gap9_us = int(t_gap9_us)

    def on_tof(self, tick_ms: int, estimate6: np.ndarray, ranges_mm: np.ndarray) -> None:
        self.tof_frames += 1
        if self._mcl is None:
            return
        odo = np.array(estimate6, dtype=np.float32)
        if self.config.perturb_odometry_m:
            odo[0] += np.float32(self.config.perturb_odometry_m)
            odo[1] += np.float32(self.config.perturb_odometry_m)
        events = self._mcl.on_tof(int(tick_ms), odo, np.asarray(ranges_mm, dtype=np.uint16))
        self.mcl_events += len(events or ())
        self._pose = self._prediction()

    def exposure_tick_ms(self, t_exposure_gap9_us: int) -> int:
        """The exposure time on the STM32 tick scale, from the newest TIMESTAMP sync."""
        if self.sync_tick_ms is None or self.sync_t_gap9_us is None:
            return 0
        return self.sync_tick_ms + (int(t_exposure_gap9_us) - self.sync_t_gap9_us) // 1000

    def on_camera(
        self, t_exposure_tick_ms: int, detections: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fuse one image's detections; returns (boxes int8 (5, 6), pose float32 (3,))."""
        self.camera_results += 1
        dets = np.asarray(detections, dtype=np.float32).reshape(-1, 6)
        if self._mcl is not None:
            rows = self.fuse_rows(dets)
            events = self._mcl.on_detections(int(t_exposure_tick_ms), rows)
            self.mcl_events += len(events or ())
            self._pose = self._prediction()
        return pack_boxes(dets), self.pose

    def fuse_rows(self, detections: np.ndarray) -> np.ndarray:
        """The slots the MCL fuses for these detections (see the module docstring)."""
        dets = np.asarray(detections, dtype=np.float32).reshape(-1, 6)
        if not self.config.quantize_detections:
            return dets
        boxes = pack_boxes(dets)[: min(len(dets), MAX_BOXES)]
        if self._rows_from_results is not None:
            return np.asarray(self._rows_from_results(boxes, self.config.profile), np.float32)
        return unpack_boxes(boxes)

    def _prediction(self) -> np.ndarray:
        pred = self._mcl.prediction
        return np.asarray(pred, dtype=np.float32).reshape(3)
