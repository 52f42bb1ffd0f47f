"""CPX header, TCP framing and the incremental stream decoder with resynchronisation."""

from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.cpx import (
    CpxFunction,
    CpxPacket,
    CpxStreamDecoder,
    CpxTarget,
    decode_packet,
    decode_tcp_frame,
    encode_tcp,
)
from protocol.errors import DecodeError, LengthError, RangeError, TruncatedError


def hand_frame(dest: int, src: int, function: int, data: bytes, lp: bool = False) -> bytes:
    """DESIGN 2.3 / facts 6.1 written out with struct."""
    header = struct.pack("<BB", dest | src << 3 | (0x40 if lp else 0), function)
    return struct.pack("<H", 2 + len(data)) + header + data


def test_what_cflib_sends_on_connect():
    # Observed on the wire: enable the CRTP bridge, then a tunnelled link-control packet.
    p = decode_tcp_frame(bytes.fromhex("040019012101"))
    assert p == CpxPacket(CpxTarget.STM32, CpxTarget.HOST, CpxFunction.SYSTEM, b"\x21\x01")
    p = decode_tcp_frame(bytes.fromhex("04001903fd00"))
    assert (p.function, p.data, p.last_packet) == (CpxFunction.CRTP, b"\xfd\x00", False)
    assert encode_tcp(p) == bytes.fromhex("04001903fd00")


def test_gap8_image_header_frame():
    raw = bytes.fromhex("0d006305") + bytes.fromhex("bc4401f4000100d0340100")
    p = decode_tcp_frame(raw)
    assert (p.destination, p.source, p.function, p.last_packet) == (
        CpxTarget.HOST,
        CpxTarget.GAP,
        CpxFunction.APP,
        True,
    )
    assert encode_tcp(p) == raw


def test_every_header_combination_matches_the_bit_layout():
    for dest in CpxTarget:
        for src in CpxTarget:
            for fn in CpxFunction:
                for lp in (False, True):
                    raw = hand_frame(dest, src, fn, b"xy", lp)
                    p = CpxPacket(dest, src, fn, b"xy", lp)
                    assert encode_tcp(p) == raw
                    assert decode_tcp_frame(raw) == p
                    assert decode_packet(raw[2:]) == p


@pytest.mark.parametrize(
    ("header", "field", "offset"),
    [
        (b"\x19\x41", "version", 3),
        (b"\x99\x01", "reserved", 2),
        (b"\x18\x01", "destination", 2),
        (b"\x3b\x01", "source", 2),
        (b"\x19\x07", "function", 3),
    ],
)
def test_header_errors(header, field, offset):
    with pytest.raises(RangeError) as exc:
        decode_tcp_frame(b"\x04\x00" + header + b"ab")
    assert (exc.value.field, exc.value.offset) == (field, offset)
    with pytest.raises(RangeError):
        decode_packet(header + b"ab")


@pytest.mark.parametrize(
    ("raw", "error", "field"),
    [
        (b"\x04", TruncatedError, "length"),
        (b"\x01\x00\x19", LengthError, "length"),
        (b"\xff\x03" + bytes(1023), LengthError, "length"),
        (b"\x05\x00\x19\x01ab", TruncatedError, "data"),
        (b"\x04\x00\x19\x01abc", LengthError, "frame"),
    ],
)
def test_frame_length_errors(raw, error, field):
    with pytest.raises(error) as exc:
        decode_tcp_frame(raw)
    assert exc.value.field == field


def test_encoder_refusals():
    with pytest.raises(ValueError):
        encode_tcp(CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.APP, bytes(1021)))
    with pytest.raises(ValueError):
        encode_tcp(CpxPacket(5, CpxTarget.GAP, CpxFunction.APP, b""))  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        encode_tcp(CpxPacket(CpxTarget.HOST, CpxTarget.GAP, 9, b""))  # type: ignore[arg-type]
    # The largest legal frame is fine.
    big = CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.APP, bytes(1020))
    assert decode_tcp_frame(encode_tcp(big)) == big


# --- stream decoder ------------------------------------------------------------------------

packets = st.builds(
    CpxPacket,
    st.sampled_from(list(CpxTarget)),
    st.sampled_from(list(CpxTarget)),
    st.sampled_from(list(CpxFunction)),
    st.binary(max_size=1020),
    st.booleans(),
)


def describe(items: list) -> list:
    return [i.to_dict() if isinstance(i, DecodeError) else i for i in items]


def feed_in_pieces(stream: bytes, cuts: list[int]) -> tuple[list, CpxStreamDecoder]:
    d = CpxStreamDecoder()
    out = []
    prev = 0
    for c in sorted(set(cuts)) + [len(stream)]:
        out += d.feed(stream[prev:c])
        prev = c
    out += d.finish()
    return describe(out), d


