"""Localisation quality as the paper reports it, from a recording and the true trajectory.

The model poses are re-derived from the recording's raw packets with the same bit-exact
model the live bridge runs (so a recording made without the model can be evaluated too),
each tagged with the STM32 tick of the ToF frame it follows; truth is a CSV of
``tick_ms,x,y,z,yaw`` (what ``groundstation mock --truth-out`` and ``make demo`` write), so
both are matched on the drone's own clock, not on host arrival times.

Definitions (docs/evaluation.md): the error at a frame is the Euclidean distance between the
model's (x, y) and the truth at the same tick. *Convergence*: the first frame from which the
error stays below ``threshold`` (0.5 m) for ``hold_s`` (2 s, as REFERENCE_RESULTS); *success*:
converged and never again above the threshold for longer than ``hold_s``; *ATE*: the RMS
position error from convergence to the end.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.core import CoreLoop
from groundstation.decoding import SessionDecoder
from groundstation.messages import Decoded, ModelPose
from groundstation.model_stage import ModelConfig, ModelStage
from groundstation.recording.reader import iter_raw_packets
from onboard_model.map import SemanticMap
from protocol import spi


@dataclass(frozen=True)
class Trajectories:
    tick_ms: np.ndarray  # (n,) STM32 tick of each ToF frame
    model: np.ndarray  # (n, 3) model x, y, yaw after that frame (NaN before the first)
    odometry: np.ndarray  # (n, 3) the frame's state estimate x, y, yaw


@dataclass(frozen=True)
class Evaluation:
    frames: int
    duration_s: float
    converged: bool
    convergence_time_s: float | None
    success: bool
    ate_m: float | None
    median_error_m: float | None
    final_error_m: float | None
    share_below_threshold: float
    times_s: np.ndarray
    errors_m: np.ndarray

    def as_dict(self) -> dict[str, object]:
        return {k: v for k, v in self.__dict__.items() if not isinstance(v, np.ndarray)}


class _Collect:
    def __init__(self) -> None:
        self.ticks: list[int] = []
        self.model: list[tuple[float, float, float]] = []
        self.odom: list[tuple[float, float, float]] = []
        self._pose = (math.nan, math.nan, math.nan)

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        p = msg.payload
        if isinstance(p, ModelPose):
            self._pose = (p.x, p.y, p.yaw)
            if self.model:
                self.model[-1] = self._pose
        elif isinstance(p, spi.TofMeasurementFrame):
            self.ticks.append(p.tick_ms)
            self.odom.append((p.odometry.x, p.odometry.y, p.odometry.yaw))
            self.model.append(self._pose)

    def close(self) -> None:
        pass


def model_trajectory(
    path: str | Path,
    config: ModelConfig | None = None,
    semantic_map: SemanticMap | None = None,
    *,
    detector: str = "onboard",
) -> Trajectories:
    """Replays a recording through the model; the pose after each ToF frame.

    ``detector`` is what feeds the camera fuse, as ``run --detector``: the recorded RESULTS
    boxes (``onboard``), the ground detector run inline on the recorded images (``ground``:
    every image is inferred, where a live run may have dropped some while busy), or nothing.
    """
    import argparse

    from groundstation.detector_stage import detector_stages

    det = detector_stages(argparse.Namespace(detector=detector), synchronous=True)
    stage = ModelStage.create(semantic_map, det.model_config(config or ModelConfig()))
    sink = _Collect()
    # processors run after sinks: the collector sees a frame, then the pose it produced
    loop = CoreLoop([sink, *det.sinks], SessionDecoder(), processors=[stage, *det.processors])
    det.attach(loop, stage)
    for pkt in iter_raw_packets(path, log_time_order=False):
        loop.process(pkt)
    loop.stop()
    return Trajectories(
        np.array(sink.ticks, dtype=np.int64),
        np.array(sink.model, dtype=np.float64).reshape(-1, 3),
        np.array(sink.odom, dtype=np.float64).reshape(-1, 3),
    )


class _FrameTimes:
    """Collects each ToF frame's host time, tick and odometry (no model)."""

    def __init__(self) -> None:
        self.t_ns: list[int] = []
        self.ticks: list[int] = []
        self.odom: list[tuple[float, float, float]] = []

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        p = msg.payload
        if isinstance(p, spi.TofMeasurementFrame):
            self.t_ns.append(msg.t_host_ns)
            self.ticks.append(p.tick_ms)
            self.odom.append((p.odometry.x, p.odometry.y, p.odometry.yaw))

    def close(self) -> None:
        pass


