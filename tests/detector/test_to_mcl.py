"""Detector output feeding the onboard MCL model (onboard_model.mcl, if present)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onboard_model import detpost
from onboard_model.detector import Detector
from onboard_model.imageprep import load_network_input

mcl = pytest.importorskip("onboard_model.mcl")

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_gap9_input_256x256_rgb.bin"


@pytest.fixture(scope="module")
def sample_detections() -> list[detpost.Detection]:
    return Detector().detect(load_network_input(SAMPLE))


def test_firmware_live_rows_agree_with_the_models_deployed_rows(sample_detections):
    block = detpost.encode_results_boxes(sample_detections)
    n = len(sample_detections)
    ours = detpost.firmware_live_rows(block, n)
    theirs = mcl.detection_rows_from_results(block[:n], "deployed")
    assert np.array_equal(
        ours.view(np.uint32), np.asarray(theirs, dtype=np.float32).view(np.uint32)
    )


def test_sample_detections_reach_the_fuse_step(sample_detections):
    model = mcl.OnboardMcl(particle_num=256, seed=13)
    model.on_tof(100, [0.0, 0.0, 0.8, 0.0, 0.0, 0.0], [1500] * 88)
    rows = detpost.mcl_rows(sample_detections)
    events = model.on_detections(150.0, rows)
    assert [e.kind for e in events] == ["fuse", "resample"]
    # fuse reports detNum: the count our detection row carries.
    assert events[0].aux == len(sample_detections)
    assert detpost.mcl_detection_row(sample_detections, 150.0)[1] == len(sample_detections)
