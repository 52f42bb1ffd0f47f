"""Param service codecs: hand-built vectors, cflib's ParamTocElement as an independent
parser of our TOC items, round trips and fuzzing."""

from __future__ import annotations

import struct

import pytest
from cflib.crazyflie.param import ParamTocElement
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import param
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError, LengthError, RangeError, TruncatedError

FLOAT = param.ParamType(param.ParamTypeCode.FLOAT)
UINT8 = param.ParamType(param.ParamTypeCode.UINT8)


@pytest.mark.parametrize(
    "byte, code, size, is_float, unsigned, fmt",
    [
        (0x00, 0x0, 1, False, False, "<b"),
        (0x01, 0x1, 2, False, False, "<h"),
        (0x02, 0x2, 4, False, False, "<i"),
        (0x03, 0x3, 8, False, False, "<q"),
        (0x05, 0x5, 2, True, False, "<e"),
        (0x06, 0x6, 4, True, False, "<f"),
        (0x07, 0x7, 8, True, False, "<d"),
        (0x08, 0x8, 1, False, True, "<B"),
        (0x09, 0x9, 2, False, True, "<H"),
        (0x0A, 0xA, 4, False, True, "<I"),
        (0x0B, 0xB, 8, False, True, "<Q"),
    ],
)
def test_type_byte_codes(byte, code, size, is_float, unsigned, fmt) -> None:
    t = param.ParamType.from_byte(byte)
    assert (t.code, t.size, t.is_float, t.is_unsigned, t.struct_format) == (
        code,
        size,
        is_float,
        unsigned,
        fmt,
    )
    assert struct.calcsize(fmt) == size
    assert t.byte == byte
    # cflib agrees on the struct format for every code it knows
    assert ParamTocElement.types[code][1] in (fmt, fmt.replace("I", "L"))


def test_type_byte_flags() -> None:
    t = param.ParamType.from_byte(0x10 | 0x20 | 0x40 | 0x06)
    assert (t.extended, t.core, t.read_only, t.code) == (True, True, True, 6)
    assert t.byte == 0x76
    assert param.ParamType.from_byte(0x48).read_only
    for bad in (0x04, 0x0C, 0x0D, 0x0E, 0x0F, 0x86):
        with pytest.raises(RangeError) as e:
            param.ParamType.from_byte(bad, offset=3)
        assert (e.value.field, e.value.offset) == ("type", 3)


@pytest.mark.parametrize(
    "code, value",
    [(0, -128), (1, -32768), (2, 2**31 - 1), (3, -(2**63)), (5, 0.5), (6, 1.25), (7, 1e300),
     (8, 255), (9, 65535), (10, 2**32 - 1), (11, 2**64 - 1)],
)  # fmt: skip
def test_values_each_type(code: int, value) -> None:
    t = param.ParamType(code)
    raw = struct.pack(t.struct_format, value)
    assert t.pack(value) == raw
    assert t.unpack(raw) == value


def test_value_refusals() -> None:
    with pytest.raises(ValueError):
        UINT8.pack(256)
    with pytest.raises(ValueError):
        UINT8.pack(1.5)
    with pytest.raises(ValueError):
        FLOAT.pack(1e39)
    with pytest.raises(ValueError):
        param.ParamType(4)
    with pytest.raises(TruncatedError):
        FLOAT.unpack(b"\x00\x00")


def test_toc_vectors() -> None:
    assert param.ParamTocInfoRequest().encode() == b"\x03"
    assert param.decode_request(CrtpPacket.decode(bytes.fromhex("2c03"))) == (
        param.ParamTocInfoRequest()
    )
    assert param.decode_request(CrtpPacket.decode(bytes.fromhex("2c020900"))) == (
        param.ParamTocItemRequest(9)
    )
    info = bytes.fromhex("030300efbeadde")
    assert param.decode_toc_reply(info) == param.ParamTocInfo(3, 0xDEADBEEF)
    # a persistent float: type 0x16; cflib will ask for its extended type
    item = b"\x02\x01\x00\x16pid_rate\x00roll_kp\x00"
    got = param.decode_toc_reply(item)
    assert got == param.ParamTocItem(1, param.ParamType(6, extended=True), "pid_rate", "roll_kp")
    assert got.encode() == item
    assert param.decode_toc_reply(b"\x02") == param.ParamTocOutOfRange()


