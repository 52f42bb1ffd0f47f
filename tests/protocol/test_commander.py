"""Commander codecs. Independent references: packets captured from real cflib
(Commander, HighLevelCommander, Supervisor driving a fake link) and hand-built struct
vectors from the facts-doc layouts. Plus encoder refusals, firmware-assert lengths,
round trips and fuzzing."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.commander import Commander
from cflib.crazyflie.high_level_commander import HighLevelCommander
from cflib.crazyflie.supervisor import Supervisor
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import commander as cmd
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError, LengthError, RangeError, TruncatedError


class FakeCf:
    """Just enough Crazyflie for cflib's command classes to build packets."""

    def __init__(self, protocol_version: int = 12) -> None:
        self.sent: list[bytes] = []
        self.platform = SimpleNamespace(get_protocol_version=lambda: protocol_version)

    def send_packet(self, pk, expected_reply=None) -> None:
        self.sent.append(bytes((pk.header,)) + bytes(pk.data))

    def add_port_callback(self, port, cb) -> None:
        pass


def _one(cf: FakeCf) -> CrtpPacket:
    assert len(cf.sent) == 1
    return CrtpPacket.decode(cf.sent.pop())


# ---- vectors from cflib ----


def test_stop_setpoint_from_cflib() -> None:
    cf = FakeCf()
    Commander(cf).send_stop_setpoint()
    pkt = _one(cf)
    assert pkt.encode() == bytes.fromhex("7c00")
    assert cmd.decode_request(pkt) == cmd.StopSetpoint()
    assert cmd.StopSetpoint().to_packet(3) == pkt


def test_velocity_world_from_cflib_and_struct() -> None:
    cf = FakeCf()
    Commander(cf).send_velocity_world_setpoint(0.5, -0.25, 0.125, 30.0)
    pkt = _one(cf)
    by_hand = b"\x7c" + struct.pack("<B4f", 8, 0.5, -0.25, 0.125, 30.0)
    assert len(by_hand) == 18 and pkt.encode() == by_hand
    msg = cmd.decode_request(pkt)
    assert msg == cmd.VelocityWorldSetpoint(0.5, -0.25, 0.125, 30.0)
    assert msg.encode() == pkt.data


def test_hover_zdistance_position_from_cflib() -> None:
    cf = FakeCf()
    c = Commander(cf)
    c.send_hover_setpoint(0.1, 0.2, 10.0, 0.5)
    assert cmd.decode_request(_one(cf)) == cmd.HoverSetpoint(
        *struct.unpack("<4f", struct.pack("<4f", 0.1, 0.2, 10.0, 0.5))
    )
    c.send_zdistance_setpoint(1.0, -2.0, 5.0, 0.75)
    pkt = _one(cf)
    assert pkt.data == struct.pack("<B4f", 9, 1.0, -2.0, 5.0, 0.75)
    assert cmd.decode_request(pkt) == cmd.ZDistanceSetpoint(1.0, -2.0, 5.0, 0.75)
    c.send_position_setpoint(1.5, 2.5, 0.5, 90.0)
    pkt = _one(cf)
    assert pkt.data == struct.pack("<B4f", 7, 1.5, 2.5, 0.5, 90.0)
    assert cmd.PositionSetpoint(1.5, 2.5, 0.5, 90.0).encode() == pkt.data


def test_legacy_types_from_old_protocol_are_length_checked() -> None:
    cf = FakeCf(protocol_version=7)
    with pytest.warns(DeprecationWarning):
        Commander(cf).send_velocity_world_setpoint(1.0, 2.0, 3.0, 4.0)
    pkt = _one(cf)
    msg = cmd.decode_request(pkt)
    assert msg == cmd.OtherSetpoint(1, struct.pack("<4f", 1.0, 2.0, 3.0, -4.0))


def test_full_state_and_manual_lengths_from_cflib() -> None:
    cf = FakeCf()
    c = Commander(cf)
    c.send_full_state_setpoint([0, 0, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0, 1], 0, 0, 0)
    pkt = _one(cf)
    assert len(pkt.data) == 29
    assert cmd.decode_setpoint(pkt.data).type == cmd.SetpointType.FULL_STATE
    c.send_setpoint_manual(1.0, 2.0, 3.0, 40.0, False)
    pkt = _one(cf)
    assert len(pkt.data) == 16
    assert cmd.decode_setpoint(pkt.data) == cmd.OtherSetpoint(11, pkt.data[1:])


