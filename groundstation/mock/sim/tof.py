"""Four VL53L5CX 8x8 ToF sensors by ray casting on the semantic map.

Geometry (the firmware's, FORMAT.md §8 and §10): sensor ``s`` sits at ``ORIGIN_s = (ox, oy,
mount_yaw)`` in the body frame (map config ``ORIGIN_F/R/B/L``); column ``h`` of its grid looks
at horizontal angle ``angles[h]`` from the sensor axis, row ``v`` at elevation ``angles[7 - v]``
(so a pixel's direction is ``(1, tan angles[h], tan angles[7 - v])``). A range is the depth
along the sensor axis (the ``x`` of that direction), which is what the MCL's ``scan2XY`` /
``scan2XYZ`` assume.

Walls are the map's non-free cells, floor to ceiling. The front sensor reports its whole
8x8 grid, whose rows also see the floor (at ``z / tan|e|``) and the ceiling; the right, back
and left sensors report their middle row (row 4, what the STM32 app copies with ``+ 32``).

Output: 88 uint16 millimetres in TOF_MEASUREMENT order (front 8x8 row-major, right 8,
back 8, left 8). 0 means no return: beyond ``max_range_m``, below ``min_range_m``, or a
random dropout. Noise is Gaussian with sigma = ``noise_sigma_m + noise_rel * depth``.

Ray casting is vectorised: all horizontal rays (32 distinct azimuths: the front grid's
columns share them) traverse the grid together, one cell boundary per iteration (exact);
sampling at a fixed step is available for cheaper, approximate casts (the camera render).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard_model.map import SemanticMap

SENSORS = ("F", "R", "B", "L")
DEFAULT_ANGLES = np.array(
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
DEFAULT_ORIGINS = {
    "F": (0.015, 0.0, 0.0),
    "R": (0.0, -0.015, -1.570796),
    "B": (-0.015, 0.0, 3.141592),
    "L": (0.0, 0.015, 1.570796),
}
SIDE_ROW = 4  # the row of the right/back/left grids the STM32 forwards


@dataclass(frozen=True)
class TofConfig:
    max_range_m: float = 4.0
    min_range_m: float = 0.02
    noise_sigma_m: float = 0.008
    noise_rel: float = 0.005
    dropout: float = 0.05
    ceiling_m: float = 2.6
    step_m: float | None = None  # None: exact grid traversal; metres: sampled rays

    @staticmethod
    def ideal(**overrides) -> TofConfig:
        """No noise and no dropouts (for tests against an exact ray cast)."""
        base = dict(noise_sigma_m=0.0, noise_rel=0.0, dropout=0.0)
        base.update(overrides)
        return TofConfig(**base)


def cast_rays(
    semantic_map: SemanticMap,
    x0: np.ndarray,
    y0: np.ndarray,
    theta: np.ndarray,
    max_dist: float,
    step: float | None = None,
) -> np.ndarray:
    """Horizontal distance from (x0, y0) along heading ``theta`` to the first non-free cell.

    Arrays broadcast together. Leaving the map counts as a hit. Returns ``inf`` where
    nothing is hit within ``max_dist``; a ray starting in a non-free cell returns 0.
    Cells are the squares the firmware's world2map rounds to (centre +- half a cell).
    ``step=None``: exact grid traversal (DDA), all rays advanced together one cell
    boundary per iteration. ``step`` in metres: sample every ``step`` along the rays at once
    (cheaper for long rays; error below ``step / 2``, may clip a corner).
    """
    x0, y0, theta = np.broadcast_arrays(
        np.asarray(x0, np.float64), np.asarray(y0, np.float64), np.asarray(theta, np.float64)
    )
    shape = x0.shape
    x0, y0, theta = x0.reshape(-1), y0.reshape(-1), theta.reshape(-1)
    if step is None:
        dist = _cast_dda(semantic_map, x0, y0, theta, max_dist)
    else:
        dist = _cast_sampled(semantic_map, x0, y0, theta, max_dist, step)
    return dist.reshape(shape)


def _blocked(semantic_map: SemanticMap, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    inside = (u >= 0) & (u < semantic_map.max_x) & (v >= 0) & (v < semantic_map.max_y)
    free = np.zeros(u.shape, dtype=bool)
    free[inside] = (semantic_map.grid[v[inside], u[inside]] & 1) != 0
    return ~free


def _cast_dda(semantic_map, x0, y0, theta, max_dist) -> np.ndarray:
    res = semantic_map.resolution
    # grid coordinates in which cell u spans [u, u + 1) and row index k spans [k, k + 1)
    gx = (x0 - semantic_map.origin_x) / res + 0.5
    gy = (y0 - semantic_map.origin_y) / res + 0.5
    dx, dy = np.cos(theta), np.sin(theta)
    u = np.floor(gx).astype(np.int64)
    k = np.floor(gy).astype(np.int64)
    step_u = np.where(dx > 0, 1, -1)
    step_k = np.where(dy > 0, 1, -1)
    with np.errstate(divide="ignore"):
        t_dx = np.where(dx != 0, 1.0 / np.abs(dx), np.inf)
        t_dy = np.where(dy != 0, 1.0 / np.abs(dy), np.inf)
    t_next_x = np.where(dx > 0, (u + 1 - gx) * t_dx, np.where(dx < 0, (gx - u) * t_dx, np.inf))
    t_next_y = np.where(dy > 0, (k + 1 - gy) * t_dy, np.where(dy < 0, (gy - k) * t_dy, np.inf))
    t = np.zeros_like(gx)
    dist = np.full(gx.shape, np.inf)
    active = np.ones(gx.shape, dtype=bool)
    t_limit = max_dist / res
    max_y = semantic_map.max_y
    while True:
        hit = active & _blocked(semantic_map, u, max_y - k)
        dist[hit] = t[hit] * res
        active &= ~hit
        go_x = t_next_x < t_next_y
        t = np.where(go_x, t_next_x, t_next_y)
        active &= t <= t_limit
        if not active.any():
            break
        u = np.where(go_x, u + step_u, u)
        k = np.where(go_x, k, k + step_k)
        t_next_x = np.where(go_x, t_next_x + t_dx, t_next_x)
        t_next_y = np.where(go_x, t_next_y, t_next_y + t_dy)
    dist[dist > max_dist] = np.inf
    return dist


def _cast_sampled(semantic_map, x0, y0, theta, max_dist, step) -> np.ndarray:
    n = int(math.ceil(max_dist / step)) + 1
    s = np.arange(n, dtype=np.float64) * step
    xs = x0[:, None] + np.cos(theta)[:, None] * s
    ys = y0[:, None] + np.sin(theta)[:, None] * s
    res = semantic_map.resolution
    u = np.floor((xs - semantic_map.origin_x) / res + 0.5).astype(np.int64)
    v = semantic_map.max_y - np.floor((ys - semantic_map.origin_y) / res + 0.5).astype(np.int64)
    blocked = _blocked(semantic_map, u, v)
    first = np.argmax(blocked, axis=1)
    dist = np.where(first == 0, 0.0, (first - 0.5) * step)
    return np.where(blocked.any(axis=1), dist, np.inf)


class TofModel:
    """Measures the 88 ranges of one TOF_MEASUREMENT frame from a true pose."""

    def __init__(self, semantic_map: SemanticMap, config: TofConfig | None = None) -> None:
        self.map = semantic_map
        self.config = config or TofConfig()
        angles = semantic_map.angles if semantic_map.angles is not None else DEFAULT_ANGLES
        self.angles = np.asarray(angles, dtype=np.float64)
        cfg = semantic_map.config or {}
        self.origins = {
            s: tuple(float(a) for a in cfg.get(f"ORIGIN_{s}", DEFAULT_ORIGINS[s])) for s in SENSORS
        }
        # per horizontal ray: body-frame origin, mount yaw, in-sensor angle (F columns, R, B, L)
        ox, oy, az, inner = [], [], [], []
        for s in SENSORS:
            o = self.origins[s]
            for h in range(8):
                ox.append(o[0])
                oy.append(o[1])
                az.append(o[2] + self.angles[h])
                inner.append(self.angles[h])
        self._ray_ox = np.array(ox)
        self._ray_oy = np.array(oy)
        self._ray_az = np.array(az)
        self._ray_cos_inner = np.cos(np.array(inner))
        # elevation of each front row v: angles[7 - v]
        self._tan_front_rows = np.tan(self.angles[::-1])
        self._tan_side_row = math.tan(self.angles[7 - SIDE_ROW])

    def wall_depths(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Depth (m, along each sensor's axis) to the walls for the 32 horizontal rays, inf if
        none within range; order: front columns 0..7, right, back, left."""
        c, s = math.cos(yaw), math.sin(yaw)
        wx = x + c * self._ray_ox - s * self._ray_oy
        wy = y + s * self._ray_ox + c * self._ray_oy
        max_h = self.config.max_range_m / float(np.min(self._ray_cos_inner)) + 0.01
        r = cast_rays(self.map, wx, wy, yaw + self._ray_az, max_h, self.config.step_m)
        return r * self._ray_cos_inner

    def true_depths(self, x: float, y: float, z: float, yaw: float) -> np.ndarray:
        """Noise-free depths (m) of the 88 pixels in frame order; inf = nothing hit."""
        walls = self.wall_depths(x, y, yaw)
        ceiling = self.config.ceiling_m
        front = np.empty((8, 8))
        for v in range(8):
            front[v] = np.minimum(walls[:8], _plane_depth(z, self._tan_front_rows[v], ceiling))
        side_plane = _plane_depth(z, self._tan_side_row, ceiling)
        sides = np.minimum(walls[8:], side_plane)
        return np.concatenate([front.reshape(-1), sides])

    def measure(
        self, x: float, y: float, z: float, yaw: float, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """The 88 ranges in mm (uint16) with noise, dropouts and the sensor's limits."""
        cfg = self.config
        d = self.true_depths(x, y, z, yaw)
        finite = np.isfinite(d)
        d = np.where(finite, d, 0.0)
        if rng is not None and (cfg.noise_sigma_m > 0 or cfg.noise_rel > 0):
            sigma = cfg.noise_sigma_m + cfg.noise_rel * d
            d = d + sigma * rng.standard_normal(d.shape)
        mm = np.round(d * 1000.0)
        valid = finite & (mm >= cfg.min_range_m * 1000.0) & (mm <= cfg.max_range_m * 1000.0)
        if rng is not None and cfg.dropout > 0:
            valid &= rng.random(d.shape) >= cfg.dropout
        return np.where(valid, mm, 0).astype(np.uint16)


def _plane_depth(z: float, tan_e: float, ceiling: float) -> float:
    """Depth along the axis at which a ray of elevation tangent ``tan_e`` meets floor or
    ceiling from height ``z``."""
    if tan_e < 0:
        return z / -tan_e
    if tan_e > 0:
        return max(ceiling - z, 0.0) / tan_e
    return math.inf
