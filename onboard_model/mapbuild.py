"""Build a SemanticMap from a floor plan: image + ROS map_server YAML + semantic boxes.

Pipeline (see docs/maps.md):

1. ``load_floorplan(yaml)``: the image is classified into occupied / free / unknown cells
   exactly as ROS map_server's ``trinary`` mode does (mean of the colour channels,
   ``p = (255 - value) / 255`` or ``value / 255`` with ``negate``, occupied if
   ``p > occupied_thresh``, free if ``p < free_thresh``).
2. The grid gets bit 0 on free cells; each annotation box sets bit ``class + 1`` on the
   free cells whose centre lies in the box.
3. The EDT is the Euclidean distance, in cells, from each cell to the nearest *occupied*
   cell, truncated at ``TRUNC_DIST`` (40) cells and scaled to 0..255 with
   ``floor(255 * min(d, 40) / 40)``. Unknown cells are not obstacles: this is what the
   shipped lab EDT shows (it is 0 exactly on the walls, and positive outside the building),
   and ``edt_from_obstacles(lab.edt == 0)`` reproduces the shipped EDT in every cell.

Geometry: the firmware computes ``u = roundf((x - MCL_origin_x) / RESOLUTION)`` and
``v = MAX_Y - roundf((y - MCL_origin_y) / RESOLUTION)``, so cell (u, v) is centred at
``(ox + u*res, oy + (MAX_Y - v)*res)``: the firmware origin is the centre of a cell one
row *below* the grid (v = MAX_Y). A ROS origin is the lower-left corner of the image. To
put every firmware cell centre on its image pixel centre, ``origin="ros"`` (default) stores
``MCL_origin_x = x0 + res/2`` and ``MCL_origin_y = y0 - res/2``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from onboard_model.map import CLASS_NAMES, FREE_BIT, SemanticMap

log = logging.getLogger(__name__)

TRUNC_DIST = 40
EDT_MAX = 255

_YAML_REQUIRED = ("image", "resolution", "origin")
_YAML_DEFAULTS: dict[str, Any] = {
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
    "mode": "trinary",
}

# Pixel values ROS uses when it saves a trinary map (map_saver): these classify back to the
# same state under the default thresholds.
_PGM_OCCUPIED, _PGM_FREE, _PGM_UNKNOWN = 0, 254, 205


class MapBuildError(ValueError):
    """A floor plan, YAML or annotation file that cannot be turned into a map."""


# --------------------------------------------------------------------------------------
# Exact Euclidean distance transform (numpy only)
# --------------------------------------------------------------------------------------


def squared_distance_transform(obstacles: np.ndarray, limit: int | None = None) -> np.ndarray:
    """Exact squared Euclidean distance, in cells², from each cell to the nearest obstacle.

    Separable and exact: a column pass gives each cell's distance to the nearest obstacle in
    its column, then a row pass takes ``min_k k² + g[v, u+k]²``. With ``limit`` the row pass
    looks only ``limit`` cells left and right, which is exact for every distance below
    ``limit``; results are clipped to ``limit²``. Without it the result is exact everywhere
    and cells with no obstacle in the grid get ``H² + W²`` (larger than any real distance).
    Returns int64 of the input's shape.
    """
    obst = np.asarray(obstacles, dtype=bool)
    if obst.ndim != 2:
        raise ValueError(f"obstacles must be 2-D, got shape {obst.shape}")
    h, w = obst.shape
    if limit is not None and limit < 1:
        raise ValueError(f"limit must be >= 1, got {limit}")
    cap_1d = (limit if limit is not None else h + w) + 1
    cap_sq = limit * limit if limit is not None else h * h + w * w

    # Column pass: forward and backward sweeps, vectorised over columns.
    g = np.empty((h, w), dtype=np.int64)
    run = np.full(w, cap_1d, dtype=np.int64)
    for v in range(h):
        run = np.where(obst[v], 0, np.minimum(run + 1, cap_1d))
        g[v] = run
    run = np.full(w, cap_1d, dtype=np.int64)
    for v in range(h - 1, -1, -1):
        run = np.where(obst[v], 0, np.minimum(run + 1, cap_1d))
        g[v] = np.minimum(g[v], run)
    g2 = g * g

    # Row pass: brute force over horizontal offsets (window = limit, or the whole row).
    reach = min(limit if limit is not None else w - 1, w - 1)
    best = np.minimum(g2, cap_sq)
    for k in range(1, reach + 1):
        kk = k * k
        if kk >= cap_sq:
            break
        np.minimum(best[:, k:], g2[:, :-k] + kk, out=best[:, k:])
        np.minimum(best[:, :-k], g2[:, k:] + kk, out=best[:, :-k])
    return best


def _isqrt(x: np.ndarray) -> np.ndarray:
    """floor(sqrt(x)) for non-negative int64 arrays, exact."""
    r = np.floor(np.sqrt(x.astype(np.float64))).astype(np.int64)
    r -= (r * r > x).astype(np.int64)
    r += ((r + 1) * (r + 1) <= x).astype(np.int64)
    return r


def edt_from_obstacles(obstacles: np.ndarray, trunc_dist: int = TRUNC_DIST) -> np.ndarray:
    """The firmware's uint8 EDT: ``floor(255 * min(d, trunc_dist) / trunc_dist)``.

    ``d`` is the exact Euclidean distance in cells to the nearest obstacle. The value is
    computed in integers, ``isqrt(255² · d²) // trunc_dist``, so there is no floating-point
    rounding to argue about (floor of a square root is the floor of the integer square root).
    """
    if trunc_dist < 1:
        raise ValueError(f"trunc_dist must be >= 1, got {trunc_dist}")
    d2 = squared_distance_transform(obstacles, limit=trunc_dist)
    scaled = _isqrt(d2 * (EDT_MAX * EDT_MAX)) // trunc_dist
    return np.minimum(scaled, EDT_MAX).astype(np.uint8)


def occupied_from_edt(edt: np.ndarray) -> np.ndarray:
    """The obstacle cells an EDT was built from: exactly the cells where it is 0.

    Any distance of at least one cell scales to at least ``floor(255/40) = 6``.
    """
    return np.asarray(edt) == 0


# --------------------------------------------------------------------------------------
# Floor plans (ROS map_server YAML + image)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FloorPlan:
    """A classified floor plan. Arrays are indexed [v, u] with v = 0 the image's top row."""

    occupied: np.ndarray  # bool
    free: np.ndarray  # bool
    resolution: float
    origin: tuple[float, float, float]  # ROS: lower-left corner of the image, yaw
    image_path: Path

    @property
    def unknown(self) -> np.ndarray:
        return ~(self.occupied | self.free)

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # type: ignore[return-value]