def recorded_trajectory(path: str | Path) -> Trajectories | None:
    """The model poses the live bridge recorded on ``/model/pose``, each assigned to the ToF
    frame it followed, or None if the recording has none.

    A pose the model derived from a frame is stamped with that frame's host time, so the
    model after frame k is the last recorded pose stamped before frame k + 1. This is what the
    bridge computed live, including a ground detector's results fused wherever they arrived
    (a re-run cannot reproduce that timing; for the onboard detector the two are identical).
    """
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap.reader import make_reader

    from groundstation.recording.reader import anchor_from_metadata, read_metadata

    anchor = anchor_from_metadata(read_metadata(path))
    t_pose: list[int] = []
    poses: list[tuple[float, float, float]] = []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/model/pose"]):
            m = PoseInFrame()
            m.ParseFromString(message.data)
            q = m.pose.orientation
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            t = anchor.to_monotonic_ns(message.log_time) if anchor else message.log_time
            t_pose.append(t)
            poses.append((m.pose.position.x, m.pose.position.y, yaw))
    if not poses:
        return None
    frames = _FrameTimes()
    loop = CoreLoop([frames], SessionDecoder())
    for pkt in iter_raw_packets(path, log_time_order=False):
        loop.process(pkt)
    loop.stop()
    order = np.argsort(np.array(t_pose, dtype=np.int64), kind="stable")
    tp = np.array(t_pose, dtype=np.int64)[order]
    pa = np.array(poses, dtype=np.float64).reshape(-1, 3)[order]
    # frame k's slot holds the model as it was just before frame k + 1 arrived: its own pose
    # and any fuse that followed it (what model_trajectory records, too)
    t_frames = np.array(frames.t_ns, dtype=np.int64)
    bounds = np.append(t_frames[1:], np.iinfo(np.int64).max)
    idx = np.searchsorted(tp, bounds, side="left") - 1
    model = np.full((len(idx), 3), np.nan)
    model[idx >= 0] = pa[idx[idx >= 0]]
    return Trajectories(
        np.array(frames.ticks, dtype=np.int64),
        model,
        np.array(frames.odom, dtype=np.float64).reshape(-1, 3),
    )


def read_truth(path: str | Path) -> np.ndarray:
    """(n, 5) tick_ms, x, y, z, yaw from a truth CSV (header line required)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        need = {"tick_ms", "x", "y", "z", "yaw"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise ValueError(f"{path}: a truth CSV needs the columns {sorted(need)}")
        rows = [[float(r[k]) for k in ("tick_ms", "x", "y", "z", "yaw")] for r in reader]
    if not rows:
        raise ValueError(f"{path}: no truth rows")
    return np.array(rows, dtype=np.float64)


def write_truth(
    path: str | Path, rows: Iterable[tuple[int, tuple[float, float, float, float]]]
) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tick_ms", "x", "y", "z", "yaw"])
        for tick, (x, y, z, yaw) in rows:
            w.writerow([tick, f"{x:.6f}", f"{y:.6f}", f"{z:.6f}", f"{yaw:.6f}"])


def truth_at(truth: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Truth (x, y, z, yaw) at the given ticks (linear interpolation between rows)."""
    t = truth[:, 0]
    order = np.argsort(t)
    t, tr = t[order], truth[order]
    out = np.empty((len(ticks), 4))
    for k in range(3):
        out[:, k] = np.interp(ticks, t, tr[:, k + 1], left=np.nan, right=np.nan)
    yaw = np.unwrap(tr[:, 4])
    out[:, 3] = np.interp(ticks, t, yaw, left=np.nan, right=np.nan)
    return out


