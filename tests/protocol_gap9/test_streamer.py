"""NINA streamer (DESIGN 2.3): hand-built packets, reassembly faults, CRC rules, buffer
payloads, and split-invariance of CPX stream + reassembly."""

from __future__ import annotations

import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.cpx import CpxFunction, CpxPacket, CpxStreamDecoder, CpxTarget, encode_tcp
from protocol.errors import (
    ChecksumError,
    DecodeError,
    LengthError,
    RangeError,
    SequenceError,
    TruncatedError,
)
from protocol.spi import Box, Pose, ResultsFrame, TimestampFrame
from protocol.streamer import (
    BufferBegin,
    BufferData,
    BufferType,
    ImageBuffer,
    ImageFormat,
    ResultsBuffer,
    StreamerBuffer,
    StreamerReassembler,
    TimeSyncBuffer,
    decode_buffer,
    decode_streamer_packet,
    encode_buffer,
    encode_message,
)


def streamer_packet(data: bytes, function: CpxFunction = CpxFunction.STREAMER) -> CpxPacket:
    return CpxPacket(CpxTarget.HOST, CpxTarget.GAP, function, data, True)


def hand_packets(btype: int, payload: bytes, crc: int, chunk: int = 1020) -> list[bytes]:
    """DESIGN 2.3 written out: BEGIN [0x10][type][size u32][crc u32][2 pad], DATA [0x11][3 pad]."""
    first = chunk - 12
    out = [struct.pack("<BBII2x", 0x10, btype, len(payload), crc) + payload[:first]]
    for i in range(first, len(payload), chunk - 4):
        out.append(b"\x11\x00\x00\x00" + payload[i : i + chunk - 4])
    return out


def reassemble(datas: list[bytes]) -> list:
    r = StreamerReassembler()
    out = []
    for d in datas:
        out += r.push(streamer_packet(d))
    return out + r.finish()


def payload_with_crc_zero(prefix: bytes) -> bytes:
    """``prefix`` + 4 bytes whose crc32 is 0, solved over GF(2) (CRC is affine in the bits)."""
    base = zlib.crc32(prefix + bytes(4))
    cols = [zlib.crc32(prefix + (1 << i).to_bytes(4, "little")) ^ base for i in range(32)]
    # Gaussian elimination: find x with XOR of the chosen cols == base.
    rows = [(c, 1 << i) for i, c in enumerate(cols)]
    pivots = []
    for bit in range(32):
        for j, (c, m) in enumerate(rows):
            if c >> bit & 1:
                rows.pop(j)
                rows = [(c2 ^ c, m2 ^ m) if c2 >> bit & 1 else (c2, m2) for c2, m2 in rows]
                pivots = [(c2 ^ c, m2 ^ m) if c2 >> bit & 1 else (c2, m2) for c2, m2 in pivots]
                pivots.append((c, m))
                break
    x = 0
    for c, m in pivots:
        if c & base:
            x ^= m
    suffix = x.to_bytes(4, "little")
    assert zlib.crc32(prefix + suffix) == 0
    return prefix + suffix


# --- packets and vectors -------------------------------------------------------------------


def test_time_sync_vector():
    payload = struct.pack("<IQ", 123456, 987654321012)
    crc = zlib.crc32(payload)
    raw = struct.pack("<BBII2x", 0x10, 0x02, 12, crc) + payload
    assert decode_streamer_packet(raw) == BufferBegin(2, 12, crc, payload)
    [buf] = reassemble([raw])
    assert buf == StreamerBuffer(BufferType.TIME_SYNC, payload, crc)
    assert decode_buffer(buf) == TimeSyncBuffer(tick_ms=123456, t_gap9_us=987654321012)
    assert [p.data for p in encode_message(TimeSyncBuffer(123456, 987654321012))] == [raw]


