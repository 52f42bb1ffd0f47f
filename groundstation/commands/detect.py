"""``groundstation detect IMAGE``: run the ground-side PicoYOLO detector on one image and
print one JSON line per box (corners in 256×256 network-input pixels)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from onboard_model import detpost, imageprep

DRAW_SCALE = 2  # the 256-px input is small; draw on an upscaled copy so labels stay legible


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "detect",
        help="run the PicoYOLO detector on an image",
        description=(
            "Run the ground-side PicoYOLO detector (onnxruntime, the GAP9's pre- and "
            "post-processing) on one image. Prints one JSON object per box: class_id, class, "
            "confidence and x1, y1, x2, y2 in pixels of the 256x256 network input."
        ),
    )
    p.add_argument("image", type=Path, help="image file")
    p.add_argument(
        "--format",
        choices=imageprep.FORMATS,
        default=None,
        help="gap9-rgb: 256x256x3 RGB bytes as the GAP9 feeds its network; bayer10: raw "
        "BGGR sensor words (16-bit LE), binned like the firmware; jpeg/png: stretched to "
        "256x256 (default: guess from the content, size and extension)",
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=detpost.SCORE_THRESHOLD,
        help="score threshold, boxes strictly above it are kept (default 0.2, the firmware's)",
    )
    p.add_argument("--draw", type=Path, metavar="OUT.png", help="write the boxes over the input")
    p.add_argument("--model", type=Path, help="ONNX model (default: the packaged picoyolo.onnx)")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default 1)")
    p.add_argument(
        "--bayer-width", type=int, default=imageprep.VGA_WIDTH, help="bayer10 row length (640)"
    )
    p.add_argument(
        "--firmware-quantized",
        action="store_true",
        help="put scores and boxes on the GAP9's output grids before thresholding and NMS",
    )
    p.set_defaults(func=run)


def _fail(message: str) -> int:
    sys.stderr.write(f"groundstation detect: error: {message}\n")
    return 1


def draw_detections(
    rgb: np.ndarray, detections: Sequence[detpost.Detection], class_names: Sequence[str]
) -> np.ndarray:
    """A BGR picture of the network input with the boxes drawn, upscaled ×DRAW_SCALE."""
    s = DRAW_SCALE
    img = cv2.resize(
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST
    )
    for d in detections:
        color = tuple(int(c) for c in cv2.applyColorMap(np.uint8([[d.class_id * 19]]), 2)[0, 0])
        p1 = (int(round(d.x1 * s)), int(round(d.y1 * s)))
        p2 = (int(round(d.x2 * s)), int(round(d.y2 * s)))
        cv2.rectangle(img, p1, p2, color, 2)
        name = class_names[d.class_id] if 0 <= d.class_id < len(class_names) else "?"
        label = f"{name} {d.confidence:.2f}"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        x = min(max(p1[0], 0), img.shape[1] - tw)
        y = max(p1[1], th + 4)
        cv2.rectangle(img, (x, y - th - 4), (x + tw, y), color, cv2.FILLED)
        cv2.putText(
            img, label, (x, y - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA
        )
    return img


def run(args: argparse.Namespace) -> int:
    if not 0.0 <= args.threshold < 1.0:
        return _fail(f"--threshold must be in [0, 1), got {args.threshold}")
    if args.threads < 1:
        return _fail(f"--threads must be >= 1, got {args.threads}")
    try:
        rgb = imageprep.load_network_input(args.image, args.format, bayer_width=args.bayer_width)
    except imageprep.ImageError as exc:
        return _fail(str(exc))

    # Imported here so that `groundstation --help` does not load onnxruntime.
    from onboard_model.detector import Detector

    try:
        detector = Detector(
            args.model, threads=args.threads, firmware_quantized=args.firmware_quantized
        )
    except Exception as exc:  # onnxruntime raises its own exception types for bad models
        return _fail(f"cannot load model {args.model}: {exc}")
    detections = detector.detect(rgb, threshold=args.threshold)
    for d in detections:
        sys.stdout.write(json.dumps(d.to_json(detector.class_names)) + "\n")
    sys.stdout.flush()
    if args.draw is not None:
        picture = draw_detections(rgb, detections, detector.class_names)
        try:
            ok = cv2.imwrite(str(args.draw), picture)
        except cv2.error as exc:
            return _fail(f"cannot write {args.draw}: {exc}")
        if not ok:
            return _fail(f"cannot write {args.draw}")
    return 0
