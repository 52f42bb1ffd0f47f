"""Link control, platform version and console codecs. Hand-built vectors from the facts
doc, cflib's PlatformService and Console fed our encoded replies, round trips, fuzz."""

from __future__ import annotations

import struct

import pytest
from cflib.crazyflie.console import Console
from cflib.crazyflie.platformservice import PlatformService
from cflib.crtp.crtpstack import CRTPPacket
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import platform as pf
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError, LengthError, RangeError, TruncatedError

FW_SOURCE_REPLY = b"Bitcraze Crazyflie" + bytes(12)


def _to_cflib(pkt: CrtpPacket) -> CRTPPacket:
    raw = pkt.encode()
    return CRTPPacket(raw[0], raw[1:])


class FakeCf:
    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.callbacks: dict[int, object] = {}

    def add_port_callback(self, port, cb) -> None:
        self.callbacks[port] = cb

    def send_packet(self, pk, expected_reply=None) -> None:
        self.sent.append(bytes((pk.header,)) + bytes(pk.data))


def test_connect_handshake_against_cflib_platform_service() -> None:
    cf = FakeCf()
    svc = PlatformService(cf)
    done: list[int] = []
    svc.fetch_platform_informations(lambda: done.append(svc.get_protocol_version()))
    # 1. cflib asks for the link source: FD 00
    assert cf.sent == [bytes.fromhex("fd00")]
    req = pf.decode_request(CrtpPacket.decode(cf.sent.pop()))
    assert req == pf.LinkSourceRequest(b"\x00")
    # our reply, as the firmware would send it
    reply = pf.LinkSourceReply().to_packet()
    assert reply.encode() == b"\xf1" + FW_SOURCE_REPLY
    svc._crt_service_callback(_to_cflib(reply))
    # 2. cflib asks for the protocol version: DD 00
    assert cf.sent == [bytes.fromhex("dd00")]
    assert pf.decode_request(CrtpPacket.decode(cf.sent.pop())) == pf.VersionRequest(0)
    ver = pf.ProtocolVersionReply(12).to_packet()
    assert ver.data == bytes.fromhex("000c000000")  # FW: 00 0C 00 00 00
    svc._platform_callback(_to_cflib(ver))
    assert done == [12]


def test_wrong_source_text_makes_cflib_fall_back() -> None:
    cf = FakeCf()
    svc = PlatformService(cf)
    done: list[int] = []
    svc.fetch_platform_informations(lambda: done.append(svc.get_protocol_version()))
    cf.sent.clear()
    reply = pf.LinkSourceReply("Some Other Drone")
    assert not reply.is_crazyflie
    svc._crt_service_callback(_to_cflib(reply.to_packet()))
    assert done == [-1] and cf.sent == []


def test_source_reply_vector_and_errors() -> None:
    assert pf.LinkSourceReply.decode(FW_SOURCE_REPLY) == pf.LinkSourceReply("Bitcraze Crazyflie")
    assert pf.LinkSourceReply.decode(FW_SOURCE_REPLY).is_crazyflie
    with pytest.raises(TruncatedError):
        pf.LinkSourceReply.decode(FW_SOURCE_REPLY[:29])
    with pytest.raises(LengthError):
        pf.LinkSourceReply.decode(FW_SOURCE_REPLY + b"\x00")
    with pytest.raises(RangeError) as e:
        pf.LinkSourceReply.decode(FW_SOURCE_REPLY[:20] + b"\x01" + bytes(9))
    assert (e.value.field, e.value.offset) == ("padding", 20)
    with pytest.raises(ValueError):
        pf.LinkSourceReply("x" * 31).encode()


def test_echo_vector() -> None:
    # cflib's latency probe: [0x00][time f64]
    raw = b"\xfc" + struct.pack("<Bd", 0, 1234.5)
    pkt = CrtpPacket.decode(raw)
    msg = pf.decode_request(pkt)
    assert msg == pf.LinkEcho(raw[1:])
    assert pf.decode_reply(pkt) == msg
    assert msg.to_packet(3).encode() == raw
    with pytest.raises(ValueError):
        pf.LinkEcho(bytes(31)).encode()


