"""protocol.nanosmcl: the firmware's console lines and the legacy port-1 'C'/'D' stream."""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import nanosmcl as ns
from protocol.errors import (
    DecodeError,
    LengthError,
    MagicError,
    RangeError,
    SequenceError,
    TruncatedError,
)

# ---- console ---------------------------------------------------------------------------


def test_real_format_lines():
    # As spi_comm.c prints them through the Crazyflie's eprintf (note the space after the
    # confidence value, and the '0' fraction eprintf writes for whole numbers).
    assert ns.parse_console_line("prediction x: 1.234567 y: -0.500000 yaw: 3.0\n") == (
        ns.OnboardPrediction(1.234567, -0.5, 3.0)
    )
    assert ns.parse_console_line("confidence: 0.787402 \n") == ns.OnboardConfidence(0.787402)
    assert ns.parse_console_line("class: extinguisher") == ns.OnboardClass("extinguisher", 11)
    assert ns.parse_console_line("class: sink\r\n") == ns.OnboardClass("sink", 0)
    # a build that defines DEBUG_MODULE prefixes its lines
    assert ns.parse_console_line("SPI: class: door") == ns.OnboardClass("door", 1)
    p = ns.parse_console_line("prediction x: nan y: -inf yaw: 0.0")
    assert math.isnan(p.x) and p.y == -math.inf


def test_other_lines_are_not_ours():
    for text in ("", "SYS: Crazyflie 2.1 is up and running!", "prediction failed",
                 "TOFMATRIX: Sensor 0 conf. status: 0  (0 means ok) ", "classes: 3"):  # fmt: skip
        assert ns.parse_console_line(text) is None
        assert not ns.looks_like_nanosmcl(text)


@pytest.mark.parametrize(
    ("text", "error", "field"),
    [
        ("prediction x: 1.0 y: 2.0", TruncatedError, "yaw"),
        ("prediction x: 1.0 yaw: 2.0", TruncatedError, "y"),
        ("prediction x: 1,5 y: 2.0 yaw: 0.1", RangeError, "x"),
        ("prediction x: 1.0 y: 2.0 yaw: 0.1 extra", MagicError, "line"),
        ("prediction x: 1 y: 2.0 yaw: 0.1", RangeError, "x"),
        ("confidence:", TruncatedError, "confidence"),
        ("confidence:0.5", MagicError, "confidence"),
        ("confidence: high", RangeError, "confidence"),
        ("class: spaceship", RangeError, "class"),
        ("class:", TruncatedError, "class"),
        ("class:door", MagicError, "class"),
        ("class: " + "x" * 300, LengthError, "line"),
    ],
)
def test_malformed_lines_raise_decode_errors(text, error, field):
    assert ns.looks_like_nanosmcl(text)
    with pytest.raises(error) as info:
        ns.parse_console_line(text)
    assert info.value.field == field


def test_error_offsets_point_into_the_line():
    with pytest.raises(RangeError) as info:
        ns.parse_console_line("prediction x: 1.0 y: oops yaw: 0.0")
    assert info.value.offset == len("prediction x: 1.0 y: ")


@pytest.mark.parametrize(
    ("value", "text"),
    [(1.0, "1.0"), (0.0, "0.0"), (-0.0, "0.0"), (-0.5, "-0.500000"), (1e-7, "0.0"),
     (3.25, "3.250000"), (-2.5e-6, "-0.000002"), (123.456, "123.456001"),
     (float("nan"), "nan")],
)  # fmt: skip
def test_eprintf_float_format(value, text):
    # float32 arithmetic like the C: 123.456f is 123.456001281738..., the fraction digits are
    # (frac * 1e6) truncated, zero fraction prints a bare '0'.
    assert ns.format_firmware_float(value) == text


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32))
@settings(max_examples=300, deadline=None)
def test_printed_floats_read_back_within_a_printed_digit(v):
    text = ns.format_firmware_float(v)
    back = ns.parse_firmware_float(text)
    # the truncated fraction loses < 1e-6, plus float32 error in the fraction product
    assert abs(back - v) <= 1e-6 + abs(v) * 2e-7


