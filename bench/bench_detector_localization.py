"""Measurement (not a test): does the model localize the mock drone with the ground detector?

Steps the deterministic mock tour offline (``bench.make_recording``'s packet generator, no
sockets, no wall clock) with full-size Bayer images rendered with ``object_style``, feeds
the packets through the real decoder, ModelStage and a synchronous DetectorStage, and
compares every model pose with the simulation's true pose. Also prints the detector's
recall on the rendered views.

    .venv/bin/python -m bench.bench_detector_localization --detector ground
    .venv/bin/python -m bench.bench_detector_localization --detector onboard
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from bench.make_recording import RecordingSpec, TourGenerator
from groundstation.core import CoreLoop
from groundstation.decoding import SessionDecoder
from groundstation.detector_stage import DetectorStage, GroundDetections
from groundstation.messages import Decoded, ModelPose
from groundstation.mock.sim import CameraConfig, Gap9Config, SimConfig
from groundstation.model_stage import ModelConfig, ModelStage
from onboard_model.map import SemanticMap


@dataclass(frozen=True)
class BayerSpec(RecordingSpec):
    object_style: str = "patches"
    image_format: str = "bayer"

    def sim_config(self) -> SimConfig:
        camera = CameraConfig(object_style=self.object_style, image_format=self.image_format)
        return SimConfig(seed=self.seed, camera=camera, gap9=Gap9Config(mcl=False))


class Truth:
    """Model poses against the simulation's true pose at the same moment."""

    def __init__(self, gen: TourGenerator) -> None:
        self.gen = gen
        self.errors: list[tuple[float, float]] = []  # (sim time, metres)
        self.hits = self.objects = self.boxes = self.correct = 0

    def on_raw(self, pkt: object) -> None:
        pass

    def close(self) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        p = msg.payload
        sim = self.gen.sim
        if isinstance(p, ModelPose):
            s = sim.true_state()
            self.errors.append((sim.t, math.hypot(p.x - s.x, p.y - s.y)))
        elif isinstance(p, GroundDetections):
            s = sim.true_state()
            truth = sim.camera.detect(s.x, s.y, s.z, s.yaw)  # what is in view now
            targets = [(int(d[0]), np.clip(d[1:5] / p.x_scale, 0, 256)) for d in truth]
            targets = [(c, b) for c, b in targets if (b[2] - b[0]) * (b[3] - b[1]) >= 300]
            found = [(d.class_id, (d.x1, d.y1, d.x2, d.y2)) for d in p.detections]
            self.objects += len(targets)
            self.hits += sum(any(c == k and _iou(b, f) > 0.3 for k, f in found) for c, b in targets)
            self.boxes += len(found)
            self.correct += sum(
                any(c == k and _iou(b, f) > 0.3 for c, b in targets) for k, f in found
            )


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / u if u > 0 else 0.0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--detector", choices=("ground", "onboard", "off"), default="ground")
    p.add_argument("--duration", type=float, default=105.0, help="sim seconds (a lap: 101)")
    p.add_argument("--particles", type=int, default=4096)
    p.add_argument("--style", choices=("boxes", "patches"), default="patches")
    p.add_argument("--image-format", choices=("bayer", "jpeg"), default="bayer")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    spec = BayerSpec(duration_s=a.duration, seed=a.seed, object_style=a.style,
                     image_format=a.image_format, wifi_bytes_per_s=50e6)  # fmt: skip
    gen = TourGenerator(spec, SemanticMap.lab())
    model = ModelStage.create(
        gen.map, ModelConfig(particle_num=a.particles, fuse_results=a.detector == "onboard")
    )
    procs: list = [model]
    stage = None
    if a.detector == "ground":
        stage = DetectorStage(model=model, synchronous=True)
        procs.append(stage)
    truth = Truth(gen)
    loop = CoreLoop([truth], SessionDecoder(), processors=procs)
    wall = time.perf_counter()
    for pkt in gen:
        loop.process(pkt)
    wall = time.perf_counter() - wall
    e = np.array(truth.errors)
    print(
        f"detector {a.detector}, {a.style} {a.image_format}, {a.duration:.0f} s sim in {wall:.0f} s"
    )
    if stage is not None:
        s = stage.summary()
        print(f"  detector: {s['inferred']} images, {s['boxes']} boxes, fused {s['fused']}, "
              f"inference {s.get('inference_ms')}")  # fmt: skip
        print(f"  recall {truth.hits}/{truth.objects} = {truth.hits / max(truth.objects, 1):.2f}, "
              f"precision {truth.correct}/{truth.boxes} = {truth.correct / max(truth.boxes, 1):.2f}")  # fmt: skip
    if e.size:
        t, err = e[:, 0], e[:, 1]
        for lo in range(0, int(t[-1]) + 1, 20):
            hi = lo + 20
            sel = (t >= lo) & (t < hi)
            if sel.any():
                print(f"  t {lo:3d}-{hi:3d} s: median error {np.median(err[sel]):.2f} m, "
                      f"< 0.5 m {np.mean(err[sel] < 0.5):.0%}")  # fmt: skip
        late = t >= min(40.0, float(t[-1]))
        print(f"  after {min(40.0, float(t[-1])):.0f} s: median {np.median(err[late]):.2f} m, p90 {np.percentile(err[late], 90):.2f} m, "
              f"< 0.5 m {np.mean(err[late] < 0.5):.0%}; final {err[-1]:.2f} m")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
