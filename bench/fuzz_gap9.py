"""Fuzz targets for the GAP9 / NINA codecs (``python -m bench.fuzz``).

Stream decoders are fuzzed by feeding one input as a whole buffer (then finishing the
stream); they must turn every problem into returned :class:`DecodeError` items, so a
target re-raises the first such item to let the runner count it.
"""

from __future__ import annotations

import struct

import numpy as np

from bench.fuzz import FuzzTarget
from protocol import aideck, appchannel, cpx, pixels, spi, streamer
from protocol.errors import DecodeError


def _raise_first(items: list) -> None:
    for item in items:
        if isinstance(item, DecodeError):
            raise item


def _spi_seeds() -> list[bytes]:
    odom = spi.Odometry(0.5, -1.0, 0.3, 1.0, 2.0, 90.0)
    boxes = tuple(spi.Box(10 * i, 5, 8, 6, 90, i) for i in range(5))
    return [
        spi.TimestampFrame(123456).encode(),
        spi.TofMeasurementFrame(99, odom, tuple(range(0, 4400, 50))).encode(),
        spi.ResultsFrame(boxes, spi.Pose(1.0, 2.0, 0.5)).encode(),
        spi.ResultsFrame(boxes, spi.Pose(1.0, 2.0, 0.5), trailer=spi.END_BYTE).encode(),
    ]


def _streamer_messages() -> list[streamer.StreamerMessage]:
    raw = bytes(range(256)) * 3
    return [
        streamer.ImageBuffer(32, 12, 2, streamer.ImageFormat.RAW_BAYER_BGGR, 1, 2, 3, 4, raw),
        streamer.ImageBuffer(16, 16, 3, streamer.ImageFormat.RGB888, 5, 6, 7, 8, raw),
        streamer.TimeSyncBuffer(1000, 2_000_000),
        streamer.ResultsBuffer(spi.decode_frame(_spi_seeds()[2]), 77),  # type: ignore[arg-type]
    ]


def _cpx_stream_seeds() -> list[bytes]:
    out = []
    for m in _streamer_messages():
        out.append(b"".join(cpx.encode_tcp(p) for p in streamer.encode_message(m, chunk=200)))
    header = aideck.AideckImageHeader(20, 10, 1, aideck.AideckFormat.RAW, 200)
    out.append(b"".join(cpx.encode_tcp(p) for p in aideck.encode_image(header, bytes(200))))
    crtp = cpx.CpxPacket(
        cpx.CpxTarget.STM32, cpx.CpxTarget.HOST, cpx.CpxFunction.SYSTEM, b"\x21\x01"
    )
    out.append(cpx.encode_tcp(crtp) * 3)
    return out


def _decode_cpx_stream(data: bytes) -> None:
    d = cpx.CpxStreamDecoder()
    _raise_first(d.feed(data) + d.finish())  # type: ignore[operator]


def _decode_cpx_streamer_stack(data: bytes) -> None:
    d = cpx.CpxStreamDecoder()
    r = streamer.StreamerReassembler()
    errors: list = []
    for item in d.feed(data) + d.finish():  # type: ignore[operator]
        if isinstance(item, DecodeError):
            errors.append(item)
            continue
        for buf in r.push(item):
            if isinstance(buf, DecodeError):
                errors.append(buf)
            else:
                streamer.decode_buffer(buf)
    _raise_first(errors + r.finish())  # type: ignore[operator]


def _decode_streamer_packets(data: bytes) -> None:
    # The input is a sequence of [u8 length][CPX data] records.
    r = streamer.StreamerReassembler()
    errors: list = []
    i = 0
    while i < len(data):
        n = data[i]
        for buf in r.push_data(data[i + 1 : i + 1 + n]):
            if isinstance(buf, DecodeError):
                errors.append(buf)
            else:
                streamer.decode_buffer(buf)
        i += 1 + n
    _raise_first(errors + r.finish())  # type: ignore[operator]


def _streamer_packet_seeds() -> list[bytes]:
    out = []
    for m in _streamer_messages():
        datas = [p.data for p in streamer.encode_message(m, chunk=200)]
        out.append(b"".join(bytes([len(d)]) + d for d in datas))
    return out


def _decode_aideck_packets(data: bytes) -> None:
    r = aideck.AideckReassembler()
    errors: list = []
    i = 0
    while i < len(data):
        n = data[i]
        errors += [x for x in r.push_data(data[i + 1 : i + 1 + n]) if isinstance(x, DecodeError)]
        i += 1 + n
    _raise_first(errors + r.finish())  # type: ignore[operator]


def _aideck_seeds() -> list[bytes]:
    header = aideck.AideckImageHeader(20, 10, 1, aideck.AideckFormat.RAW, 400)
    datas = [p.data for p in aideck.encode_image(header, bytes(range(200)) * 2, chunk=150)]
    return [b"".join(bytes([len(d)]) + d for d in datas)]


