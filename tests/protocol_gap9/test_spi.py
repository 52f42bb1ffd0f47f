"""SPI frames: hand-built vectors from DESIGN 2.1, checksums, bit-exact floats, boxes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import (
    ChecksumError,
    DecodeError,
    LengthError,
    MagicError,
    RangeError,
    TruncatedError,
)
from protocol.spi import (
    BOX_UNIT_PX,
    CONFIDENCE_UNIT,
    Box,
    Odometry,
    Pose,
    ResultsFrame,
    TimestampFrame,
    TofMeasurementFrame,
    decode_frame,
    encode_box_px,
    f32_from_bits,
    f32_to_bits,
)


def f32(v: float) -> float:
    return float(np.float32(v))


def timestamp_vector(tick: int, filler: bytes = bytes(199)) -> bytes:
    body = struct.pack("<I", tick)
    frame = b"S\x00" + body + struct.pack("<I", sum(body)) + filler + b"E"
    assert len(frame) == 210
    return frame


def tof_vector(tick: int, odom: tuple[float, ...], ranges: list[int]) -> bytes:
    head = b"S\x01"
    body = struct.pack("<I6f88H", tick, *odom, *ranges)
    return head + body + struct.pack("<H", sum(body)) + b"\x00" + b"E"


def results_vector(boxes: list[int], pose: tuple[float, float, float], trailer: bytes) -> bytes:
    return b"S\x02" + struct.pack("<30b3f", *boxes, *pose) + bytes(165) + trailer


# --- vectors -------------------------------------------------------------------------------


def test_timestamp_vector():
    raw = timestamp_vector(0x01020304)
    assert raw[6:10] == bytes((10, 0, 0, 0))
    assert decode_frame(raw) == TimestampFrame(tick_ms=0x01020304)
    assert TimestampFrame(0x01020304).encode() == raw


def test_timestamp_ignores_stale_bytes_left_by_the_previous_tof_frame():
    stale = tof_vector(5, (1, 2, 3, 4, 5, 6), list(range(88)))[10:209]
    assert decode_frame(timestamp_vector(77, stale)) == TimestampFrame(77)


def test_tof_vector():
    odom = (0.5, -1.25, 0.3, 2.0, -3.5, 179.9)
    ranges = [i * 37 % 4000 for i in range(88)]
    raw = tof_vector(123456, odom, ranges)
    frame = decode_frame(raw)
    assert isinstance(frame, TofMeasurementFrame)
    assert frame.tick_ms == 123456
    assert frame.odometry == Odometry(*(f32(v) for v in odom))
    assert frame.ranges_mm == tuple(ranges)
    assert frame.encode() == raw


def test_tof_checksum_is_the_16_bit_byte_sum():
    raw = bytearray(tof_vector(1, (0,) * 6, [4000] * 88))
    assert struct.unpack_from("<H", raw, 206)[0] == sum(raw[2:206])
    assert sum(raw[2:206]) > 0xFF  # the second byte of the sum is exercised
    raw[100] ^= 0x01
    with pytest.raises(ChecksumError) as exc:
        decode_frame(bytes(raw))
    assert (exc.value.field, exc.value.offset) == ("checksum", 206)


def test_tof_byte_208_must_be_zero():
    raw = bytearray(tof_vector(1, (0,) * 6, [1] * 88))
    raw[208] = 1
    with pytest.raises(ChecksumError) as exc:
        decode_frame(bytes(raw))
    assert exc.value.offset == 208


def test_results_vector_with_both_trailers():
    boxes = [10, 20, 8, 6, 100, 3, -5, 60, 30, 31, -128, 12] + [0] * 18
    pose = (1.5, -2.25, 0.7853982)
    for trailer in (b"\x00", b"E"):
        raw = results_vector(boxes, pose, trailer)
        frame = decode_frame(raw)
        assert isinstance(frame, ResultsFrame)
        assert frame.boxes[0] == Box(10, 20, 8, 6, 100, 3)
        assert frame.boxes[1] == Box(-5, 60, 30, 31, -128, 12)
        assert frame.pose == Pose(*(f32(v) for v in pose))
        assert frame.trailer == trailer[0]
        assert frame.encode() == raw


def test_results_padding_must_be_zero():
    raw = bytearray(results_vector([0] * 30, (0, 0, 0), b"\x00"))
    raw[150] = 9
    with pytest.raises(RangeError) as exc:
        decode_frame(bytes(raw))
    assert (exc.value.field, exc.value.offset) == ("padding", 150)
    raw[150] = 0
    raw[209] = ord("X")
    with pytest.raises(MagicError) as exc:
        decode_frame(bytes(raw))
    assert exc.value.offset == 209


@pytest.mark.parametrize(
    ("mutate", "error", "field", "offset"),
    [
        (lambda b: b[:209], TruncatedError, "frame", 209),
        (lambda b: b + b"\x00", LengthError, "frame", 210),
        (lambda b: b"X" + b[1:], MagicError, "start", 0),
        (lambda b: b[:1] + b"\x07" + b[2:], RangeError, "command", 1),
        (lambda b: b[:209] + b"F", MagicError, "end", 209),
        (lambda b: b[:6] + b"\x0b" + b[7:], ChecksumError, "checksum", 6),
    ],
)
def test_timestamp_errors(mutate, error, field, offset):
    with pytest.raises(error) as exc:
        decode_frame(mutate(timestamp_vector(0x01020304)))
    assert (exc.value.field, exc.value.offset) == (field, offset)


def test_gap9_idle_frame_is_rejected():
    # Between RESULTS the GAP9 answers with an all-zero buffer: no 'S', nothing to decode.
    with pytest.raises(MagicError):
        decode_frame(bytes(210))


# --- floats --------------------------------------------------------------------------------


@pytest.mark.parametrize("bits", [0x7F800001, 0xFFC00123, 0x7FC00000, 0x80000000, 0x00000001])
def test_float_bits_survive_decode_and_encode(bits):
    raw = bytearray(tof_vector(9, (0,) * 6, [0] * 88))
    struct.pack_into("<I", raw, 6, bits)
    struct.pack_into("<H", raw, 206, sum(raw[2:206]))
    frame = decode_frame(bytes(raw))
    assert f32_to_bits(frame.odometry.x) == bits
    assert frame.encode() == bytes(raw)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0xFFFFFFFF))
def test_f32_bits_round_trip(bits):
    assert f32_to_bits(f32_from_bits(bits)) == bits


# --- boxes in pixels -------------------------------------------------------------------------


def test_box_units_match_the_firmware_float32_arithmetic():
    box = Box(x=37, y=-12, w=127, h=-128, confidence=100, class_id=4)
    px = box.to_px()
    unit = np.float32(4.14939484)
    assert px.cx == float(unit * np.float32(37))
    assert px.cy == float(unit * np.float32(-12))
    assert px.w == float(unit * np.float32(127))
    assert px.h == float(unit * np.float32(-128))
    assert px.confidence == float(np.float32(0.00787402) * np.float32(100))
    assert px.class_id == 4
    assert BOX_UNIT_PX == float(unit) and CONFIDENCE_UNIT == float(np.float32(0.00787402))


def test_box_corners():
    px = Box(x=10, y=20, w=4, h=6, confidence=0, class_id=0).to_px()
    x1, y1, x2, y2 = px.corners()
    assert (x1 + x2) / 2 == pytest.approx(px.cx) and x2 - x1 == pytest.approx(px.w)
    assert (y1 + y2) / 2 == pytest.approx(px.cy) and y2 - y1 == pytest.approx(px.h)
    assert x1 == pytest.approx(BOX_UNIT_PX * 8) and y2 == pytest.approx(BOX_UNIT_PX * 23)


def test_encode_box_px_inverts_to_px_for_every_int8():
    for v in range(-128, 128):
        px = Box(v, v, v, v, v, 1).to_px()
        assert encode_box_px(px.cx, px.cy, px.w, px.h, px.confidence, 1) == Box(v, v, v, v, v, 1)


def test_encode_box_px_rounds_and_clamps():
    assert encode_box_px(128.0, 0.0, 1e6, -1e6, 2.0, 0) == Box(
        round(128 / BOX_UNIT_PX), 0, 127, -128, 127, 0
    )
    assert encode_box_px(BOX_UNIT_PX * 2.4, 0, 0, 0, 0, 0).x == 2
    assert encode_box_px(BOX_UNIT_PX * 2.6, 0, 0, 0, 0, 0).x == 3
    with pytest.raises(ValueError):
        encode_box_px(float("nan"), 0, 0, 0, 0, 0)
    with pytest.raises(ValueError):
        encode_box_px(0, 0, 0, 0, 0, 200)


# --- encoder refusals ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "frame",
    [
        TimestampFrame(-1),
        TimestampFrame(1 << 32),
        TofMeasurementFrame(0, Odometry(0, 0, 0, 0, 0, 0), (0,) * 87),
        TofMeasurementFrame(0, Odometry(0, 0, 0, 0, 0, 0), (70000,) + (0,) * 87),
        TofMeasurementFrame(0, Odometry(1e39, 0, 0, 0, 0, 0), (0,) * 88),
        ResultsFrame((Box(0, 0, 0, 0, 0, 0),) * 4, Pose(0, 0, 0)),
        ResultsFrame((Box(200, 0, 0, 0, 0, 0),) * 5, Pose(0, 0, 0)),
        ResultsFrame((Box(0, 0, 0, 0, 0, 0),) * 5, Pose(0, 0, 0), trailer=1),
    ],
)
def test_encoders_refuse_invalid_frames(frame):
    with pytest.raises(ValueError):
        frame.encode()


# --- properties ------------------------------------------------------------------------------

floats32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
int8 = st.integers(-128, 127)
boxes = st.builds(Box, int8, int8, int8, int8, int8, int8)
frames = st.one_of(
    st.builds(TimestampFrame, st.integers(0, 0xFFFFFFFF)),
    st.builds(
        TofMeasurementFrame,
        st.integers(0, 0xFFFFFFFF),
        st.builds(Odometry, floats32, floats32, floats32, floats32, floats32, floats32),
        st.lists(st.integers(0, 0xFFFF), min_size=88, max_size=88).map(tuple),
    ),
    st.builds(
        ResultsFrame,
        st.lists(boxes, min_size=5, max_size=5).map(tuple),
        st.builds(Pose, floats32, floats32, floats32),
        st.sampled_from([0, 0x45]),
    ),
)


@settings(max_examples=300, deadline=None)
@given(frames)
def test_round_trip(frame):
    raw = frame.encode()
    assert len(raw) == 210
    again = decode_frame(raw)
    assert type(again) is type(frame)
    assert again.encode() == raw  # byte-exact, NaNs included
    assert repr(again) == repr(frame)  # equal field by field (NaN != NaN, so via repr)


@settings(max_examples=300, deadline=None)
@given(frames, st.data())
def test_corrupted_frames_raise_only_decode_errors(frame, data):
    raw = bytearray(frame.encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, 209))
        raw[i] = data.draw(st.integers(0, 255))
    try:
        decode_frame(bytes(raw))
    except DecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_raise_only_decode_errors(raw):
    try:
        decode_frame(raw)
    except DecodeError:
        pass


@settings(max_examples=200, deadline=None)
@given(frames, st.integers(0, 209), st.integers(1, 255))
def test_a_single_byte_error_in_a_checksummed_frame_is_detected(frame, index, flip):
    if isinstance(frame, ResultsFrame) and index < 44:
        return  # RESULTS has no checksum over boxes and pose: documented
    if isinstance(frame, TimestampFrame) and 10 <= index < 209:
        return  # not part of a TIMESTAMP frame
    if index == 1:
        return  # the command byte: another command's layout may accept the same bytes
    raw = bytearray(frame.encode())
    raw[index] ^= flip
    with pytest.raises(DecodeError):
        decode_frame(bytes(raw))
