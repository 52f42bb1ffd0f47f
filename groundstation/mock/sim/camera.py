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
detected objects drawn as filled boxes in class colours (``object_style="boxes"``) or, with
``object_style="patches"``, as image patches the real PicoYOLO detector recognises as their
class, so that the ground-side detector can localize the mock drone from its images
(measured recall per class in docs/detector.md). It is encoded as raw Bayer BGGR with 10
bits in 16-bit words, or as JPEG via OpenCV.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from functools import cache

import cv2
import numpy as np

from onboard_model.map import SemanticMap

from .tof import cast_rays

NET_W = 256
NET_H = 192
DEFAULT_K_INV = (0.00170269, 0.0, -0.20700302, 0.0, 0.0016986, -0.14943851, 0.0, 0.0, 1.0)
FORMAT_BAYER = 0
FORMAT_JPEG = 1
OBJECT_STYLES = ("boxes", "patches")
_TUNING_GRID = 6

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
    # "boxes": flat class colours; "patches": textures PicoYOLO detects (classes without
    # one stay flat boxes), for --detector ground on the mock
    object_style: str = "boxes"

    def __post_init__(self) -> None:
        if self.object_style not in OBJECT_STYLES:
            raise ValueError(f"object_style must be one of {OBJECT_STYLES}")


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
        if detections is not None and cfg.object_style == "patches":
            _draw_patches(img, detections, w / NET_W, h / NET_H)
        elif detections is not None:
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


# --- object patches for the real detector ----------------------------------------------------

# Regions (y1, y2, x1, x2, mirrored) of the real camera frame below that PicoYOLO, pasted
# stretched over an object's box in a rendered view, detects as the object's class, and for
# most of them a tuning (per-channel gain in percent, then a 6x6 RGB grid of offsets added
# after bilinear upsampling to the region's size). Found by searching crops of the frame for
# each class, then a (1+6) evolution strategy on the tuning, scored by the network's class
# score over object boxes of the lab tour's views (docs/detector.md). Classes missing here
# stay flat boxes: no region or tuning made PicoYOLO see them.
PATCH_REGIONS: dict[int, tuple[int, int, int, int, bool]] = {
    1: (100, 182, 100, 247, False),  # door
    2: (56, 132, 29, 120, False),  # fridge
    4: (73, 235, 173, 201, True),  # table
    7: (88, 192, 165, 200, True),  # drawers
    8: (53, 238, 148, 192, False),  # sofa
    9: (88, 248, 67, 173, True),  # cabinet
    10: (34, 235, 24, 202, True),  # chair
    11: (171, 218, 125, 150, False),  # extinguisher
}
# fmt: off
PATCH_TUNING: dict[int, tuple[tuple[int, int, int], tuple[int, ...]]] = {
    1: (  # door
        (-56, -31, 11),
        (
            18, -33, -68, 9, 82, 50, -8, -55, 16, -83, 94, 23, -109, 100, 8, -91, 106, 82,
            40, 17, -9, 31, -44, 43, 23, 33, -30, -17, 66, -45, 3, 34, 38, -31, 34, 4,
            -13, 42, 41, 114, 98, 8, 10, -49, -14, -13, 2, -3, -58, -30, 49, -11, -13, -37,
            -4, -15, 25, -85, 44, 21, 34, -25, -16, 0, -48, 89, -38, 85, 8, 25, -78, -14,
            24, 28, -46, -102, 26, 2, 15, 30, 5, -27, -86, 51, 71, 38, 16, 65, -27, 37,
            -1, 9, 87, -99, 14, -5, -29, -49, -57, 47, 9, -8, 25, 5, 44, 55, 53, 0,
        ),
    ),
    2: (  # fridge
        (179, -90, -207),
        (
            240, 126, 36, -43, 0, 112, -151, 178, 70, -190, 152, -13, 87, 142, -11, -20, -176, -44,
            35, -25, -269, 47, -137, 23, 112, 142, -9, -71, -94, -230, 87, -50, -158, 92, 112, 272,
            197, 11, -11, 37, -97, 145, 286, 125, 164, -78, -142, -112, -1, -64, 33, 108, -154, -85,
            7, 10, 138, -67, -3, -44, -42, 88, 11, 41, -50, -50, 79, -82, 38, -110, -34, 228,
            -135, -182, -97, -34, 54, 53, -35, -24, -100, 105, -21, 78, 54, 39, 93, -116, 51, -50,
            23, -40, 145, 98, 14, -17, 67, 24, 41, -50, -78, 94, -282, -58, 14, 202, -111, -69,
        ),
    ),
    4: (  # table
        (21, 30, -100),
        (
            54, -77, 105, 33, -64, 34, 49, -18, 19, 36, 51, 113, 128, 25, 2, 48, -110, -91,
            -5, 156, -18, -91, -50, 120, 111, -37, -136, -54, -50, -40, -21, -20, -41, -94, -172, 63,
            6, -80, -18, 64, 181, 70, -84, 4, 71, -47, -54, -57, -12, -58, -28, 93, 60, -36,
            20, 38, 28, 84, 47, -45, -66, 128, -48, 68, 4, 45, 18, 4, -78, -88, -31, -56,
            98, -93, -42, -2, -51, -50, -64, -55, 16, -63, 6, -72, -8, 87, -171, 161, -99, 11,
            87, 74, 77, -147, 101, 5, 3, 9, 1, -73, 57, 79, 15, 92, 34, -76, -57, 21,
        ),
    ),
    7: (  # drawers
        (10, 7, 5),
        (
            22, 9, 17, 7, -6, -2, 3, -1, -27, 19, -4, 12, 21, 10, 20, 13, 6, -2,
            -5, 11, -8, -6, -18, 11, -1, -6, -4, -18, -15, 11, 18, -20, 13, -11, 6, -4,
            -7, -6, -1, -15, -9, -2, -17, 23, -8, -14, -7, 5, -11, 2, -2, 10, -13, -13,
            1, -1, 5, -1, -2, 14, 8, -16, 39, -21, -7, 10, 8, 14, -19, -24, -11, 8,
            25, 21, -19, 11, -14, 22, -9, -10, 0, 10, 11, -2, 6, 2, -18, 21, -4, 1,
            8, -25, -11, 2, -17, 28, 0, 4, 1, 21, -10, -16, -15, 18, 4, 16, 2, -18,
        ),
    ),
    8: (  # sofa
        (121, -35, -102),
        (
            -143, -10, 45, 42, -46, 84, -174, -44, -98, 168, -63, 2, 308, 67, 45, -58, 109, -176,
            -22, 71, -86, 79, 14, -15, 98, -110, 47, 35, 262, -84, 56, 140, -200, 90, 120, 9,
            -31, 87, -221, -133, -109, 16, -5, -139, -87, -67, 87, 85, -18, -218, 40, -46, 38, 99,
            -72, -96, 139, -266, 117, 186, 38, -121, 44, -28, -258, 68, -19, 68, -135, 150, 229, 41,
            91, -2, -230, 59, -52, 77, -10, 170, -137, -10, -204, -40, 164, 87, 37, 76, 59, 102,
            179, 175, -2, 17, -45, 37, 177, -83, 11, 53, -25, -58, 160, -121, 92, 37, -132, 16,
        ),
    ),
    9: (  # cabinet
        (11, 17, 115),
        (
            21, 67, -96, 134, 61, -50, -29, 7, 82, -69, -56, 1, -107, 96, 19, 9, 71, -16,
            104, 32, -2, -34, -70, -21, -25, -106, 63, -51, -65, 64, -25, 28, 3, 64, 13, 28,
            2, -76, -70, -5, 11, 33, 13, -14, 78, 86, -81, -47, -127, -44, -13, 35, 72, -51,
            -43, 13, 17, 85, -49, -65, 70, 31, 67, -28, -76, -100, 97, 28, -32, 18, -14, 37,
            -66, -32, -69, 105, 35, 43, 168, -21, 77, -12, 25, -26, 10, 55, -42, 141, -101, 20,
            15, 38, 4, 76, 38, -11, 104, -75, 53, 17, -47, -8, 86, 70, -22, -10, -43, 42,
        ),
    ),
    11: (  # extinguisher
        (59, -7, -10),
        (
            71, 23, -117, -13, -9, -30, 3, -27, -107, 12, 9, -16, -13, -36, 65, 20, 26, 72,
            -46, -4, 18, -6, -48, -121, -62, 61, -41, 30, 21, 27, -190, -54, 65, 104, 83, 96,
            23, 8, 8, -86, -54, -52, -24, -29, 126, 34, 24, 57, -6, 32, -143, -50, 17, -26,
            -94, -180, -66, -48, 34, -35, 98, -68, -54, -31, 80, -9, 26, -73, -63, 91, -10, 73,
            -7, -61, 20, -69, 76, 58, -33, -23, 1, -73, 30, 37, 33, 5, -58, 103, 43, 90,
            -30, -22, 39, 62, 55, -87, -65, -68, 14, 55, 15, 32, 13, 67, 7, 6, 1, 114,
        ),
    ),
}
# fmt: on


