"""The semantic map the MCL localises in: a uint16 grid, its EDT and its geometry.

Cell semantics (DESIGN 6): bit 0 set = free space; bit ``l + 1`` set = semantic class ``l``
present (13 classes). The EDT is uint8, the distance to the nearest occupied cell truncated
at ``TRUNC_DIST`` cells and scaled to 0..255. Row ``v`` 0 is the top of the floor plan: the
firmware maps ``y`` to ``v = MAX_Y - roundf((y - origin_y) / resolution)``.

The bit-exact float32 coordinate transforms live with the MCL kernels; the float64 helpers
here are for simulation, plotting and map tooling.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CLASS_NAMES: tuple[str, ...] = (
    "sink", "door", "fridge", "board", "table", "box", "plant",
    "drawers", "sofa", "cabinet", "chair", "extinguisher", "person",
)  # fmt: skip
FREE_BIT = 1
_DATA_DIR = Path(__file__).resolve().parent / "data"


@dataclass(frozen=True, eq=False)
class SemanticMap:
    grid: np.ndarray  # uint16 (MAX_Y, MAX_X), indexed [v, u]
    edt: np.ndarray  # uint8, same shape
    resolution: float = 0.05
    origin_x: float = 0.0
    origin_y: float = 0.0
    origin_yaw: float = 0.0
    class_names: tuple[str, ...] = CLASS_NAMES
    # MCL parameters that travel with the map in the firmware headers (float32 arrays).
    angles: np.ndarray | None = None
    conf_th: np.ndarray | None = None
    loc_classes: np.ndarray | None = None
    config: dict = field(default_factory=dict)
    name: str = "map"

    def __post_init__(self) -> None:
        if self.grid.dtype != np.uint16 or self.grid.ndim != 2:
            raise ValueError(
                f"grid must be a 2-D uint16 array, got {self.grid.dtype} {self.grid.shape}"
            )
        if self.edt.dtype != np.uint8 or self.edt.shape != self.grid.shape:
            raise ValueError(
                f"edt must be uint8 of shape {self.grid.shape}, got {self.edt.dtype} {self.edt.shape}"
            )

    # geometry ---------------------------------------------------------------------------
    @property
    def max_x(self) -> int:
        """Number of columns (the firmware's MAX_X)."""
        return int(self.grid.shape[1])

    @property
    def max_y(self) -> int:
        """Number of rows (the firmware's MAX_Y)."""
        return int(self.grid.shape[0])

    @property
    def free(self) -> np.ndarray:
        return (self.grid & FREE_BIT).astype(bool)

    def world_to_cell(self, x, y):
        """Float64 version of the firmware's world2map: returns integer (u, v) arrays."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        u = _round_half_away((x - self.origin_x) / self.resolution)
        v = self.max_y - _round_half_away((y - self.origin_y) / self.resolution)
        return u.astype(np.int64), v.astype(np.int64)

    def cell_to_world(self, u, v):
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        return u * self.resolution + self.origin_x, (
            self.max_y - v
        ) * self.resolution + self.origin_y

    def in_bounds(self, u, v) -> np.ndarray:
        u = np.asarray(u)
        v = np.asarray(v)
        return (u >= 0) & (u < self.max_x) & (v >= 0) & (v < self.max_y)

    def is_free(self, x, y) -> np.ndarray:
        """True where the world point lies on a free cell of the map."""
        u, v = self.world_to_cell(x, y)
        ok = self.in_bounds(u, v)
        out = np.zeros(np.shape(u), dtype=bool)
        out[ok] = (self.grid[v[ok], u[ok]] & FREE_BIT) != 0
        return out

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) in metres of the cell centres."""
        x0, y1 = self.cell_to_world(0, 0)
        x1, y0 = self.cell_to_world(self.max_x - 1, self.max_y - 1)
        return float(x0), float(y0), float(x1), float(y1)

    def class_mask(self, class_id: int) -> np.ndarray:
        return (self.grid & (1 << (class_id + 1))) != 0

    def class_id(self, name: str) -> int:
        """Index of a class by name (case-insensitive); KeyError lists the known names."""
        lookup = {n.lower(): i for i, n in enumerate(self.class_names)}
        try:
            return lookup[name.lower()]
        except KeyError:
            raise KeyError(
                f"unknown class {name!r} (known: {', '.join(self.class_names)})"
            ) from None

    @property
    def occupied(self) -> np.ndarray:
        """The obstacle cells the EDT measures from: exactly where the EDT is 0.

        Not the same as ``~free``: unknown cells (outside the building) are neither free nor
        obstacles, and the shipped lab EDT is positive there.
        """
        return self.edt == 0

    @property
    def sha256(self) -> str:
        """Identity of the map content (grid, EDT and geometry), for recordings."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.grid, dtype="<u2").tobytes())
        h.update(np.ascontiguousarray(self.edt, dtype="u1").tobytes())
        h.update(
            np.array(
                [self.resolution, self.origin_x, self.origin_y, self.origin_yaw], "<f4"
            ).tobytes()
        )
        return h.hexdigest()

    # files ------------------------------------------------------------------------------
    @classmethod
    def from_npz(cls, path: str | Path, name: str | None = None) -> SemanticMap:
        with np.load(path) as d:
            cfg = json.loads(str(d["config_json"])) if "config_json" in d.files else {}
            names = (
                tuple(str(s) for s in d["class_names"]) if "class_names" in d.files else CLASS_NAMES
            )
            return cls(
                grid=np.array(d["map"], dtype=np.uint16),
                edt=np.array(d["edt"], dtype=np.uint8),
                resolution=float(d["resolution"]),
                origin_x=float(d["origin_x"]),
                origin_y=float(d["origin_y"]),
                origin_yaw=float(d["origin_yaw"]) if "origin_yaw" in d.files else 0.0,
                class_names=names,
                angles=np.array(d["angles"], dtype=np.float32) if "angles" in d.files else None,
                conf_th=np.array(d["conf_th"], dtype=np.float32) if "conf_th" in d.files else None,
                loc_classes=np.array(d["loc_classes"], dtype=np.int8)
                if "loc_classes" in d.files
                else None,
                config=cfg,
                name=name or Path(path).stem,
            )

    def to_npz(self, path: str | Path) -> None:
        arrays: dict[str, np.ndarray] = {
            "map": self.grid,
            "edt": self.edt,
            "resolution": np.float32(self.resolution),
            "origin_x": np.float32(self.origin_x),
            "origin_y": np.float32(self.origin_y),
            "origin_yaw": np.float32(self.origin_yaw),
            "max_x": np.int32(self.max_x),
            "max_y": np.int32(self.max_y),
            "class_names": np.array(self.class_names),
            "config_json": np.array(json.dumps(self.config)),
        }
        for key in ("angles", "conf_th", "loc_classes"):
            val = getattr(self, key)
            if val is not None:
                arrays[key] = val
        np.savez_compressed(path, **arrays)

    @classmethod
    def from_floorplan(
        cls, yaml_path: str | Path, annotations: str | Path | None = None, **kwargs
    ) -> SemanticMap:
        """Build from a ROS map_server YAML + image and semantic boxes (see mapbuild)."""
        from onboard_model.mapbuild import build_semantic_map

        return build_semantic_map(yaml_path, annotations, **kwargs)

    @classmethod
    def from_headers(cls, map_h: str | Path, edt_h: str | Path, **kwargs) -> SemanticMap:
        """Read the firmware's ``map.h``/``edt.h`` (geometry from a template; see cheaders)."""
        from onboard_model.cheaders import import_map_headers

        return import_map_headers(map_h, edt_h, **kwargs)

    def to_headers(self, outdir: str | Path, *, provenance: bool = True) -> tuple[Path, Path]:
        """Write the firmware's ``map.h`` and ``edt.h`` into ``outdir``."""
        from onboard_model.cheaders import export_map_headers

        return export_map_headers(self, outdir, provenance=provenance)

    @classmethod
    def lab(cls) -> SemanticMap:
        """The lab map shipped with the package (the firmware's ``map.h``/``edt.h``)."""
        # Located next to this file rather than through importlib.resources by package name:
        # under pytest's default import mode a tests/onboard_model/ package can shadow the name.
        return cls.from_npz(_DATA_DIR / "map_lab.npz", name="lab")


def _round_half_away(a: np.ndarray) -> np.ndarray:
    """C's roundf: halves go away from zero (numpy's round goes to even)."""
    return np.sign(a) * np.floor(np.abs(a) + 0.5)
