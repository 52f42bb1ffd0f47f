"""Ground-side detector, one frame at a time on one onnxruntime thread: pre-processing (raw
VGA Bayer bytes → binned 256×256 RGB), inference (incl. the float conversion), post-processing
(threshold, NMS, MCL rows and RESULTS boxes). Target ≤ 6 ms per frame end to end."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from onboard_model import detpost, imageprep
from onboard_model.detector import Detector

WARMUP = 20
FRAMES = 300


def _vga_bayer_bytes(rgb: np.ndarray) -> bytes:
    # A 640×480 BGGR frame whose binning is the sample frame (top 240 rows): real image
    # content, so the post-processing sees real candidates.
    frame = np.zeros((480, 640), dtype=np.uint16)
    r, g, b = (rgb[:240, :, k].astype(np.uint16) << 2 for k in range(3))
    frame[0::2, 0:512:2] = b
    frame[0::2, 1:512:2] = g
    frame[1::2, 0:512:2] = g
    frame[1::2, 1:512:2] = r
    return frame.astype("<u2").tobytes()


def _sample_rgb() -> np.ndarray:
    # Benchmarks run from the repository; the sample frame lives with the tests.
    path = Path(__file__).resolve().parents[1] / "tests" / "data"
    data = (path / "sample_gap9_input_256x256_rgb.bin").read_bytes()
    return imageprep.gap9_rgb_from_bytes(data)


def _stats(ns: list[int]) -> str:
    ms = np.asarray(ns, dtype=np.float64) / 1e6
    return f"median {np.median(ms):6.3f} ms  p90 {np.percentile(ms, 90):6.3f} ms"


def main() -> None:
    rgb = _sample_rgb()
    raw = _vga_bayer_bytes(rgb)
    detector = Detector(threads=1)
    stages: dict[str, list[int]] = {
        "preprocess": [],
        "inference": [],
        "postprocess": [],
        "total": [],
    }
    n_boxes = 0
    for i in range(WARMUP + FRAMES):
        t0 = time.perf_counter_ns()
        net_input = imageprep.bin_bayer_bggr(imageprep.bayer10_from_bytes(raw, 640, 480))
        t1 = time.perf_counter_ns()
        output = detector.infer(net_input)
        t2 = time.perf_counter_ns()
        dets = detector.postprocess(output)
        detpost.mcl_rows(dets)
        detpost.encode_results_boxes(dets)
        t3 = time.perf_counter_ns()
        if i >= WARMUP:
            stages["preprocess"].append(t1 - t0)
            stages["inference"].append(t2 - t1)
            stages["postprocess"].append(t3 - t2)
            stages["total"].append(t3 - t0)
            n_boxes += len(dets)
    print(
        f"detector: {FRAMES} frames, VGA Bayer -> PicoYOLO (1 thread), {n_boxes / FRAMES:.1f} boxes/frame"
    )
    for name, ns in stages.items():
        print(f"  {name:<12} {_stats(ns)}")
    # onnxruntime alone on a prepared tensor, for the overhead of everything around it.
    tensor = (rgb.transpose(2, 0, 1)[None] / np.float32(255)).astype(np.float32)
    feed = {detector.input_name: tensor}
    bare = []
    for i in range(WARMUP + FRAMES):
        t0 = time.perf_counter_ns()
        detector.session.run([detector.output_name], feed)
        if i >= WARMUP:
            bare.append(time.perf_counter_ns() - t0)
    print(f"  {'ort alone':<12} {_stats(bare)}")
    total = np.median(np.asarray(stages["total"])) / 1e6
    print(f"  end to end: {1000 / total:.0f} frames/s (target <= 6 ms/frame)")


if __name__ == "__main__":
    main()
