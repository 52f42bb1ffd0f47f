"""Throughput of the CRTP log path: log-data packets decoded per second against a block
layout (a 6-float pose block and a full 26-byte mixed block), with and without the CRTP
header and the 24-bit timestamp unwrapper."""

from __future__ import annotations

import random
import time

from protocol import log
from protocol.crtp import CrtpPacket

POSE = log.BlockLayout(
    [(f"stateEstimate.{n}", log.LogType.FLOAT) for n in ("x", "y", "z", "roll", "pitch", "yaw")]
)
MIXED = log.BlockLayout(
    [
        ("a", log.LogType.FLOAT),
        ("b", log.LogType.FLOAT),
        ("c", log.LogType.UINT32),
        ("d", log.LogType.INT32),
        ("e", log.LogType.FP16),
        ("f", log.LogType.INT16),
        ("g", log.LogType.UINT16),
        ("h", log.LogType.UINT16),
        ("i", log.LogType.UINT8),
        ("j", log.LogType.INT8),
    ]
)


def _packets(layout: log.BlockLayout, block_id: int, n: int = 256) -> list[bytes]:
    rng = random.Random(block_id)
    out = []
    for i in range(n):
        values = []
        for t in layout.types:
            if t in (log.LogType.FLOAT, log.LogType.FP16):
                values.append(rng.uniform(-100, 100))
            else:
                size = log.LOG_TYPE_SIZE[t]
                signed = t in (log.LogType.INT8, log.LogType.INT16, log.LogType.INT32)
                lo = -(1 << (8 * size - 1)) if signed else 0
                values.append(rng.randrange(lo, lo + (1 << (8 * size))))
        out.append(layout.encode(block_id, (i * 10) % (1 << 24), values))
    return out


def _rate(fn, packets: list[bytes], seconds: float) -> float:
    done = 0
    t0 = time.perf_counter()
    deadline = t0 + seconds
    while True:
        for p in packets:
            fn(p)
        done += len(packets)
        now = time.perf_counter()
        if now >= deadline:
            return done / (now - t0)


def main() -> None:
    assert MIXED.packet_size == 4 + log.LOG_MAX_PAYLOAD
    layouts = {1: POSE, 2: MIXED}
    for name, layout, block_id in (("pose 6xf32", POSE, 1), ("mixed 26 B", MIXED, 2)):
        payloads = _packets(layout, block_id)
        frames = [b"\x52" + p for p in payloads]
        unwrap = log.Timestamp24Unwrapper()

        def full(raw: bytes, unwrap=unwrap) -> None:
            d = log.decode_data(CrtpPacket.decode(raw).data, layouts)
            unwrap.feed(d.timestamp_ms)

        r_layout = _rate(layout.decode, payloads, 1.0)
        r_full = _rate(full, frames, 1.0)
        print(f"log data {name}: layout.decode {r_layout:10,.0f} packets/s")
        print(f"log data {name}: header+dispatch+decode+unwrap {r_full:10,.0f} packets/s")


if __name__ == "__main__":
    main()