def test_packets_split_anywhere_come_out_whole():
    ps = [
        CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.STREAMER, bytes([i]) * i)
        for i in range(50)
    ]
    stream = b"".join(encode_tcp(p) for p in ps)
    out, d = feed_in_pieces(stream, list(range(len(stream))))  # one byte at a time
    assert out == ps
    assert d.stats.packets == 50 and d.stats.errors == 0 and d.stats.bytes_skipped == 0


def test_resynchronises_after_garbage_and_counts_skipped_bytes():
    good = [CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.APP, b"img" * 10)] * 3
    frames = [encode_tcp(p) for p in good]
    garbage = b"\xff\xff\xff"
    stream = frames[0] + garbage + frames[1] + frames[2]
    out, d = feed_in_pieces(stream, [])
    assert [o for o in out if isinstance(o, CpxPacket)] == good
    errors = [o for o in out if isinstance(o, dict)]
    assert len(errors) == 1
    assert errors[0]["error"] == "LengthError" and errors[0]["offset"] == len(frames[0])
    assert d.stats.bytes_skipped == 3
    assert d.stats.resyncs == 1


def test_bad_header_resynchronises_too():
    good = encode_tcp(CpxPacket(CpxTarget.HOST, CpxTarget.STM32, CpxFunction.CRTP, b"\x52abc"))
    bad = b"\x04\x00\x19\xc1ab"  # version 3
    out, d = feed_in_pieces(bad + good, [])
    assert out[0]["error"] == "RangeError" and out[0]["field"] == "version"
    assert out[1] == decode_tcp_frame(good)
    assert d.stats.bytes_skipped == len(bad)


def test_truncated_tail_is_reported_at_finish():
    frame = encode_tcp(CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.APP, b"abcdef"))
    out, _ = feed_in_pieces(frame + frame[:5], [3])
    assert out[0] == decode_tcp_frame(frame)
    assert out[1]["error"] == "TruncatedError" and out[1]["offset"] == len(frame)


def test_pure_garbage_never_kills_the_decoder():
    rng = random.Random(5)
    d = CpxStreamDecoder()
    for _ in range(200):
        for item in d.feed(rng.randbytes(rng.randrange(0, 500))):
            assert isinstance(item, (CpxPacket, DecodeError))
    frame = encode_tcp(
        CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.STREAMER, b"\x11\0\0\0ok")
    )
    # A few frames in a row always get through once the garbage stops.
    got = [i for i in d.feed(frame * 5) if isinstance(i, CpxPacket)]
    assert got[-3:] == [decode_tcp_frame(frame)] * 3


@st.composite
def noisy_streams(draw):
    parts = []
    for p in draw(st.lists(packets, max_size=8)):
        parts.append(encode_tcp(p))
        if draw(st.booleans()):
            parts.append(draw(st.binary(max_size=20)))
    return b"".join(parts)


@settings(max_examples=200, deadline=None)
@given(noisy_streams(), st.data())
def test_output_does_not_depend_on_how_the_stream_is_split(stream, data):
    reference, ref_dec = feed_in_pieces(stream, [])
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=12))
    out, dec = feed_in_pieces(stream, cuts)
    assert out == reference
    assert dec.stats == ref_dec.stats


@settings(max_examples=200, deadline=None)
@given(st.lists(packets, max_size=6))
def test_clean_stream_round_trip(ps):
    stream = b"".join(encode_tcp(p) for p in ps)
    out, d = feed_in_pieces(stream, [])
    assert out == ps
    assert d.stats.bytes_skipped == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 2000), max_size=5))
def test_arbitrary_bytes_are_accounted_for(stream, cuts):
    d = CpxStreamDecoder()
    consumed = 0
    prev = 0
    for c in sorted(min(c, len(stream)) for c in cuts) + [len(stream)]:
        for item in d.feed(stream[prev:c]):
            assert isinstance(item, (CpxPacket, DecodeError))
            if isinstance(item, CpxPacket):
                consumed += 4 + len(item.data)
        prev = c
    # Every byte is in a packet, skipped, or still buffered.
    assert consumed + d.stats.bytes_skipped + d.buffered == len(stream)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=1100))
def test_single_frame_decoders_raise_only_decode_errors(raw):
    for fn in (decode_tcp_frame, decode_packet):
        try:
            fn(raw)
        except DecodeError:
            pass


@settings(max_examples=500, deadline=None)
@given(
    st.one_of(
        st.binary(min_size=4, max_size=4),
        st.builds(
            lambda n, d, s_, f, lp: struct.pack("<HBB", n, d | s_ << 3 | lp << 6, f),
            st.integers(0, 1100),
            st.integers(0, 7),
            st.integers(0, 7),
            st.integers(0, 0x4F),
            st.integers(0, 1),
        ),
    )
)
def test_resync_scan_accepts_exactly_what_the_decoder_accepts(window):
    from protocol.cpx import _PLAUSIBLE, _header_error

    length = window[0] | window[1] << 8
    accepted = 2 <= length <= 1022 and _header_error(window[2], window[3], 0) is None
    assert (_PLAUSIBLE.fullmatch(window) is not None) == accepted
