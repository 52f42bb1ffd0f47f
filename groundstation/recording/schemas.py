"""Builders of the Foxglove protobuf messages the recorder writes on its decoded channels.

Each builder takes plain numbers and arrays plus a timestamp in **nanoseconds since the Unix
epoch** (the recorder converts host monotonic time before calling) and returns a message from
``foxglove_schemas_protobuf``. Conventions (see docs/recording.md):

- Frames: ``map`` (the semantic map, metres), ``odom`` (the Crazyflie's own state-estimate
  frame), ``base_link`` (the drone body), ``camera`` (the GAP9 camera).
- Yaw in radians, counter-clockwise about +z. The firmware's degrees are converted by the
  caller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

if TYPE_CHECKING:
    from onboard_model.map import SemanticMap

_F32 = PackedElementField.NumericType.FLOAT32
_U8 = PackedElementField.NumericType.UINT8
_U16 = PackedElementField.NumericType.UINT16


def timestamp(epoch_ns: int) -> Timestamp:
    epoch_ns = int(epoch_ns)
    return Timestamp(seconds=epoch_ns // 1_000_000_000, nanos=epoch_ns % 1_000_000_000)


def quaternion(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> Quaternion:
    """Rotation from intrinsic z-y'-x'' (yaw, pitch, roll) Euler angles in radians."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quaternion(
        x=sr * cp * cy - cr * sp * sy,
        y=cr * sp * cy + sr * cp * sy,
        z=cr * cp * sy - sr * sp * cy,
        w=cr * cp * cy + sr * sp * sy,
    )


def pose(
    x: float, y: float, z: float = 0.0, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0
) -> Pose:
    return Pose(
        position=Vector3(x=float(x), y=float(y), z=float(z)),
        orientation=quaternion(float(roll), float(pitch), float(yaw)),
    )


def pose_in_frame(
    epoch_ns: int, x: float, y: float, yaw: float, *, z: float = 0.0, frame: str = "map"
) -> PoseInFrame:
    return PoseInFrame(timestamp=timestamp(epoch_ns), frame_id=frame, pose=pose(x, y, z, yaw=yaw))


def odometry(
    epoch_ns: int,
    x: float,
    y: float,
    z: float,
    roll: float,
    pitch: float,
    yaw: float,
    *,
    velocity: Sequence[float] | None = None,
    frame: str = "odom",
    body_frame: str = "base_link",
) -> Odometry:
    msg = Odometry(
        timestamp=timestamp(epoch_ns),
        frame_id=frame,
        body_frame_id=body_frame,
        pose=pose(x, y, z, roll, pitch, yaw),
    )
    if velocity is not None:
        vx, vy, vz = (float(v) for v in velocity)
        msg.linear_velocity.CopyFrom(Vector3(x=vx, y=vy, z=vz))
    return msg


def point_cloud(
    epoch_ns: int,
    points: np.ndarray,
    *,
    frame: str = "base_link",
    extra: dict[str, np.ndarray] | None = None,
) -> PointCloud:
    """Points (N, 3) in metres, packed as float32 x, y, z and then one float32 per ``extra``
    field (e.g. ``{"range": ...}``), in order."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    columns = [pts]
    fields = [
        PackedElementField(name="x", offset=0, type=_F32),
        PackedElementField(name="y", offset=4, type=_F32),
        PackedElementField(name="z", offset=8, type=_F32),
    ]
    for i, (name, values) in enumerate((extra or {}).items()):
        col = np.asarray(values, dtype=np.float32).reshape(-1, 1)
        if len(col) != len(pts):
            raise ValueError(f"field {name!r} has {len(col)} values for {len(pts)} points")
        columns.append(col)
        fields.append(PackedElementField(name=name, offset=12 + 4 * i, type=_F32))
    packed = np.ascontiguousarray(np.hstack(columns), dtype="<f4")
    return PointCloud(
        timestamp=timestamp(epoch_ns),
        frame_id=frame,
        pose=pose(0.0, 0.0),
        point_stride=4 * packed.shape[1],
        fields=fields,
        data=packed.tobytes(),
    )


def particles(
    epoch_ns: int,
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    weight: np.ndarray,
    *,
    frame: str = "map",
) -> PointCloud:
    """The particle set as a point cloud (z = 0) with ``yaw`` and ``weight`` fields, so the 3D
    panel can colour by weight."""
    x = np.asarray(x, dtype=np.float32)
    pts = np.stack([x, np.asarray(y, dtype=np.float32), np.zeros_like(x)], axis=1)
    return point_cloud(epoch_ns, pts, frame=frame, extra={"yaw": yaw, "weight": weight})


def compressed_image(
    epoch_ns: int, data: bytes, *, format: str = "jpeg", frame: str = "camera"
) -> CompressedImage:
    return CompressedImage(
        timestamp=timestamp(epoch_ns), frame_id=frame, data=bytes(data), format=format
    )


def raw_image(
    epoch_ns: int,
    data: bytes,
    *,
    width: int,
    height: int,
    encoding: str,
    step: int | None = None,
    frame: str = "camera",
) -> RawImage:
    """``encoding`` is a Foxglove RawImage encoding: ``mono8``, ``mono16``, ``rgb8``,
    ``bayer_bggr8``, ``bayer_bggr16``... ``step`` defaults to width x bytes per pixel."""
    data = bytes(data)
    if step is None:
        if height <= 0 or len(data) % height:
            raise ValueError(f"{len(data)} bytes do not split into {height} rows")
        step = len(data) // height
    return RawImage(
        timestamp=timestamp(epoch_ns),
        frame_id=frame,
        width=int(width),
        height=int(height),
        encoding=encoding,
        step=int(step),
        data=data,
    )


@dataclass(frozen=True, slots=True)
class Box:
    """A detection box in image pixels (x right, y down), corners inclusive of the extent."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float
    label: str = ""
    confidence: float = 0.0


