"""Check the model against a golden trace: ``python -m onboard_model.verify INPUTS.npz TRACE.npz``.

Runs the offline driver on the inputs with the trace's seed and particle count and compares
every event (kind, row, detection row, RNG state, particle SHA-256, prediction, odometry
command, aux) with the trace. Prints ``events bit-exact: K/E`` and exits 0 iff all E events
match. At the first divergence it says what differs and, from the stored particle
checkpoints (at that event, else the next one), which particle and field differ first, with
both bit patterns.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .mcl import EVENT_KINDS, Event, OnboardMcl, RowLog

EXIT_OK, EXIT_DIVERGED, EXIT_USAGE = 0, 1, 2
FIELDS = ("x", "y", "theta", "w")


@dataclass
class Trace:
    kind: np.ndarray
    row: np.ndarray
    det_row: np.ndarray
    rng: np.ndarray
    sha: np.ndarray
    has_pred: np.ndarray
    pred: np.ndarray
    cmd: np.ndarray
    aux: np.ndarray
    checkpoint_idx: np.ndarray
    checkpoints: np.ndarray
    seed: int
    particle_num: int
    rows: RowLog | None = None

    @classmethod
    def load(cls, path: Path) -> Trace:
        with np.load(path) as d:
            return cls(
                kind=np.array(d["event_kind"]),
                row=np.array(d["event_row"]),
                det_row=np.array(d["event_det_row"]),
                rng=np.array(d["event_rng"]),
                sha=np.array(d["event_sha256"]),
                has_pred=np.array(d["event_has_pred"]),
                pred=np.array(d["event_pred"], dtype="<f4"),
                cmd=np.array(d["event_cmd"], dtype="<f4"),
                aux=np.array(d["event_aux"]),
                checkpoint_idx=np.array(d["checkpoint_event_idx"]),
                checkpoints=np.array(d["checkpoint_particles"], dtype="<f4"),
                seed=int(d["seed"]),
                particle_num=int(d["particle_num"]),
                rows=RowLog(
                    gate=np.array(d["row_gate"]),
                    trigger=np.array(d["row_trigger"]),
                    masked=np.array(d["row_masked"]),
                    fused=np.array(d["row_fused"]),
                )
                if "row_gate" in d.files
                else None,
            )

    def __len__(self) -> int:
        return int(self.kind.size)


def _hex(v) -> str:
    return f"0x{int(np.array(v, dtype='<f4').view('<u4')):08x}"


def _fmt_f32(v) -> str:
    return f"{float(np.float32(v))!r} ({_hex(v)})"


def _fmt_vec(values) -> str:
    if values is None:
        return "none"
    return "(" + ", ".join(_fmt_f32(v) for v in values) + ")"


def _bits_equal(a, b) -> bool:
    return np.array(a, dtype="<f4").tobytes() == np.array(b, dtype="<f4").tobytes()


def compare_event(ev: Event, tr: Trace, e: int) -> list[str]:
    """Names of the fields of model event ``ev`` that differ from trace event ``e``."""
    diffs = []
    if ev.kind_index != int(tr.kind[e]):
        diffs.append("kind")
    if ev.row != int(tr.row[e]):
        diffs.append("row")
    if ev.det_row != int(tr.det_row[e]):
        diffs.append("det_row")
    if ev.rng != int(tr.rng[e]):
        diffs.append("rng")
    if ev.sha256() != str(tr.sha[e]):
        diffs.append("sha256")
    if bool(tr.has_pred[e]) != (ev.prediction is not None) or (
        ev.prediction is not None and not _bits_equal(ev.prediction, tr.pred[e])
    ):
        diffs.append("prediction")
    trace_has_cmd = not np.isnan(tr.cmd[e]).all()
    if trace_has_cmd != (ev.cmd is not None) or (
        ev.cmd is not None and not _bits_equal(ev.cmd, tr.cmd[e])
    ):
        diffs.append("cmd")
    if ev.aux != int(tr.aux[e]):
        diffs.append("aux")
    return diffs


def describe_particles(model: np.ndarray, golden: np.ndarray) -> list[str]:
    """Lines naming the first differing particle/field (bit patterns) and the count."""
    m = np.ascontiguousarray(model, dtype="<f4")
    g = np.ascontiguousarray(golden, dtype="<f4")
    if m.shape != g.shape:
        return [f"particle arrays differ in shape: model {m.shape}, trace {g.shape}"]
    diff = m.view("<u4") != g.view("<u4")
    rows = np.flatnonzero(diff.any(axis=1))
    if rows.size == 0:
        return ["all particles are bit-identical"]
    p = int(rows[0])
    f = int(np.flatnonzero(diff[p])[0])
    return [
        f"first differing particle {p}, field {FIELDS[f]}: "
        f"model {_fmt_f32(m[p, f])}, trace {_fmt_f32(g[p, f])}",
        f"model particle {p}: {_fmt_vec(m[p])}",
        f"trace particle {p}: {_fmt_vec(g[p])}",
        f"{rows.size} of {m.shape[0]} particles differ "
        f"(fields: " + ", ".join(f"{FIELDS[i]} {int(diff[:, i].sum())}" for i in range(4)) + ")",
    ]


def describe_rows(model: RowLog, golden: RowLog) -> list[str]:
    """The first row whose diagnostics (gate, trigger, masked, fused) differ, if any."""
    names = ("gate", "trigger", "masked", "fused")
    n = min(model.gate.size, golden.gate.size)
    for i in range(n):
        diffs = [
            f"{name} model {int(getattr(model, name)[i])}, trace {int(getattr(golden, name)[i])}"
            for name in names
            if int(getattr(model, name)[i]) != int(getattr(golden, name)[i])
        ]
        if diffs:
            return [f"first row whose diagnostics differ: row {i}: " + "; ".join(diffs)]
    return ["row diagnostics (gate, trigger, masked, fused) all agree"]


def _event_label(kind: int, row: int, det_row: int) -> str:
    name = EVENT_KINDS[kind] if 0 <= kind < len(EVENT_KINDS) else f"kind {kind}"
    det = f", detection row {det_row}" if det_row >= 0 else ""
    return f"{name}, row {row}{det}"


class _Progress:
    def __init__(self, total: int, enabled: bool) -> None:
        self.total = total
        self.enabled = enabled
        self.t0 = time.monotonic()
        self.last = self.t0
        self.tty = sys.stderr.isatty()
        self.shown = False

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self.last < (0.25 if self.tty else 2.0) or now - self.t0 < 1.0:
            return
        self.last = now
        msg = f"  verifying: event {done}/{self.total} ({now - self.t0:.1f} s)"
        sys.stderr.write(("\r" + msg) if self.tty else (msg + "\n"))
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def verify(
    inputs_path: Path,
    trace_path: Path,
    map_path: Path | None = None,
    progress: bool = True,
    out=None,
) -> int:
    """Run the check, print the report to ``out`` (stdout), return the exit status."""
    out = out or sys.stdout
    tr = Trace.load(trace_path)
    with np.load(inputs_path) as d:
        inputs = {k: np.array(d[k]) for k in ("odom", "scan", "detections")}
    semantic_map = None
    if map_path is not None:
        from .map import SemanticMap

        semantic_map = SemanticMap.from_npz(map_path)
    model = OnboardMcl(map=semantic_map, particle_num=tr.particle_num, seed=tr.seed)
    total = len(tr)
    print(
        f"verifying {inputs_path.name} against {trace_path.name}: {inputs['odom'].shape[0]} rows, "
        f"{inputs['detections'].shape[0]} detection rows, N={tr.particle_num}, seed {tr.seed}, "
        f"{total} trace events",
        file=out,
    )
    checkpoints = {int(e): k for k, e in enumerate(tr.checkpoint_idx)}
    matched = 0
    produced = 0
    first: tuple[int, Event, list[str]] | None = None
    last_good_checkpoint: int | None = None
    particle_report: list[str] | None = None
    bar = _Progress(total, progress)
    row_log = RowLog.empty(inputs["odom"].shape[0])
    for e, ev in enumerate(model.offline(inputs, row_log)):
        produced += 1
        bar.update(e)
        if e >= total:
            continue
        diffs = compare_event(ev, tr, e)
        if not diffs:
            matched += 1
            if first is None and e in checkpoints:
                last_good_checkpoint = e
        elif first is None:
            first = (e, ev, diffs)
        if first is not None and particle_report is None and e in checkpoints:
            golden = tr.checkpoints[checkpoints[e]]
            where = (
                "at the divergent event" if e == first[0] else f"at the next checkpoint, event {e}"
            )
            particle_report = [f"particles {where}:"] + [
                "  " + line for line in describe_particles(ev.particles, golden)
            ]
    bar.close()
    if first is not None:
        e, ev, diffs = first
        print(
            f"first divergence at event {e} ({_event_label(int(tr.kind[e]), int(tr.row[e]), int(tr.det_row[e]))})",
            file=out,
        )
        if "kind" in diffs or "row" in diffs or "det_row" in diffs:
            print(f"  model event is {_event_label(ev.kind_index, ev.row, ev.det_row)}", file=out)
        print(f"  differs in: {', '.join(diffs)}", file=out)
        mark = {True: "DIFFERENT", False: "same"}
        print(
            f"  rng state:  model 0x{ev.rng:08x}, trace 0x{int(tr.rng[e]):08x}  "
            f"[{mark['rng' in diffs]}]",
            file=out,
        )
        print(
            f"  sha256:     model {ev.sha256()[:16]}…, trace {str(tr.sha[e])[:16]}…  "
            f"[{mark['sha256' in diffs]}]",
            file=out,
        )
        trace_pred = tuple(tr.pred[e]) if tr.has_pred[e] else None
        print(
            f"  prediction: model {_fmt_vec(ev.prediction)}, trace {_fmt_vec(trace_pred)}  "
            f"[{mark['prediction' in diffs]}]",
            file=out,
        )
        if "cmd" in diffs:
            trace_cmd = None if np.isnan(tr.cmd[e]).all() else tuple(tr.cmd[e])
            print(f"  cmd:        model {_fmt_vec(ev.cmd)}, trace {_fmt_vec(trace_cmd)}", file=out)
        if "aux" in diffs:
            print(f"  aux:        model {ev.aux}, trace {int(tr.aux[e])}", file=out)
        if last_good_checkpoint is not None:
            print(f"  last matching checkpoint: event {last_good_checkpoint}", file=out)
        for line in particle_report or ["  no particle checkpoint at or after the divergence"]:
            print("  " + line, file=out)
        if tr.rows is not None:
            for line in describe_rows(row_log, tr.rows):
                print("  " + line, file=out)
    if produced != total:
        print(f"the model produced {produced} events, the trace has {total}", file=out)
    print(f"events bit-exact: {matched}/{total}", file=out)
    return EXIT_OK if matched == total and produced == total else EXIT_DIVERGED


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m onboard_model.verify",
        description="Replay INPUTS through the bit-exact model and compare with TRACE.",
    )
    ap.add_argument("inputs", type=Path, help="<case>.inputs.npz (FORMAT.md §4)")
    ap.add_argument("trace", type=Path, help="<case>.trace.npz (FORMAT.md §5)")
    ap.add_argument("--map", type=Path, default=None, help="map .npz (default: the lab map)")
    ap.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    for p in (args.inputs, args.trace, args.map):
        if p is not None and not p.is_file():
            print(f"error: no such file: {p}", file=sys.stderr)
            return EXIT_USAGE
    try:
        return verify(args.inputs, args.trace, args.map, progress=not args.no_progress)
    except (KeyError, ValueError, OSError) as exc:
        print(f"error: cannot read the inputs/trace: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