def test_version_text_replies() -> None:
    fw = b"\x01" + b"2026.08 +2"
    assert pf.decode_version_reply(fw) == pf.FirmwareVersionReply("2026.08 +2")
    assert pf.FirmwareVersionReply("2026.08 +2").encode() == fw
    dev = pf.decode_reply(CrtpPacket(13, 1, b"\x02CF2.1"))
    assert dev == pf.DeviceTypeReply("CF2.1")
    assert pf.VersionRequest(pf.VersionCmd.DEVICE_TYPE).encode() == b"\x02"
    with pytest.raises(RangeError):
        pf.decode_version_reply(b"\x01abc\x00")
    with pytest.raises(RangeError):
        pf.decode_version_reply(b"\x02\xc3\xa9")
    with pytest.raises(TruncatedError):
        pf.decode_version_reply(b"\x00\x0c\x00")
    with pytest.raises(RangeError):
        pf.decode_version_request(b"\x03")
    with pytest.raises(LengthError):
        pf.decode_version_request(b"\x00\x00")


def test_console_text_against_cflib_console() -> None:
    cf = FakeCf()
    console = Console(cf)
    got: list[str] = []
    console.receivedChar.add_callback(got.append)
    text = "SYS: Crazyflie 2.1 is up and running!\n"
    chunks = pf.ConsoleText.chunks(text)
    assert [len(c.text) for c in chunks] == [30, len(text) - 30]
    for c in chunks:
        cf.callbacks[0](_to_cflib(c.to_packet()))
    assert "".join(got) == text
    assert pf.decode_reply(CrtpPacket.decode(b"\x00Hi\n")) == pf.ConsoleText("Hi\n")
    with pytest.raises(RangeError):
        pf.ConsoleText.decode(b"caf\xe9")
    with pytest.raises(ValueError):
        pf.ConsoleText("x" * 31).encode()


def test_null_packet_is_not_a_request() -> None:
    pkt = CrtpPacket.decode(b"\xff")
    assert pkt.is_null
    with pytest.raises(RangeError) as e:
        pf.decode_request(pkt)
    assert e.value.field == "header"


ascii_text = st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=29)
host = st.one_of(
    st.builds(pf.LinkEcho, st.binary(max_size=30)),
    st.builds(pf.LinkSourceRequest, st.binary(max_size=30)),
    st.builds(pf.LinkSink, st.binary(max_size=30)),
    st.builds(pf.VersionRequest, st.sampled_from(list(pf.VersionCmd))),
)
drone = st.one_of(
    st.builds(pf.LinkEcho, st.binary(max_size=30)),
    st.builds(pf.LinkSourceReply, ascii_text),
    st.builds(pf.ProtocolVersionReply, st.integers(-(2**31), 2**31 - 1)),
    st.builds(pf.FirmwareVersionReply, ascii_text),
    st.builds(pf.DeviceTypeReply, ascii_text),
    st.builds(pf.ConsoleText, ascii_text),
)


@settings(max_examples=200, deadline=None)
@given(host)
def test_host_round_trip(msg) -> None:
    assert pf.decode_request(CrtpPacket.decode(msg.to_packet(3).encode())) == msg


@settings(max_examples=200, deadline=None)
@given(drone)
def test_drone_round_trip(msg) -> None:
    assert pf.decode_reply(CrtpPacket.decode(msg.to_packet().encode())) == msg


@settings(max_examples=200, deadline=None)
@given(ascii_text.map(lambda s: s * 3))
def test_console_chunks_round_trip(text: str) -> None:
    chunks = pf.ConsoleText.chunks(text)
    assert all(len(c.encode()) <= 30 for c in chunks)
    assert "".join(pf.ConsoleText.decode(c.encode()).text for c in chunks) == text


DECODERS = [
    pf.LinkEcho.decode,
    pf.LinkSourceRequest.decode,
    pf.LinkSourceReply.decode,
    pf.decode_version_request,
    pf.decode_version_reply,
    pf.ConsoleText.decode,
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
    for decode in (pf.decode_request, pf.decode_reply):
        try:
            decode(CrtpPacket(port, channel, data))
        except DecodeError:
            pass