@settings(max_examples=100, deadline=None)
@given(
    st.sampled_from(sorted(param.PARAM_TYPE_STRUCT)),
    st.booleans(),
    st.booleans(),
    st.text("abcdefghij_", min_size=1, max_size=10),
    st.text("klmnopqrstuvwxyz0", min_size=1, max_size=10),
)
def test_toc_item_parsed_by_cflib(code: int, ext: bool, ro: bool, group: str, name: str) -> None:
    msg = param.ParamTocItem(5, param.ParamType(code, extended=ext, read_only=ro), group, name)
    raw = msg.encode()
    el = ParamTocElement(5, raw[3:])  # cflib's TocFetcher hands it the bytes after the id
    pytype = el.pytype.replace("L", "I")  # cflib spells u32 "<L"
    assert (el.group, el.name, pytype, el.extended) == (group, name, msg.type.struct_format, ext)
    assert el.get_readable_access() == ("RO" if ro else "RW")
    assert param.decode_toc_reply(raw) == msg


def test_read_vectors() -> None:
    assert param.ParamReadRequest(0x0102).encode() == b"\x02\x01"
    assert param.decode_request(CrtpPacket.decode(bytes.fromhex("2d0700"))) == (
        param.ParamReadRequest(7)
    )
    raw = b"\x07\x00\x00" + struct.pack("<f", 2.5)
    r = param.ParamReadReply.decode(raw)
    assert r == param.ParamReadReply(7, 0, struct.pack("<f", 2.5))
    assert r.value_as(FLOAT) == 2.5
    assert param.ParamReadReply.of(7, FLOAT, 2.5).encode() == raw
    err = param.ParamReadReply.decode(b"\x63\x00\x02")
    assert err.status == param.ENOENT and err.value == b""
    with pytest.raises(RangeError):
        err.value_as(FLOAT)
    with pytest.raises(LengthError):
        param.ParamReadReply.decode(b"\x07\x00\x02\x01")  # error reply with a value
    with pytest.raises(LengthError):
        param.ParamReadReply.decode(b"\x07\x00\x00\x01\x02\x03")  # 3-byte value


def test_write_vectors() -> None:
    raw = b"\x0a\x00\x01"  # write uint8 param 10 = 1
    w = param.decode_request(CrtpPacket(2, 2, raw))
    assert w == param.ParamWrite(10, b"\x01")
    assert w.value_as(UINT8) == 1
    assert param.ParamWrite.of(10, UINT8, 1).encode() == raw
    assert param.decode_reply(CrtpPacket(2, 2, raw)) == w  # the echo
    with pytest.raises(ValueError):
        param.ParamWrite.of(10, param.ParamType(8, read_only=True), 1)
    with pytest.raises(TruncatedError):
        param.ParamWrite.decode(b"\x0a\x00")


def test_misc_vectors() -> None:
    req = param.decode_request(CrtpPacket.decode(bytes.fromhex("2f070100")))
    assert req == param.ParamGetExtendedTypeRequest(1)
    ok = bytes.fromhex("0701000001")
    rep = param.decode_misc_reply(ok)
    assert rep == param.ParamGetExtendedTypeReply(1, 0, 1) and rep.persistent
    assert rep.encode() == ok
    err = param.decode_misc_reply(bytes.fromhex("07010002"))
    assert err == param.ParamGetExtendedTypeReply(1, 2, 0) and not err.persistent
    assert err.encode() == bytes.fromhex("07010002")
    upd = param.decode_reply(CrtpPacket(2, 3, b"\x01\x05\x00" + struct.pack("<f", -1.0)))
    assert upd == param.ParamValueUpdated(5, struct.pack("<f", -1.0))
    assert upd.value_as(FLOAT) == -1.0
    with pytest.raises(RangeError):
        param.decode_misc_request(b"\x00g\x00n\x00\x08\x01")  # SET_BY_NAME not implemented
    with pytest.raises(TruncatedError):
        param.decode_misc_reply(b"\x07\x01\x00\x00")