def _decode_appchannel_stream(data: bytes) -> None:
    # [u8 length][payload] records, 10 ms apart, through one reassembler.
    r = appchannel.Reassembler()
    errors: list = []
    i = 0
    t = 0.0
    while i < len(data):
        n = data[i] & 0x3F
        try:
            r.push(data[i + 1 : i + 1 + n], t)
        except DecodeError as exc:
            errors.append(exc)
        t += 0.01
        i += 1 + n
    _raise_first(errors + r.flush())  # type: ignore[operator]


def _appchannel_seeds() -> list[bytes]:
    frags = [f for fr in _spi_seeds() for f in appchannel.fragment_message(fr, 7)]
    return [b"".join(bytes([len(f)]) + f for f in frags)]


def _decode_streamer_buffer(data: bytes) -> None:
    if not data:
        raise DecodeError("empty", field="type", offset=0)
    streamer.decode_buffer(streamer.StreamerBuffer(data[0], data[1:], 0))


def _decode_pixels(data: bytes) -> None:
    # [format u8][width u8][height u8] + pixel bytes
    if len(data) < 3:
        raise DecodeError("short", field="header", offset=0)
    fmt, w, h, body = data[0] % 4, data[1], data[2], data[3:]
    if fmt == 0:
        pixels.bayer8_to_bgr(body, w, h)
    elif fmt == 1:
        pixels.bayer10_to_bgr(body, w, h)
    elif fmt == 2:
        pixels.rgb888_to_bgr(body, w, h)
    else:
        pixels.jpeg_to_bgr(body)


def _pixel_seeds() -> list[bytes]:
    import cv2

    ok, jpeg = cv2.imencode(".jpg", np.full((8, 8, 3), 120, np.uint8))
    assert ok
    return [
        bytes([0, 8, 4]) + bytes(32),
        bytes([1, 4, 4]) + struct.pack("<16H", *range(0, 1024, 64)),
        bytes([2, 4, 2]) + bytes(24),
        bytes([3, 8, 8]) + jpeg.tobytes(),
    ]


def targets() -> list[FuzzTarget]:
    tcp_frames = [
        cpx.encode_tcp(p) for s in _cpx_stream_seeds()[:1] for p in cpx.CpxStreamDecoder().feed(s)
    ]  # type: ignore[arg-type]
    payloads = [p.data for m in _streamer_messages() for p in streamer.encode_message(m)]
    return [
        FuzzTarget("gap9.spi_frame", spi.decode_frame, _spi_seeds(), max_random_len=260),
        FuzzTarget(
            "gap9.appchannel_fragment",
            appchannel.decode_fragment,
            [f for f in appchannel.fragment_message(_spi_seeds()[0], 1)],
            max_random_len=40,
        ),
        FuzzTarget(
            "gap9.appchannel_stream",
            _decode_appchannel_stream,
            _appchannel_seeds(),
            max_random_len=600,
        ),
        FuzzTarget(
            "gap9.cpx_tcp_frame",
            cpx.decode_tcp_frame,
            tcp_frames[:8],
            length_offsets=(0,),
            max_random_len=1100,
        ),
        FuzzTarget("gap9.cpx_packet", cpx.decode_packet, [f[2:] for f in tcp_frames[:8]]),
        FuzzTarget(
            "gap9.cpx_stream",
            _decode_cpx_stream,
            _cpx_stream_seeds(),
            length_offsets=(0,),
            max_random_len=2000,
        ),
        FuzzTarget(
            "gap9.cpx_streamer_stack",
            _decode_cpx_streamer_stack,
            _cpx_stream_seeds(),
            length_offsets=(0, 4, 6),
            max_random_len=2000,
        ),
        FuzzTarget(
            "gap9.streamer_packet",
            streamer.decode_streamer_packet,
            payloads[:6],
            length_offsets=(2,),
        ),
        FuzzTarget(
            "gap9.streamer_reassembly",
            _decode_streamer_packets,
            _streamer_packet_seeds(),
            length_offsets=(3,),
            max_random_len=1500,
        ),
        FuzzTarget(
            "gap9.streamer_buffer",
            _decode_streamer_buffer,
            [bytes([m.BUFFER_TYPE]) + m.encode() for m in _streamer_messages()],
            length_offsets=(2, 4),
            max_random_len=1000,
        ),
        FuzzTarget(
            "gap9.aideck_header",
            aideck.decode_header,
            [aideck.AideckImageHeader(324, 244, 1, aideck.AideckFormat.RAW, 79056).encode()],
            length_offsets=(1, 3, 7),
            max_random_len=20,
        ),
        FuzzTarget(
            "gap9.aideck_reassembly", _decode_aideck_packets, _aideck_seeds(), max_random_len=800
        ),
        FuzzTarget(
            "gap9.pixels", _decode_pixels, _pixel_seeds(), length_offsets=(1,), max_random_len=400
        ),
    ]