def test_results_lines_as_the_firmware_prints_them():
    boxes = [(10, 20, 5, 6, 100, 1), (0, 0, 0, 0, 60, 3), (1, 1, 1, 1, 63, 2),
             (0, 0, 0, 0, 120, 13), (0, 0, 0, 0, 0, 0)]  # fmt: skip
    lines = ns.format_results_lines(boxes, (1.5, -2.25, 0.1))
    # box 2: 60 * 0.00787402 = 0.472 (not printed); box 3: 63 -> 0.496 (not printed);
    # box 4: class 13 has no name in the switch, so only its confidence line appears
    assert lines == [
        "prediction x: 1.500000 y: -2.250000 yaw: 0.100000\n",
        "confidence: 0.787402 \n",
        "class: door\n",
        "confidence: 0.944882 \n",
    ]
    parsed = [ns.parse_console_line(t) for t in lines]
    assert parsed[0] == ns.OnboardPrediction(1.5, -2.25, 0.1)
    assert parsed[2] == ns.OnboardClass("door", 1)


_keyword_lines = st.builds(
    lambda k, tail: k + tail,
    st.sampled_from(["prediction x:", "confidence:", "class:", "X: class:"]),
    st.text(max_size=60),
)


@given(st.one_of(st.text(max_size=120), _keyword_lines))
@settings(max_examples=400, deadline=None)
def test_fuzz_console_parser_raises_only_decode_errors(text):
    try:
        out = ns.parse_console_line(text)
    except DecodeError:
        assert ns.looks_like_nanosmcl(text)
        return
    assert out is None or isinstance(
        out, ns.OnboardPrediction | ns.OnboardConfidence | ns.OnboardClass
    )


# ---- legacy 'C'/'D' stream --------------------------------------------------------------