def test_image_vector_over_several_packets():
    pixels = bytes((i * 7) & 0xFF for i in range(40 * 30 * 2))
    pixels = bytes(b & (0x03 if i % 2 else 0xFF) for i, b in enumerate(pixels))  # 10-bit words
    header = struct.pack("<BHHBBIQIQ", 1, 40, 30, 2, 0, 77, 5_000_123, 4_999, 4_990_000)
    assert len(header) == 31
    payload = header + pixels
    datas = hand_packets(0x01, payload, zlib.crc32(payload))
    assert len(datas) == 3  # 1008 + 1016 + the rest
    [buf] = reassemble(datas)
    image = decode_buffer(buf)
    assert image == ImageBuffer(
        40, 30, 2, ImageFormat.RAW_BAYER_BGGR, 77, 5_000_123, 4_999, 4_990_000, pixels
    )
    assert [p.data for p in encode_message(image)] == datas


def test_results_vector():
    frame = b"S\x02" + struct.pack("<30b3f", *([3, 4, 5, 6, 90, 1] * 5), 1.0, 2.0, 0.5) + bytes(166)
    payload = frame + struct.pack("<Q", 42)
    [buf] = reassemble(hand_packets(0x03, payload, zlib.crc32(payload)))
    msg = decode_buffer(buf)
    assert msg == ResultsBuffer(
        ResultsFrame((Box(3, 4, 5, 6, 90, 1),) * 5, Pose(1.0, 2.0, 0.5)), 42
    )


def test_data_packet_vector():
    assert decode_streamer_packet(b"\x11\x00\x00\x00abc") == BufferData(b"abc")
    assert BufferData(b"abc").encode() == b"\x11\x00\x00\x00abc"


@pytest.mark.parametrize(
    ("raw", "error"),
    [
        (b"", TruncatedError),
        (b"\x10" + bytes(10), TruncatedError),
        (b"\x11\x00", TruncatedError),
        (b"\x12\x00\x00\x00", RangeError),
        (struct.pack("<BBII2x", 0x10, 1, 2, 0) + b"abc", LengthError),
    ],
)
def test_packet_errors(raw, error):
    with pytest.raises(error):
        decode_streamer_packet(raw)


# --- CRC rules -----------------------------------------------------------------------------


def test_crc_zero_means_not_computed():
    payload = b"no crc here"
    out = reassemble(hand_packets(0x02, payload, 0))
    assert out == [StreamerBuffer(2, payload, 0)]
    assert encode_buffer(2, payload, crc=False)[0].data[6:10] == bytes(4)


def test_a_real_crc_of_zero_travels_as_all_ones():
    payload = payload_with_crc_zero(b"streamer")
    [begin] = encode_buffer(2, payload)
    assert begin.data[6:10] == b"\xff\xff\xff\xff"
    assert reassemble([begin.data]) == [StreamerBuffer(2, payload, 0xFFFFFFFF)]


def test_crc_mismatch_drops_the_buffer():
    payload = bytes(3000)
    datas = hand_packets(0x01, payload, zlib.crc32(payload))
    datas[1] = datas[1][:100] + b"\x01" + datas[1][101:]
    [err] = reassemble(datas)
    assert isinstance(err, ChecksumError)


# --- reassembly faults ---------------------------------------------------------------------


def test_data_without_begin_is_reported_once_then_dropped_quietly():
    payload = bytes(3000)
    datas = hand_packets(0x01, payload, 0)
    r = StreamerReassembler()
    out = []
    for d in datas[1:] + datas:  # joined mid-buffer, then a whole one
        out += r.push(streamer_packet(d))
    assert isinstance(out[0], SequenceError)
    assert out[1:] == [StreamerBuffer(1, payload, 0)]
    assert r.stats.errors == 1
    assert r.stats.bytes_dropped == sum(len(d) - 4 for d in datas[1:])


def test_new_begin_before_the_old_buffer_finished():
    a = hand_packets(0x01, bytes(3000), 0)
    b = hand_packets(0x02, b"x" * 12, 0)
    out = reassemble(a[:2] + b)
    assert isinstance(out[0], SequenceError) and "2024 of 3000" in out[0].message
    assert out[1] == StreamerBuffer(2, b"x" * 12, 0)