def _number(value: Any, key: str, where: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MapBuildError(f"{where}: {key} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise MapBuildError(f"{where}: {key} must be finite, got {value!r}")
    return float(value)


def read_map_yaml(yaml_path: str | Path) -> dict[str, Any]:
    """Read and validate a ROS map_server YAML; returns the settings with defaults filled."""
    path = Path(yaml_path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: map YAML not found")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise MapBuildError(f"{path}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict):
        raise MapBuildError(
            f"{path}: expected a mapping of map_server keys, got {type(doc).__name__}"
        )
    missing = [k for k in _YAML_REQUIRED if k not in doc]
    if missing:
        raise MapBuildError(f"{path}: missing key(s) {', '.join(missing)}")
    known = set(_YAML_REQUIRED) | set(_YAML_DEFAULTS)
    unknown = sorted(str(k) for k in doc if k not in known)
    if unknown:
        raise MapBuildError(
            f"{path}: unknown key(s) {', '.join(unknown)} (map_server keys: {', '.join(sorted(known))})"
        )
    cfg = {**_YAML_DEFAULTS, **doc}
    if not isinstance(cfg["image"], str) or not cfg["image"]:
        raise MapBuildError(f"{path}: image must be a file name, got {cfg['image']!r}")
    res = _number(cfg["resolution"], "resolution", path)
    if res <= 0:
        raise MapBuildError(f"{path}: resolution must be > 0, got {res}")
    origin = cfg["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapBuildError(f"{path}: origin must be [x, y, yaw], got {origin!r}")
    ox, oy, oyaw = (_number(v, f"origin[{i}]", path) for i, v in enumerate(origin))
    if oyaw != 0.0:
        raise MapBuildError(
            f"{path}: origin yaw is {oyaw}; the firmware's world2map has no rotation, "
            "so the map must be axis-aligned (yaw 0)"
        )
    negate = cfg["negate"]
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapBuildError(f"{path}: negate must be 0 or 1, got {negate!r}")
    occ_t = _number(cfg["occupied_thresh"], "occupied_thresh", path)
    free_t = _number(cfg["free_thresh"], "free_thresh", path)
    if not (0.0 <= free_t < occ_t <= 1.0):
        raise MapBuildError(
            f"{path}: need 0 <= free_thresh < occupied_thresh <= 1, got {free_t}, {occ_t}"
        )
    if cfg["mode"] not in ("trinary", "scale"):
        raise MapBuildError(
            f"{path}: mode {cfg['mode']!r} is not supported (use trinary; scale classifies "
            "the same way)"
        )
    return {
        "image": cfg["image"],
        "resolution": res,
        "origin": (ox, oy, oyaw),
        "negate": int(negate),
        "occupied_thresh": occ_t,
        "free_thresh": free_t,
        "mode": cfg["mode"],
    }


def load_floorplan(yaml_path: str | Path) -> FloorPlan:
    """Load a ROS map_server map (YAML + PNG/PGM) and classify its pixels."""
    path = Path(yaml_path)
    cfg = read_map_yaml(path)
    image_path = Path(cfg["image"])
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    if not image_path.is_file():
        raise FileNotFoundError(f"{path}: image {image_path} not found")
    img = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise MapBuildError(f"{image_path}: cannot be decoded as an image (PNG or PGM expected)")
    if img.dtype != np.uint8:
        raise MapBuildError(f"{image_path}: 8-bit images only, got {img.dtype}")
    alpha = None
    if img.ndim == 3:
        if img.shape[2] == 4:
            alpha = img[:, :, 3]
            img = img[:, :, :3]
        value = img.astype(np.float64).mean(axis=2)
    else:
        value = img.astype(np.float64)
    p = value / 255.0 if cfg["negate"] else (255.0 - value) / 255.0
    occupied = p > cfg["occupied_thresh"]
    free = p < cfg["free_thresh"]
    if alpha is not None and cfg["mode"] == "scale":
        transparent = alpha < 255
        occupied &= ~transparent
        free &= ~transparent
    if not free.any():
        raise MapBuildError(f"{image_path}: no free cell under the YAML's thresholds")
    return FloorPlan(
        occupied=occupied,
        free=free,
        resolution=cfg["resolution"],
        origin=cfg["origin"],
        image_path=image_path,
    )


# --------------------------------------------------------------------------------------
# Semantic annotations
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Annotation:
    """One semantic box: class id and (x1, y1, x2, y2) in metres, x1 <= x2, y1 <= y2."""

    class_id: int
    box: tuple[float, float, float, float]


def parse_annotations(
    doc: Any, class_names: Sequence[str] = CLASS_NAMES, where: str = "annotations"
) -> list[Annotation]:
    """Validate annotation JSON: a list (or {"annotations": [...]}) of {"class", "box"}.

    ``class`` is a class name (case-insensitive) or an id; ``box`` is [x1, y1, x2, y2] in
    metres (corners in any order). An optional ``comment`` is ignored.
    """
    if isinstance(doc, dict):
        if set(doc) != {"annotations"}:
            raise MapBuildError(f'{where}: expected a list or {{"annotations": [...]}}')
        doc = doc["annotations"]
    if not isinstance(doc, list):
        raise MapBuildError(f"{where}: expected a list of annotations, got {type(doc).__name__}")
    lookup = {name.lower(): i for i, name in enumerate(class_names)}
    out: list[Annotation] = []
    for k, item in enumerate(doc):
        tag = f"{where}[{k}]"
        if not isinstance(item, dict):
            raise MapBuildError(f"{tag}: expected an object with class and box")
        extra = sorted(set(item) - {"class", "box", "comment"})
        if extra:
            raise MapBuildError(f"{tag}: unknown key(s) {', '.join(extra)} (use class, box)")
        if "class" not in item or "box" not in item:
            raise MapBuildError(f"{tag}: needs both 'class' and 'box'")
        cls = item["class"]
        if isinstance(cls, str):
            if cls.lower() not in lookup:
                raise MapBuildError(
                    f"{tag}: unknown class {cls!r} (known: {', '.join(class_names)})"
                )
            class_id = lookup[cls.lower()]
        elif isinstance(cls, int) and not isinstance(cls, bool):
            if not 0 <= cls < len(class_names):
                raise MapBuildError(f"{tag}: class id {cls} outside 0..{len(class_names) - 1}")
            class_id = cls
        else:
            raise MapBuildError(f"{tag}: class must be a name or an integer id, got {cls!r}")
        box = item["box"]
        if not isinstance(box, list) or len(box) != 4:
            raise MapBuildError(f"{tag}: box must be [x1, y1, x2, y2], got {box!r}")
        x1, y1, x2, y2 = (_number(v, f"box[{i}]", Path(tag)) for i, v in enumerate(box))
        out.append(Annotation(class_id, (min(x1, x2), min(y1, y2), max(x1, x2), max(y1, y2))))
    return out


def load_annotations(
    path: str | Path, class_names: Sequence[str] = CLASS_NAMES
) -> list[Annotation]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: annotations file not found")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise MapBuildError(f"{p}: not valid JSON ({exc})") from exc
    return parse_annotations(doc, class_names, where=str(p))


def apply_annotations(
    smap: SemanticMap, annotations: Iterable[Annotation], *, free_only: bool = True
) -> np.ndarray:
    """Grid with the class bits of ``annotations`` set; returns a new uint16 array.

    A cell is in a box when its firmware centre (``cell_to_world``) lies in the closed box.
    Boxes must lie within the map's extent (cell edges), else MapBuildError. With
    ``free_only`` (default) bits go on free cells only: the firmware never reads a class
    bit on a non-free cell (ray tracing stops at the first non-free cell, and a particle's
    own cell is free).
    """
    grid = smap.grid.copy()
    res = smap.resolution
    x_lo, y_hi = smap.cell_to_world(0, 0)
    x_hi, y_lo = smap.cell_to_world(smap.max_x - 1, smap.max_y - 1)
    x_lo, y_lo = float(x_lo) - res / 2, float(y_lo) - res / 2
    x_hi, y_hi = float(x_hi) + res / 2, float(y_hi) + res / 2
    tol = 1e-3 * res  # float32 origins are off by up to ~1e-6 m; a box may touch the edge
    us = np.arange(smap.max_x)
    vs = np.arange(smap.max_y)
    cx, _ = smap.cell_to_world(us, np.zeros_like(us))
    _, cy = smap.cell_to_world(np.zeros_like(vs), vs)
    free = smap.free
    for k, ann in enumerate(annotations):
        x1, y1, x2, y2 = ann.box
        if x1 < x_lo - tol or x2 > x_hi + tol or y1 < y_lo - tol or y2 > y_hi + tol:
            raise MapBuildError(
                f"annotation {k} ({smap.class_names[ann.class_id]}): box {list(ann.box)} is "
                f"outside the map [{x_lo:.4f}, {y_lo:.4f}, {x_hi:.4f}, {y_hi:.4f}]"
            )
        inside = ((cy >= y1) & (cy <= y2))[:, None] & ((cx >= x1) & (cx <= x2))[None, :]
        target = inside & free if free_only else inside
        if not target.any():
            log.warning(
                "annotation %d (%s) box %s covers no %scell",
                k,
                smap.class_names[ann.class_id],
                list(ann.box),
                "free " if free_only else "",
            )
        grid[target] |= np.uint16(1 << (ann.class_id + 1))
    return grid


# --------------------------------------------------------------------------------------
# Floor plan -> SemanticMap, and back
# --------------------------------------------------------------------------------------


def firmware_origin(
    ros_origin: tuple[float, float] | Sequence[float], resolution: float
) -> tuple[float, float]:
    """MCL_origin_x/y (float32 values) that put firmware cell centres on the pixel centres."""
    res = float(np.float32(resolution))
    return (
        float(np.float32(float(ros_origin[0]) + res / 2)),
        float(np.float32(float(ros_origin[1]) - res / 2)),
    )


def ros_origin(smap: SemanticMap) -> tuple[float, float]:
    """The ROS map_server origin (image lower-left corner) of a SemanticMap."""
    return smap.origin_x - smap.resolution / 2, smap.origin_y + smap.resolution / 2


def _c_literal_value(value: float) -> float:
    """The decimal a C source would write for this float32 (config keeps C's literals)."""
    return float(np.format_float_positional(np.float32(value), unique=True))


def build_semantic_map(
    yaml_path: str | Path,
    annotations: str | Path | Sequence[Annotation] | None = None,
    *,
    trunc_dist: int = TRUNC_DIST,
    origin: str = "ros",
    edt_obstacles: str = "occupied",
    free_only: bool = True,
    template: SemanticMap | None = None,
    name: str | None = None,
) -> SemanticMap:
    """A SemanticMap from a ROS floor plan and semantic boxes.

    ``origin="ros"`` shifts the YAML origin by half a cell (see the module docstring) so
    cell centres match pixel centres; ``origin="firmware"`` uses the YAML origin verbatim as
    MCL_origin_x/y. ``edt_obstacles="occupied"`` (default, like the shipped lab EDT)
    measures distances to occupied cells; ``"nonfree"`` also treats unknown cells as walls.
    The MCL parameters that travel with a map (angles, thresholds, config) come from
    ``template`` (default: the lab map).
    """
    if origin not in ("ros", "firmware"):
        raise ValueError(f"origin must be 'ros' or 'firmware', got {origin!r}")
    if edt_obstacles not in ("occupied", "nonfree"):
        raise ValueError(f"edt_obstacles must be 'occupied' or 'nonfree', got {edt_obstacles!r}")
    plan = load_floorplan(yaml_path)
    base = template if template is not None else SemanticMap.lab()
    if isinstance(annotations, str | Path):
        ann = load_annotations(annotations, base.class_names)
    else:
        ann = list(annotations or [])
    res = float(np.float32(plan.resolution))
    if origin == "ros":
        ox, oy = firmware_origin(plan.origin[:2], res)
    else:
        ox, oy = float(np.float32(plan.origin[0])), float(np.float32(plan.origin[1]))
    grid = np.where(plan.free, np.uint16(FREE_BIT), np.uint16(0)).astype(np.uint16)
    obstacles = plan.occupied if edt_obstacles == "occupied" else ~plan.free
    if not obstacles.any():
        log.warning("floor plan %s has no obstacle cell: the EDT is 255 everywhere", yaml_path)
    edt = edt_from_obstacles(obstacles, trunc_dist)
    config = dict(base.config)
    config.update(
        {
            "MAX_X": int(grid.shape[1]),
            "MAX_Y": int(grid.shape[0]),
            "RESOLUTION": _c_literal_value(res),
            "MCL_origin_x": _c_literal_value(ox),
            "MCL_origin_y": _c_literal_value(oy),
            "TRUNC_DIST": int(trunc_dist),
        }
    )
    smap = SemanticMap(
        grid=grid,
        edt=edt,
        resolution=res,
        origin_x=ox,
        origin_y=oy,
        origin_yaw=0.0,
        class_names=base.class_names,
        angles=base.angles,
        conf_th=base.conf_th,
        loc_classes=base.loc_classes,
        config=config,
        name=name or Path(yaml_path).stem,
    )
    if ann:
        smap = replace(smap, grid=apply_annotations(smap, ann, free_only=free_only))
    return smap


def write_floorplan(smap: SemanticMap, outdir: str | Path, stem: str | None = None) -> Path:
    """Write a map's geometry as a ROS map (PGM + YAML); returns the YAML path.

    Occupied = EDT 0 (black), free = bit 0 (254), everything else unknown (205). The YAML
    origin is the image's lower-left corner, so ``build_semantic_map`` on the result gives
    back the same free bits, EDT, resolution and origin. Class bits are not written.
    """
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    stem = stem or smap.name
    occupied = occupied_from_edt(smap.edt)
    if (occupied & smap.free).any():
        raise MapBuildError("some cells are free and have EDT 0; a floor plan cannot hold that")
    img = np.full(smap.grid.shape, _PGM_UNKNOWN, dtype=np.uint8)
    img[smap.free] = _PGM_FREE
    img[occupied] = _PGM_OCCUPIED
    pgm = out / f"{stem}.pgm"
    if not cv2.imwrite(str(pgm), img):
        raise MapBuildError(f"{pgm}: could not be written")
    x0, y0 = ros_origin(smap)
    doc = {
        "image": pgm.name,
        "resolution": float(np.format_float_positional(np.float32(smap.resolution), unique=True)),
        "origin": [x0, y0, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    yml = out / f"{stem}.yaml"
    yml.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return yml


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m onboard_model.mapbuild FLOOR.yaml [-a ANN.json] -o MAP.npz [--headers DIR]``."""
    parser = argparse.ArgumentParser(
        prog="python -m onboard_model.mapbuild",
        description="Build a semantic map (.npz, optionally map.h/edt.h) from a ROS floor plan.",
    )
    parser.add_argument("yaml", help="ROS map_server YAML of the floor plan")
    parser.add_argument("-a", "--annotations", help="JSON list of {class, box} in metres")
    parser.add_argument("-o", "--output", required=True, help="output .npz")
    parser.add_argument("--headers", help="also write the firmware's map.h/edt.h into DIR")
    parser.add_argument("--origin", choices=("ros", "firmware"), default="ros")
    parser.add_argument("--edt-obstacles", choices=("occupied", "nonfree"), default="occupied")
    parser.add_argument("--trunc-dist", type=int, default=TRUNC_DIST)
    args = parser.parse_args(argv)
    try:
        smap = build_semantic_map(
            args.yaml,
            args.annotations,
            trunc_dist=args.trunc_dist,
            origin=args.origin,
            edt_obstacles=args.edt_obstacles,
        )
    except (MapBuildError, FileNotFoundError) as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 1
    smap.to_npz(args.output)
    if args.headers:
        from onboard_model.cheaders import export_map_headers

        export_map_headers(smap, args.headers)
    sys.stdout.write(
        f"{args.output}: {smap.max_x} x {smap.max_y} cells, resolution {smap.resolution:g}, "
        f"MCL_origin ({smap.origin_x:.9g}, {smap.origin_y:.9g}), sha256 {smap.sha256}\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "Annotation",
    "EDT_MAX",
    "FloorPlan",
    "MapBuildError",
    "TRUNC_DIST",
    "apply_annotations",
    "build_semantic_map",
    "edt_from_obstacles",
    "firmware_origin",
    "load_annotations",
    "load_floorplan",
    "main",
    "occupied_from_edt",
    "parse_annotations",
    "read_map_yaml",
    "ros_origin",
    "squared_distance_transform",
    "write_floorplan",
]
