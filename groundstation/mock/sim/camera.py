"""The GAP9 deck's camera: detections of the map's semantic objects and a rendered image.

Objects are the connected components (8-connectivity) of each class bit of the map. A
component is detected when some of its cells are in the horizontal field of view, within
``max_range_m`` and in line of sight (no non-free cell on the straight line from the camera).
Boxes live in the 256x192 network input and use the intrinsics the firmware inverts
(``k_inv`` of the map config, FORMAT.md §8/§10): a bearing ``beta`` (positive to the left)
maps to ``u = (-tan(beta) - k_inv[2]) / k_inv[0]`` and an elevation ``e`` (positive up) to
``v = (-tan(e) - k_inv[5]) / k_inv[4]``; the field of view is ``u`` in [0, 256], about
-12.9 deg .. +11.7 deg. The vertical extent of a box comes from a per-class height range
(:data:`CLASS_HEIGHTS`) at the depth of the object's nearest visible cell.

The image is a simple ray-cast rendering (floor, walls shaded by distance, ceiling) with the
detected objects drawn as filled boxes in class colours; it is encoded as raw Bayer BGGR with
10 bits in 16-bit words, or as JPEG via OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from onboard_model.map import SemanticMap

from .tof import cast_rays

NET_W = 256
NET_H = 192
DEFAULT_K_INV = (0.00170269, 0.0, -0.20700302, 0.0, 0.0016986, -0.14943851, 0.0, 0.0, 1.0)
FORMAT_BAYER = 0
FORMAT_JPEG = 1

# (bottom, top) height in metres of each class, for the vertical extent of boxes
CLASS_HEIGHTS: tuple[tuple[float, float], ...] = (
    (0.80, 1.00),  # sink
    (0.00, 2.00),  # door
    (0.00, 1.80),  # fridge
    (0.90, 2.00),  # board
    (0.00, 0.75),  # table
    (0.00, 0.40),  # box
    (0.00, 1.00),  # plant
    (0.00, 0.80),  # drawers
    (0.00, 0.80),  # sofa
    (0.00, 1.90),  # cabinet
    (0.00, 0.90),  # chair
    (0.10, 0.60),  # extinguisher
    (0.00, 1.75),  # person
)
CLASS_COLOURS_BGR: tuple[tuple[int, int, int], ...] = (
    (200, 200, 40), (40, 120, 230), (230, 230, 230), (40, 200, 40), (30, 90, 160),
    (60, 160, 200), (20, 160, 20), (140, 60, 140), (160, 60, 60), (100, 100, 180),
    (60, 60, 200), (20, 20, 230), (180, 140, 220),
)  # fmt: skip


@dataclass(frozen=True)
class CameraConfig:
    rate_hz: float = 5.0
    latency_s: float = 0.06  # exposure end -> detections (and the GAP9's RESULTS) ready
    width: int = 640
    height: int = 480
    image_format: str = "bayer"  # "bayer" (BGGR 10-bit in 16) or "jpeg"
    jpeg_quality: int = 80
    render: bool = True  # False: no pixels (detections only; saves CPU)
    max_range_m: float = 5.0
    min_visible_cells: int = 2
    box_jitter_px: float = 1.5
    confidence: tuple[float, float] = (0.5, 0.95)
    miss_probability: float = 0.0
    false_positive_rate: float = 0.0  # expected false detections per frame
    max_detections: int = 10
    class_heights: tuple[tuple[float, float], ...] = field(default=CLASS_HEIGHTS)


@dataclass(frozen=True, eq=False)
class SemanticObject:
    class_id: int
    xs: np.ndarray  # world x of the centres of the component's outline cells
    ys: np.ndarray


@dataclass(frozen=True)
class VisibleObject:
    """Noise-free view of one object: its box in the 256x192 image and distance."""

    class_id: int
    x1: float
    y1: float
    x2: float
    y2: float
    distance: float


def find_objects(semantic_map: SemanticMap) -> list[SemanticObject]:
    """Connected components of every class bit of the map, as their outline cells."""
    objects = []
    for l in range(len(semantic_map.class_names)):
        mask = semantic_map.class_mask(l).astype(np.uint8)
        if not mask.any():
            continue
        n, labels = cv2.connectedComponents(mask, connectivity=8)
        # only the outline can bound a box or be seen first; the inside is skipped for speed
        inner = cv2.erode(
            mask, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0
        )
        outline = labels * (inner == 0)
        for k in range(1, n):
            vs, us = np.nonzero(outline == k)
            xs, ys = semantic_map.cell_to_world(us, vs)
            objects.append(SemanticObject(l, np.asarray(xs), np.asarray(ys)))
    return objects


class Camera:
    def __init__(self, semantic_map: SemanticMap, config: CameraConfig | None = None) -> None:
        self.map = semantic_map
        self.config = config or CameraConfig()
        k = (semantic_map.config or {}).get("k_inv", DEFAULT_K_INV)
        self.k_inv = tuple(float(a) for a in k)
        self.objects = find_objects(semantic_map)
        if self.objects:
            self._obj_x = np.concatenate([o.xs for o in self.objects])
            self._obj_y = np.concatenate([o.ys for o in self.objects])
            self._obj_idx = np.concatenate(
                [np.full(o.xs.shape, i) for i, o in enumerate(self.objects)]
            )
        else:
            self._obj_x = self._obj_y = np.zeros(0)
            self._obj_idx = np.zeros(0, dtype=np.int64)

    # ------------------------------------------------------------------ projection
    def u_of_bearing(self, tan_beta: np.ndarray) -> np.ndarray:
        k = self.k_inv
        return (-np.asarray(tan_beta) - k[2]) / k[0]

    def v_of_elevation(self, tan_e: np.ndarray) -> np.ndarray:
        k = self.k_inv
        return (-np.asarray(tan_e) - k[5]) / k[4]

    def bearing_of_u(self, u: np.ndarray) -> np.ndarray:
        """tan(beta) of image column u (inverse of u_of_bearing), the firmware's uv2camera."""
        k = self.k_inv
        return -(np.asarray(u) * k[0] + k[2])

    def elevation_of_v(self, v: np.ndarray) -> np.ndarray:
        k = self.k_inv
        return -(np.asarray(v) * k[4] + k[5])

    # ------------------------------------------------------------------ detections
    def visible_objects(self, x: float, y: float, z: float, yaw: float) -> list[VisibleObject]:
        """Objects in view (noise-free boxes), nearest first."""
        cfg = self.config
        if self._obj_x.size == 0:
            return []
        dx = self._obj_x - x
        dy = self._obj_y - y
        c, s = math.cos(yaw), math.sin(yaw)
        fwd = c * dx + s * dy
        left = -s * dx + c * dy
        dist = np.hypot(dx, dy)
        half = 0.5 * self.map.resolution
        ok = (fwd > half) & (dist <= cfg.max_range_m)
        # any part of the cell (its centre +- half a cell sideways) inside the field of view
        u_lo = self.u_of_bearing((left + half) / np.maximum(fwd, 1e-9))
        u_hi = self.u_of_bearing((left - half) / np.maximum(fwd, 1e-9))
        ok &= (u_hi >= 0.0) & (u_lo <= NET_W)
        idx = np.nonzero(ok)[0]
        if idx.size == 0:
            return []
        # line of sight: sample the segment camera -> cell, stop one cell short of the target
        d = dist[idx]
        step = 0.5 * self.map.resolution
        n = int(math.ceil(cfg.max_range_m / step))
        frac = np.arange(1, n + 1) * step
        along = frac[None, :] < (d[:, None] - self.map.resolution)
        px = x + (dx[idx, None] / d[:, None]) * frac[None, :]
        py = y + (dy[idx, None] / d[:, None]) * frac[None, :]
        blocked = ~self.map.is_free(px, py) & along
        seen = ~blocked.any(axis=1)
        idx = idx[seen]
        out = []
        if idx.size == 0:
            return out
        for oi in np.unique(self._obj_idx[idx]):
            sel = idx[self._obj_idx[idx] == oi]
            if sel.size < cfg.min_visible_cells:
                continue
            obj = self.objects[int(oi)]
            x1 = float(np.clip(np.min(u_lo[sel]), 0.0, NET_W))
            x2 = float(np.clip(np.max(u_hi[sel]), 0.0, NET_W))
            if x2 - x1 < 1.0:
                continue
            zb, zt = cfg.class_heights[obj.class_id]
            depth = float(np.min(fwd[sel]))
            y1 = float(np.clip(self.v_of_elevation((zt - z) / depth), 0.0, NET_H))
            y2 = float(np.clip(self.v_of_elevation((zb - z) / depth), 0.0, NET_H))
            if y2 - y1 < 1.0:
                continue
            out.append(VisibleObject(obj.class_id, x1, y1, x2, y2, float(np.min(dist[sel]))))
        out.sort(key=lambda o: o.distance)
        return out

    def detect(
        self, x: float, y: float, z: float, yaw: float, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Detections as float32 (n, 6): class, x1, y1, x2, y2, confidence; sorted by
        confidence, at most ``max_detections``. Without ``rng``: noise-free, confidence 1."""
        cfg = self.config
        rows = []
        for obj in self.visible_objects(x, y, z, yaw):
            box = np.array([obj.x1, obj.y1, obj.x2, obj.y2])
            conf = 1.0
            if rng is not None:
                if cfg.miss_probability > 0 and rng.random() < cfg.miss_probability:
                    continue
                box = box + rng.uniform(-cfg.box_jitter_px, cfg.box_jitter_px, 4)
                conf = float(rng.uniform(*cfg.confidence))
            rows.append([obj.class_id, *box, conf])
        if rng is not None and cfg.false_positive_rate > 0:
            for _ in range(int(rng.poisson(cfg.false_positive_rate))):
                cx, cy = rng.uniform(0, NET_W), rng.uniform(0, NET_H)
                w, h = rng.uniform(10, 60), rng.uniform(10, 60)
                cls = int(rng.integers(0, len(self.map.class_names)))
                conf = float(rng.uniform(*cfg.confidence))
                rows.append([cls, cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, conf])
        if not rows:
            return np.zeros((0, 6), dtype=np.float32)
        a = np.array(rows, dtype=np.float64)
        a[:, 1:5] = np.clip(a[:, 1:5], 0.0, [NET_W, NET_H, NET_W, NET_H])
        a[:, 1] = np.minimum(a[:, 1], a[:, 3])
        a[:, 2] = np.minimum(a[:, 2], a[:, 4])
        # the firmware's compute_average_range reads one past its grid for boxes reaching
        # both the right (x2 >= 236) and bottom (y2 >= 189) edges; keep the MCL defined
        edge = a[:, 3] >= 236.0
        a[edge, 4] = np.minimum(a[edge, 4], 188.5)
        a[edge, 2] = np.minimum(a[edge, 2], 186.5)
        a = a[np.argsort(-a[:, 5], kind="stable")][: cfg.max_detections]
        return a.astype(np.float32)

    # ------------------------------------------------------------------ images
    def render(
        self, x: float, y: float, z: float, yaw: float, detections: np.ndarray | None = None
    ) -> np.ndarray:
        """A BGR uint8 image (height, width, 3) of the view from the true pose."""
        cfg = self.config
        w, h = cfg.width, cfg.height
        n_rays = min(w, 160)
        cols_u = (np.arange(n_rays) + 0.5) * NET_W / n_rays
        tan_b = self.bearing_of_u(cols_u)
        beta = np.arctan(tan_b)
        r = cast_rays(self.map, x, y, yaw + beta, 12.0, 0.02)
        depth = np.where(np.isfinite(r), r * np.cos(beta), 12.0)
        depth = np.repeat(depth, int(math.ceil(w / n_rays)))[:w]
        rows_v = (np.arange(h) + 0.5) * NET_H / h
        tan_e = self.elevation_of_v(rows_v)[:, None]
        hit_z = z + tan_e * depth[None, :]
        ceiling = 2.6
        img = np.empty((h, w, 3), dtype=np.uint8)
        wall = np.clip(200.0 - 14.0 * depth, 60, 200)[None, :].repeat(h, axis=0)
        floor_mask = hit_z < 0.0
        ceil_mask = hit_z > ceiling
        gray = np.where(floor_mask, 90.0, np.where(ceil_mask, 225.0, wall))
        img[...] = gray.astype(np.uint8)[..., None]
        img[floor_mask] = (70, 100, 120)
        if detections is not None:
            sx, sy = w / NET_W, h / NET_H
            for row in detections:
                cls = int(row[0]) % len(CLASS_COLOURS_BGR)
                p1 = (int(row[1] * sx), int(row[2] * sy))
                p2 = (int(row[3] * sx), int(row[4] * sy))
                cv2.rectangle(img, p1, p2, CLASS_COLOURS_BGR[cls], thickness=-1)
                cv2.rectangle(img, p1, p2, (0, 0, 0), thickness=1)
        return img

    def encode(self, image_bgr: np.ndarray) -> tuple[int, int, bytes]:
        """(bpp, image_format, bytes) for the streamer's IMAGE header (DESIGN 2.3)."""
        if self.config.image_format == "jpeg":
            ok, buf = cv2.imencode(
                ".jpg", image_bgr, [int(cv2.IMWRITE_JPEG_QUALITY), self.config.jpeg_quality]
            )
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            return 1, FORMAT_JPEG, buf.tobytes()
        return 2, FORMAT_BAYER, bayer_bggr10(image_bgr).astype("<u2").tobytes()


def bayer_bggr10(image_bgr: np.ndarray) -> np.ndarray:
    """Mosaic a BGR image into BGGR Bayer, 10-bit values in uint16 (even rows B G, odd G R)."""
    h, w, _ = image_bgr.shape
    out = np.empty((h, w), dtype=np.uint16)
    ten = image_bgr.astype(np.uint16) << 2
    out[0::2, 0::2] = ten[0::2, 0::2, 0]
    out[0::2, 1::2] = ten[0::2, 1::2, 1]
    out[1::2, 0::2] = ten[1::2, 0::2, 1]
    out[1::2, 1::2] = ten[1::2, 1::2, 2]
    return out