def _packets(buf: bytes, *, count: int | None = None, tick: int | None = None):
    n = -(-len(buf) // 28)
    extra = b"" if tick is None else struct.pack("<I", tick)
    cmd = ns.LegacyCommand(1, n if count is None else count, extra)
    data = [ns.LegacyData(i, buf[28 * i : 28 * i + 28]) for i in range(n)]
    return cmd, data


def _feed(r: ns.LegacyReassembler, msgs):
    out = []
    for m in msgs:
        out += r.push(ns.decode_legacy_packet(m.encode()))
    return out


def test_decode_both_command_variants():
    # Nano-SMCL's send_command: 5 bytes, the last two never written
    c5 = ns.decode_legacy_packet(b"C\x01\x0a\xde\xad")
    assert (c5.command, c5.arg, c5.tick_ms) == (1, 10, None)
    # Matrix_ToF_Drones: 7 bytes with a u32 tick
    c7 = ns.decode_legacy_packet(b"C\x01\x07" + struct.pack("<I", 123456))
    assert c7.tick_ms == 123456
    d = ns.decode_legacy_packet(b"D\x03" + bytes(range(28)))
    assert d == ns.LegacyData(3, bytes(range(28)))


@pytest.mark.parametrize(
    ("raw", "error"),
    [(b"", TruncatedError), (b"C\x01", TruncatedError), (b"D\x00", TruncatedError),
     (b"C\x01\x02" + bytes(5), LengthError), (b"D\x00" + bytes(29), LengthError),
     (b"X\x00\x00", MagicError)],
)  # fmt: skip
def test_decode_errors(raw, error):
    with pytest.raises(error):
        ns.decode_legacy_packet(raw)


@given(st.binary(max_size=40))
@settings(max_examples=300, deadline=None)
def test_fuzz_legacy_decoder_raises_only_decode_errors(raw):
    try:
        msg = ns.decode_legacy_packet(raw)
    except DecodeError:
        return
    assert msg.encode() == raw


def test_reassembly_in_order_and_reordered():
    buf = bytes(random.Random(1).randrange(256) for _ in range(192))  # 128 + 64 bytes
    cmd, data = _packets(buf, tick=77)
    assert cmd.arg == 7 and len(data[-1].data) == 24
    r = ns.LegacyReassembler()
    (out,) = _feed(r, [cmd, *data])
    assert out.data == buf and out.tick_ms == 77 and not out.overcount
    shuffled = data[:]
    random.Random(2).shuffle(shuffled)
    (out,) = _feed(r, [cmd, *shuffled])
    assert out.data == buf
    assert r.buffers == 2 and r.errors == 0


def test_loss_is_reported_when_the_next_buffer_starts():
    buf = bytes(range(192))
    cmd, data = _packets(buf)
    r = ns.LegacyReassembler()
    out = _feed(r, [cmd, *data[:3], *data[4:], cmd, *data])
    assert isinstance(out[0], SequenceError) and "missing [3]" in str(out[0])
    assert out[1].data == buf
    # and at the end of the stream
    assert _feed(r, [cmd, data[0]]) == []
    (err,) = r.finish()
    assert isinstance(err, SequenceError)


def test_bad_index_duplicates_short_packets_and_orphans():
    buf = bytes(range(192))
    cmd, data = _packets(buf)
    r = ns.LegacyReassembler()
    assert isinstance(_feed(r, [data[0]])[0], SequenceError)  # no buffer open
    out = _feed(r, [cmd, ns.LegacyData(7, b"x"), data[0], data[0],
                    ns.LegacyData(1, b"short")])  # fmt: skip
    assert [type(e) for e in out] == [RangeError, SequenceError, LengthError]
    rest = _feed(r, data[1:])
    assert rest[-1].data == buf  # the good packets still make the buffer


def test_other_commands_pass_through_without_closing_a_buffer():
    buf = bytes(range(60))
    cmd, data = _packets(buf)
    r = ns.LegacyReassembler()
    out = _feed(r, [cmd, data[0], ns.LegacyCommand(9, 3), *data[1:]])
    assert out[0] == ns.LegacyCommand(9, 3)
    assert out[1].data == buf


def test_overcount_needs_the_buffer_size():
    # 4 * 64 = 256 bytes: the app announces 256 // 28 + 1 = 10 packets and sends 10 (fine);
    # a 224-byte buffer (multiple of 28) is announced as 9 but sent as 8.
    buf = bytes(range(224))
    cmd, data = _packets(buf, count=224 // 28 + 1)
    assert len(data) == 8
    known = ns.LegacyReassembler(buffer_size=224)
    (out,) = _feed(known, [cmd, *data])
    assert out.overcount and out.data == buf
    unknown = ns.LegacyReassembler()
    assert _feed(unknown, [cmd, *data]) == []
    (err,) = unknown.finish()
    assert isinstance(err, SequenceError)
    # a known size that the buffer does not have is an error, not a buffer
    wrong = ns.LegacyReassembler(buffer_size=250)
    cmd2, data2 = _packets(bytes(192))
    (err,) = _feed(wrong, [cmd2, *data2])
    assert isinstance(err, LengthError)


@given(st.lists(st.binary(min_size=0, max_size=31), max_size=40))
@settings(max_examples=200, deadline=None)
def test_fuzz_reassembler_returns_only_known_items(raws):
    r = ns.LegacyReassembler(buffer_size=192)
    for raw in raws:
        try:
            msg = ns.decode_legacy_packet(raw)
        except DecodeError:
            continue
        for item in r.push(msg):
            assert isinstance(item, DecodeError | ns.LegacyBuffer | ns.LegacyCommand)
            if isinstance(item, ns.LegacyBuffer):
                assert len(item.data) == 192
    for item in r.finish():
        assert isinstance(item, DecodeError)


def test_encoders_refuse_invalid_packets():
    with pytest.raises(ValueError):
        ns.LegacyCommand(256, 0).encode()
    with pytest.raises(ValueError):
        ns.LegacyData(0, bytes(29)).encode()
    with pytest.raises(ValueError):
        ns.LegacyData(0, b"").encode()
