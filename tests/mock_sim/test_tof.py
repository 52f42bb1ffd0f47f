"""ToF ray casting against an independent brute-force ray/box intersection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.mock.sim import TofConfig, TofModel, cast_rays
from onboard_model.map import SemanticMap

RES = 0.05
ANGLES = np.array(
    [
        0.3926991,
        0.28049934,
        0.16829962,
        0.05609987,
        -0.05609987,
        -0.16829962,
        -0.28049934,
        -0.3926991,
    ],
    dtype=np.float32,
)
ORIGINS = {
    "ORIGIN_F": [0.015, 0.0, 0.0],
    "ORIGIN_R": [0.0, -0.015, -1.570796],
    "ORIGIN_B": [-0.015, 0.0, 3.141592],
    "ORIGIN_L": [0.0, 0.015, 1.570796],
}


def synthetic_map() -> SemanticMap:
    """A 4 m x 3 m room (80 x 60 cells) with border walls, a pillar and a diagonal wall."""
    h, w = 60, 80
    grid = np.ones((h, w), dtype=np.uint16)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 0
    grid[20:26, 50:54] = 0  # pillar
    for i in range(15):  # a staircase wall, full of corners
        grid[40 + i // 2, 10 + i] = 0
    return SemanticMap(
        grid=grid,
        edt=np.zeros((h, w), dtype=np.uint8),
        resolution=RES,
        origin_x=-1.0,
        origin_y=-0.5,
        angles=ANGLES,
        config=dict(ORIGINS),
        name="synthetic",
    )


def brute_force_distance(m: SemanticMap, x0: float, y0: float, theta: float) -> float:
    """Smallest t >= 0 at which the ray enters any non-free cell square (slab test)."""
    dx, dy = math.cos(theta), math.sin(theta)
    best = math.inf
    vs, us = np.nonzero((m.grid & 1) == 0)
    for u, v in zip(us, vs, strict=True):
        cx = m.origin_x + u * m.resolution
        cy = m.origin_y + (m.max_y - v) * m.resolution
        lo_x, hi_x = cx - m.resolution / 2, cx + m.resolution / 2
        lo_y, hi_y = cy - m.resolution / 2, cy + m.resolution / 2
        t_in, t_out = 0.0, math.inf
        ok = True
        for o, d, lo, hi in ((x0, dx, lo_x, hi_x), (y0, dy, lo_y, hi_y)):
            if abs(d) < 1e-15:
                if not lo <= o < hi:
                    ok = False
                continue
            a, b = (lo - o) / d, (hi - o) / d
            t_in, t_out = max(t_in, min(a, b)), min(t_out, max(a, b))
        if ok and t_in <= t_out and t_in < best:
            best = t_in
    return best


def brute_force_frame(m, x, y, z, yaw, ceiling=2.6):
    out = np.zeros(88)
    k = 0
    for sensor in ("F", "R", "B", "L"):
        ox, oy, mount = ORIGINS[f"ORIGIN_{sensor}"]
        sx = x + math.cos(yaw) * ox - math.sin(yaw) * oy
        sy = y + math.sin(yaw) * ox + math.cos(yaw) * oy
        rows = range(8) if sensor == "F" else (4,)
        for v in rows:
            tan_e = math.tan(float(ANGLES[7 - v]))
            for h in range(8):
                a = float(ANGLES[h])
                d_wall = brute_force_distance(m, sx, sy, yaw + mount + a) * math.cos(a)
                if tan_e < 0:
                    d_plane = z / -tan_e
                elif tan_e > 0:
                    d_plane = (ceiling - z) / tan_e
                else:
                    d_plane = math.inf
                out[k] = min(d_wall, d_plane)
                k += 1
    return out


@pytest.mark.parametrize(
    "pose",
    [(0.5, 0.5, 0.9, 0.0), (1.2, 1.0, 0.5, 2.1), (0.1, 1.3, 1.2, -0.7), (1.8, 0.2, 0.3, 3.0)],
)
def test_ranges_match_brute_force_ray_cast(pose):
    m = synthetic_map()
    tof = TofModel(m, TofConfig.ideal())
    got = tof.true_depths(*pose)
    want = brute_force_frame(m, *pose)
    assert got.shape == (88,)
    finite = np.isfinite(want)
    assert np.array_equal(np.isfinite(got), finite)
    np.testing.assert_allclose(got[finite], want[finite], atol=1e-9, rtol=1e-9)
    # millimetres in the frame: rounded depth, beyond 4 m no return
    mm = tof.measure(*pose)
    assert mm.dtype == np.uint16
    expect = np.where(finite & (want <= 4.0) & (want >= 0.02), np.round(want * 1000), 0)
    np.testing.assert_array_equal(mm, expect)


def test_random_rays_match_brute_force():
    m = synthetic_map()
    rng = np.random.default_rng(7)
    xs = rng.uniform(-0.9, 2.9, 60)
    ys = rng.uniform(-0.4, 2.4, 60)
    th = rng.uniform(-math.pi, math.pi, 60)
    got = cast_rays(m, xs, ys, th, 10.0)
    for x, y, t, g in zip(xs, ys, th, got, strict=True):
        if not m.is_free(x, y):
            assert g == 0.0
            continue
        assert g == pytest.approx(brute_force_distance(m, x, y, t), abs=1e-9)
    sampled = cast_rays(m, xs, ys, th, 10.0, step=0.002)
    assert np.nanmax(np.abs(sampled - got)) < 0.06  # approximate mode: close, not exact


def test_frame_order_front_grid_then_right_back_left_rows():
    m = synthetic_map()
    tof = TofModel(m, TofConfig.ideal(ceiling_m=100.0))
    # near the bottom wall (row 59: its upper edge at y = -0.5 + 1.5 cells) facing +x: the
    # right sensor (-y) is closest; depth along the axis = distance to the wall's plane
    x, y, z = 1.0, -0.2, 0.9
    d = tof.true_depths(x, y, z, 0.0)
    right, back, left = d[64:72], d[72:80], d[80:88]
    wall_edge = -0.5 + 1.5 * RES
    np.testing.assert_allclose(right, (y - 0.015) - wall_edge, atol=1e-6)  # mount: 1.570796
    assert np.all(right < back) and np.all(right < left)
    # front rows looking down see the floor at z / tan|e|, symmetric rows with a ceiling far up
    d = tof.true_depths(-0.5, 1.0, z, 0.0)  # the end wall is 3.4 m ahead
    assert d[0] == pytest.approx(z / math.tan(0.3926991), rel=1e-6)  # row 0 = angles[7]
    assert d[8] == pytest.approx(z / math.tan(0.28049934), rel=1e-6)  # less steeply down
    assert d[16] == pytest.approx(3.41, abs=1e-6)  # floor beyond the wall: the wall
    assert np.all(d[32:64:8] == d[32])  # rows 4..7 look up: the far wall, not the ceiling
    # column order: column 0 looks left (+angles[0]); facing +x with a wall ahead, turning
    # the drone to the left brings column 7 to where column 0 looked
    yaw_step = float(ANGLES[0] - ANGLES[7])
    a = tof.true_depths(0.5, 0.5, 0.9, 0.0)
    b = tof.true_depths(0.5, 0.5, 0.9, yaw_step)
    assert b[32 + 7] == pytest.approx(a[32 + 0], abs=0.015)  # the origin turns with it


def test_noise_dropouts_and_limits():
    m = synthetic_map()
    tof = TofModel(m, TofConfig(dropout=0.1))
    rng = np.random.default_rng(3)
    frames = np.array([tof.measure(0.5, 0.5, 0.9, 0.0, rng) for _ in range(300)])
    ideal = TofModel(m, TofConfig.ideal()).measure(0.5, 0.5, 0.9, 0.0)
    returns = ideal > 0
    zero_frac = (frames[:, returns] == 0).mean()
    assert 0.07 < zero_frac < 0.13
    got = frames[:, returns].astype(float)
    err = np.where(got > 0, got - ideal[returns], np.nan)
    assert abs(np.nanmean(err)) < 2.0  # unbiased, mm
    sigma = np.nanstd(err, axis=0)
    expect = 8.0 + 0.005 * ideal[returns]
    assert np.all(np.abs(sigma - expect) < 0.25 * expect)
    # long rays: nothing beyond 4 m
    lab = SemanticMap.lab()
    far = TofModel(lab, TofConfig.ideal()).true_depths(-1.0, 0.2, 0.9, 0.0)
    mm = TofModel(lab, TofConfig.ideal()).measure(-1.0, 0.2, 0.9, 0.0)
    assert np.all(mm[far > 4.0] == 0) and np.any(far > 4.0)


def test_lab_map_uses_its_config_geometry():
    lab = SemanticMap.lab()
    tof = TofModel(lab)
    assert tof.origins["R"] == tuple(lab.config["ORIGIN_R"])
    np.testing.assert_array_equal(tof.angles, lab.angles.astype(np.float64))
