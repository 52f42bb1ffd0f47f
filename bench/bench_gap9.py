"""Throughput of the GAP9/NINA codecs: app-channel fragment + reassemble, and streamer
images through the CPX TCP stream decoder and the streamer reassembler."""

from __future__ import annotations

import random
import time

from protocol.appchannel import Fragmenter, Reassembler
from protocol.cpx import CpxStreamDecoder, encode_tcp
from protocol.spi import Box, Odometry, Pose, ResultsFrame, TofMeasurementFrame
from protocol.streamer import (
    ImageBuffer,
    ImageFormat,
    StreamerBuffer,
    StreamerReassembler,
    decode_buffer,
    encode_message,
)


def _frames() -> list[bytes]:
    rng = random.Random(7)
    out = []
    for i in range(64):
        if i % 4 == 3:
            boxes = tuple(Box(*(rng.randrange(-128, 128) for _ in range(6))) for _ in range(5))
            out.append(ResultsFrame(boxes, Pose(1.0, 2.0, 0.5)).encode())
        else:
            odom = Odometry(*(rng.uniform(-3, 3) for _ in range(6)))
            ranges = tuple(rng.randrange(0, 4000) for _ in range(88))
            out.append(TofMeasurementFrame(i * 66, odom, ranges).encode())
    return out


def bench_appchannel(seconds: float = 1.5) -> tuple[float, float]:
    """Returns (frames per wall-clock second, frames per CPU second of this process)."""
    frames = _frames()
    fragmenter = Fragmenter()
    reassembler = Reassembler()
    done = 0
    now = 0.0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while True:
        for frame in frames:
            now += 0.001  # a plausible 1 kHz of messages, so expiry bookkeeping runs
            push = reassembler.push
            for fragment in fragmenter.fragment(frame):
                done += len(push(fragment, now))
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    cpu = time.process_time() - c0
    assert reassembler.stats.completed == done
    return done / elapsed, done / cpu


def _image_stream(n_images: int, width: int, height: int, bpp: int) -> bytes:
    rng = random.Random(3)
    parts = []
    for i in range(n_images):
        img = ImageBuffer(
            width=width,
            height=height,
            bpp=bpp,
            format=ImageFormat.RAW_BAYER_BGGR,
            frame_id=i,
            t_gap9_us=i * 33_333,
            sync_tick_ms=i * 33,
            sync_t_gap9_us=i * 33_000,
            pixels=bytes(rng.randrange(4) for _ in range(64)) * (width * height * bpp // 64),
        )
        parts.extend(encode_tcp(p) for p in encode_message(img))
    return b"".join(parts)


def bench_stream(seconds: float = 1.5, read_size: int = 65536) -> tuple[float, float, int]:
    """Returns (MB per wall-clock second, MB per CPU second, images decoded)."""
    stream = _image_stream(4, 640, 480, 2)
    n = len(stream)
    total = 0
    images = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while True:
        decoder = CpxStreamDecoder()
        streamer = StreamerReassembler()
        for start in range(0, n, read_size):
            for item in decoder.feed(stream[start : start + read_size]):
                for buf in streamer.push(item):  # type: ignore[arg-type]
                    if isinstance(buf, StreamerBuffer):
                        decode_buffer(buf)
                        images += 1
        total += n
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    cpu = time.process_time() - c0
    return total / elapsed / 1e6, total / cpu / 1e6, images


def main() -> None:
    # Wall-clock rates suffer when other jobs share the cores; the CPU-time rate is the
    # codec's own speed.
    wall, cpu = bench_appchannel()
    print(
        f"appchannel fragment+reassemble (210-byte frames, 8 fragments): "
        f"{wall:,.0f} frames/s wall, {cpu:,.0f} frames/s CPU"
    )
    for read_size in (65536, 4096):
        wall, cpu, images = bench_stream(read_size=read_size)
        print(
            f"CPX stream + streamer reassembly + decode_buffer, 640x480x2 raw images, "
            f"{read_size // 1024} KiB reads: {wall:,.0f} MB/s wall, {cpu:,.0f} MB/s CPU "
            f"({images} images)"
        )


if __name__ == "__main__":
    main()
