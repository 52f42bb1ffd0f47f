"""Camera detections through the firmware's intrinsics, and the rendered image."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from groundstation.mock.sim import Camera, CameraConfig, pack_boxes, unpack_boxes
from groundstation.mock.sim.camera import DEFAULT_K_INV, NET_H, NET_W, bayer_bggr10
from onboard_model.map import SemanticMap

RES = 0.05
K = DEFAULT_K_INV


def room_with_sink(wall_between: bool = False, object_x_cell: int = 50) -> SemanticMap:
    """8 m x 3 m room; a 'sink' (class 0) strip of 5 cells at y 0.4..0.6 (free cells)."""
    h, w = 60, 160
    grid = np.ones((h, w), dtype=np.uint16)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 0
    m = SemanticMap(grid, np.zeros((h, w), np.uint8), RES, -0.5, -0.5, name="room")
    vs = [m.max_y - round((y + 0.5) / RES) for y in (0.4, 0.45, 0.5, 0.55, 0.6)]
    for v in vs:
        grid[v, object_x_cell] |= 1 << 1  # class 0 -> bit 1
    if wall_between:
        grid[vs[0] - 3 : vs[-1] + 4, 35] = 0
    return m


def expected_u(tan_beta: float) -> float:
    return (-tan_beta - K[2]) / K[0]


def expected_v(tan_e: float) -> float:
    return (-tan_e - K[5]) / K[4]


def test_detects_a_known_object_where_the_intrinsics_put_it():
    m = room_with_sink()
    cam = Camera(m, CameraConfig(min_visible_cells=1))
    x_obj = m.cell_to_world(50, 0)[0]  # 2.0 m
    assert x_obj == pytest.approx(2.0)
    pose = (0.5, 0.5, 0.9, 0.0)
    dets = cam.detect(*pose)
    assert dets.dtype == np.float32 and dets.shape == (1, 6)
    cls, x1, y1, x2, y2, conf = dets[0]
    fwd = x_obj - pose[0]
    assert cls == 0 and conf == 1.0
    assert x1 == pytest.approx(expected_u((0.625 - 0.5) / fwd), abs=1e-3)
    assert x2 == pytest.approx(expected_u((0.375 - 0.5) / fwd), abs=1e-3)
    # sink: 0.8 .. 1.0 m high, seen from 0.9 m
    assert y1 == pytest.approx(expected_v((1.0 - 0.9) / fwd), abs=1e-3)
    assert y2 == pytest.approx(expected_v((0.8 - 0.9) / fwd), abs=1e-3)
    # the firmware's uv2camera turns the box centre back into the bearing of the object
    cu = 0.5 * (x1 + x2)
    bearing = math.atan(-(cu * K[0] + K[2]))
    assert abs(bearing) < 0.01


def test_bearing_moves_the_box_and_fov_limits_it():
    m = room_with_sink()
    cam = Camera(m, CameraConfig(min_visible_cells=1))
    # turning left (positive yaw) moves the object to the right of the image
    d0 = cam.detect(0.5, 0.5, 0.9, 0.0)[0]
    d1 = cam.detect(0.5, 0.5, 0.9, 0.1)[0]
    assert d1[1] > d0[1] and d1[3] > d0[3]
    # the field of view is about -12.9 .. +11.7 degrees
    assert cam.detect(0.5, 0.5, 0.9, math.radians(30)).shape == (0, 6)
    assert cam.detect(0.5, 0.5, 0.9, math.radians(-30)).shape == (0, 6)
    # partly out of view: clamped to the image
    part = cam.detect(0.5, 0.5, 0.9, math.radians(-14))
    assert part.shape == (1, 6) and part[0, 1] == 0.0


def test_occlusion_and_range():
    cam = Camera(room_with_sink(wall_between=True), CameraConfig(min_visible_cells=1))
    assert cam.detect(0.5, 0.5, 0.9, 0.0).shape == (0, 6)
    far = Camera(room_with_sink(object_x_cell=130), CameraConfig(min_visible_cells=1))
    assert far.detect(0.5, 0.5, 0.9, 0.0).shape == (0, 6)  # 6 m away > 5 m
    assert far.detect(1.6, 0.5, 0.9, 0.0).shape == (1, 6)  # 4.9 m


def test_noisy_detections_are_seeded_and_bounded():
    m = room_with_sink()
    cam = Camera(m, CameraConfig(min_visible_cells=1, false_positive_rate=0.5))
    a = [cam.detect(0.5, 0.5, 0.9, 0.0, np.random.default_rng(5)) for _ in range(3)]
    assert all(np.array_equal(a[0], x) for x in a)
    rng = np.random.default_rng(1)
    for _ in range(50):
        d = cam.detect(0.5, 0.5, 0.9, 0.0, rng)
        assert np.all(d[:, 1] <= d[:, 3]) and np.all(d[:, 2] <= d[:, 4])
        assert np.all((d[:, 1:5] >= 0) & (d[:, 1:5] <= [NET_W, NET_H, NET_W, NET_H]))
        assert np.all(np.diff(d[:, 5]) <= 0)  # sorted by confidence
        # never the box that makes the firmware read past its grid
        assert not np.any((d[:, 3] >= 236) & (d[:, 4] >= 189))


def test_lab_map_objects_are_connected_components():
    lab = SemanticMap.lab()
    cam = Camera(lab)
    classes = {o.class_id for o in cam.objects}
    assert classes == {l for l in range(13) if lab.class_mask(l).any()}
    for o in cam.objects:  # outline cells of one class, each on a cell of that class
        u, v = lab.world_to_cell(o.xs, o.ys)
        assert np.all(lab.grid[v, u] & (1 << (o.class_id + 1)))
    # one object per 8-connected component; only its outline is kept
    table = lab.class_mask(4)
    n_components, _ = cv2.connectedComponents(table.astype(np.uint8), connectivity=8)
    tables = [o for o in cam.objects if o.class_id == 4]
    assert len(tables) == n_components - 1
    assert sum(o.xs.size for o in tables) < table.sum()


def test_render_and_encodings():
    m = room_with_sink()
    cam = Camera(m, CameraConfig(width=320, height=240))
    dets = cam.detect(0.5, 0.5, 0.9, 0.0)
    img = cam.render(0.5, 0.5, 0.9, 0.0, dets)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # floor at the bottom, the object's colour inside its box
    assert not np.array_equal(img[-1, 160], img[0, 160])
    cx = int(0.5 * (dets[0, 1] + dets[0, 3]) * 320 / NET_W)
    cy = int(0.5 * (dets[0, 2] + dets[0, 4]) * 240 / NET_H)
    assert tuple(img[cy, cx]) == (200, 200, 40)
    bpp, fmt, raw = cam.encode(img)
    assert (bpp, fmt, len(raw)) == (2, 0, 320 * 240 * 2)
    words = np.frombuffer(raw, "<u2")
    assert words.max() < 1024
    jcam = Camera(m, CameraConfig(width=320, height=240, image_format="jpeg"))
    bpp, fmt, jpg = jcam.encode(img)
    assert (bpp, fmt) == (1, 1) and jpg[:2] == b"\xff\xd8"
    decoded = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (240, 320, 3)


def test_bayer_bggr_layout():
    img = np.zeros((4, 6, 3), np.uint8)
    img[...] = (10, 20, 30)  # B, G, R
    b = bayer_bggr10(img)
    assert b[0, 0] == 40 and b[0, 1] == 80 and b[1, 0] == 80 and b[1, 1] == 120
    # OpenCV names Bayer patterns after the second row and column, so standard BGGR (blue
    # top-left) is its "BayerRG"; demosaicing gives the colour back
    rgb = cv2.cvtColor((b >> 2).astype(np.uint8), cv2.COLOR_BayerRG2BGR)
    assert tuple(rgb[2, 2]) == (10, 20, 30)


def test_results_box_packing_round_trip():
    dets = np.array(
        [[4, 20.0, 30.0, 120.0, 100.0, 0.9], [1, 200.0, 10.0, 250.0, 180.0, 0.6]], np.float32
    )
    boxes = pack_boxes(dets)
    assert boxes.dtype == np.int8 and boxes.shape == (5, 6)
    assert list(boxes[0]) == [17, 16, 24, 17, 114, 4]  # centre 70,65 / 4.149 ...; 0.9 * 127
    assert not boxes[2:].any()
    back = unpack_boxes(boxes)
    assert back.shape == (2, 6)
    np.testing.assert_allclose(back[:, 1:5], dets[:, 1:5], atol=4.15)
    np.testing.assert_allclose(back[:, 5], dets[:, 5], atol=0.005)
    assert pack_boxes(np.tile(dets, (4, 1))).shape == (5, 6)  # at most 5