def evaluate(
    traj: Trajectories, truth: np.ndarray, *, threshold: float = 0.5, hold_s: float = 2.0
) -> Evaluation:
    ticks = traj.tick_ms.astype(np.float64)
    tr = truth_at(truth, ticks)
    err = np.hypot(traj.model[:, 0] - tr[:, 0], traj.model[:, 1] - tr[:, 1])
    ok = np.isfinite(err)
    times = (ticks - ticks[0]) / 1000.0 if len(ticks) else ticks
    t, e = times[ok], err[ok]
    if len(e) == 0:
        return Evaluation(0, 0.0, False, None, False, None, None, None, 0.0, t, e)
    below = e < threshold
    conv_idx = None
    for i in range(len(e)):
        if not below[i]:
            continue
        j = np.searchsorted(t, t[i] + hold_s)
        if j >= len(e) and t[-1] - t[i] < hold_s:
            break
        if below[i:j].all():
            conv_idx = i
            break
    success = False
    ate = None
    if conv_idx is not None:
        success = True
        run_start = None
        for i in range(conv_idx, len(e)):
            if below[i]:
                run_start = None
            else:
                run_start = t[i] if run_start is None else run_start
                if t[i] - run_start > hold_s:
                    success = False
                    break
        ate = float(np.sqrt(np.mean(e[conv_idx:] ** 2)))
    return Evaluation(
        frames=int(len(e)),
        duration_s=float(t[-1] - t[0]),
        converged=conv_idx is not None,
        convergence_time_s=None if conv_idx is None else float(t[conv_idx]),
        success=success,
        ate_m=ate,
        median_error_m=float(np.median(e)),
        final_error_m=float(e[-1]),
        share_below_threshold=float(below.mean()),
        times_s=t,
        errors_m=e,
    )


def plot(
    path: str | Path,
    semantic_map: SemanticMap,
    traj: Trajectories,
    truth: np.ndarray,
    result: Evaluation | None = None,
    title: str = "",
) -> None:
    """PNG: the floor plan with the truth, odometry and model trajectories, and the error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.4, 1]})
    x0, y0, x1, y1 = semantic_map.bounds
    res = semantic_map.resolution
    img = np.where(semantic_map.free, 1.0, 0.35)
    ax.imshow(
        img,
        cmap="gray",
        vmin=0,
        vmax=1,
        origin="upper",
        extent=(x0 - res / 2, x1 + res / 2, y0 - res / 2, y1 + res / 2),
    )
    sem = (semantic_map.grid >> 1) != 0
    ys, xs = np.nonzero(sem)
    wx, wy = semantic_map.cell_to_world(xs, ys)
    ax.scatter(wx, wy, s=0.3, c="tab:orange", alpha=0.4, label="semantic objects")
    tr = truth_at(truth, traj.tick_ms.astype(np.float64))
    ax.plot(tr[:, 0], tr[:, 1], "k-", lw=1.8, label="truth")
    # odometry lives in its own frame: shown aligned to the truth at its first frame
    od = _align_odometry(traj.odometry, tr)
    ax.plot(od[:, 0], od[:, 1], "-", color="tab:blue", lw=1.0, label="odometry (aligned at start)")
    ax.plot(traj.model[:, 0], traj.model[:, 1], ".", color="tab:red", ms=2.5, label="model (MCL)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(title or "trajectories over the floor plan")
    if result is not None and len(result.errors_m):
        ax2.plot(result.times_s, result.errors_m, color="tab:red", lw=1)
        ax2.axhline(0.5, color="gray", ls="--", lw=0.8)
        if result.convergence_time_s is not None:
            ax2.axvline(
                result.convergence_time_s,
                color="tab:green",
                ls=":",
                label=f"converged at {result.convergence_time_s:.1f} s",
            )
            ax2.legend(fontsize=8)
        ax2.set_xlabel("time [s]")
        ax2.set_ylabel("position error [m]")
        ax2.set_yscale("log")
        ax2.set_title("model error vs truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _align_odometry(odom: np.ndarray, truth: np.ndarray) -> np.ndarray:
    good = np.isfinite(truth[:, 0])
    if not good.any() or len(odom) == 0:
        return odom[:, :2]
    i = int(np.argmax(good))
    dyaw = truth[i, 3] - odom[i, 2]
    c, s = math.cos(dyaw), math.sin(dyaw)
    d = odom[:, :2] - odom[i, :2]
    return np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1) + truth[i, :2]