def test_notify_stop_from_cflib() -> None:
    cf = FakeCf()
    Commander(cf).send_notify_setpoint_stop(100)
    pkt = _one(cf)
    assert pkt.encode() == bytes.fromhex("7d0064000000")
    assert cmd.decode_request(pkt) == cmd.NotifySetpointStop(100)
    assert cmd.NotifySetpointStop().encode() == bytes(5)


def test_close_link_rpyt_vector() -> None:
    # a real cflib Crazyflie's close_link() sends header 3C + 14 zero bytes
    cf = Crazyflie(rw_cache=None)
    sent: list[bytes] = []
    cf.send_packet = lambda pk, *a, **k: sent.append(bytes((pk.header,)) + bytes(pk.data))
    cf.link = SimpleNamespace(close=lambda: None)
    cf.close_link()
    assert len(sent) == 1
    pkt = CrtpPacket.decode(sent[0])
    assert pkt.encode() == b"\x3c" + bytes(14)
    assert cmd.decode_request(pkt) == cmd.RpytSetpoint(0.0, 0.0, 0.0, 0)
    assert cmd.RpytSetpoint(0.0, 0.0, 0.0, 0).to_packet(3).encode() == b"\x3c" + bytes(14)


def test_rpyt_pitch_is_the_wire_value() -> None:
    cf = FakeCf()
    Commander(cf).send_setpoint(1.0, 2.0, 3.0, 30000)
    assert cmd.decode_rpyt(_one(cf).data) == cmd.RpytSetpoint(1.0, -2.0, 3.0, 30000)


def test_high_level_from_cflib() -> None:
    cf = FakeCf()
    hl = HighLevelCommander(cf)
    hl.takeoff(0.5, 2.0)
    pkt = _one(cf)
    assert (pkt.port, pkt.channel) == (8, 0)
    assert pkt.data == struct.pack("<BBff?f", 7, 0, 0.5, 0.0, False, 2.0)
    assert len(pkt.data) == 15
    assert cmd.decode_request(pkt) == cmd.HlTakeoff(0.5, 2.0)
    assert cmd.HlTakeoff(0.5, 2.0).encode() == pkt.data

    hl.land(0.0, 3.0, group_mask=2, yaw=None)
    assert cmd.decode_request(_one(cf)) == cmd.HlLand(0.0, 3.0, 0.0, True, 2)

    hl.go_to(1.0, 2.0, 0.5, 0.25, 4.0, relative=True, linear=True)
    pkt = _one(cf)
    assert pkt.data == struct.pack("<BBBBfffff", 12, 0, 1, 1, 1.0, 2.0, 0.5, 0.25, 4.0)
    assert len(pkt.data) == 24
    assert cmd.decode_request(pkt) == cmd.HlGoTo(1.0, 2.0, 0.5, 0.25, 4.0, True, True, 0)

    hl.stop(group_mask=5)
    pkt = _one(cf)
    assert pkt.data == b"\x03\x05"
    assert cmd.decode_request(pkt) == cmd.HlStop(5)

    hl.set_group_mask(3)
    assert cmd.decode_request(_one(cf)) == cmd.HlSetGroupMask(3)


def test_high_level_reply() -> None:
    # firmware answer to TAKEOFF_2 [07 00 00 00 3f ...] refused with EBUSY
    reply = cmd.decode_reply(CrtpPacket(8, 0, b"\x07\x00\x00\x10"))
    assert reply == cmd.HlReply(7, cmd.HL_EBUSY, b"\x00\x00")
    request = cmd.HlGoTo(1.0, 2.0, 0.5, 0.0, 1.0, relative=True).encode()
    built = cmd.HlReply.for_request(request, 0)
    assert built.encode() == request[:3] + b"\x00"
    assert cmd.HlReply.for_request(b"\x03\x00", 0).encode() == b"\x03\x00\x00\x00"


