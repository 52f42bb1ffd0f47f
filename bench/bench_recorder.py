"""Recorder and reader throughput: raw packets/s written and read back (replay speed depends
on the reader), image MB/s for JPEG-sized and raw camera frames."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording import McapRecorder, iter_raw_packets


def _raw_packets(n: int) -> list[RawPacket]:
    rng = np.random.default_rng(0)
    t0 = time.monotonic_ns()
    kinds = [(Link.CRTP, Direction.RX)] * 8 + [(Link.CRTP, Direction.TX), (Link.CPX, Direction.RX)]
    return [RawPacket(t0 + i * 1_000_000, *kinds[i % len(kinds)], rng.bytes(30)) for i in range(n)]


def bench_raw(tmp: Path, n: int = 200_000) -> Path:
    packets = _raw_packets(n)
    path = tmp / "raw.mcap"
    t = time.perf_counter()
    with McapRecorder(path) as rec:
        for p in packets:
            rec.write_raw(p)
    dt = time.perf_counter() - t
    print(
        f"recorder raw packets (30 B): {n / dt:,.0f} packets/s "
        f"({path.stat().st_size / n:.1f} B/packet on disk)"
    )
    t = time.perf_counter()
    count = sum(1 for _ in iter_raw_packets(path))
    dt = time.perf_counter() - t
    print(f"reader iter_raw_packets (log-time order): {count / dt:,.0f} packets/s")
    t = time.perf_counter()
    count = sum(1 for _ in iter_raw_packets(path, log_time_order=False))
    dt = time.perf_counter() - t
    print(f"reader iter_raw_packets (write order, as replay uses): {count / dt:,.0f} packets/s")
    t = time.perf_counter()
    with open(path, "rb") as f:
        count = sum(1 for _ in make_reader(f).iter_messages())
    dt = time.perf_counter() - t
    print(f"  (plain mcap reader iter_messages, for comparison: {count / dt:,.0f} messages/s)")
    return path


def bench_images(tmp: Path, label: str, frames: list[bytes], **kwargs) -> None:
    path = tmp / f"img-{label}.mcap"
    t0 = time.monotonic_ns()
    total = sum(len(f) for f in frames)
    t = time.perf_counter()
    with McapRecorder(path) as rec:
        for i, frame in enumerate(frames):
            rec.write_image(t0 + i * 66_000_000, frame, **kwargs)
    dt = time.perf_counter() - t
    print(
        f"recorder {label}: {total / dt / 1e6:,.1f} MB/s, {len(frames) / dt:,.0f} frames/s "
        f"(file {path.stat().st_size / total:.2f}x the image bytes)"
    )


def main() -> None:
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        bench_raw(tmp)
        # JPEG data is already entropy-coded: random bytes are a fair stand-in.
        jpegs = [b"\xff\xd8" + os.urandom(20_000) + b"\xff\xd9" for _ in range(500)]
        bench_images(tmp, "20 KB JPEG", jpegs, format="jpeg")
        # 10-bit Bayer in 16-bit words (640x480x2 = 614 KB): sensor noise over a gradient.
        base = np.add.outer(np.arange(480), np.arange(640)).astype(np.float64) % 1024
        raws = [
            np.clip(base + rng.normal(0, 8, base.shape), 0, 1023).astype("<u2").tobytes()
            for _ in range(40)
        ]
        bench_images(tmp, "600 KB raw Bayer", raws, encoding="bayer_bggr16", width=640, height=480)


if __name__ == "__main__":
    main()