def test_bytes_beyond_size_are_an_overflow():
    datas = hand_packets(0x01, bytes(2000), 0)
    datas[-1] += b"extra"
    out = reassemble(datas)
    assert len(out) == 1 and isinstance(out[0], LengthError)


def test_size_over_the_limit_is_refused_and_its_data_dropped():
    r = StreamerReassembler(max_size=1000)
    datas = hand_packets(0x01, bytes(3000), 0)
    out = []
    for d in datas:
        out += r.push(streamer_packet(d))
    assert len(out) == 1 and isinstance(out[0], RangeError) and out[0].field == "size"


def test_end_of_stream_inside_a_buffer():
    out = reassemble(hand_packets(0x01, bytes(3000), 0)[:2])
    assert len(out) == 1 and isinstance(out[0], TruncatedError)


def test_empty_buffer_and_other_functions():
    r = StreamerReassembler()
    assert r.push(streamer_packet(b"\x10\x05" + bytes(10), CpxFunction.APP)) == []
    [begin] = encode_buffer(5, b"")
    assert r.push(begin) == [StreamerBuffer(5, b"", 0xFFFFFFFF)]  # crc32(b"") is 0


# --- buffer payloads -----------------------------------------------------------------------


def image_payload(**over) -> bytes:
    f = dict(version=1, w=4, h=2, bpp=1, fmt=0, fid=1, t=2, st=3, su=4)
    f.update(over)
    head = struct.pack(
        "<BHHBBIQIQ",
        f["version"],
        f["w"],
        f["h"],
        f["bpp"],
        f["fmt"],
        f["fid"],
        f["t"],
        f["st"],
        f["su"],
    )
    return head + over.get("pixels", bytes(f["w"] * f["h"] * f["bpp"]))


@pytest.mark.parametrize(
    ("btype", "payload", "error", "field"),
    [
        (9, b"", RangeError, "type"),
        (1, image_payload()[:20], TruncatedError, "header"),
        (1, image_payload(version=2), RangeError, "version"),
        (1, image_payload(fmt=3), RangeError, "format"),
        (1, image_payload(bpp=3), RangeError, "bpp"),
        (1, image_payload(fmt=2, bpp=1), RangeError, "bpp"),
        (1, image_payload(w=0, pixels=b""), RangeError, "width"),
        (1, image_payload(pixels=bytes(7)), LengthError, "pixels"),
        (1, image_payload(fmt=1, pixels=b""), LengthError, "pixels"),
        (2, bytes(11), TruncatedError, "t_gap9_us"),
        (2, bytes(13), LengthError, "buffer"),
        (3, bytes(217), TruncatedError, "t_gap9_us"),
        (3, TimestampFrame(5).encode() + bytes(8), RangeError, "command"),
        (3, bytes(218), DecodeError, "start"),
    ],
)
def test_buffer_payload_errors(btype, payload, error, field):
    with pytest.raises(error) as exc:
        decode_buffer(StreamerBuffer(btype, payload, 0))
    assert exc.value.field == field


def test_encoder_refusals():
    with pytest.raises(ValueError):
        encode_buffer(1, b"x", chunk=12)
    with pytest.raises(ValueError):
        encode_buffer(1, b"x", chunk=1021)
    with pytest.raises(ValueError):
        encode_buffer(256, b"x")
    with pytest.raises(ValueError):
        ImageBuffer(4, 2, 1, ImageFormat.RAW_BAYER_BGGR, 0, 0, 0, 0, bytes(7)).encode()
    with pytest.raises(ValueError):
        ImageBuffer(4, 2, 1, ImageFormat.RAW_BAYER_BGGR, -1, 0, 0, 0, bytes(8)).encode()
    with pytest.raises(ValueError):
        TimeSyncBuffer(1 << 32, 0).encode()