def test_supervisor_from_cflib() -> None:
    cf = FakeCf()
    sv = Supervisor(cf)
    sv.send_arming_request(True)
    pkt = _one(cf)
    assert pkt.encode() == bytes.fromhex("9d0101")
    assert cmd.decode_request(pkt) == cmd.SupervisorArm(True)
    sv.send_arming_request(False)
    assert cmd.decode_request(_one(cf)) == cmd.SupervisorArm(False)
    sv.send_emergency_stop()
    pkt = _one(cf)
    assert pkt.encode() == bytes.fromhex("9d03")
    assert cmd.decode_request(pkt) == cmd.EmergencyStop()
    sv.send_emergency_stop_watchdog()
    assert cmd.decode_request(_one(cf)) == cmd.EmergencyStopWatchdog()
    sv.send_crash_recovery_request()
    assert cmd.decode_request(_one(cf)) == cmd.SupervisorRecover()
    assert cmd.SupervisorStateRequest().to_packet(3).encode() == bytes.fromhex("9c0c")


_CFLIB_STATE_NAME = {
    "CAN_BE_ARMED": "Can be armed",
    "IS_ARMED": "Is armed",
    "AUTO_ARM": "Is auto armed",
    "CAN_FLY": "Can fly",
    "IS_FLYING": "Is flying",
    "IS_TUMBLED": "Is tumbled",
    "IS_LOCKED": "Is locked",
    "IS_CRASHED": "Is crashed",
    "HL_CONTROL_ACTIVE": "HL control is active",
    "HL_TRAJ_FINISHED": "Finished HL trajectory",
    "HL_CONTROL_DISABLED": "HL control is disabled",
}


def test_supervisor_replies_and_bits_match_cflib() -> None:
    raw = bytes.fromhex("8c1b08")  # bits 0,1,3,4 and 11 (deck fault)
    rep = cmd.decode_reply(CrtpPacket(9, 0, raw))
    assert rep.bitfield == 0x081B
    assert rep.names() == ["CAN_BE_ARMED", "IS_ARMED", "CAN_FLY", "IS_FLYING", "DECK_FAULT"]
    assert rep.has(cmd.SupervisorFlag.IS_FLYING) and not rep.has(cmd.SupervisorFlag.IS_LOCKED)
    assert rep.encode() == raw
    sv = Supervisor(FakeCf())
    for bits in (0x07FF, 0x0FFF, 0x0001, 0x0550, 0x0A2B, 0):
        ours = [
            _CFLIB_STATE_NAME[n]
            for n in cmd.SupervisorStateReply(bits).names()
            if n != "DECK_FAULT"
        ]
        assert ours == sv.decode_bitfield(bits)
    arm = cmd.decode_reply(CrtpPacket(9, 1, b"\x81\x01\x01"))
    assert arm == cmd.SupervisorCommandReply(cmd.SupervisorCmd.ARM, True, True)
    assert arm.encode() == b"\x81\x01\x01"


# ---- decoders: firmware asserts ----


@pytest.mark.parametrize("kind", [1, 2, 4, 5, 8, 9, 10])
@pytest.mark.parametrize("delta", [-1, +1])
def test_asserted_four_float_lengths(kind: int, delta: int) -> None:
    data = bytes((kind,)) + bytes(16 + delta)
    with pytest.raises(cmd.FirmwareAssertError) as e:
        cmd.decode_setpoint(data)
    assert isinstance(e.value, LengthError) and e.value.field == "payload"


@pytest.mark.parametrize("kind, size", [(6, 29), (11, 16)])
def test_asserted_other_lengths(kind: int, size: int) -> None:
    assert cmd.decode_setpoint(bytes((kind,)) + bytes(size - 1)).type == kind
    for n in (size - 2, size):
        with pytest.raises(cmd.FirmwareAssertError):
            cmd.decode_setpoint(bytes((kind,)) + bytes(n))


def test_cppm_length_follows_aux_count() -> None:
    two_aux = b"\x03\x02" + bytes(8) + bytes(4)
    assert cmd.decode_setpoint(two_aux) == cmd.OtherSetpoint(3, two_aux[1:])
    with pytest.raises(cmd.FirmwareAssertError):
        cmd.decode_setpoint(two_aux[:-1])
    with pytest.raises(cmd.FirmwareAssertError):
        cmd.decode_setpoint(b"\x03\x00" + bytes(7))  # under 9 payload bytes
    with pytest.raises(cmd.FirmwareAssertError):
        cmd.decode_setpoint(b"\x03\x0b" + bytes(30 - 2))  # 11 aux channels cannot fit
    with pytest.raises(ValueError):
        cmd.OtherSetpoint(3, b"\x0b" + bytes(30)).encode()


