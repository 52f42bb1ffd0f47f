"""Scripted flight: the true pose as a function of time (``pose_at(t) -> (x, y, z, yaw)``).

In scripted mode the vehicle's true pose follows a pattern and setpoints are ignored except
stop and emergency stop. Patterns are in the map frame and start with a take-off from the
floor at the first waypoint to ``altitude`` (0.9 m, inside the MCL's 0.5-1.3 m height gate).

* ``hover``: take off and hover at the start, turning slowly.
* ``square``: a square of side ``side_m`` around the start (checked against the map).
* ``tour``: a closed loop through the lab map's corridor and two rooms (waypoints checked
  for clearance in the tests; other maps: pass your own waypoints).
* a trajectory file: CSV rows ``t,x,y,z,yaw`` (s, m, m, m, rad), linearly interpolated,
  held at the last row; a header line is allowed.

Between waypoints the drone turns on the spot to face the next leg, then flies it, both with
a smooth rest-to-rest profile, so velocity and acceleration stay bounded. Legs that would
point the drone more than ``yaw_band`` (2.4 rad) away from its start yaw are flown sideways
instead, so the odometry yaw never wraps at +-pi (the firmware's MCL has no wrap handling).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from onboard_model.map import SemanticMap

from .vehicle import _smooth7, wrap_pi

DEFAULT_ALTITUDE = 0.9

# A loop through the lab map (map frame, metres): corridor -> upper-middle room through its
# door -> back to the corridor -> right corridor and back. Clearance >= 0.3 m from walls.
LAB_TOUR: tuple[tuple[float, float], ...] = (
    (-1.0, 0.2),
    (1.1, 0.2),
    (1.1, 2.2),
    (-0.9, 2.2),
    (-0.9, 4.0),
    (1.1, 4.0),
    (1.1, 2.2),
    (1.1, 0.2),
    (2.75, 0.2),
    (2.75, -3.5),
    (2.75, 0.2),
    (-2.5, 0.2),
)
LAB_START = (LAB_TOUR[0][0], LAB_TOUR[0][1], 0.0)


class Pattern(Protocol):
    def pose_at(self, t: float) -> tuple[float, float, float, float]: ...


@dataclass
class WaypointLoop:
    """Take off at ``waypoints[0]``, then fly the closed polygon forever (or once)."""

    waypoints: np.ndarray  # (n, 2)
    altitude: float = DEFAULT_ALTITUDE
    speed: float = 0.4  # m/s, mean speed of a leg
    turn_rate: float = 0.8  # rad/s, mean rate of a turn on the spot
    takeoff_s: float = 3.0
    start_yaw: float = 0.0
    loop: bool = True
    yaw_band: float | None = 2.4  # rad around start_yaw the heading stays in (None: free)

    def __post_init__(self) -> None:
        wp = np.asarray(self.waypoints, dtype=np.float64).reshape(-1, 2)
        self.waypoints = wp
        # segments: (kind, t0, duration, data)
        legs = []
        pts = list(wp)
        if self.loop and len(pts) > 1:
            pts.append(pts[0])
        yaw = self.start_yaw
        t = self.takeoff_s
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            d = b - a
            length = float(math.hypot(d[0], d[1]))
            if length < 1e-9:
                continue
            heading = self._leg_heading(math.atan2(d[1], d[0]), yaw)
            turn = abs(heading - yaw)
            if turn > 1e-9:
                dur = max(turn / self.turn_rate, 0.5)
                legs.append(("turn", t, dur, (a, yaw, heading)))
                t += dur
            yaw = heading
            dur = max(length / self.speed, 0.5)
            legs.append(("move", t, dur, (a, b, yaw)))
            t += dur
        if self.loop and len(pts) > 1:
            # turn back to the starting yaw modulo 2 pi so the next lap continues smoothly
            end = pts[-1]
            target = self.start_yaw + 2 * math.pi * round((yaw - self.start_yaw) / (2 * math.pi))
            if abs(target - yaw) > 1e-9:
                dur = max(abs(target - yaw) / self.turn_rate, 0.5)
                legs.append(("turn", t, dur, (end, yaw, target)))
                t += dur
                yaw = target
        self._legs = legs
        self._lap_s = t - self.takeoff_s
        self._lap_yaw = yaw - self.start_yaw

    def _leg_heading(self, tangent: float, yaw: float) -> float:
        """Face along the leg, unless that would take the yaw more than ``yaw_band`` from the
        start yaw: then fly the leg sideways. The firmware's MCL does not wrap odometry yaw
        (FORMAT.md §8), so a heading dithering around +-pi relative to the odometry frame
        would scramble its particles' headings at every wrap."""
        if self.yaw_band is None:
            return yaw + wrap_pi(tangent - yaw)
        for offset in (0.0, math.pi / 2, -math.pi / 2):
            rel = wrap_pi(tangent + offset - self.start_yaw)
            if abs(rel) <= self.yaw_band:
                return self.start_yaw + rel
        return self.start_yaw + wrap_pi(tangent - self.start_yaw)  # pragma: no cover

    @property
    def lap_s(self) -> float:
        return self._lap_s

    def pose_at(self, t: float) -> tuple[float, float, float, float]:
        x0, y0 = self.waypoints[0]
        if t < self.takeoff_s:
            s, _, _ = _smooth7(t / self.takeoff_s)
            return float(x0), float(y0), self.altitude * s, self.start_yaw
        if not self._legs:
            return float(x0), float(y0), self.altitude, self.start_yaw
        lap = 0
        tl = t - self.takeoff_s
        if self.loop and self._lap_s > 0:
            lap = int(tl // self._lap_s)
            tl -= lap * self._lap_s
        elif tl > self._lap_s:
            tl = self._lap_s
        tt = tl + self.takeoff_s
        yaw_off = lap * self._lap_yaw
        for kind, t0, dur, data in self._legs:
            if tt <= t0 + dur:
                s, _, _ = _smooth7((tt - t0) / dur)
                if kind == "turn":
                    p, ya, yb = data
                    return float(p[0]), float(p[1]), self.altitude, yaw_off + ya + (yb - ya) * s
                a, b, yaw = data
                p = a + (b - a) * s
                return float(p[0]), float(p[1]), self.altitude, yaw_off + yaw
        kind, t0, dur, data = self._legs[-1]
        if kind == "turn":
            p, _, yb = data
            return float(p[0]), float(p[1]), self.altitude, yaw_off + yb
        _, b, yaw = data
        return float(b[0]), float(b[1]), self.altitude, yaw_off + yaw


@dataclass
class HoverPattern:
    """Take off at (x, y) and hover, yawing slowly back and forth."""

    x: float
    y: float
    altitude: float = DEFAULT_ALTITUDE
    takeoff_s: float = 3.0
    yaw0: float = 0.0
    yaw_amplitude: float = 0.3
    yaw_period_s: float = 20.0

    def pose_at(self, t: float) -> tuple[float, float, float, float]:
        if t < self.takeoff_s:
            s, _, _ = _smooth7(t / self.takeoff_s)
            return self.x, self.y, self.altitude * s, self.yaw0
        ph = 2 * math.pi * (t - self.takeoff_s) / self.yaw_period_s
        return self.x, self.y, self.altitude, self.yaw0 + self.yaw_amplitude * math.sin(ph)


@dataclass
class TrajectoryPattern:
    """Linear interpolation of rows (t, x, y, z, yaw); the yaw is unwrapped first."""

    rows: np.ndarray  # (n, 5)

    def __post_init__(self) -> None:
        r = np.asarray(self.rows, dtype=np.float64).reshape(-1, 5)
        if r.shape[0] == 0:
            raise ValueError("trajectory has no rows")
        if np.any(np.diff(r[:, 0]) <= 0):
            raise ValueError("trajectory times must increase strictly")
        r = r.copy()
        r[:, 4] = np.unwrap(r[:, 4])
        self.rows = r

    @classmethod
    def from_csv(cls, path: str | Path) -> TrajectoryPattern:
        rows = []
        with open(path, newline="") as f:
            for i, rec in enumerate(csv.reader(f)):
                if not rec or rec[0].lstrip().startswith("#"):
                    continue
                try:
                    vals = [float(v) for v in rec[:5]]
                except ValueError:
                    if i == 0:
                        continue  # header
                    raise ValueError(f"{path}: line {i + 1}: not numeric: {rec}") from None
                if len(vals) != 5:
                    raise ValueError(f"{path}: line {i + 1}: expected t,x,y,z,yaw")
                rows.append(vals)
        return cls(np.array(rows))

    def pose_at(self, t: float) -> tuple[float, float, float, float]:
        r = self.rows
        tt = r[:, 0]
        return tuple(float(np.interp(t - tt[0] + tt[0], tt, r[:, k])) for k in range(1, 5))


def square_waypoints(x: float, y: float, side: float) -> np.ndarray:
    """From (x, y) out to a square of side ``side`` centred on (x, y), counter-clockwise;
    the loop passes through the centre once per lap."""
    h = side / 2.0
    return np.array(
        [(x, y), (x + h, y - h), (x + h, y + h), (x - h, y + h), (x - h, y - h), (x + h, y - h)]
    )


def make_pattern(
    name: str,
    semantic_map: SemanticMap,
    start: tuple[float, float, float],
    altitude: float = DEFAULT_ALTITUDE,
) -> Pattern:
    """``hover``, ``square`` or ``tour`` from ``start`` (x, y, yaw), or a CSV file path."""
    if name == "hover":
        return HoverPattern(start[0], start[1], altitude, yaw0=start[2])
    if name == "square":
        return WaypointLoop(square_waypoints(start[0], start[1], 1.0), altitude, start_yaw=start[2])
    if name == "tour":
        if semantic_map.name != "lab":
            raise ValueError("the built-in tour is for the lab map; use a trajectory file")
        return WaypointLoop(np.array(LAB_TOUR), altitude, start_yaw=start[2])
    path = Path(name)
    if path.suffix.lower() == ".csv" or path.exists():
        return TrajectoryPattern.from_csv(path)
    raise ValueError(f"unknown pattern {name!r} (hover, square, tour or a CSV file)")


def pattern_clearance(
    semantic_map: SemanticMap, pattern: Pattern, t_end: float, dt: float = 0.05
) -> float:
    """The smallest distance (m) from the pattern's path to a non-free cell over [0, t_end],
    measured with the map's EDT (truncated: values at the truncation mean 'at least')."""
    ts = np.arange(0.0, t_end + dt / 2, dt)
    poses = np.array([pattern.pose_at(float(t))[:2] for t in ts])
    u, v = semantic_map.world_to_cell(poses[:, 0], poses[:, 1])
    inside = semantic_map.in_bounds(u, v)
    if not inside.all():
        return 0.0
    free = (semantic_map.grid[v, u] & 1) != 0
    if not free.all():
        return 0.0
    trunc = float((semantic_map.config or {}).get("TRUNC_DIST", 40))
    edt = semantic_map.edt[v, u].astype(np.float64) / 255.0 * trunc * semantic_map.resolution
    return float(edt.min())