# --- properties ----------------------------------------------------------------------------

u32 = st.integers(0, 0xFFFFFFFF)
u64 = st.integers(0, (1 << 64) - 1)


@st.composite
def images(draw):
    fmt = draw(st.sampled_from(list(ImageFormat)))
    w, h = draw(st.integers(1, 40)), draw(st.integers(1, 30))
    if fmt == ImageFormat.JPEG:
        bpp, pixels = draw(st.integers(0, 255)), draw(st.binary(min_size=1, max_size=3000))
    else:
        bpp = 3 if fmt == ImageFormat.RGB888 else draw(st.sampled_from([1, 2]))
        pixels = draw(st.binary(min_size=w * h * bpp, max_size=w * h * bpp))
    return ImageBuffer(w, h, bpp, fmt, draw(u32), draw(u64), draw(u32), draw(u64), pixels)


messages = st.one_of(
    images(),
    st.builds(TimeSyncBuffer, u32, u64),
    st.builds(
        ResultsBuffer,
        st.builds(
            ResultsFrame,
            st.lists(st.builds(Box, *[st.integers(-128, 127)] * 6), min_size=5, max_size=5).map(
                tuple
            ),
            st.builds(Pose, *[st.floats(width=32, allow_nan=False)] * 3),
        ),
        u64,
    ),
)


@settings(max_examples=200, deadline=None)
@given(messages, st.integers(13, 1020), st.booleans())
def test_round_trip_through_packets(message, chunk, crc):
    packets = encode_message(message, chunk=chunk, crc=crc)
    assert all(len(p.data) <= chunk for p in packets)
    r = StreamerReassembler()
    out = [o for p in packets for o in r.push(p)]
    assert len(out) == 1 and decode_buffer(out[0]) == message


def decode_stream(stream: bytes, cuts: list[int]) -> list:
    cpx = CpxStreamDecoder()
    r = StreamerReassembler()
    out: list = []
    prev = 0
    for c in sorted(set(cuts)) + [len(stream)]:
        for item in cpx.feed(stream[prev:c]):
            out += [item] if isinstance(item, DecodeError) else r.push(item)
        prev = c
    out += cpx.finish() + r.finish()
    return [o.to_dict() if isinstance(o, DecodeError) else o for o in out]


@settings(max_examples=100, deadline=None)
@given(st.lists(messages, min_size=1, max_size=4), st.data())
def test_stream_and_reassembly_do_not_depend_on_splitting(msgs, data):
    frames = [encode_tcp(p) for m in msgs for p in encode_message(m)]
    if data.draw(st.booleans()) and frames:
        frames.insert(data.draw(st.integers(0, len(frames))), data.draw(st.binary(max_size=16)))
    stream = b"".join(frames)
    reference = decode_stream(stream, [])
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=20))
    assert decode_stream(stream, cuts) == reference


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=60), max_size=20))
def test_arbitrary_packets_give_only_buffers_and_decode_errors(datas):
    r = StreamerReassembler()
    for d in datas:
        for item in r.push_data(d):
            assert isinstance(item, (StreamerBuffer, DecodeError))
            if isinstance(item, StreamerBuffer):
                try:
                    decode_buffer(item)
                except DecodeError:
                    pass


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 255), st.binary(max_size=300))
def test_decode_buffer_raises_only_decode_errors(btype, payload):
    try:
        decode_buffer(StreamerBuffer(btype, payload, 0))
    except DecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=40))
def test_decode_streamer_packet_raises_only_decode_errors(raw):
    try:
        pkt = decode_streamer_packet(raw)
    except DecodeError:
        return
    # Padding is ignored on reading, so compare everything but the padding bytes.
    again = pkt.encode()
    assert len(again) == len(raw)
    head = 10 if isinstance(pkt, BufferBegin) else 1
    assert again[:head] == raw[:head] and again[len(again) - len(pkt.chunk) :] == pkt.chunk
