"""``groundstation detect`` end to end, as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_gap9_input_256x256_rgb.bin"
KEYS = {"class_id", "class", "confidence", "x1", "y1", "x2", "y2"}


def detect(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "groundstation", "detect", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_sample_frame_prints_json_lines_and_draws(tmp_path: Path):
    out_png = tmp_path / "boxes.png"
    res = detect(SAMPLE, "--draw", out_png)
    assert res.returncode == 0, res.stderr
    boxes = [json.loads(line) for line in res.stdout.splitlines()]
    assert 1 <= len(boxes) <= 5
    assert all(set(b) == KEYS for b in boxes)
    assert {(10, "chair"), (7, "drawers")} <= {(b["class_id"], b["class"]) for b in boxes}
    assert all(b["x1"] < b["x2"] and b["y1"] < b["y2"] and b["confidence"] > 0.2 for b in boxes)
    picture = cv2.imread(str(out_png))
    assert picture is not None and picture.shape == (512, 512, 3)


def test_png_of_another_size_and_threshold(tmp_path: Path):
    rgb = np.fromfile(SAMPLE, dtype=np.uint8).reshape(256, 256, 3)
    small = cv2.resize(rgb, (256, 192), interpolation=cv2.INTER_AREA)  # like a 256×192 frame
    png = tmp_path / "frame.png"
    assert cv2.imwrite(str(png), cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
    res = detect(png, "--format", "png")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip(), "expected boxes on the stretched sample frame"
    res = detect(SAMPLE, "--threshold", "0.95")
    assert res.returncode == 0 and res.stdout == ""


def test_unreadable_inputs_fail_clearly(tmp_path: Path):
    res = detect(tmp_path / "missing.bin")
    assert res.returncode == 1 and "No such file" in res.stderr and res.stdout == ""
    junk = tmp_path / "junk.dat"
    junk.write_bytes(b"not an image")
    res = detect(junk)
    assert res.returncode == 1 and "--format" in res.stderr
    res = detect(SAMPLE, "--format", "bayer10")  # 196608 bytes is not whole 640-word rows
    assert res.returncode == 1 and "error" in res.stderr
