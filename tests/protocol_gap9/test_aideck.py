"""Stock AI-deck image stream: the GAP8 header, chunking by size, filtering, faults."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.aideck import (
    AideckFormat,
    AideckImage,
    AideckImageHeader,
    AideckReassembler,
    decode_header,
    encode_image,
)
from protocol.cpx import CpxFunction, CpxPacket, CpxStreamDecoder, CpxTarget, encode_tcp
from protocol.errors import DecodeError, LengthError, MagicError, RangeError, TruncatedError


def gap8(data: bytes) -> CpxPacket:
    return CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.APP, data, True)


def test_header_vector_from_the_gap8_example():
    raw = struct.pack("<BHHBBI", 0xBC, 324, 244, 1, 0, 79056)
    assert raw.hex() == "bc4401f4000100d0340100"
    header = decode_header(raw)
    assert header == AideckImageHeader(324, 244, 1, AideckFormat.RAW, 79056)
    assert header.encode() == raw


def test_raw_qvga_frame_is_header_plus_78_chunks():
    pixels = bytes(i & 0xFF for i in range(79056))
    header = AideckImageHeader(324, 244, 1, AideckFormat.RAW, len(pixels))
    packets = encode_image(header, pixels)
    assert [len(p.data) for p in packets] == [11] + [1020] * 77 + [516]
    assert encode_tcp(packets[0])[:4] == bytes.fromhex("0d006305")
    # Through the TCP decoder as a viewer would see it.
    stream = b"".join(encode_tcp(p) for p in packets)
    r = AideckReassembler()
    out = [o for p in CpxStreamDecoder().feed(stream) for o in r.push(p)]
    assert out == [AideckImage(header, pixels)]


def test_the_gap8_extra_empty_packet_is_ignored():
    header = AideckImageHeader(10, 204, 1, AideckFormat.RAW, 2040)
    packets = encode_image(header, bytes(2040))
    assert [len(p.data) for p in packets] == [11, 1020, 1020, 0]
    r = AideckReassembler()
    out = [o for p in packets for o in r.push(p)]
    assert out == [AideckImage(header, bytes(2040))]
    assert r.stats.errors == 0


def test_jpeg_in_header_body_footer_packets():
    jpeg = b"\xff\xd8" + bytes(range(256)) * 5 + b"\xff\xd9"
    header = AideckImageHeader(324, 244, 1, AideckFormat.JPEG, len(jpeg))
    r = AideckReassembler()
    parts = [header.encode(), jpeg[:20], jpeg[20:1040], jpeg[1040:]]
    out = [o for d in parts for o in r.push(gap8(d))]
    assert out == [AideckImage(header, jpeg)]


def test_only_app_packets_from_the_gap_are_taken():
    r = AideckReassembler()
    header = AideckImageHeader(2, 2, 1, AideckFormat.RAW, 4).encode()
    assert r.push(CpxPacket(CpxTarget.HOST, CpxTarget.STM32, CpxFunction.APP, header)) == []
    assert r.push(CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.STREAMER, header)) == []
    assert not r.in_progress


def test_faults():
    r = AideckReassembler(max_size=100)
    out = r.push(gap8(b"\x00" * 20))  # data with no header
    assert isinstance(out[0], MagicError)
    assert r.push(gap8(b"\x00" * 20)) == []  # reported once
    out = r.push(gap8(struct.pack("<BHHBBI", 0xBC, 1, 1, 1, 7, 1)))
    assert isinstance(out[0], RangeError) and out[0].field == "format"
    out = r.push(gap8(struct.pack("<BHHBBI", 0xBC, 1, 1, 1, 0, 101)))
    assert isinstance(out[0], RangeError) and out[0].field == "size"
    r.push(gap8(struct.pack("<BHHBBI", 0xBC, 2, 2, 1, 0, 4)))
    out = r.push(gap8(b"12345"))
    assert isinstance(out[0], LengthError)
    r.push(gap8(struct.pack("<BHHBBI", 0xBC, 2, 2, 1, 0, 4)))
    r.push(gap8(b"12"))
    [err] = r.finish()
    assert isinstance(err, TruncatedError)


@pytest.mark.parametrize(
    ("raw", "error"),
    [
        (b"", MagicError),
        (b"\xbc\x01", TruncatedError),
        (bytes(11), MagicError),
        (b"\xbc" + bytes(11), LengthError),
    ],
)
def test_header_errors(raw, error):
    with pytest.raises(error):
        decode_header(raw)


def test_encoder_refusals():
    header = AideckImageHeader(2, 2, 1, AideckFormat.RAW, 4)
    with pytest.raises(ValueError):
        encode_image(header, bytes(3))
    with pytest.raises(ValueError):
        encode_image(header, bytes(4), chunk=0)
    with pytest.raises(ValueError):
        AideckImageHeader(70000, 2, 1, AideckFormat.RAW, 4).encode()


headers_and_data = st.builds(
    lambda w, h, d, f, data: (AideckImageHeader(w, h, d, f, len(data)), data),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
    st.sampled_from(list(AideckFormat)),
    st.binary(max_size=5000),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(headers_and_data, min_size=1, max_size=4), st.integers(1, 1020), st.data())
def test_round_trip_and_split_invariance(images, chunk, data):
    stream = b"".join(encode_tcp(p) for h, d in images for p in encode_image(h, d, chunk=chunk))

    def run(cuts: list[int]) -> list:
        dec, r, out, prev = CpxStreamDecoder(), AideckReassembler(), [], 0
        for c in sorted(cuts) + [len(stream)]:
            out += [o for p in dec.feed(stream[prev:c]) for o in r.push(p)]
            prev = c
        return out

    reference = run([])
    assert reference == [AideckImage(h, d) for h, d in images]
    assert run(data.draw(st.lists(st.integers(0, len(stream)), max_size=10))) == reference


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=30), max_size=20))
def test_arbitrary_packets_give_only_images_and_decode_errors(datas):
    r = AideckReassembler()
    for d in datas:
        for item in r.push_data(d):
            assert isinstance(item, (AideckImage, DecodeError))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=20))
def test_decode_header_raises_only_decode_errors(raw):
    try:
        header = decode_header(raw)
    except DecodeError:
        return
    assert header.encode() == raw