_BOX_COLOR = Color(r=1.0, g=0.6, b=0.0, a=1.0)
_TEXT_COLOR = Color(r=1.0, g=1.0, b=1.0, a=1.0)
_TEXT_BG = Color(r=0.0, g=0.0, b=0.0, a=0.6)


def image_annotations(epoch_ns: int, boxes: Sequence[Box]) -> ImageAnnotations:
    """Boxes as closed outlines with a "label 0.87" caption at the top-left corner."""
    ts = timestamp(epoch_ns)
    msg = ImageAnnotations(timestamp=ts)
    for b in boxes:
        corners = [
            (b.x_min, b.y_min),
            (b.x_max, b.y_min),
            (b.x_max, b.y_max),
            (b.x_min, b.y_max),
        ]
        msg.points.append(
            PointsAnnotation(
                timestamp=ts,
                type=PointsAnnotation.Type.LINE_LOOP,
                points=[Point2(x=float(px), y=float(py)) for px, py in corners],
                outline_color=_BOX_COLOR,
                thickness=2.0,
            )
        )
        caption = f"{b.label} {b.confidence:.2f}".strip()
        msg.texts.append(
            TextAnnotation(
                timestamp=ts,
                position=Point2(x=float(b.x_min), y=float(b.y_min)),
                text=caption,
                font_size=12.0,
                text_color=_TEXT_COLOR,
                background_color=_TEXT_BG,
            )
        )
    return msg


def frame_transform(
    epoch_ns: int,
    parent: str,
    child: str,
    x: float,
    y: float,
    z: float = 0.0,
    *,
    roll: float = 0.0,
    pitch: float = 0.0,
    yaw: float = 0.0,
) -> FrameTransform:
    return FrameTransform(
        timestamp=timestamp(epoch_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(x), y=float(y), z=float(z)),
        rotation=quaternion(float(roll), float(pitch), float(yaw)),
    )


def frame_transforms(transforms: Sequence[FrameTransform]) -> FrameTransforms:
    return FrameTransforms(transforms=list(transforms))


# The map as a Grid: one 5-byte cell per map cell.
GRID_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("bits", 0, _U16),  # the raw uint16 cell (bit 0 free, bit l+1 class l)
    ("edt", 2, _U8),  # truncated distance transform, 0..255
    ("free", 3, _U8),  # 1 free, 0 occupied
    ("class", 4, _U8),  # 1 + lowest semantic class present, 0 none
)
GRID_CELL_STRIDE = 5


def grid(epoch_ns: int, semantic_map: SemanticMap, *, frame: str = "map") -> Grid:
    """The semantic map as a foxglove.Grid in ``frame``.

    Grid rows run along +y from the grid's corner; the map's row 0 is the top of the plan, so
    rows are flipped. Cell (u, v) is centred at ``semantic_map.cell_to_world(u, v)``; the
    corner is half a cell beyond the centre of the bottom-left cell. ``origin_yaw`` is not
    applied (the firmware's world-to-map transform ignores it too).
    """
    bits = np.ascontiguousarray(semantic_map.grid[::-1], dtype="<u2")
    edt = np.ascontiguousarray(semantic_map.edt[::-1], dtype=np.uint8)
    rows, cols = bits.shape
    cells = np.zeros((rows, cols, GRID_CELL_STRIDE), dtype=np.uint8)
    cells[:, :, 0:2] = bits.view(np.uint8).reshape(rows, cols, 2)
    cells[:, :, 2] = edt
    cells[:, :, 3] = bits & 1
    classes = bits >> 1
    lowest = np.zeros(bits.shape, dtype=np.uint8)
    for c in range(15, -1, -1):  # the last assignment wins: the lowest class set
        lowest[(classes >> c) & 1 == 1] = c + 1
    cells[:, :, 4] = lowest
    res = float(semantic_map.resolution)
    cx, cy = semantic_map.cell_to_world(0, semantic_map.max_y - 1)
    return Grid(
        timestamp=timestamp(epoch_ns),
        frame_id=frame,
        pose=pose(float(cx) - res / 2, float(cy) - res / 2),
        column_count=cols,
        cell_size=Vector2(x=res, y=res),
        row_stride=cols * GRID_CELL_STRIDE,
        cell_stride=GRID_CELL_STRIDE,
        fields=[PackedElementField(name=n, offset=o, type=t) for n, o, t in GRID_FIELDS],
        data=cells.tobytes(),
    )
