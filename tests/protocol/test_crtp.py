"""CRTP header codec: vectors from the facts doc and cflib's own CRTPPacket, round trips,
fuzzing."""

from __future__ import annotations

import pytest
from cflib.crtp.crtpstack import CRTPPacket
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.crtp import (
    HOST_LINK_BITS,
    HOST_NULL_PACKET,
    CrtpPacket,
    LinkChannel,
    LogChannel,
    Port,
    header_byte,
    is_null_header,
)
from protocol.errors import DecodeError, LengthError, TruncatedError

packets = st.builds(
    CrtpPacket,
    port=st.integers(0, 15),
    channel=st.integers(0, 3),
    data=st.binary(max_size=30),
    link_bits=st.integers(0, 3),
)


@pytest.mark.parametrize(
    "raw, port, channel, link_bits, data",
    [
        ("fd00", 15, 1, 3, "00"),  # cflib's link-control source request
        ("dd00", 13, 1, 3, "00"),  # cflib's protocol version request
        ("5d05", 5, 1, 3, "05"),  # log RESET
        ("5c03", 5, 0, 3, "03"),  # log TOC GET_INFO_V2
        ("52" + "01563412", 5, 2, 0, "01563412"),  # firmware-built log data header
        ("ff", 15, 3, 3, ""),  # host null packet
        ("0c4869", 0, 0, 3, "4869"),  # console text "Hi"
    ],
)
def test_vectors(raw: str, port: int, channel: int, link_bits: int, data: str) -> None:
    p = CrtpPacket.decode(bytes.fromhex(raw))
    assert (p.port, p.channel, p.link_bits, p.data) == (
        port,
        channel,
        link_bits,
        bytes.fromhex(data),
    )
    assert p.encode() == bytes.fromhex(raw)


@pytest.mark.parametrize("header", [0xFF, 0xF3, 0xF7, 0xFB])
def test_null_packets_any_link_bits(header: int) -> None:
    assert is_null_header(header)
    assert CrtpPacket.decode(bytes((header, 0x01, 0x42))).is_null


@pytest.mark.parametrize("header", [0xFC, 0xFD, 0xFE, 0xF0, 0x73, 0x03, 0xE3])
def test_not_null(header: int) -> None:
    assert not is_null_header(header)
    assert not CrtpPacket.decode(bytes((header,))).is_null


def test_host_null_packet_constant() -> None:
    assert CrtpPacket.decode(HOST_NULL_PACKET) == CrtpPacket(
        Port.LINKCTRL, LinkChannel.NULL, b"", HOST_LINK_BITS
    )


@pytest.mark.parametrize("port", range(16))
@pytest.mark.parametrize("channel", range(4))
def test_header_matches_cflib(port: int, channel: int) -> None:
    pk = CRTPPacket()
    pk.set_header(port, channel)
    pk.data = b"\x01\x02"
    assert header_byte(port, channel, HOST_LINK_BITS) == pk.header
    mine = CrtpPacket(port, channel, b"\x01\x02", HOST_LINK_BITS)
    assert mine.encode() == bytes((pk.header,)) + bytes(pk.data)


def test_port_and_channel_constants() -> None:
    assert (Port.LOGGING, LogChannel.DATA) == (5, 2)
    assert [p.value for p in Port] == [0, 2, 3, 4, 5, 6, 7, 8, 9, 13, 14, 15]


def test_decode_rejects_empty_and_oversize() -> None:
    with pytest.raises(TruncatedError) as e:
        CrtpPacket.decode(b"")
    assert (e.value.field, e.value.offset) == ("header", 0)
    with pytest.raises(LengthError) as e2:
        CrtpPacket.decode(bytes(32))
    assert e2.value.offset == 31
    assert CrtpPacket.decode(bytes(31)).data == bytes(30)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"port": 16, "channel": 0},
        {"port": -1, "channel": 0},
        {"port": 0, "channel": 4},
        {"port": 0, "channel": 0, "link_bits": 4},
        {"port": 0, "channel": 0, "data": bytes(31)},
        {"port": 0, "channel": 0, "data": bytearray(2)},
    ],
)
def test_constructor_refuses_bad_fields(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        CrtpPacket(**kwargs)


@settings(max_examples=300, deadline=None)
@given(packets)
def test_round_trip(p: CrtpPacket) -> None:
    raw = p.encode()
    assert len(raw) == 1 + len(p.data)
    assert CrtpPacket.decode(raw) == p


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=40))
def test_fuzz_only_decode_error(raw: bytes) -> None:
    try:
        p = CrtpPacket.decode(raw)
    except DecodeError:
        return
    assert p.encode() == raw
