"""PicoYOLO post-processing as the GAP9 does it, and the two output forms the rest of the
system consumes.

The network's output is ``(17, 1344)`` per image: rows 0..3 are the box centre x, y and the
width, height in pixels of the 256×256 network input, rows 4..16 the 13 class scores (already
sigmoid; there is no objectness). The firmware (``postprocess`` in the GAP9's ``smcl.c``):

1. takes per anchor the best class score and its class (first class on ties);
2. keeps anchors whose best score is above the threshold (strictly; its uint8 threshold 153
   is 0.197 on its score scale, the configured 0.2 here);
3. repeatedly takes the highest remaining score (lowest anchor index on ties) and accepts it
   unless it overlaps an accepted box with IoU > 0.5, regardless of class; it stops after 5
   accepted boxes.

Here step 3 is the equivalent suppression form: accept the best remaining candidate, drop
every candidate overlapping it by more than the IoU threshold, repeat. It loops at most
``max_boxes`` times, each pass vectorised over all candidates.

Outputs:

* :func:`mcl_rows` / :func:`mcl_detection_row`: the MCL's detection rows ``(class, x1, y1,
  x2, y2, confidence)`` in the 256×192 image the MCL's camera model assumes (y × 192/256).
* :func:`encode_results_boxes` / :func:`decode_results_boxes`: the RESULTS frame's 5 × 6
  int8 box block (DESIGN 2.1), quantized the way the network's output layers quantize.
* :func:`firmware_live_rows`: the rows the deployed firmware actually hands its MCL, with its
  ``x - w/2, y - w/2, w, h`` defect, computed in float32 like the C.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from onboard_model.map import CLASS_NAMES

NET_INPUT_SIZE = 256
NUM_ANCHORS = 1344  # 32² + 16² + 8²
SCORE_THRESHOLD = 0.2
IOU_THRESHOLD = 0.5
MAX_BOXES = 5
RESULTS_BOX_FIELDS = 6  # x, y, w, h, confidence value, class

# The network's output quantization (GAP9 NNTool graph): boxes are int8 with this scale
# (pixels of the 256-px input, zero point 0); scores are uint8 with zero point 128 and
# scale 1/127, which the firmware writes as 0.00787402.
BOX_SCALE_PX = np.float32(4.14939484)
CONFIDENCE_SCALE = np.float32(0.00787402)
SCORE_ZERO_POINT = 128

# The MCL's camera model works in a 256×192 image (the reference evaluation resized camera
# frames to 256×192 and stretched them to the 256×256 network input).
MCL_IMAGE_WIDTH = 256
MCL_IMAGE_HEIGHT = 192
MCL_Y_SCALE = MCL_IMAGE_HEIGHT / NET_INPUT_SIZE
MCL_ROW_SLOTS = 10  # detection rows carry up to 10 boxes
# The firmware bins sensor columns/rows 0..511 of the VGA frame; the MCL's 256×192 image is
# the VGA frame scaled by 0.4, so a network pixel (2 sensor pixels) is 0.8 MCL pixels.
GAP9_WINDOW_TO_MCL_SCALE = 0.8


@dataclass(frozen=True)
class Detection:
    """One box in network-input pixels (256×256): centre ``cx, cy``, size ``w, h``."""

    class_id: int
    confidence: float
    cx: float
    cy: float
    w: float
    h: float
    anchor: int = -1  # index into the 1344 anchors, -1 when not from a network output

    @property
    def x1(self) -> float:
        return self.cx - self.w / 2

    @property
    def y1(self) -> float:
        return self.cy - self.h / 2

    @property
    def x2(self) -> float:
        return self.cx + self.w / 2

    @property
    def y2(self) -> float:
        return self.cy + self.h / 2

    def to_json(self, class_names: Sequence[str] = CLASS_NAMES) -> dict[str, object]:
        """The ``groundstation detect`` line: corners in network-input pixels."""
        name = class_names[self.class_id] if 0 <= self.class_id < len(class_names) else "?"
        return {
            "class_id": self.class_id,
            "class": name,
            "confidence": round(float(self.confidence), 4),
            "x1": round(float(self.x1), 2),
            "y1": round(float(self.y1), 2),
            "x2": round(float(self.x2), 2),
            "y2": round(float(self.y2), 2),
        }


# --- quantization to the firmware's output grids ----------------------------------------------


def _round_half_up(values: np.ndarray) -> np.ndarray:
    # The GAP kernels' gap_roundnorm adds half and shifts right: round half towards +inf.
    return np.floor(np.asarray(values, dtype=np.float64) + 0.5)


def quantize_coords(values: np.ndarray | float) -> np.ndarray:
    """Pixels → the int8 box grid (units of 4.149 px), rounded and saturated like the
    network's last expression kernel."""
    q = _round_half_up(np.asarray(values, dtype=np.float64) / float(BOX_SCALE_PX))
    return np.clip(q, -128, 127).astype(np.int8)