values_bytes = st.sampled_from([1, 2, 4, 8]).flatmap(lambda n: st.binary(min_size=n, max_size=n))
names = st.text("abcdefghijklmnopqrstuvwxyz_0123456789", min_size=1, max_size=12)
ptypes = st.builds(
    param.ParamType,
    st.sampled_from(sorted(param.PARAM_TYPE_STRUCT)),
    st.booleans(),
    st.booleans(),
    st.booleans(),
)
u16 = st.integers(0, 65535)
messages = st.one_of(
    st.just(param.ParamTocInfoRequest()),
    st.builds(param.ParamTocItemRequest, u16),
    st.builds(param.ParamTocInfo, u16, st.integers(0, 2**32 - 1)),
    st.builds(param.ParamTocItem, u16, ptypes, names, names),
    st.just(param.ParamTocOutOfRange()),
    st.builds(param.ParamReadRequest, u16),
    st.builds(param.ParamReadReply, u16, st.just(0), values_bytes),
    st.builds(param.ParamReadReply, u16, st.integers(1, 255)),
    st.builds(param.ParamWrite, u16, values_bytes),
    st.builds(param.ParamValueUpdated, u16, values_bytes),
    st.builds(param.ParamGetExtendedTypeRequest, u16),
    st.builds(param.ParamGetExtendedTypeReply, u16, st.just(0), st.integers(0, 255)),
    st.builds(param.ParamGetExtendedTypeReply, u16, st.integers(1, 255)),
)
HOST_SIDE = (
    param.ParamTocInfoRequest,
    param.ParamTocItemRequest,
    param.ParamReadRequest,
    param.ParamGetExtendedTypeRequest,
)


@settings(max_examples=300, deadline=None)
@given(messages)
def test_round_trip(msg) -> None:
    pkt = CrtpPacket.decode(msg.to_packet(link_bits=3).encode())
    if isinstance(msg, HOST_SIDE):
        assert param.decode_request(pkt) == msg
    elif isinstance(msg, param.ParamWrite):
        assert param.decode_request(pkt) == msg == param.decode_reply(pkt)
    else:
        assert param.decode_reply(pkt) == msg


@settings(max_examples=200, deadline=None)
@given(ptypes, st.data())
def test_value_round_trip(t: param.ParamType, data: st.DataObject) -> None:
    if t.is_float:
        v = data.draw(st.floats(width=8 * t.size if t.size < 8 else 64, allow_nan=False))
    else:
        bits = 8 * t.size
        lo, hi = (0, 2**bits - 1) if t.is_unsigned else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
        v = data.draw(st.integers(lo, hi))
    assert t.unpack(t.pack(v)) == v
    assert param.ParamType.from_byte(t.byte) == t


DECODERS = [
    param.decode_toc_request,
    param.decode_toc_reply,
    param.ParamReadRequest.decode,
    param.ParamReadReply.decode,
    param.ParamWrite.decode,
    param.decode_misc_request,
    param.decode_misc_reply,
    lambda b: param.ParamType.from_byte(b[0]) if b else None,
    lambda b: FLOAT.unpack(b),
]


@pytest.mark.parametrize("decode", DECODERS)
@settings(max_examples=200, deadline=None)
@given(raw=st.binary(max_size=40))
def test_fuzz_only_decode_error(decode, raw: bytes) -> None:
    try:
        decode(raw)
    except DecodeError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 15), st.integers(0, 3), st.binary(max_size=30))
def test_fuzz_packet_dispatch(port: int, channel: int, data: bytes) -> None:
    pkt = CrtpPacket(port, channel, data)
    for decode in (param.decode_request, param.decode_reply):
        try:
            decode(pkt)
        except DecodeError:
            pass