@cache
def _sample_frame_bgr() -> np.ndarray:
    data = np.frombuffer(base64.b64decode("".join(_SAMPLE_FRAME_JPEG_B64)), np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if img is None:  # pragma: no cover - the constant is part of this module
        raise RuntimeError("the embedded sample frame does not decode")
    img.setflags(write=False)
    return img


@cache
def object_patch(class_id: int) -> np.ndarray | None:
    """The BGR patch drawn for ``class_id`` with ``object_style="patches"`` (None: a flat
    box). Read-only."""
    region = PATCH_REGIONS.get(class_id)
    if region is None:
        return None
    y1, y2, x1, x2, mirrored = region
    rgb = _sample_frame_bgr()[y1:y2, x1:x2, ::-1].astype(np.float32)
    if mirrored:
        rgb = rgb[:, ::-1]
    tuning = PATCH_TUNING.get(class_id)
    if tuning is not None:
        gain, offsets = tuning
        grid = np.array(offsets, dtype=np.float32).reshape(_TUNING_GRID, _TUNING_GRID, 3)
        up = cv2.resize(grid, (x2 - x1, y2 - y1), interpolation=cv2.INTER_LINEAR)
        rgb = rgb * (1.0 + np.array(gain, dtype=np.float32) / 100.0) + up
    patch = np.ascontiguousarray(np.clip(rgb, 0, 255).astype(np.uint8)[..., ::-1])
    patch.setflags(write=False)
    return patch


def _draw_patches(img: np.ndarray, detections: np.ndarray, sx: float, sy: float) -> None:
    h, w = img.shape[:2]
    rows = np.asarray(detections, dtype=np.float64).reshape(-1, 6)
    # larger (usually nearer) boxes first, so small objects in front of them stay visible
    area = (rows[:, 3] - rows[:, 1]) * (rows[:, 4] - rows[:, 2])
    for row in rows[np.argsort(-area, kind="stable")]:
        cls = int(row[0])
        x1, y1 = max(int(row[1] * sx), 0), max(int(row[2] * sy), 0)
        x2, y2 = min(int(row[3] * sx), w), min(int(row[4] * sy), h)
        if x2 - x1 < 2 or y2 - y1 < 2:
            continue
        patch = object_patch(cls)
        if patch is None:
            colour = CLASS_COLOURS_BGR[cls % len(CLASS_COLOURS_BGR)]
            cv2.rectangle(img, (x1, y1), (x2, y2), colour, thickness=-1)
            continue
        img[y1:y2, x1:x2] = cv2.resize(patch, (x2 - x1, y2 - y1), interpolation=cv2.INTER_LINEAR)


# The project's real GAP9 camera frame (tests/data/sample_gap9_input_256x256_rgb.bin, Nano-SMCL
# Input_1.bin: an office with two chairs and a set of drawers) as a JPEG (quality 90), so the
# mock needs no data file.
_SAMPLE_FRAME_JPEG_B64 = (
    "/9j/4AAQSkZJRgABAQAAAQABAAD/2wBDAAMCAgMCAgMDAwMEAwMEBQgFBQQEBQoHBwYIDAoMDAsKCwsNDhIQDQ4RDgsLEBYQ"
    "ERMUFRUVDA8XGBYUGBIUFRT/2wBDAQMEBAUEBQkFBQkUDQsNFBQUFBQUFBQUFBQUFBQUFBQUFBQUFBQUFBQUFBQUFBQUFBQU"
    "FBQUFBQUFBQUFBQUFBT/wAARCAEAAQADASIAAhEBAxEB/8QAHwAAAQUBAQEBAQEAAAAAAAAAAAECAwQFBgcICQoL/8QAtRAA"
    "AgEDAwIEAwUFBAQAAAF9AQIDAAQRBRIhMUEGE1FhByJxFDKBkaEII0KxwRVS0fAkM2JyggkKFhcYGRolJicoKSo0NTY3ODk6"
    "Q0RFRkdISUpTVFVWV1hZWmNkZWZnaGlqc3R1dnd4eXqDhIWGh4iJipKTlJWWl5iZmqKjpKWmp6ipqrKztLW2t7i5usLDxMXG"
    "x8jJytLT1NXW19jZ2uHi4+Tl5ufo6erx8vP09fb3+Pn6/8QAHwEAAwEBAQEBAQEBAQAAAAAAAAECAwQFBgcICQoL/8QAtREA"
    "AgECBAQDBAcFBAQAAQJ3AAECAxEEBSExBhJBUQdhcRMiMoEIFEKRobHBCSMzUvAVYnLRChYkNOEl8RcYGRomJygpKjU2Nzg5"
    "OkNERUZHSElKU1RVVldYWVpjZGVmZ2hpanN0dXZ3eHl6goOEhYaHiImKkpOUlZaXmJmaoqOkpaanqKmqsrO0tba3uLm6wsPE"
    "xcbHyMnK0tPU1dbX2Nna4uPk5ebn6Onq8vP09fb3+Pn6/9oADAMBAAIRAxEAPwD9U6KKKACiiigAooooAKKKKACiiigAoooo"
    "AKKKKACiiigAooooAKKKKACiiigAoopnmpnG9c+maBXMfxj4rtfBugXOp3XzCMfJGOrt2Ffnf+0D8aL3X9Uu7m+uDgnEcCdh"
    "2AFfRf7VHxD8i9TQ7QNdXagBbePk5Pc+navlLxN8PBZWE2p6vJ9p1OZ8lf4Ih6LXoQiqcdtWeVOt7Sprsj5912e81ieW5uso"
    "gOUjPp71yOq3JUyAHj2Nd/4zljiklROAK8y1WYMzn17VhJ6nZB36HYfBz4p33wr+Imh+J7NiZdPuUlaPPEiA4dD7MpI/Gve/"
    "j7+2F4v+M6z2Mci6L4aZsx2FqTlx2Mj9WP0wOelfHv2kKzc9MEV22iXy3mmsu7LR4H4Vi0t7GrdkkgvLiQs+WJ6VmzTvlxk9"
    "PWtG9Kgsc+lZk7DL+tJPXY0oP95H1X6H9AFFFFSMKKKKACiiigAooooAKKKKACiiigAooooAKKKKACiiigAooooAKa7BFLMc"
    "ADJNOrA8Xaqtlo9wQ+MLya0pwc5KKMqtRUouTPP/AIm/FKbSZJ7ayfywqfeB5JzivBZ/iXqknie1ZLoq32mEgk5/iFQfEnxT"
    "5+rXXzbiFx19zXlV3rqpfiQMcq6sPYgivUvGC5Yr+tDy4VHJqclf+kfbHxW8D6N4f8HanqdvaK+oyyB5byb55XJJ6nsPYV8b"
    "fE6/a40a5b0YHOa+5Pi0Be/CS+kzuH2dJc9c9DXwH4nu/t2lX0Z52HJx2rkhVcoKT1NaiUKjil2/Q+Z/Gc7tcTkc8151qLtl"
    "weD6V6L41ULcS8cV5xqBG56ybOyD0RjzSFWY+mK2vC+pm2u2iZvkf5f8Kwrpx81RW915MwYHGCOai5rfQ9MvFJ38/jWVcggs"
    "PatGyvY9RsFlz82AGHvVe7RQ747VKeqKov8AeR06r9D9/aKKKgYUUUUAFFFFABRRRQAUUUUAFFFFABRRRQAUUUUAFFFFABSE"
    "4oZgoyazr3UFQMoOCBVxi5OyInNQV2PvtREKHbzXmHxQ1iSLQ77GFGB+FdleXKkS56cda8j+OetxWWiToHUMcHrzXrUIKkua"
    "x49Ws5ySt/Wh8q+NdYdtUuiTuGPX3Nee6jqchllI55HetXxNqYk1C5IbOVHP4muPv75N8uSexrn9p7x1J2itP60P058I3SeM"
    "v2b9MkSTzmm0NUZv+miJtYfgykV+f+ozyQ3mr2p4O45B+tfbf7HGtDxH+z9aWrKNtlPc2WR/ECfM/wDauPwr4i+Jk66J8QtX"
    "tmO1TMygfjXPCXLC3Zlzb507bo8C8eAi5n4wM15jqRIdxXqvj9g08/A68V5Vq0gzJUORtTehhXb4LVQM+WZexqS9mDFhVNiM"
    "k1Jvc7bwdqTb5Ldj98Aj6iumuYWPmcV5rpV99kvEkBIwwNfVvgL4Qaf4rt7W51DUiIrkIVitQCcMO7H6+lS5qLVx0m3Vgkuq"
    "/NH7MUUUVIBRRRQAUUUUAFFFFABRRRQAUUUUAFFFFABRRRQAUdKOlVr24WCBiTjimld2QnpqUdX1MwRuq9veuRvr6WRp+fTp"
    "V7V7+MfaNzHPyisW4u4i06lsDK17FFRprb+tDyK2IcpaL+tCp4g1x9Isbq4IM0x2xwwjrI5+6v8AntmvmX41ajNaQTxz3LXF"
    "4/7yaUucFz1x6AdAPSvctc8SWlzNqF8RmK3xBbE4OSP9Y4/H5QfY+tfKnxX8RLqusTRK333VAAfU4rWpVSjt/WhlSk3Jaf1o"
    "eQ6vevJd3JPBAUGuav7h90vOeldJ4thGneJtbsiMG3uHiwR/dYj+lcnfTAM/rxXlc9pHq30Wh9+/8E5NWnu/A3i2xkfdBb38"
    "Uka+heMhv/QFr5U/auSTR/itrRBwftTc+26vf/8AgmtqyvqXjqw80AmK1nWMnrgyAkD2yPzFeF/t3FbT4t6yi4/1xOfrz/Wo"
    "hO7kE3eUGl0/y/yPnPxRfG6WRieteZa3cEO6iuz1S8D27nPQV59qE3mTSHPepuaxM2Zid1QPnntViQqM1A5GTSuVcRZSldzp"
    "3xl8T6ZoyaVp92LWGNdvmgZfH1rgZJAGojmKsxxwaTs7XRpTk4yTR/TFRXisX7WPg52kDxX8YU4BMSnPT3/zilv/ANqzwha2"
    "k0saXbug+VXQKCT07+tZc6MeePc9porxfQf2nNE1hy72zwW4wMlstnnJx+VegWnxN8M3gymrQD2fK4/Op9rDqyk77HUUVmQe"
    "JdKuf9VqFu/0kFX0uIpBlZEYezVSnF7MZJRUc08dvC8sjhI0GWYngCs9fE+ltnF7Fx1yabkluwNSiuT1n4peG9BlMd3f4I6l"
    "ELAflVeH4x+D5uBrcIPcMrDH14oUkwO0oqppmqWms2aXVlOlzbv92RDwat1QBRRRQAUUUUAV727js4Gkc8AdK828Q+L2hku4"
    "DLgLtZG9j0/WmfEnxxFZfaIY5M7QBkV4J4r8dF5JXEhz0/DqP5Gu2namr9TlnUu7Jf1oeg61413SXCiQZ471yviT4hGx0y/M"
    "UgM21VTn+I8D9a8n1XxoS8+H64rmdZ8TGYhC5YGVOvsc10Ks/wCvkYNXtdf1od94m8Ym10i4SOUiKCMKvNeE+HodQ8f/ABN0"
    "bS7IebcXmoQRqD0HzjJOOwGSfpWr4/8AE6QaV9mVv3kxBPPavqL9iP4Ct4etJPHut2my/vYgumxyrzHCwBMo9Cw4B9M+tTVq"
    "rltb+tC6Dakml/Wh8afGaNl+LfjlYxhRq9yAB6ec1Z/hH4PeMvibeyW3hvQbvVGDKrSRptiQkZG6Q4VeB3Ir9HYP2Vfh9pPi"
    "PU/E2vW763e31012Uu+YUcszlQg4Yc9Gz0qHxx8c28FWIsPDWgW+nQwqiI14oRVTbjasSdMcYJOOOlcsqsU72uaRbSSlp/SO"
    "Q/ZE/ZN174HeIb7xJ4g1e1e7vLP7KNNtAXCBijku5x8wK4wARz1r44/b1u2f4ya+F6Ccg19PfC7406rrHxw0AeI/EdxeJLI0"
    "CwNII4QzRuikRrhc5Yc4zXxv+2Vr41j4seIpwchrt8H2zWUZ8zbt2LbV42PnjUrhltpOa5Kcn5jW/qkwNu3PWufncEmlc2TK"
    "shPNVpWIJqxK4G7PWn2Vib2Rjg7V+8aAvYoLE8hJPT1p7gjIFalzCIsgDAFUpABmlccXqj9CX1KQvLjjJFQeINSlFhN838cf"
    "X/eFVY7uMiXLdx+NR61NHc2s6FsANG35EGsefy/rQ44y20/rQ7jQr+WBHTPTArv9N1Wb9782Pu815vp1zGrSD/drtdNuoj5m"
    "Dx8tc7n5f1obRns7f1oekabrMsfnfOedveu90TxFchpvnx93oa8r026iKy8nPFdlpV2iRylyu7Ck4rHnt0/rQqNTbT+tD0Hx"
    "Zr11d6JNbJJw5XIz26/4VBZaNP5Mg56LzVCO4iufN6MAq16PYrEqsMblIUZ9KcK22n9aG0JOb1Xb9Dkb7wkly04kgV2O37wz"
    "mtzRPAemmSYTWcJDbeCgrpHMLTTAjkYq/C8YLheoxXo0a2ll/WxXs1vb+tCexsLfTbdYLaJYYl6KowKsUgOQMUtN67mewUUU"
    "UgCmugkRlPRhg06igD5n+O3gbWvDSXWsWzm90d2BdgPngz/eHp7/AJ4r5j8R6tKfPIfuDX6X3VtFe28kE8azQyqUeNxkMD1B"
    "FfnZ+0n4Cf4XeN7uxQE6Zdj7VZOef3ZJyn1U8fTB712KpzLbVGLfK0uh5lqGqyF5fm9BxWVcaixkXno4/karXd4rebz6Vm3V"
    "8Fy2fukGhSJ5vIb9q/4SL4haXYyjfbtdQxOvqpcbv0r9S5/jj4N8N6eIvNe3t7WJVRAgVVUDAAyegFflx8GLWHxD8XvD9rPI"
    "8SXep28Jkj+8oaQAkZ71+gfir9h3wp4vllkvvEfiBixyE+0JsX1wu3FYy9+XxWNFJxgko3+7yOT+Jn7evhSxWWw0mXexX/X4"
    "3L9CRnH5V8x/EP8AaLsfGF7LJ/a6xxEAAKhRunQk5r6Xvf8Agmj4DuvN2+INejLY2kvCQP8AyHXyF+1p+z94U/Z/8aWei2l7"
    "qmqRXNmty0kksSsjFmG3AT2z+NQ4qPW5Km5WThb7v8yj4V+IOi2HjPSry3uYDPHdxOrmTLZDDpmvNv2gtR/tHxrqkqkndMxy"
    "frXJxvpNrqcE8K3iMkiMN7qehHoBTvH+qf2jrV1KedzZoUh2s1p/WhwerkrCR71hTOea3tYYGL8a56c8kUXNEyAks5HXsK6y"
    "C60/SNNERcNORufHrXMx7Vf5s8c8UyWNJZmZiQrHP0pNgWNQ1mOaRtikCsma9didoq4bS33NmYbe3FO+y2omCiZNp6tjpQmr"
    "jjuj66g8YWjCTFyvJHepb7xNbTWlyFuVG7b0PPUV4lBbuS3zN19a2Y7UgHljnHesuVmakux9Baf4ptWy/wBpQAhT1rr9L8V2"
    "uXH2uMA4x84r5Yhjk2H53BGO5q5Ctwu4iaUdP4jWTi+5rGUex9n6Z4qtm8zF3EMgfxiutsPE8EgkxdRZO3GHHNfC0D3ihitz"
    "MuB2c1pQXmoRlgLu4AGOkhrLkkaKcV0/rQ/QXSfEMeLgm5jI+Uj5x0r1/R9bW4tmKzKflQgg1+WMOravGH26hcjp/wAtDW5Z"
    "+NvFFohWLWb1QAMASmsnTn0t/VjSFWC6f1ofqEur/wCl3ADjt+NX11V45JTuGDjHNfl6/j/xoXBg8QXkZXrmQ811Phjxb8Rt"
    "Tv4oh4snhQlQzs/QcZP5VcI1YtWsU68Ev+B6H6fabe+fvBPTFaFeFeCfjn4U8NaLBp82pT39zEg826mYM8rY55+ua3Jf2lvC"
    "abtssh2nHOP8a9Lll13OB1oS1SsetUV4peftS+HIN/loX2+r4zWVc/tZaSPMEUCgr0y+aOVh7RPY+gKZLKkEbSSOsaKMlmOA"
    "Pxr5m1L9rmJVkEKxJjGOOa8X+Kv7T2o69DPELx1t8Y2K2AaTjYald6I+w/FXx48F+ElkF1q8c8qcGK2G8/n0/Wvlr9on47eC"
    "vivZ2dpcabP/AKDIzRXCTBXwwAYHg8HA/KvkvxD8RZr6aUmV2J/2q5C+8RzXG87jjjvRF8rui7J7o9T1q+8IyecLZLu2Y4wx"
    "lDgfhiuU1bSzdQynTLqO8HBEZOyTp6Hj8jXn93qMzFzvJPFU/wC3Li1YsHYHjBrRVJdSGl0PVP2bGltP2ifBcV3AwMer27PE"
    "y4PDjsa/Xy6HiO+jnS3bT9JYMPJncPdll77k/d4P0Y1+Q/7PXieaX41+EJryLzJ7e/hZS/BI3DjPpX2342+P3xlv/F2u6F4Y"
    "0Cxt7W1vZLe2vlsZpZnjDkK2GOzJA9Kzbbei/wCAW5pRSk7frse4+ONGuNI0a61PVdR8S+IYmZEbStEVY8gkA7FQB8Dqcv0r"
    "4j/4KD+E/DqaH4Q1vw9ZvbrdW7vIZ9/msu4Ab95LZHIwemK9F1rw9+0f4ukSG71zxBbRpjmwihsOvqyHJrif2qvBWqeF/hl4"
    "M0TXbi4u9WSxujNNd3JuJGZrhnG6Qgbjhh/Ksm5Qd7Wv/wADy/UhTjJJR1/r+uh+fd2Skp7YIqLX7nzbhmB64qzqa+XLICCC"
    "DWFqVxl25rVMdzN1WUmMj3rDkyWNad/IGVu9ZbSLG+WG5QRxTuCY/BUOcE0xgWBJBUf7VTXetKI/LghEa8cnk1lTXTyZJNNt"
    "AmyxI6jPNQyzKAaqvL1zUbyZ7VNylufTC6BPC7gJ5mSANvNbU/hjUbNlae0kjTZuyV7f5BrGufFjeEbb7cP3io6gI3IzyRXU"
    "aH+0A2q63He6lAk2mGIRvGB9z/OP1rnqVpw2jc3w9KnVXvys/wCtzIgsyFlXvvP8zWlBZFi3HcVqyw6dqUF7q9hOiWZlykbN"
    "zg5P8qsWYicsRhgcHis1WUtUOVOVJpSRHBpud+UzjFakOkFw52jjHStG0jiO8cds10FraxkP04xml7QhS8v60MSLReHGzrit"
    "KPQNwcGPHSuqtrONw4A5wM12Ph3wgNYM7swt7WJQ0k7cAD0Hqan2olLy/rQ8g1vTTZPEUXbu/wDrVuahoWr6N8O9W8SKi29v"
    "AqBWkba0mWAO0dT1rsPFZ0W1uoBBZG4K5w8jcducUurWc3iiwuLbVRJ9nni8tYsFVCHjj/PaqjVs07Et3vp/Wh82RfEW8Bb9"
    "+2frVr/hYt42798e3euf+I/w/v8A4e629rKxntpR5kE6jh1z0PuK5Y3LoG3AjpXoqV9jJNPoejt48uyWJlY9O9OPjW5ct+9P"
    "OO9ecG8Zd2c1Ml/ncRmp5mWmd7P4wuZA/wC8PbvWLqviGe4DrvJ3VhfaWbdgHtU+mkxalFNKAURwxB6VLloWmU7mS4SR1ZWR"
    "u4IxVSeWVVdicV0PirVFvbx5QASeOPSudlkkffxxxnNSpX6FNlOS9kXdyTU8Nw3zGWItGexpoVI51kkCkKQSvrVu/u4LxmMM"
    "qIMYCmjmIv5HcfAS+E/xl8OLErKEvIR8zZ/jX8q/bsHIzX4ffAaJbH4taJcmQNGt/COP98V+3Gm3kd9ZRSxsGVlGCKy9oufk"
    "8i27wWnX/ItV8Vf8FCmI1DwuB3tph/4+K+1a+Kv+Cg7BdV8MZP8Ay6y8f8DFObtEzW6PzJ8YWjWWr3cfQbsj6VxeoviR8j9a"
    "9T+J1oqX4nHRxg/WvMdRtJJN7oMjpxVwldXJbsYN05ww9KoqvmyFSM5q/NbyFmUI2enIpFtFhZi+GPoRV3sK5U1zR7rR3VLq"
    "B4JGUOFkXBIPQ1jux+biuhuJN2cnOKoXG1lPSlcZlbHfOFzUbggnNW3Zk3KpwD6VWccmmNM9w8cM1z4cuQvO1lYgf5964TSN"
    "TmsFbZ8wIwyHow9K7G41B1EscqbkYYOa47VHhj1NvKG1GH3fSqnFx0kjOEr7HYaTrVpOn2SXUJLW3ZwQqsBjsQa+u/h/8DIP"
    "FfhO3u/D+uRajI6IQu7JGR0PHWvgK+JivGYdGwRXp/wQ+Puu/B/xFBeWNyz224edau3ySL3Ht9a8+tGrFc1GzfZ9T1cNUoSl"
    "y4hOz69j6g1fwdeeFNQns9VLWUiMF/eLwfoa0rG1t2dgt9ERxk5Gf519KeF/Ffgv9q/4UXV1bPDbagFGRIB5lrMB0Psf5Gvm"
    "TxR4Uu/CNx5rputZiQkkeShKnDAH1B5x6GuKli/baNWfb7jqr4N0VzQ1X/Dfed7pMmh2Ad52kvXAHyLwD/n61pa34tn1OKS3"
    "t0FraDH7qPjP1rzjStRV957cV0qXcZD89hW3NrqeWp+X9aGb4lv5rW8tRDbi5kzv8stjcARkfiK+gPjR8SPDvivwn4bXw/Zx"
    "m9tlHnrt8tolKjKHjnkV8++KZ/LuIZ152ZH0zirmi38t7BKQuRwKHJ6NDU01Zr+tDciEXjC2mivdDiuY4X2r5zDr7Vn6n8G9"
    "E1S5aMeH4o2bGfLm24+nFdXoUbWcEoK5BIY10Fpcf8TMqcFiAaI15Q+H+thXT3X9aHmX7Sf7LPhP4UfAbTvGttcXkGqXJgha"
    "2ciSEyOpJwQAR904r4otdRl8084BxxX69/tBeHbTx7+ylHp91HuSWGFkPdJFB2sPoRX5LaH4Q1PV7q/W0tGma1BLDHUg9B79"
    "a9CnPngm99DLmSexbF4VQNHsdW7HqKZPqMqFsKp9eKzo5pLVnSWFlYHnjGKfczfe9PXFO7NFIdNeu5Ynr71WlkkO75jUsKPd"
    "zCKGNpJGICqoyTXt/wAM/gAmrxfb9fkZIDhltlOCfqaTmoq7Fe/Q8MttMvtTlZLS1muX4+WJCx/StG5+H3ii23GTQr5eAcGF"
    "gcV926L4d0Tw1bPBptjDaqNo+RRk/jUurXUO9/8Acb+Vc31pX0iHLJ6/10Pjb4f6LqXh7xpoP2+0ltHluY5FSUFSV3Dmvbp/"
    "B3x91HxLrF94WvfENpY+eXhhs9RDKqk8bV39PwrlfiLqCn4n+GTn5UEQA/4HX3b8B9ci8y7Rm67eaVauoNNxTv3+Q4OUo22/"
    "pHyg+s/tb6CXjGqeMNseOW03zxz7+W2au/GvV/F2q/DfwDP42urq78Qm3uRPLeQeVKcTtjcu1ccAdq/Te3lWaJWXpiviP/go"
    "kwXVvCwx/wAu0nT/AH63mqTipQjYhTne03c+BfH9ubvTZGx80ZBFeUSXDweYByD2r2jXilxb3MeOq8V4xqKeVNKh6g0U5XQp"
    "Myby5kdmIVQfWsu4Er7vnx+FadwR8x6VSlxzW6Zncy5Y5RnndVOSUqSGUitaQjnvVeVFfIPNMLmY5yDjioXzk1s3dqq2C7Vx"
    "k1mPbFASWBpIaeqPVryczFwOh9K47Wx5d2W/Kui+3RLuJauc8SSobktEcqea7qsrowhuNu4/tMG4feArNUnJHQ1pWUqvD9MV"
    "WvYRHKWA4NcKZ0XPSvgd8YtW+FnimC6tLuWK0kZY7qEN8ssZODkeo6g1+n3hS20e5+DN5PrTRvY7jexyyc7D1BH1/rX48ODF"
    "tboTXsuu/tOeKfEfhK18PPdG2sYoViKxnGcDFeTisNOclKkrX3Z9Dl+PhQpyjW1tsvu/yPebXUImu7r7LJvtTJmIjptzx+ld"
    "Ja3rsH5wDivCPg/4nNx4e8u4kBkhYx5Lc46ivW7DXLUBwZkHA6sK0craM8Zyu7pG74hWW5tW2HJBFbnhWxmjtD65BOK4Hxf8"
    "Q7TwrZRzPC1xBK4TfGQQGxwDS6N8ewLRXtdCnnU4+YMKlyk1oik+59BWdhK0UnH93gVPPYTLrcJX5cgCvHLf9ozV41Kx+F2Y"
    "HHWYVDdftD+JG1OGYeG7dcHGGuRzWS5+xqpxVtv6sfbnieORv2brONwS6OF/Jmr4/wBK0u20+O5kgt44pJG3Oyrgsc19BeL/"
    "AIm6jH+xzY+IHsbeG9ku1ilt3lygBdwSrD8D+dfPtrq0MFkEvCIpj1CfMPwPcVpzvTTohJpa2/rQ5jxh8O9F8RTTTy2/2e6O"
    "MyxDGfqK4HV/hJZokii5IAxg7ea9P1vxFZxeaVdscfwGuK1fxVbs0gHmn1whrWFWpaxHuvocx4N8HxaL4502SKXz08zGGXIH"
    "Br6F0y6eKGUE4wa+e73xk/hU2evafDFLc27k7LiMMrdiGBqxb/tiaxbIyv4Y0SYHrugIPt0NOpzz1UblQlFLf+tD6PfUHPmq"
    "Dzx0NUNSupXkYYJO0gDHXivApP2zdSLFv+EP0MMQM4ST/wCLqrcfti6xPMsg8N6TGyjHyxvj/wBDrNQn/L+Q3Nd0J8Rr0r8Q"
    "dF5O5dn/AKFX158DPGtnc6heW9tqFvLcLtDxLKpdfqucivgrWPHreNfFllqUsEdvMWUPHCcIDu6jOcV3svwC1XxXqV3qeiau"
    "BeEh1WVij59nH+FaVY86SbsY06ip7q5+w/g7VGuoWDnIwMflXx9/wUaLf2z4Z28YtX5/4Ea+ZNC+Kv7RnwDmITU9TutPRlBT"
    "UovtsDKOgDkEqPoRXY/Gz41ax8cPA/hLxBr9laWOomOWJ47IMI+HYZAYkjp60R54QUZL5kynTm1KL/r+vM+e9Slbc4P0ry/x"
    "VbmHUJeMBjmvS9WlAeTpXDeMY1dVlWtoS1M5O5xE+TmqU2ckVfnP3qoykc10JmdyrJnJqBznNTyHrVdz1phctXXOnJ9aym71"
    "pTNmwHtWazDnFCGt0aDXbsD8xxVS6naQnnNDyjBFQyDrk1o5XEtC1Y3BiJBPymtCeQeUN/fkVjRjIIzyKtRyNKoVjkCsyrk8"
    "zs5DDgDpQysM4FTkxiPg05ZVcbVGcUXC5b0zXLjTEYRu6A/3TWrH44vVBAkk/wC+qox6THLNGjSrskGQ+Oh9DWtH4Stepuh2"
    "7VDUN2NTYmqeNLzV9OjtWZ1VTk4bINVrXV9TjUrDczoB2RjXuvwD+BfhL4sa7NoNzqxsb8wGaKZwdhIIG0+nXr7V9B2n/BOL"
    "Tlndk8U2+wFdvynn/wAerP2tGOjFzzT2Z8S6RYeKdaSR7RruZVIBw5H9a7vR/gb4910QmJS3muEUPcYIJ+pr7Mj/AGBb/SZJ"
    "joPjWwtwwUMjxEhvqN1d1YfsTa7c6eEk+IsNrcoUbdb2vyk+/wA35VmsTTv7vL9/oWm3un9zK8X7OfjfUP2IX+Hk9tjxJDee"
    "YkbSA5XeWGD9GrxLTv2S/wBpDS9JTT7OCzkgt8CIyzJuwe2TX6c6NoFrpfhmz0jzDPHbQJGZWPzsVH3yR3JGc+tedXX7QnhP"
    "wvA8GqaxcT3MZKs6W4BJHHIzjNEq0I254p31NlzTd4trY+Dbr9jr9pe9DB007BwP+PuEUlt+w18Z7eO8vPEms22mWUCb1lt3"
    "SfcRycgEYGM88/SvsLXP21vhzZwTJ5mrTkgghFEePoQ3H4V45rf7aPw5hgns4/DOuX0E+VdJNbdQd3BOMnk5PNSsRCStGml8"
    "n/kylTqJ+9K/3f5o+evi/qd1c3Y8Qtb2NtqVtBHbzLDaJ5FyQu0s8ZBXJGM4A9etfJeo6gj3k7LbxxBmJCICFX2HPSvq/wCL"
    "l7p97oeoy6bDLbWTsGhgmk8x0U8gM2Bkj1r5Gvh/pEv1rak3JO5i2layI2vlyf3QNRtfrz+5X9ahdgM8YqNmHzcVsRc07O88"
    "6b5YxGQR93PPNfbHwZ1GQx5zzsSvhzSpVju8k4AIya+xvgxrUBhZyd0W1f3i8qOgwfTrXHiNLGsJWWx9j+CrtZ3kilRZUbau"
    "1xkH2rxH9uDTbHR7jQ49PsoLKJoixSBAikknJwO9em+C9Wh3Fg6lSVwVORivLP23r1bqbQ2BztiIx+JrkpSbl/XkQ5ptaf1o"
    "fHmquSZOK5bXMzWcoI6V02qspLmubvnBWQHnIrviybnA3O4MwqjLnDVp6iojlcVmTEcjmuhMzuVpCeagbJJFTyY5qFiN341Q"
    "rmne6YyWAZHAXGSDya55iRkV2V+QNL49PWuNk5ZqlMcd0OdsuamkiBOQ2RgHNa0ejiTedhBzVgaC5zhentWlieY554WjJwc1"
    "LGJBnAya6WPws7ZyDitW08MBAcrkcUC5zj4rG4mJ+Uitay0Z0yWzXZ2/h4AlQvXGK008OEA/Lnpx3pXDnOOfTJFAkjQkpjI9"
    "a24LclM7MZx1rprXQQVkUoTwOtatt4ayrgLyMZFTqCmjP8C+JdS8D65/aemOIrlF2Akdj1r0+P8AaX8foDt1MJ0/hzXIQ+Hg"
    "r8rlTjtWvD4XjLEOODjBArCVKE3eUTaNeUVZM6FP2l/iPuYrrRH0StW0/aj+J8Z+TXnzkYGwVz0HhRFZgE3KCCCO9X5NC0O1"
    "umstT1CPThOh2TOuQpxxn/Gs3h6XWKLji6nRs+ovg5+2F4uhudTTxtpT3tpdWAhiu9NaNZklUNtbYzAHO49+w4NfNGteD/HH"
    "irVL25l1CNvNcvte8Rc5Oema5LwT8J/F3j+S4j0m/muDDMY1ELFlIBwCCO1fQPgj/gnX8QtZlW48QeJLfQbAcszkvJj6ZAH1"
    "zW1PDuOyVjOWKjzbu/kjxC8+DXiEyMJZrcEkAMboN+gJr0Xw1+yVPY6LN4j8XXi6doyqDGoJDznr8uece+K+jFsP2dv2UrU3"
    "Gq6qni/xEgBWJ3F1JvA5wo+Ree55FfMvxx/ao1X9oHWxEsaaJoUZ8uCxSTJK+rtxn+Va88ILS1wjzz3VvzGt4D1b4iaRc2vh"
    "bT59YiUMUCY3usalmwO5wDjHJxwMkVHdf8E89e8QaDF4j0PVCbG4jDtYTw/6RG/JZU5xIAAAOjk5G3jJ9F/Yv+I9t4Q+I+m2"
    "NzIBa3Ept8seFLjaD+tfd/xY1fw94D8G6lc6v/oelXrkPKB+7jnboT/d3EdfX3NZ+3dKPPGN+/n/AJDUXOXK9O34fefid8Q/"
    "gVfeCNQuLOe4uYL2EgPb3tm8DrkccHnkVwU/gy+TcfNX8jX3xrv7WFxp9xc6dfnR/G+hCVnWx1+Bblc9AQ5+bjsM45PFc5ef"
    "FD4B+OMrrXw9vvDF7OQ0+oeH77eiN38uBhtCn07VUcRTqJNpr5XX4f5A6dSOiV/nZ/j/AJs+L7TwpcRtuc5Ix92vXPhh4ut/"
    "DN0IruSSwZsAXUQyn/A07/UV63rvw7+D+s291deFPiHcWhTBj0/XbHbK/wDwNDt/SvMNV+Hf+uNrqFhfkHjyZcMfwIFRJwmr"
    "XX9eQozlB6xa/rvt9zPpfwZ4rTC3XmqsD4xe2hMtu/QZZP4f85Nc9+1XqEmo2mjys8UnycPA+5CMnGDXgXh/V9e+H9401lcN"
    "b7SN8J+aOQe46Gut8S/Hbwze/ZL7WvCUeoPGNk9n9qmhgY5HzqY2Ug+xyOa5lTakiue+x5Zqgba/5Vy9/uUvXovj347eBNdg"
    "MOhfDjTtGz1la9ubiT82fH6V5bd+MrKUuRYwR57LGf6108qW2vyJUm91Y5/V1JdmrFmJya6abxPalj+4TH/XMU3/AISayJO5"
    "FXP+xVp26E6nNxWU12WEak/hV+LwhfysS6+UvGN3U/hXQ23ivTkyPNVCfbFXzrSTSK1vIGJ6MO1HP5CdznNZtHs7byXbL4HB"
    "GK4y4gkhYhga7PXrs3mppk5BbGSas3Ol211BtdcNjhqaY43ukdImj7fM+Xng1aj0nlxtGDjtXWGxjAkQjDA8Yqe3s0y5ZR26"
    "V1X8jjU/I5yHR1MTnuMDnsa0ItJIV8jsBnHQ10aWMJjmAGTwRjvWhDbJIjKRyMUri53/AF8jmodIJQ/KR0OR2Naw0pkUMy/d"
    "P6V0Qs4Y42K+25cdPerUNqHMiAAocAg9jSuCmYsGhHLsq7lwDjHOK3LTQy8MmFAIxyeDWw1rHucRgpIoBA65rWtLRHSQHK5F"
    "Lm8hqfkYcfh9lDq8fKkdO4rQtNFYFkYD5dvOOordFvln43bQAw9vX/69XbKxn1R5YraMvd4wmz+KlfpYaqdbf1odboPwM8QX"
    "NjLqL2gtbZSMNOQoYYz0PT8cV4r8VNP8I6N4kll1K4a6mTH7kt8qkdhiqup/Hj4oeLFu/DR1KVVsH+zPI2RKQDgBvUjpXKap"
    "8KNRuZXutTuZLuZgHy5z9Risk6reqSsb3pxtrdmxpP7S2p+DRJb+DrX7ECc7o1xz26U7VviD8Z/iskkdzrWoC24HliZo15+n"
    "NN0C40vQojDcaYjEADcVwRXc6L4vsmlzbTiHoAp6fT6VSUHrLV+Ye0ktkcZpP7NGo3rPLq2pOrEgkAcn1+tdV/wz1ommafex"
    "vuvJHQqJMkbTjgiu4/4SkzI4aRhnBwoGQfWpotYgvY52W4ImUcAHBP8Aj/OuheSMfaN7nyP4e13V/ht4xeCQyCOGcFGZslSD"
    "wQa/YP4a+JdB/aw/Z/uNN1dVuVvbT7DqMP8AEsmPlkHocgMD2I9q/Ljxz8P7i78RvfLcxPbFw5OMEc9CK9Z/Zy+P1x8B/Grx"
    "25FzpF6FE9pv+VvXHofQ/wCNc0k6b54o6YzVSPJI+ffGHwU1X4XfFXWvC+v2xmFpcGIEsRuTOVcexXB/GtW4+FejTozRTXNm"
    "/AxHLkA19qftcP4M+KOneHviL4bvLe4u2/0O+tzgTAdULr6r8y59xXzRftbtIxRBuIwR2P8AhXRpLWOzMOeS0e6PLb/4V3Nt"
    "vaz1qTauOJEDY+tYtx4f8TaYzmOWC5C9NrlGr1uaeELjaykYBPeqtxbxyJNgbwRncPWs3CLWsSlVkjx2+1nxBp8RW5s7gRry"
    "WUCRfxI5qrF4s0fU9Cv7bU7ZjdMcw3ELbSvsQetdH4h+Lt5Yabd6AI4RbbjyYxu3dM56145dW9zeyyzQ5kQn5sDH8qzSin7m"
    "hteTXvnS2MMV3ab1Vfrio7iyO1yMdelGhXK29sYXUq2BnNWrmcHcMlh+tMm9jBuLP7x2/hWbcwA5UriugmmGDk4PvU+jaLHr"
    "MsoFxbxypgrFK+1n+nap9QucrZaC8kpeY/IMYFXrvUI9NRkjPzHuKs69ef2fI8AGJFO045rmJ90pLMTk0rtlDrvV5n+ZVwQc"
    "7jUaeJr9Rhpd4H94U6T/AFDDbmsxxyaEkVFu6PqOFjNvXIVhjB9RV+PMxZHO1uOgrMJUM7KeByPatFXW5jDg7ZAMH3NdPMef"
    "fyJVikiDgH51xxmr8b/MrH5TwpqmkpALDJUgDJq/HIjBwwBHcetHMHMW/mUvkgg469/UGrxZoWZlO7AAyP4h6Gqto6NuUNkD"
    "A56itOO2RN7gBl4BFCfkLmLcNw8uJFPzHAG7v7Vto0jlmP3eM5OD7Gsi2t44lZhngg7fUGtcwpJKUX5X2gqD39qSY+byLf8A"
    "abpPlRueIBWB7r9a8O8e/GrVPD/iqQadcPbvE3BVsV7TfiKyt3nduF/iz29K+WPjJpv2vxTLe2inZKfmA6Z9fxrOSUlY2pT1"
    "uej/AAn8bX/ijxpqWo3flyTTorO6pjew7kete1XN4NQVgePQY+6R/SvAPg0E0a3aSeLZLwc969oXxLYW8Tt5gw2O9aRaihSb"
    "b0RDqHh83ck+6JA7DII6GuK1Pw9JYvI0CyQsuMgc/lXZ6l8RdMim8yNwQRgxk1xmsfE22E9wY08yKThkPUHsQfam5xaCKkuh"
    "Vs/F2p6XMAzl1B4bPUVqS/E+CFGeWMbiMkehrzLWPE8l+8gjUqT0PTNc7c3dzNuEgIHrWPM18Jvo9zofFfxG1G8un8hwIj68"
    "Gk0CR9RiaSa4Ec6kFWz0NcZNbTOzAnPoa09EhSOKXzZzHOD8ozjilzdyl5HqFt8T7NbI2N5b3NlqokO+6hkD21wnYNHjKHg/"
    "MCQc9BWsuuRy4cyIwIB3Z614Zcs0mprtckemcg/Q1t+XeQHG5ih6AU6bcdUTNp7nrVxqFvIzPDcKQR8yM2OfXNVH1JTvKTqr"
    "Z6N3rzWO3nYn9+QKnOn3IRh5h5xwDWvPLsZWRifFPSjfX5ureNS7feKEYNUfArpZiSG5TBbnkDmt+bR5pQyu5x6moD4dEe5i"
    "5B4rO77Fpq1i3fWVlclmCIpPtisG60kDcUYj29K3UsXiVg2WU9yaqzwLubDbfbNDEmc1PYTHcoIcdgR1rL1PS7y0jZzCyjrk"
    "iuk1G6kslZwfmHtWdd+PGurF7eYA+461N12KV3scixLgl8nH6VFJyDg4+tXredZnkz3PU02WJCxHH4UDuZMiyAHB49jVV1fJ"
    "OK3Xt1IOBVWWAZOaCou7R76s2Qx3e1W4xKgcK2QeR9azyFBZcgE8irsdxuRtp+YYz71rzHJc0rV2LSrnk4Iq5DNiQ84YEYDf"
    "yrJhuVkn3Btu4gFj/Cf8KseY3nyKVweuM8g0cwrm8Lkbi6rkNgNjj8frWkLpxuAO4YB4PPvXP217GNxbGDjI9K13kix50Tja"
    "MAqeop3uTfyNu2mZ4ihJZDjDexq3HeMhaN3O6M/K464rDsbwxSzDIIXnbjqKuG7hkZph14Vge1HMCdiTWbme/ilRJCJehQd6"
    "86vNHeeeRJYNzDqD3969EcQXRZ87W4PB/wA5qFYIhdkuwLDBzj71LfUpTt0OMg0m48l44VMbrjHGM02fw9qVwjfOwX0PGK9J"
    "d7ZtzKg3cZU9/pSTXcTRlo1G7gFB/OhWK52eaQ+BbxhIJi2RggmrMfgJJfMWQ7Hxwx7+2K9NivYpYiJFwe22sPUrlIHcAB0Y"
    "8MB0qk12Dmb3OBn8EiDfkDA5yPzrJu9GEAYMQQeldhe3kiyMFkYKefwqheN5sUiyqsikdQOv09KlyLTdzhb+xWAHjafWuP8A"
    "EksltJ5kbYzwcdq9K1GFZAy9x2auR13w8LlX5wDjFZN9zVSOY8N3U91qaDOQDyDXrMZUJtYYJAyr15npGjvpd8HDHGRgivQh"
    "el0HmBXAGBVJ22CTuXofs2xwyhSRwc5/Oq0rIAwwUx0Zegqk9yCzMpyPrzVhZA6N84zjv3p82hBKZ/MRgWD4/A1FPMHBVlGT"
    "0LDqKrSkBmCnBHYd6qSvuDbXPHbNHMBPPN5O4ZPt3rMvX3ZYgY9aSaV3VgfmGM4qs78HDcfypXAp6jD9ohdQ25cY4rzzVLK5"
    "s7hwUYoT1xXozzAls4PbPeqN5bJcBskN7MKRSdjidPJUnJKk+orR2DLHoau3GnqGOMD61XaFlyM8fWlcd7kEgxnBB/Gq8vJP"
    "FWZEPOf1qIjBOMikXH4keuPcNNu28OpH4irltOW3E8OOfrVK1ZGR8n5h6elSvOqvnoD6GteY5LmihBkkGcA89elXFcmQsH+c"
    "AAZ6Gs0TIwLD7w96ke7jV+SOaLgtTY3KzOTgHjoeK0rbmJgGzkDGD+lc39vGWXjtz6Vahv8AYPvAZxyKObQRuQXTxrvR9xTA"
    "KnqanF8AXPQn+9XOzagBctu+R2xyOh96sPfAxbXIJ7H1HoadwN7+0GWJwcnb90jqKWLUhOpJOQDwR1BrLtLsIjxyfPHwCpPI"
    "+hpqXCQl1V/lc9TRcaZ0A1MxqUOGGQAQf0ps11IY2dZMNnpn/PNc+98PMZc7WPvwale/DwuQw7Zqbso6m01YyWxL8MMZI6/W"
    "sXWtRdJyzfMO7qevv9ayI9WABKsRjqD3p1xdLPBw+c8Ad8+hpcwyS4DOu0uACMhvX/69Zctwy71J+YfqKR784Kk7T6dR9RWf"
    "dTCfdzsYe/SlcpFi4f7QjcDI6HNZF5G2OnI6EnircFyVLbiCR/EP61Wnk+YlTwakq5khfLlORgHjB7VqwuNjK+AMcMDkGoZ4"
    "llIbHPfHQ00EIp2kFewNIdxz8OxYbfRh3pm4oCDlkPQ96QTqrkYwSPu9s1DPcLEeeFPpTuIfMSpJyeRnNVJpCxLKcMOoNSGc"
    "Nn5sH19frUEjqQQDhqdxETTkHBYj61HI/mA7cH1GeabNubceGx1qvuCk4J44607hcZKQS3JHtVaWQ5PWpppBjkbge4qrI4Yk"
    "jkeoNAXEebcmMDHpjFVXIIIAyPSpJGKZZTmo3kWQHcuD7UhlSWPOcZ+lRPHgnrVmQq2earyZRqZcH7yP/9k="
)