def test_empty_setpoint_asserts_and_unknown_type_is_range_error() -> None:
    with pytest.raises(cmd.FirmwareAssertError):
        cmd.decode_setpoint(b"")
    with pytest.raises(RangeError) as e:
        cmd.decode_setpoint(b"\x0c" + bytes(16))
    assert e.value.field == "type"


def test_meta_length_asserts() -> None:
    with pytest.raises(cmd.FirmwareAssertError):
        cmd.decode_meta(b"\x00\x00\x00\x00")
    with pytest.raises(cmd.FirmwareAssertError):
        cmd.decode_meta(bytes(6))
    with pytest.raises(RangeError):
        cmd.decode_meta(b"\x01" + bytes(4))


def test_unchecked_lengths_are_plain_length_errors() -> None:
    # position, stop, RPYT and the high-level commander have no firmware length check
    for data, decode in [
        (b"\x07" + bytes(15), cmd.decode_setpoint),
        (b"\x00\x00", cmd.decode_setpoint),
        (bytes(13), cmd.decode_rpyt),
        (bytes(15), cmd.decode_rpyt),
        (b"\x07" + bytes(13), cmd.decode_hl_command),
        (b"\x0c" + bytes(24), cmd.decode_hl_command),
    ]:
        with pytest.raises((LengthError, TruncatedError)) as e:
            decode(data)
        assert not isinstance(e.value, cmd.FirmwareAssertError)


def test_decoder_bool_bytes_and_unknown_commands() -> None:
    bad_bool = bytearray(cmd.HlTakeoff(1.0, 1.0).encode())
    bad_bool[10] = 2
    with pytest.raises(RangeError) as e:
        cmd.decode_hl_command(bytes(bad_bool))
    assert (e.value.field, e.value.offset) == ("use_current_yaw", 10)
    with pytest.raises(RangeError):
        cmd.decode_hl_command(b"\x0d" + bytes(9))  # START_TRAJECTORY_2: not modelled
    with pytest.raises(RangeError):
        cmd.decode_supervisor_command(b"\x09")
    with pytest.raises(RangeError):
        cmd.decode_request(CrtpPacket(5, 0, b"\x03"))


# ---- encoder refusals ----

BAD_FLOATS = [float("nan"), float("inf"), float("-inf"), 1e39, "1.0", None]


@pytest.mark.parametrize("bad", BAD_FLOATS)
def test_setpoints_refuse_bad_floats(bad) -> None:
    for build in (
        lambda v: cmd.VelocityWorldSetpoint(v, 0, 0, 0),
        lambda v: cmd.HoverSetpoint(0, 0, v, 0.3),
        lambda v: cmd.ZDistanceSetpoint(0, 0, 0, v),
        lambda v: cmd.PositionSetpoint(0, v, 0, 0),
        lambda v: cmd.RpytSetpoint(v, 0, 0, 0),
        lambda v: cmd.HlTakeoff(v, 1.0),
        lambda v: cmd.HlGoTo(0, 0, 0, v, 1.0),
    ):
        with pytest.raises(ValueError):
            build(bad).encode()


@pytest.mark.parametrize(
    "build",
    [
        lambda: cmd.RpytSetpoint(0, 0, 0, -1),
        lambda: cmd.RpytSetpoint(0, 0, 0, 65536),
        lambda: cmd.RpytSetpoint(0, 0, 0, 1000.5),
        lambda: cmd.HlTakeoff(0.5, -1.0),
        lambda: cmd.HlTakeoff(0.5, 0.0),
        lambda: cmd.HlLand(0.0, float("nan")),
        lambda: cmd.HlGoTo(0, 0, 0, 0, -0.1),
        lambda: cmd.HlTakeoff(0.5, 1.0, group_mask=256),
        lambda: cmd.HlStop(group_mask=-1),
        lambda: cmd.HlStop(group_mask=1.0),
        lambda: cmd.NotifySetpointStop(-1),
        lambda: cmd.NotifySetpointStop(2**32),
        lambda: cmd.OtherSetpoint(8, bytes(15)),
        lambda: cmd.OtherSetpoint(6, bytes(27)),
        lambda: cmd.OtherSetpoint(12, b""),
        lambda: cmd.HlReply(7, 0, b"\x00"),
        lambda: cmd.SupervisorCommandReply(3, True, True),
        lambda: cmd.SupervisorStateReply(1 << 16),
    ],
)
def test_encoders_refuse(build) -> None:
    with pytest.raises(ValueError):
        build().encode()


