"""``groundstation export-firmware FILE.mcap -o DIR``: a recorded flight -> the firmware's
offline inputs (``odom.h``, ``scan.h``, ``sem_q.h`` for the GAP9's ``RUN_FROM_FILE`` build).

The recording's raw packets are decoded again exactly as in the live session
(:class:`~groundstation.decoding.SessionDecoder`). Measurement rows come from

* TOF_MEASUREMENT frames (our bridge app: the very frames the GAP9 got), or
* the log blocks of the unmodified Nano-SMCL firmware, assembled by
  :class:`~groundstation.nanosmcl.rows.RowAssembler`; one row per sensor cycle is kept
  (:class:`~groundstation.nanosmcl.rows.CycleSelector`: a good row that the next round
  repeats; ``--no-confirm`` keeps every good row that starts a new cycle, mixed ones included;
  see docs/nano-smcl-firmware.md for the timing caveat).

``--source auto`` takes frames if the recording has any, else log rows. Ranges become metres
as the firmware intends (``float(mm) / 1000.0f``, binary32). Detection rows come from RESULTS
frames (app channel or CPX): the boxes the GAP9 fused, rebuilt as the model does
(``detection_rows_from_results``, profile ``intended`` corners or ``deployed`` slots), stamped
with the tick of the scan row they were fused after. The unmodified firmware prints only
confidence and class on its console, no box, so its recordings give no detection rows; since
C has no empty arrays, ``sem_q.h`` then holds one empty row stamped after the last scan (it
blocks nothing in the driver loop).

Times: ``t`` is the STM32 tick in ms minus the first row's tick (float32 holds whole ms
exactly only below 2^24 ms), unless ``--absolute-time``.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.decoding import SessionDecoder
from groundstation.messages import Decoded
from groundstation.model_stage import occupied_boxes
from groundstation.nanosmcl.rows import CycleSelector, MeasurementRow, RowAssembler
from groundstation.recording.reader import RecordingError, iter_raw_packets
from onboard_model.cheaders import MAX_DETECTIONS, export_inputs_headers
from onboard_model.mcl import detection_rows_from_results
from protocol import spi, streamer
from protocol.log import LogData

log = logging.getLogger(__name__)
F32 = np.float32
NO_DETECTION_DELAY_MS = 1_000_000.0


@dataclass
class ExportResult:
    inputs: dict[str, np.ndarray]
    source: str  # "frames" | "logs"
    rows: int
    detection_rows: int
    skipped_rows: int = 0  # log rows flagged or repeating a sensor cycle
    decode_errors: int = 0
    notes: list[str] = field(default_factory=list)


@dataclass
class _Row:
    tick: int
    odometry: tuple[float, ...]
    ranges_mm: tuple[int, ...]


def inputs_from_recording(
    path: str | Path,
    *,
    source: str = "auto",
    profile: str = "intended",
    angles_in_degrees: bool = False,
    absolute_time: bool = False,
    confirm: bool = True,
) -> ExportResult:
    """Decode a recording into the offline inputs layout (odom, scan, detections)."""
    if source not in ("auto", "frames", "logs"):
        raise ValueError("source must be auto, frames or logs")
    decoder = SessionDecoder()
    assembler = RowAssembler()
    selector = CycleSelector(confirm=confirm)
    frames: list[_Row] = []
    log_rows: list[_Row] = []
    errors = 0
    # detection rows are stamped with the tick of the scan row they follow, per source
    dets: dict[str, list[tuple[int, np.ndarray]]] = {"frames": [], "logs": []}

    def take_row(row: MeasurementRow) -> None:
        for r in selector.push(row):
            log_rows.append(_Row(r.tick_ms, tuple(r.odometry), tuple(r.ranges_mm)))  # type: ignore[arg-type]

    def take_results(frame: spi.ResultsFrame) -> None:
        boxes = occupied_boxes(frame.boxes)
        rows = detection_rows_from_results(boxes, profile)
        for name, scans in (("frames", frames), ("logs", log_rows)):
            if scans:
                dets[name].append((scans[-1].tick, rows))

    for pkt in iter_raw_packets(path):
        for item in decoder.decode(pkt):
            if not isinstance(item, Decoded):
                errors += 1
                continue
            payload = item.payload
            if isinstance(payload, spi.TofMeasurementFrame):
                frames.append(_Row(payload.tick_ms, payload.odometry.as_tuple(), payload.ranges_mm))
            elif isinstance(payload, LogData):
                for d in assembler.on_message(item):
                    take_row(d.payload)
            elif isinstance(payload, streamer.ResultsBuffer):
                take_results(payload.frame)
            elif isinstance(payload, spi.ResultsFrame):
                take_results(payload)
    for row in assembler.flush():
        take_row(row)
    skipped = selector.skipped + selector.unconfirmed

    chosen = source
    if source == "auto":
        chosen = "frames" if frames else "logs"
    rows = frames if chosen == "frames" else log_rows
    if not rows:
        raise ValueError(f"{path}: no measurement rows ({chosen}) in the recording")
    t0 = 0 if absolute_time else rows[0].tick
    notes: list[str] = []
    odom = np.zeros((len(rows), 7), dtype=F32)
    scan = np.zeros((len(rows), 89), dtype=F32)
    for i, r in enumerate(rows):
        t = F32(r.tick - t0)
        od = np.asarray(r.odometry, dtype=F32)
        if angles_in_degrees:
            od[3:6] = (od[3:6].astype(np.float64) * (math.pi / 180.0)).astype(F32)
        odom[i, 0], odom[i, 1:] = t, od
        scan[i, 0] = t
        scan[i, 1:] = np.asarray(r.ranges_mm, dtype=F32) / F32(1000.0)
    det_list = dets[chosen]
    if det_list:
        detections = np.zeros((len(det_list), 62), dtype=F32)
        for i, (tick, drows) in enumerate(det_list):
            n = min(len(drows), MAX_DETECTIONS)
            detections[i, 0] = F32(tick - t0)
            detections[i, 1] = F32(n)
            detections[i, 2 : 2 + 6 * n] = drows[:n].reshape(-1)
    else:
        detections = np.zeros((1, 62), dtype=F32)
        detections[0, 0] = odom[-1, 0] + F32(NO_DETECTION_DELAY_MS)
        notes.append("no RESULTS frames: sem_q.h holds one empty row after the last scan")
    if chosen == "logs":
        notes.append(f"log rows: {len(rows)} kept (one per sensor cycle), {skipped} flagged, "
                     f"repeating a cycle or unconfirmed ({selector.unconfirmed})")  # fmt: skip
    inputs = {"odom": odom, "scan": scan, "detections": detections}
    return ExportResult(inputs, chosen, len(rows), len(det_list), skipped, errors, notes)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "export-firmware",
        help="write a recording's ToF/odometry/detections as odom.h, scan.h, sem_q.h",
        description=(
            "Decode a recording and write the Nano-SMCL RUN_FROM_FILE input headers, so the "
            "flight can be compiled into the GAP9 build and its printed predictions compared "
            "with the model. Works with bridge recordings (TOF_MEASUREMENT frames) and with "
            "the unmodified firmware's log blocks (--firmware nano-smcl recordings)."
        ),
    )
    parser.add_argument("recording", metavar="FILE.mcap")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--source", choices=("auto", "frames", "logs"), default="auto",
                        help="measurement rows from TOF frames or log blocks (default: auto)")  # fmt: skip
    parser.add_argument("--profile", choices=("intended", "deployed"), default="intended",
                        help="how RESULTS boxes become detection slots (default: intended)")  # fmt: skip
    parser.add_argument("--angles-in-degrees", action="store_true",
                        help="convert roll/pitch/yaw from degrees (a real stateEstimate) to rad")  # fmt: skip
    parser.add_argument("--no-confirm", dest="confirm", action="store_false",
                        help="log rows: keep every new-cycle row, not only those the next "
                        "round repeats (mixed rows then pass)")  # fmt: skip
    parser.add_argument("--absolute-time", action="store_true",
                        help="keep STM32 ticks as t (default: ms since the first row)")  # fmt: skip
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        result = inputs_from_recording(
            args.recording,
            source=args.source,
            profile=args.profile,
            angles_in_degrees=args.angles_in_degrees,
            absolute_time=args.absolute_time,
            confirm=getattr(args, "confirm", True),
        )
        paths = export_inputs_headers(result.inputs, args.output)
    except (OSError, RecordingError, ValueError) as exc:
        print(f"export-firmware: {exc}", file=sys.stderr)
        return 1
    print(f"{result.rows} rows ({result.source}), {result.detection_rows} detection rows, "
          f"{result.decode_errors} decode errors")  # fmt: skip
    for note in result.notes:
        print(f"note: {note}")
    for key in ("odom", "scan", "detections"):
        print(f"wrote {paths[key]}")
    return 0
