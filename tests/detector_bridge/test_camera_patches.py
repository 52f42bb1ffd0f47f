"""The mock camera's ``object_style="patches"``: objects PicoYOLO detects with their class."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.mock.sim.camera import PATCH_REGIONS, Camera, CameraConfig, object_patch
from groundstation.mock.sim.patterns import make_pattern
from groundstation.mock.sim.simulation import default_start
from onboard_model.imageprep import network_input_from_stream
from onboard_model.map import SemanticMap


def test_style_is_checked_and_boxes_stay_the_default():
    assert CameraConfig().object_style == "boxes"
    with pytest.raises(ValueError):
        CameraConfig(object_style="textures")


def test_patches_are_regions_of_the_real_frame():
    for cls, (y1, y2, x1, x2, _) in PATCH_REGIONS.items():
        patch = object_patch(cls)
        assert patch is not None and patch.shape == (y2 - y1, x2 - x1, 3)
        assert not patch.flags.writeable and patch.std() > 10  # texture, not a flat colour
    assert object_patch(6) is None  # plant: no patch found, drawn as a flat box


def test_only_the_objects_pixels_change():
    lab = SemanticMap.lab()
    pose = make_pattern("tour", lab, default_start(lab)).pose_at(30.0)
    flat = Camera(lab, CameraConfig(width=320, height=240))
    patched = Camera(lab, CameraConfig(width=320, height=240, object_style="patches"))
    dets = flat.detect(*pose)
    assert len(dets)
    a, b = flat.render(*pose, dets), patched.render(*pose, dets)
    assert np.array_equal(flat.render(*pose), patched.render(*pose))  # no objects: same
    changed = np.any(a != b, axis=2)
    inside = np.zeros_like(changed)
    for row in dets:
        x1, y1, x2, y2 = (row[1:5] * 320 / 256).astype(int)
        inside[y1 : y2 + 1, x1 : x2 + 1] = True
    assert changed.any() and not (changed & ~inside).any()


def test_picoyolo_finds_the_tours_objects_in_patched_views(detector):
    """A coarse recall check over ten views of the lab tour (the full numbers are in
    docs/detector.md): most views with a large door, table or cabinet in front yield a box
    of that class over it."""
    lab = SemanticMap.lab()
    cam = Camera(lab, CameraConfig(object_style="patches"))
    tour = make_pattern("tour", lab, default_start(lab))
    found = objects = 0
    for t in np.linspace(5.0, 100.0, 10):
        x, y, z, yaw = tour.pose_at(float(t))
        dets = cam.detect(x, y, z, yaw)
        bpp, fmt, pixels = cam.encode(cam.render(x, y, z, yaw, dets))
        boxes = detector.detect(network_input_from_stream(fmt, 640, 480, bpp, pixels))
        for row in dets:
            cls = int(row[0])
            # MCL image -> network input: the firmware window is 0.8 of the view
            x1, y1, x2, y2 = np.clip(row[1:5] / 0.8, 0, [256, 240, 256, 240])
            if cls not in PATCH_REGIONS or (x2 - x1) * (y2 - y1) < 2000:
                continue
            objects += 1
            found += any(
                b.class_id == cls and b.x1 < (x1 + x2) / 2 < b.x2 and b.y1 < (y1 + y2) / 2 < b.y2
                for b in boxes
            )
    assert objects >= 5 and found >= objects // 2