# ---- round trips ----

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
pos_f32 = st.floats(min_value=0.125, max_value=1e6, width=32)
u8 = st.integers(0, 255)
host_messages = st.one_of(
    st.just(cmd.StopSetpoint()),
    st.builds(cmd.VelocityWorldSetpoint, f32, f32, f32, f32),
    st.builds(cmd.ZDistanceSetpoint, f32, f32, f32, f32),
    st.builds(cmd.HoverSetpoint, f32, f32, f32, f32),
    st.builds(cmd.PositionSetpoint, f32, f32, f32, f32),
    st.builds(
        cmd.OtherSetpoint, st.sampled_from([1, 2, 4, 5]), st.binary(min_size=16, max_size=16)
    ),
    st.builds(cmd.OtherSetpoint, st.just(6), st.binary(min_size=28, max_size=28)),
    st.builds(cmd.OtherSetpoint, st.just(11), st.binary(min_size=15, max_size=15)),
    st.integers(0, 10).flatmap(
        lambda n: st.builds(
            cmd.OtherSetpoint,
            st.just(3),
            st.binary(min_size=8 + 2 * n, max_size=8 + 2 * n).map(lambda b, n=n: bytes((n,)) + b),
        )
    ),
    st.builds(cmd.NotifySetpointStop, st.integers(0, 2**32 - 1)),
    st.builds(cmd.RpytSetpoint, f32, f32, f32, st.integers(0, 65535)),
    st.builds(cmd.HlTakeoff, f32, pos_f32, f32, st.booleans(), u8),
    st.builds(cmd.HlLand, f32, pos_f32, f32, st.booleans(), u8),
    st.builds(cmd.HlGoTo, f32, f32, f32, f32, pos_f32, st.booleans(), st.booleans(), u8),
    st.builds(cmd.HlStop, u8),
    st.builds(cmd.HlSetGroupMask, u8),
    st.builds(cmd.SupervisorArm, st.booleans()),
    st.just(cmd.SupervisorRecover()),
    st.just(cmd.EmergencyStop()),
    st.just(cmd.EmergencyStopWatchdog()),
    st.just(cmd.SupervisorStateRequest()),
)
drone_messages = st.one_of(
    st.builds(cmd.HlReply, u8, u8, st.binary(min_size=2, max_size=2)),
    st.builds(cmd.SupervisorCommandReply, st.sampled_from([1, 2]), st.booleans(), st.booleans()),
    st.builds(cmd.SupervisorStateReply, st.integers(0, 65535)),
)


@settings(max_examples=300, deadline=None)
@given(host_messages)
def test_host_round_trip(msg) -> None:
    raw = msg.to_packet(link_bits=3).encode()
    assert len(raw) <= 31
    assert cmd.decode_request(CrtpPacket.decode(raw)) == msg


@settings(max_examples=200, deadline=None)
@given(drone_messages)
def test_drone_round_trip(msg) -> None:
    assert cmd.decode_reply(CrtpPacket.decode(msg.to_packet().encode())) == msg


DECODERS = [
    cmd.decode_setpoint,
    cmd.decode_meta,
    cmd.decode_rpyt,
    cmd.decode_hl_command,
    cmd.decode_hl_reply,
    cmd.decode_supervisor_command,
    cmd.decode_supervisor_info_request,
    cmd.SupervisorCommandReply.decode,
    cmd.SupervisorStateReply.decode,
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
    for decode in (cmd.decode_request, cmd.decode_reply):
        try:
            decode(CrtpPacket(port, channel, data))
        except DecodeError:
            pass