def dequantize_coords(q: np.ndarray | int) -> np.ndarray:
    """int8 box grid → pixels, in float32 as the firmware computes ``4.14939484f * (float)q``."""
    return BOX_SCALE_PX * np.asarray(q, dtype=np.int8).astype(np.float32)


def quantize_scores(scores: np.ndarray | float) -> np.ndarray:
    """Scores in [0, 1] → the firmware's uint8 score (zero point 128, step 1/127)."""
    q = _round_half_up(np.asarray(scores, dtype=np.float64) / float(CONFIDENCE_SCALE))
    return np.clip(q + SCORE_ZERO_POINT, 0, 255).astype(np.uint8)


def confidence_from_value(value: np.ndarray | int) -> np.ndarray:
    """RESULTS confidence value (uint8 score − 128, int8) → confidence, float32 like the C."""
    return CONFIDENCE_SCALE * np.asarray(value, dtype=np.int8).astype(np.float32)


def score_threshold_q(threshold: float) -> int:
    """The uint8 threshold equivalent to ``threshold`` (0.2 → 153, the firmware's)."""
    return int(quantize_scores(threshold))


# --- NMS ---------------------------------------------------------------------------------------


def iou_one_to_many(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one ``(x1, y1, x2, y2)`` box against ``(n, 4)`` boxes; 0 where the union is 0."""
    ix1 = np.maximum(box[0], boxes[:, 0])
    iy1 = np.maximum(box[1], boxes[:, 1])
    ix2 = np.minimum(box[2], boxes[:, 2])
    iy2 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)
    area = max(box[2] - box[0], 0) * max(box[3] - box[1], 0)
    areas = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(
        boxes[:, 3] - boxes[:, 1], 0, None
    )
    union = area + areas - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def nms(
    boxes_xyxy: np.ndarray,
    scores: np.ndarray,
    *,
    iou_threshold: float = IOU_THRESHOLD,
    max_keep: int = MAX_BOXES,
) -> np.ndarray:
    """Greedy class-agnostic NMS. Returns indices into the inputs, best first.

    Candidates are taken by descending score, ties by ascending index (the firmware's scan
    order); a candidate overlapping an accepted box by IoU > ``iou_threshold`` is dropped.
    """
    boxes_xyxy = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores)
    if scores.shape != (boxes_xyxy.shape[0],):
        raise ValueError(f"{scores.shape[0]} scores for {boxes_xyxy.shape[0]} boxes")
    order = np.argsort(-scores.astype(np.float64), kind="stable")
    sorted_boxes = boxes_xyxy[order]
    alive = np.ones(order.size, dtype=bool)
    keep: list[int] = []
    while len(keep) < max_keep:
        remaining = np.flatnonzero(alive)
        if remaining.size == 0:
            break
        best = remaining[0]
        keep.append(int(order[best]))
        alive[best] = False
        rest = remaining[1:]
        if rest.size:
            overlap = iou_one_to_many(sorted_boxes[best], sorted_boxes[rest])
            alive[rest[overlap > iou_threshold]] = False
    return np.asarray(keep, dtype=np.int64)


# --- the whole post-processing -----------------------------------------------------------------


def postprocess(
    output: np.ndarray,
    *,
    threshold: float = SCORE_THRESHOLD,
    iou_threshold: float = IOU_THRESHOLD,
    max_boxes: int = MAX_BOXES,
    firmware_quantized: bool = False,
) -> list[Detection]:
    """Network output ``(17, N)`` or ``(1, 17, N)`` → at most ``max_boxes`` detections, best
    first.

    With ``firmware_quantized`` the scores and boxes are first put on the firmware's output
    grids (uint8 scores, int8 boxes), so threshold, class choice, ties and NMS see what the
    GAP9 would see given the same float outputs; confidences and boxes come out dequantized.
    """
    out = np.asarray(output)
    if out.ndim == 3 and out.shape[0] == 1:
        out = out[0]
    if out.ndim != 2 or out.shape[0] < 5:
        raise ValueError(f"expected a (4 + classes, anchors) output, got shape {out.shape}")
    boxes = out[:4].astype(np.float32, copy=False)
    class_scores = out[4:]

    best = class_scores.max(axis=0)
    if firmware_quantized:
        # Quantization is monotonic, so the quantized maximum is the maximum's quantization.
        best_q = quantize_scores(np.nan_to_num(best, nan=0.0))
        candidate = best_q > score_threshold_q(threshold)
    else:
        # float32 comparison: a score equal to float32(threshold) is not above it
        candidate = best > np.float32(threshold)
    candidate &= np.isfinite(boxes).all(axis=0)
    idx = np.flatnonzero(candidate)
    if idx.size == 0 or max_boxes <= 0:
        return []
    if firmware_quantized:
        # The firmware's argmax runs on uint8 scores: ties there go to the first class.
        class_ids = np.argmax(quantize_scores(np.nan_to_num(class_scores[:, idx], nan=0.0)), axis=0)
        rank = best_q[idx].astype(np.int64)
        confidences = confidence_from_value(best_q[idx].astype(np.int16) - SCORE_ZERO_POINT)
        cand_boxes = dequantize_coords(quantize_coords(boxes[:, idx])).astype(np.float64)
    else:
        class_ids = np.argmax(class_scores[:, idx], axis=0)
        rank = best[idx]
        confidences = rank
        cand_boxes = boxes[:, idx].astype(np.float64)
    cx, cy, w, h = cand_boxes
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    kept = nms(xyxy, rank, iou_threshold=iou_threshold, max_keep=max_boxes)
    return [
        Detection(
            class_id=int(class_ids[k]),
            confidence=float(confidences[k]),
            cx=float(cx[k]),
            cy=float(cy[k]),
            w=float(w[k]),
            h=float(h[k]),
            anchor=int(idx[k]),
        )
        for k in kept
    ]


# --- (a) MCL detection rows --------------------------------------------------------------------


def mcl_rows(
    detections: Sequence[Detection],
    *,
    x_scale: float = 1.0,
    y_scale: float = MCL_Y_SCALE,
    reference_integer: bool = False,
) -> np.ndarray:
    """``(n, 6)`` float32 rows ``(class, x1, y1, x2, y2, confidence)`` in the MCL's 256×192
    image: network-input x × ``x_scale``, y × ``y_scale`` (default 1 and 192/256, the
    reference evaluation's mapping of a stretched full-view frame). For input binned by the
    firmware from its 512×512 sensor window the geometric mapping is
    :data:`GAP9_WINDOW_TO_MCL_SCALE` on both axes (see docs/detector.md).

    ``reference_integer`` reproduces how the offline detection files were made (Nano-SMCL
    ``model/pred2header.py``): left, top, width, height truncated to int, then left/top
    clamped at 0 *after* the width was taken, so x2 = width + clamped left.
    """
    rows = np.zeros((len(detections), 6), dtype=np.float32)
    for i, d in enumerate(detections):
        if reference_integer:
            left = int((d.cx - d.w / 2) * x_scale)
            top = int((d.cy - d.h / 2) * y_scale)
            width = int(d.w * x_scale)
            height = int(d.h * y_scale)
            left, top = max(left, 0), max(top, 0)
            rows[i] = (d.class_id, left, top, left + width, top + height, d.confidence)
        else:
            rows[i] = (
                d.class_id,
                d.x1 * x_scale,
                d.y1 * y_scale,
                d.x2 * x_scale,
                d.y2 * y_scale,
                d.confidence,
            )
    return rows


def mcl_detection_row(
    detections: Sequence[Detection],
    t_ms: float,
    *,
    slots: int = MCL_ROW_SLOTS,
    x_scale: float = 1.0,
    y_scale: float = MCL_Y_SCALE,
    reference_integer: bool = False,
) -> np.ndarray:
    """The MCL's full detection row: ``[t_ms, n, slots × (class, x1, y1, x2, y2, conf)]``,
    float32, unused slots 0 (the golden ``detections`` layout, 62 floats for 10 slots)."""
    rows = mcl_rows(
        detections[:slots], x_scale=x_scale, y_scale=y_scale, reference_integer=reference_integer
    )
    row = np.zeros(2 + 6 * slots, dtype=np.float32)
    row[0] = t_ms
    row[1] = rows.shape[0]
    row[2 : 2 + rows.size] = rows.ravel()
    return row


# --- (b) RESULTS frame int8 boxes ---------------------------------------------------------------


def encode_results_boxes(detections: Sequence[Detection]) -> np.ndarray:
    """``(5, 6)`` int8 rows ``(x, y, w, h, confidence value, class)`` for the RESULTS frame.

    x, y are the box centre; x, y, w, h are on the 4.149-px grid and the confidence value is
    the uint8 score − 128, both rounded half up and saturated like the network's output
    layers. Rows beyond the detections are zero (a confidence value of 0 never passes the
    threshold, so a zero row reads as "no box").
    """
    if len(detections) > MAX_BOXES:
        raise ValueError(f"a RESULTS frame holds {MAX_BOXES} boxes, got {len(detections)}")
    block = np.zeros((MAX_BOXES, RESULTS_BOX_FIELDS), dtype=np.int8)
    n = len(detections)
    if n == 0:
        return block
    class_ids = [d.class_id for d in detections]
    if not all(0 <= c <= 127 for c in class_ids):
        raise ValueError(f"class ids {class_ids} do not all fit the int8 class field")
    geometry = np.array([(d.cx, d.cy, d.w, d.h) for d in detections], dtype=np.float64)
    scores = np.array([d.confidence for d in detections], dtype=np.float64)
    if not (np.isfinite(geometry).all() and np.isfinite(scores).all()):
        raise ValueError("boxes and confidences must be finite to encode")
    block[:n, :4] = quantize_coords(geometry)
    block[:n, 4] = quantize_scores(scores).astype(np.int16) - SCORE_ZERO_POINT
    block[:n, 5] = class_ids
    return block


def results_boxes_bytes(detections: Sequence[Detection]) -> bytes:
    """The 30 bytes at offsets 2..31 of a RESULTS frame."""
    return encode_results_boxes(detections).tobytes()


def decode_results_boxes(block: np.ndarray | bytes) -> list[Detection]:
    """RESULTS int8 boxes (30 bytes or ``(5, 6)``) → detections in network-input pixels.

    Rows with a confidence value ≤ 0 are empty (the firmware only writes boxes whose uint8
    score exceeds 153). The firmware never clears its box table, so a frame with fewer than
    five new boxes repeats older ones in the remaining rows; nothing in the frame tells
    them apart.
    """
    if isinstance(block, bytes | bytearray | memoryview):
        raw = np.frombuffer(bytes(block), dtype=np.int8)
    else:
        raw = np.asarray(block)
        if raw.dtype != np.int8:
            raise ValueError(f"RESULTS boxes must be int8, got {raw.dtype}")
    if raw.size != MAX_BOXES * RESULTS_BOX_FIELDS:
        raise ValueError(
            f"RESULTS boxes are {MAX_BOXES * RESULTS_BOX_FIELDS} bytes, got {raw.size}"
        )
    rows = raw.reshape(MAX_BOXES, RESULTS_BOX_FIELDS)
    out = []
    for r in rows:
        if r[4] <= 0:
            continue
        cx, cy, w, h = (float(v) for v in dequantize_coords(r[:4]))
        out.append(
            Detection(
                class_id=int(r[5]),
                confidence=float(confidence_from_value(r[4])),
                cx=cx,
                cy=cy,
                w=w,
                h=h,
            )
        )
    return out


def firmware_live_rows(block: np.ndarray, count: int) -> np.ndarray:
    """What the deployed firmware writes into its live detection input for the MCL: per box
    ``(class, x - w/2, y - w/2, w, h, confidence)`` in network-input pixels, float32 with the
    C's operation order. Note the defects: y1 uses w, and w, h sit where the MCL reads x2, y2.
    """
    rows = np.asarray(block, dtype=np.int8).reshape(MAX_BOXES, RESULTS_BOX_FIELDS)[:count]
    out = np.zeros((rows.shape[0], 6), dtype=np.float32)
    half = np.float32(2.0)
    for i, r in enumerate(rows):
        x, y, w, h = dequantize_coords(r[:4])
        out[i] = (
            np.float32(r[5]),
            x - w / half,
            y - w / half,
            w,
            h,
            confidence_from_value(r[4]),
        )
    return out


def to_results_frame(
    detections: Sequence[Detection], pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
):  # noqa: ANN201
    """A ``protocol.spi.ResultsFrame`` carrying these boxes (quantized as
    :func:`encode_results_boxes` does) and ``pose`` (x, y, yaw).

    ``protocol.spi`` is imported here, not at module load: the detector does not need it.
    """
    from protocol import spi

    block = encode_results_boxes(detections)
    boxes = tuple(spi.Box(*(int(v) for v in row)) for row in block)
    return spi.ResultsFrame(boxes=boxes, pose=spi.Pose(*(float(v) for v in pose)))


def from_results_frame(frame: object) -> list[Detection]:
    """The non-empty boxes of a ``protocol.spi.ResultsFrame`` as detections."""
    block = np.array([b.as_tuple() for b in frame.boxes], dtype=np.int8)  # type: ignore[attr-defined]
    return decode_results_boxes(block)
