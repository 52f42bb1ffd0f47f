"""Flight commands: setpoints (ports 3 and 7), the high-level commander (port 8) and the
supervisor (port 9). Encoders for the host, decoders for a drone (the mock).

A wrong-length setpoint reboots a real Crazyflie (the firmware ASSERTs on the length), so
every encoder refuses, with ValueError, anything that would not make a valid packet: NaN or
infinite floats, floats beyond float32, integers outside their field, non-positive
durations. Decoders check lengths exactly; where the firmware itself would ASSERT (and
reboot) they raise :class:`FirmwareAssertError`, a :class:`~protocol.errors.LengthError`
subclass, so a simulator can reboot on exactly those packets and merely drop the rest.

Payload layouts (little-endian; offsets into the CRTP payload)::

    port 7 ch 0  generic setpoint  [type u8][payload]
        0  STOP            -                                   1 byte, no length check
        7  POSITION        x, y, z f32 m, yaw f32 deg           17 bytes, no length check
        8  VELOCITY_WORLD  vx, vy, vz f32 m/s, yawrate f32 deg/s 17 bytes, ASSERTed
        9  ZDISTANCE       roll, pitch f32 deg, yawrate, z m    17 bytes, ASSERTed
        10 HOVER           vx, vy f32 m/s (body), yawrate, z m  17 bytes, ASSERTed
        1,2,4,5 (legacy / altHold: 4 f32)                       17 bytes, ASSERTed
        6  FULL_STATE      9 i16, u32, 3 i16                    29 bytes, ASSERTed
        11 MANUAL          3 f32, u16, u8                       16 bytes, ASSERTed
        3  CPPM_EMU        hdr u8 (aux count low nibble), 4+n u16   10+2n bytes, ASSERTed
        empty packet: ASSERTed. Types >= 12: ignored (zeroed setpoint).
    port 7 ch 1  meta              [0x00 notify-setpoints-stop][remain_valid_ms u32]  ASSERTed
    port 3 ch 0  legacy RPYT       roll f32, pitch f32, yaw f32, thrust u16  (14 bytes)
    port 8 ch 0  high-level        [cmd u8][payload], reply [cmd][2 leftover bytes][result]
        3  STOP       group_mask u8
        7  TAKEOFF_2  group_mask u8, height f32, yaw f32 rad, use_current_yaw u8, duration f32
        8  LAND_2     same as TAKEOFF_2
        12 GO_TO_2    group_mask u8, relative u8, linear u8, x, y, z f32, yaw f32 rad,
                      duration f32
    port 9 ch 1  supervisor command  [1 arm][do_arm u8] | [2 recover] | [3 e-stop]
                                     | [4 e-stop watchdog];  reply [cmd|0x80][success][state]
    port 9 ch 0  supervisor info     [0x0C] -> [0x8C][bitfield u16]
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar

from protocol.crtp import (
    CommanderChannel,
    CommanderGenericChannel,
    CrtpMessage,
    CrtpPacket,
    Port,
    SetpointHlChannel,
    SupervisorChannel,
    check_f32,
    check_uint,
)
from protocol.errors import LengthError, RangeError, TruncatedError


class FirmwareAssertError(LengthError):
    """A length the firmware ASSERTs on: a real Crazyflie stops its motors and reboots."""


def _length(data: bytes, size: int, field: str, *, asserted: bool) -> None:
    n = len(data)
    if n == size:
        return
    if asserted:
        raise FirmwareAssertError(
            f"{n} bytes where the firmware asserts {size}", field=field, offset=min(n, size)
        )
    if n < size:
        raise TruncatedError(f"need {size} bytes, got {n}", field=field, offset=n)
    raise LengthError(f"expected {size} bytes, got {n}", field=field, offset=size)


def _bool_byte(data: bytes, i: int, field: str) -> bool:
    b = data[i]
    if b > 1:
        raise RangeError(f"boolean byte {b}", field=field, offset=i)
    return bool(b)


# ---- port 7 channel 0: generic setpoints ----


class SetpointType(IntEnum):
    STOP = 0
    VELOCITY_WORLD_LEGACY = 1
    ZDISTANCE_LEGACY = 2
    CPPM_EMU = 3
    ALT_HOLD = 4
    HOVER_LEGACY = 5
    FULL_STATE = 6
    POSITION = 7
    VELOCITY_WORLD = 8
    ZDISTANCE = 9
    HOVER = 10
    MANUAL = 11


# Packet sizes (type byte included) the firmware ASSERTs for the types modelled only as
# OtherSetpoint; CPPM_EMU is variable (10 + 2 x aux channels, at most 10 aux).
_OTHER_SETPOINT_SIZE = {1: 17, 2: 17, 4: 17, 5: 17, 6: 29, 11: 16}
_CPPM_MAX_AUX = 10
_F4 = struct.Struct("<Bffff")


def _pack4(kind: int, names: tuple[str, ...], values: tuple[float, ...]) -> bytes:
    return _F4.pack(kind, *(check_f32(n, v) for n, v in zip(names, values, strict=True)))


def _unpack4(data: bytes, kind: int, *, asserted: bool) -> tuple[float, ...]:
    if not data:
        raise FirmwareAssertError("empty setpoint packet", field="type", offset=0)
    if data[0] != kind:
        raise RangeError(f"expected setpoint type {kind}, got {data[0]}", field="type", offset=0)
    _length(data, 17, "payload", asserted=asserted)
    return _F4.unpack(data)[1:]


@dataclass(frozen=True, slots=True)
class StopSetpoint(CrtpMessage):
    """Type 0: all modes off, thrust 0 (motors stop; in flight the drone falls)."""

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.SETPOINT

    def encode(self) -> bytes:
        return b"\x00"

    @classmethod
    def decode(cls, data: bytes) -> StopSetpoint:
        if not data:
            raise FirmwareAssertError("empty setpoint packet", field="type", offset=0)
        if data[0] != SetpointType.STOP:
            raise RangeError(f"expected setpoint type 0, got {data[0]}", field="type", offset=0)
        # The firmware ignores bytes after a stop; a strict decoder reports them.
        _length(data, 1, "payload", asserted=False)
        return cls()


@dataclass(frozen=True, slots=True)
class VelocityWorldSetpoint(CrtpMessage):
    """Type 8: world-frame velocity (m/s) and yaw rate (deg/s)."""

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.SETPOINT
    vx: float
    vy: float
    vz: float
    yawrate: float

    def encode(self) -> bytes:
        return _pack4(
            SetpointType.VELOCITY_WORLD,
            ("vx", "vy", "vz", "yawrate"),
            (self.vx, self.vy, self.vz, self.yawrate),
        )

    @classmethod
    def decode(cls, data: bytes) -> VelocityWorldSetpoint:
        return cls(*_unpack4(data, SetpointType.VELOCITY_WORLD, asserted=True))


@dataclass(frozen=True, slots=True)
class ZDistanceSetpoint(CrtpMessage):
    """Type 9: roll/pitch angles (deg), yaw rate (deg/s), absolute height (m)."""

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.SETPOINT
    roll: float
    pitch: float
    yawrate: float
    z_distance: float

    def encode(self) -> bytes:
        return _pack4(
            SetpointType.ZDISTANCE,
            ("roll", "pitch", "yawrate", "z_distance"),
            (self.roll, self.pitch, self.yawrate, self.z_distance),
        )

    @classmethod
    def decode(cls, data: bytes) -> ZDistanceSetpoint:
        return cls(*_unpack4(data, SetpointType.ZDISTANCE, asserted=True))


@dataclass(frozen=True, slots=True)
class HoverSetpoint(CrtpMessage):
    """Type 10: body-frame vx/vy (m/s), yaw rate (deg/s), absolute height (m)."""

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.SETPOINT
    vx: float
    vy: float
    yawrate: float
    z_distance: float

    def encode(self) -> bytes:
        return _pack4(
            SetpointType.HOVER,
            ("vx", "vy", "yawrate", "z_distance"),
            (self.vx, self.vy, self.yawrate, self.z_distance),
        )

    @classmethod
    def decode(cls, data: bytes) -> HoverSetpoint:
        return cls(*_unpack4(data, SetpointType.HOVER, asserted=True))


@dataclass(frozen=True, slots=True)
class PositionSetpoint(CrtpMessage):
    """Type 7: absolute position (m) and yaw (degrees). The firmware checks no length."""

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.SETPOINT
    x: float
    y: float
    z: float
    yaw: float

    def encode(self) -> bytes:
        return _pack4(
            SetpointType.POSITION, ("x", "y", "z", "yaw"), (self.x, self.y, self.z, self.yaw)
        )

    @classmethod
    def decode(cls, data: bytes) -> PositionSetpoint:
        return cls(*_unpack4(data, SetpointType.POSITION, asserted=False))


@dataclass(frozen=True, slots=True)
class OtherSetpoint(CrtpMessage):
    """A setpoint type modelled only by its length (legacy 1/2/5, cppm 3, altHold 4,
    fullState 6, manual 11): ``payload`` is everything after the type byte."""

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.SETPOINT
    type: int
    payload: bytes

    def encode(self) -> bytes:
        out = bytes((check_uint("type", self.type, 8),)) + bytes(self.payload)
        _check_other_size(out, ValueError)
        return out

    @classmethod
    def decode(cls, data: bytes) -> OtherSetpoint:
        if not data:
            raise FirmwareAssertError("empty setpoint packet", field="type", offset=0)
        _check_other_size(data, None)
        return cls(data[0], bytes(data[1:]))


def _check_other_size(data: bytes, err: type[ValueError] | None) -> None:
    kind = data[0]
    if kind == SetpointType.CPPM_EMU:
        if len(data) < 10:
            if err:
                raise err("cppm setpoint shorter than 10 bytes")
            raise FirmwareAssertError(
                "cppm setpoint under 10 bytes", field="payload", offset=len(data)
            )
        n_aux = data[1] & 0x0F
        want = 10 + 2 * n_aux
        # More than 10 aux channels cannot fit 30 bytes, so the firmware's length
        # assert fails for them too (below); only the encoder names the reason.
        if n_aux > _CPPM_MAX_AUX and err:
            raise err(f"cppm aux count {n_aux} > {_CPPM_MAX_AUX}")
    elif kind in _OTHER_SETPOINT_SIZE:
        want = _OTHER_SETPOINT_SIZE[kind]
    else:
        if err:
            raise err(f"setpoint type {kind} is not an OtherSetpoint")
        raise RangeError(f"setpoint type {kind} not modelled here", field="type", offset=0)
    if len(data) != want:
        if err:
            raise err(f"setpoint type {kind} needs {want} bytes, got {len(data)}")
        raise FirmwareAssertError(
            f"setpoint type {kind}: {len(data)} bytes, firmware asserts {want}",
            field="payload",
            offset=min(len(data), want),
        )


Setpoint = (
    StopSetpoint
    | VelocityWorldSetpoint
    | ZDistanceSetpoint
    | HoverSetpoint
    | PositionSetpoint
    | OtherSetpoint
)

_SETPOINT_DECODERS: dict[int, Callable[[bytes], Setpoint]] = {
    SetpointType.STOP: StopSetpoint.decode,
    SetpointType.POSITION: PositionSetpoint.decode,
    SetpointType.VELOCITY_WORLD: VelocityWorldSetpoint.decode,
    SetpointType.ZDISTANCE: ZDistanceSetpoint.decode,
    SetpointType.HOVER: HoverSetpoint.decode,
}


def decode_setpoint(data: bytes) -> Setpoint:
    """A port 7 channel 0 payload.

    FirmwareAssertError for an empty packet and for wrong lengths of the asserted types;
    RangeError for a type >= 12 (the firmware applies a zeroed setpoint for those).
    """
    if not data:
        raise FirmwareAssertError("empty setpoint packet", field="type", offset=0)
    dec = _SETPOINT_DECODERS.get(data[0])
    if dec is not None:
        return dec(data)
    if data[0] > SetpointType.MANUAL:
        raise RangeError(f"unknown setpoint type {data[0]}", field="type", offset=0)
    return OtherSetpoint.decode(data)


# ---- port 7 channel 1: meta ----


class MetaCmd(IntEnum):
    NOTIFY_SETPOINT_STOP = 0


@dataclass(frozen=True, slots=True)
class NotifySetpointStop(CrtpMessage):
    """Drop the streaming-setpoint priority so the high-level commander may take over.

    Send it right before the first high-level command after streaming setpoints; the
    firmware ignores the value of ``remain_valid_ms``.
    """

    PORT: ClassVar[int] = Port.COMMANDER_GENERIC
    CHANNEL: ClassVar[int] = CommanderGenericChannel.META
    remain_valid_ms: int = 0

    def encode(self) -> bytes:
        ms = check_uint("remain_valid_ms", self.remain_valid_ms, 32)
        return struct.pack("<BI", MetaCmd.NOTIFY_SETPOINT_STOP, ms)

    @classmethod
    def decode(cls, data: bytes) -> NotifySetpointStop:
        if not data:
            raise TruncatedError("empty meta packet", field="command", offset=0)
        if data[0] != MetaCmd.NOTIFY_SETPOINT_STOP:
            raise RangeError(f"unknown meta command {data[0]}", field="command", offset=0)
        _length(data, 5, "remain_valid_ms", asserted=True)
        return cls(struct.unpack_from("<I", data, 1)[0])


def decode_meta(data: bytes) -> NotifySetpointStop:
    """A port 7 channel 1 payload. Unknown commands: RangeError (the firmware ignores them)."""
    return NotifySetpointStop.decode(data)


# ---- port 3: legacy RPYT ----


@dataclass(frozen=True, slots=True)
class RpytSetpoint(CrtpMessage):
    """Legacy roll/pitch/yaw/thrust, wire values as they are.

    cflib's ``send_setpoint`` negates pitch before packing; this codec does not (pass the
    wire value). Thrust is u16; the firmware locks thrust until it sees one packet with
    thrust 0 (cflib's ``close_link`` sends ``3C`` + 14 zero bytes).
    """

    PORT: ClassVar[int] = Port.COMMANDER
    CHANNEL: ClassVar[int] = CommanderChannel.RPYT
    roll: float
    pitch: float
    yaw: float
    thrust: int

    def encode(self) -> bytes:
        return struct.pack(
            "<fffH",
            check_f32("roll", self.roll),
            check_f32("pitch", self.pitch),
            check_f32("yaw", self.yaw),
            check_uint("thrust", self.thrust, 16),
        )

    @classmethod
    def decode(cls, data: bytes) -> RpytSetpoint:
        # The firmware reads the struct without a length check.
        _length(data, 14, "rpyt", asserted=False)
        return cls(*struct.unpack("<fffH", data))


decode_rpyt = RpytSetpoint.decode


# ---- port 8: high-level commander ----


class HlCmd(IntEnum):
    SET_GROUP_MASK = 0
    TAKEOFF = 1  # removed from firmware
    LAND = 2  # removed from firmware
    STOP = 3
    GO_TO = 4
    START_TRAJECTORY = 5
    DEFINE_TRAJECTORY = 6
    TAKEOFF_2 = 7
    LAND_2 = 8
    TAKEOFF_WITH_VELOCITY = 9
    LAND_WITH_VELOCITY = 10
    SPIRAL = 11
    GO_TO_2 = 12
    START_TRAJECTORY_2 = 13


HL_ALL_GROUPS = 0
HL_EBUSY = 16  # reply result when the supervisor does not allow flight
HL_ENOEXEC = 8  # reply result for an unknown command


def _duration(value: float) -> float:
    v = check_f32("duration", value)
    if v <= 0.0:
        raise ValueError(f"duration={value} must be > 0 s")
    return v


def _hl_cmd(data: bytes, cmd: int) -> None:
    if not data:
        raise TruncatedError("empty high-level command", field="command", offset=0)
    if data[0] != cmd:
        raise RangeError(f"expected command {cmd}, got {data[0]}", field="command", offset=0)


_TAKEOFF = struct.Struct("<BBffBf")
_GO_TO = struct.Struct("<BBBBfffff")


@dataclass(frozen=True, slots=True)
class _HlTakeoffLand(CrtpMessage):
    PORT: ClassVar[int] = Port.SETPOINT_HL
    CHANNEL: ClassVar[int] = SetpointHlChannel.COMMAND
    COMMAND: ClassVar[int]
    height: float  # absolute, m
    duration: float  # s, > 0
    yaw: float = 0.0  # rad; ignored when use_current_yaw
    use_current_yaw: bool = False
    group_mask: int = HL_ALL_GROUPS

    def encode(self) -> bytes:
        return _TAKEOFF.pack(
            self.COMMAND,
            check_uint("group_mask", self.group_mask, 8),
            check_f32("height", self.height),
            check_f32("yaw", self.yaw),
            1 if self.use_current_yaw else 0,
            _duration(self.duration),
        )

    @classmethod
    def _decode(cls, data: bytes) -> tuple[float, float, float, bool, int]:
        _hl_cmd(data, cls.COMMAND)
        _length(data, 15, "payload", asserted=False)
        _, mask, height, yaw, _, duration = _TAKEOFF.unpack(data)
        return height, duration, yaw, _bool_byte(data, 10, "use_current_yaw"), mask


@dataclass(frozen=True, slots=True)
class HlTakeoff(_HlTakeoffLand):
    """TAKEOFF_2 (cmd 7): climb to ``height`` (absolute m) in ``duration`` s."""

    COMMAND: ClassVar[int] = HlCmd.TAKEOFF_2

    @classmethod
    def decode(cls, data: bytes) -> HlTakeoff:
        return cls(*cls._decode(data))


@dataclass(frozen=True, slots=True)
class HlLand(_HlTakeoffLand):
    """LAND_2 (cmd 8): descend to ``height`` (absolute m) in ``duration`` s."""

    COMMAND: ClassVar[int] = HlCmd.LAND_2

    @classmethod
    def decode(cls, data: bytes) -> HlLand:
        return cls(*cls._decode(data))


@dataclass(frozen=True, slots=True)
class HlGoTo(CrtpMessage):
    """GO_TO_2 (cmd 12): fly to x, y, z (m), yaw (rad) in ``duration`` s."""

    PORT: ClassVar[int] = Port.SETPOINT_HL
    CHANNEL: ClassVar[int] = SetpointHlChannel.COMMAND
    x: float
    y: float
    z: float
    yaw: float
    duration: float
    relative: bool = False
    linear: bool = False
    group_mask: int = HL_ALL_GROUPS

    def encode(self) -> bytes:
        return _GO_TO.pack(
            HlCmd.GO_TO_2,
            check_uint("group_mask", self.group_mask, 8),
            1 if self.relative else 0,
            1 if self.linear else 0,
            check_f32("x", self.x),
            check_f32("y", self.y),
            check_f32("z", self.z),
            check_f32("yaw", self.yaw),
            _duration(self.duration),
        )

    @classmethod
    def decode(cls, data: bytes) -> HlGoTo:
        _hl_cmd(data, HlCmd.GO_TO_2)
        _length(data, 24, "payload", asserted=False)
        _, mask, _, _, x, y, z, yaw, duration = _GO_TO.unpack(data)
        return cls(
            x,
            y,
            z,
            yaw,
            duration,
            _bool_byte(data, 2, "relative"),
            _bool_byte(data, 3, "linear"),
            mask,
        )


@dataclass(frozen=True, slots=True)
class HlStop(CrtpMessage):
    """STOP (cmd 3): abandon the trajectory and cut the motors."""

    PORT: ClassVar[int] = Port.SETPOINT_HL
    CHANNEL: ClassVar[int] = SetpointHlChannel.COMMAND
    group_mask: int = HL_ALL_GROUPS

    def encode(self) -> bytes:
        return bytes((HlCmd.STOP, check_uint("group_mask", self.group_mask, 8)))

    @classmethod
    def decode(cls, data: bytes) -> HlStop:
        _hl_cmd(data, HlCmd.STOP)
        _length(data, 2, "group_mask", asserted=False)
        return cls(data[1])


@dataclass(frozen=True, slots=True)
class HlSetGroupMask(CrtpMessage):
    """SET_GROUP_MASK (cmd 0, deprecated): the groups this drone belongs to."""

    PORT: ClassVar[int] = Port.SETPOINT_HL
    CHANNEL: ClassVar[int] = SetpointHlChannel.COMMAND
    group_mask: int

    def encode(self) -> bytes:
        return bytes((HlCmd.SET_GROUP_MASK, check_uint("group_mask", self.group_mask, 8)))

    @classmethod
    def decode(cls, data: bytes) -> HlSetGroupMask:
        _hl_cmd(data, HlCmd.SET_GROUP_MASK)
        _length(data, 2, "group_mask", asserted=False)
        return cls(data[1])


@dataclass(frozen=True, slots=True)
class HlReply(CrtpMessage):
    """The firmware's answer to every high-level command, 4 bytes:
    ``[cmd][request bytes 1..2, left in the buffer][result]`` (0 ok, 16 EBUSY, 8 ENOEXEC)."""

    PORT: ClassVar[int] = Port.SETPOINT_HL
    CHANNEL: ClassVar[int] = SetpointHlChannel.COMMAND
    command: int
    result: int = 0
    leftover: bytes = b"\x00\x00"

    def encode(self) -> bytes:
        if not isinstance(self.leftover, bytes) or len(self.leftover) != 2:
            raise ValueError("leftover must be 2 bytes")
        cmd = check_uint("command", self.command, 8)
        return bytes((cmd,)) + self.leftover + bytes((check_uint("result", self.result, 8),))

    @classmethod
    def for_request(cls, request: bytes, result: int) -> HlReply:
        """The reply the firmware builds from a request payload (what a simulator sends)."""
        if not request:
            raise ValueError("empty request")
        return cls(request[0], result, (bytes(request[1:3]) + b"\x00\x00")[:2])

    @classmethod
    def decode(cls, data: bytes) -> HlReply:
        _length(data, 4, "result", asserted=False)
        return cls(data[0], data[3], bytes(data[1:3]))


HlCommand = HlTakeoff | HlLand | HlGoTo | HlStop | HlSetGroupMask

_HL_DECODERS: dict[int, Callable[[bytes], HlCommand]] = {
    HlCmd.SET_GROUP_MASK: HlSetGroupMask.decode,
    HlCmd.STOP: HlStop.decode,
    HlCmd.TAKEOFF_2: HlTakeoff.decode,
    HlCmd.LAND_2: HlLand.decode,
    HlCmd.GO_TO_2: HlGoTo.decode,
}


def decode_hl_command(data: bytes) -> HlCommand:
    """A port 8 payload. Commands not modelled here raise RangeError(field="command");
    the firmware answers unknown ones with result ENOEXEC. The firmware checks no
    high-level length, so length errors here are plain LengthError/TruncatedError."""
    if not data:
        raise TruncatedError("empty high-level command", field="command", offset=0)
    dec = _HL_DECODERS.get(data[0])
    if dec is None:
        raise RangeError(f"high-level command {data[0]} not modelled", field="command", offset=0)
    return dec(data)


decode_hl_reply = HlReply.decode


# ---- port 9: supervisor ----


class SupervisorCmd(IntEnum):
    ARM = 0x01
    RECOVER = 0x02
    EMERGENCY_STOP = 0x03
    EMERGENCY_STOP_WATCHDOG = 0x04
    GET_STATE_BITFIELD = 0x0C


SUPERVISOR_REPLY_BIT = 0x80


class SupervisorFlag(IntFlag):
    """Bits of the supervisor state bitfield (firmware log ``supervisor.info``)."""

    CAN_BE_ARMED = 1 << 0
    IS_ARMED = 1 << 1
    AUTO_ARM = 1 << 2
    CAN_FLY = 1 << 3
    IS_FLYING = 1 << 4
    IS_TUMBLED = 1 << 5
    IS_LOCKED = 1 << 6
    IS_CRASHED = 1 << 7
    HL_CONTROL_ACTIVE = 1 << 8
    HL_TRAJ_FINISHED = 1 << 9
    HL_CONTROL_DISABLED = 1 << 10
    DECK_FAULT = 1 << 11  # firmware only; cflib's list stops at bit 10


def _sv_cmd(data: bytes, cmd: int, size: int) -> None:
    if not data:
        raise TruncatedError("empty supervisor packet", field="command", offset=0)
    if data[0] != cmd:
        raise RangeError(
            f"expected command 0x{cmd:02x}, got 0x{data[0]:02x}", field="command", offset=0
        )
    _length(data, size, "payload", asserted=False)


@dataclass(frozen=True, slots=True)
class SupervisorArm(CrtpMessage):
    """Arm (True) or disarm (False) the motors."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.COMMAND
    arm: bool = True

    def encode(self) -> bytes:
        return bytes((SupervisorCmd.ARM, 1 if self.arm else 0))

    @classmethod
    def decode(cls, data: bytes) -> SupervisorArm:
        _sv_cmd(data, SupervisorCmd.ARM, 2)
        return cls(_bool_byte(data, 1, "do_arm"))


@dataclass(frozen=True, slots=True)
class SupervisorRecover(CrtpMessage):
    """Crash recovery request."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.COMMAND

    def encode(self) -> bytes:
        return bytes((SupervisorCmd.RECOVER,))

    @classmethod
    def decode(cls, data: bytes) -> SupervisorRecover:
        _sv_cmd(data, SupervisorCmd.RECOVER, 1)
        return cls()


@dataclass(frozen=True, slots=True)
class EmergencyStop(CrtpMessage):
    """Stop the motors now; latches until reboot. No reply."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.COMMAND

    def encode(self) -> bytes:
        return bytes((SupervisorCmd.EMERGENCY_STOP,))

    @classmethod
    def decode(cls, data: bytes) -> EmergencyStop:
        _sv_cmd(data, SupervisorCmd.EMERGENCY_STOP, 1)
        return cls()


@dataclass(frozen=True, slots=True)
class EmergencyStopWatchdog(CrtpMessage):
    """Arms/feeds the e-stop watchdog: once sent, repeat within 1000 ms or motors stop."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.COMMAND

    def encode(self) -> bytes:
        return bytes((SupervisorCmd.EMERGENCY_STOP_WATCHDOG,))

    @classmethod
    def decode(cls, data: bytes) -> EmergencyStopWatchdog:
        _sv_cmd(data, SupervisorCmd.EMERGENCY_STOP_WATCHDOG, 1)
        return cls()


@dataclass(frozen=True, slots=True)
class SupervisorCommandReply(CrtpMessage):
    """Reply to ARM / RECOVER: ``[cmd | 0x80][success][is_armed or is_recovered]``."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.COMMAND
    command: int
    success: bool
    state: bool

    def encode(self) -> bytes:
        if self.command not in (SupervisorCmd.ARM, SupervisorCmd.RECOVER):
            raise ValueError(f"command {self.command} has no reply")
        return bytes(
            (self.command | SUPERVISOR_REPLY_BIT, 1 if self.success else 0, 1 if self.state else 0)
        )

    @classmethod
    def decode(cls, data: bytes) -> SupervisorCommandReply:
        if not data:
            raise TruncatedError("empty supervisor reply", field="command", offset=0)
        cmd = data[0] ^ SUPERVISOR_REPLY_BIT
        if data[0] & SUPERVISOR_REPLY_BIT == 0 or cmd not in (
            SupervisorCmd.ARM,
            SupervisorCmd.RECOVER,
        ):
            raise RangeError(
                f"not an arm/recover reply: 0x{data[0]:02x}", field="command", offset=0
            )
        _length(data, 3, "payload", asserted=False)
        return cls(cmd, _bool_byte(data, 1, "success"), _bool_byte(data, 2, "state"))


@dataclass(frozen=True, slots=True)
class SupervisorStateRequest(CrtpMessage):
    """Ask for the state bitfield (channel 0, ``[0x0C]``)."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.INFO

    def encode(self) -> bytes:
        return bytes((SupervisorCmd.GET_STATE_BITFIELD,))

    @classmethod
    def decode(cls, data: bytes) -> SupervisorStateRequest:
        _sv_cmd(data, SupervisorCmd.GET_STATE_BITFIELD, 1)
        return cls()


@dataclass(frozen=True, slots=True)
class SupervisorStateReply(CrtpMessage):
    """``[0x8C][bitfield u16]``; :attr:`flags` names the bits (unknown ones are kept)."""

    PORT: ClassVar[int] = Port.SUPERVISOR
    CHANNEL: ClassVar[int] = SupervisorChannel.INFO
    bitfield: int

    @property
    def flags(self) -> SupervisorFlag:
        return SupervisorFlag(self.bitfield)

    def has(self, flag: SupervisorFlag) -> bool:
        return self.bitfield & flag == flag

    def names(self) -> list[str]:
        """Names of the known bits that are set, lowest bit first."""
        return [f.name for f in SupervisorFlag if f.name and self.bitfield & f]

    def encode(self) -> bytes:
        bits = check_uint("bitfield", self.bitfield, 16)
        return struct.pack("<BH", SupervisorCmd.GET_STATE_BITFIELD | SUPERVISOR_REPLY_BIT, bits)

    @classmethod
    def decode(cls, data: bytes) -> SupervisorStateReply:
        _sv_cmd(data, SupervisorCmd.GET_STATE_BITFIELD | SUPERVISOR_REPLY_BIT, 3)
        return cls(data[1] | data[2] << 8)


SupervisorCommand = SupervisorArm | SupervisorRecover | EmergencyStop | EmergencyStopWatchdog

_SV_DECODERS: dict[int, Callable[[bytes], SupervisorCommand]] = {
    SupervisorCmd.ARM: SupervisorArm.decode,
    SupervisorCmd.RECOVER: SupervisorRecover.decode,
    SupervisorCmd.EMERGENCY_STOP: EmergencyStop.decode,
    SupervisorCmd.EMERGENCY_STOP_WATCHDOG: EmergencyStopWatchdog.decode,
}


def decode_supervisor_command(data: bytes) -> SupervisorCommand:
    """A host packet on port 9 channel 1."""
    if not data:
        raise TruncatedError("empty supervisor command", field="command", offset=0)
    dec = _SV_DECODERS.get(data[0])
    if dec is None:
        raise RangeError(f"unknown supervisor command {data[0]}", field="command", offset=0)
    return dec(data)


decode_supervisor_info_request = SupervisorStateRequest.decode


# ---- whole packets ----

HostCommand = (
    Setpoint
    | NotifySetpointStop
    | RpytSetpoint
    | HlCommand
    | SupervisorCommand
    | SupervisorStateRequest
)
DroneReply = HlReply | SupervisorCommandReply | SupervisorStateReply


def decode_request(packet: CrtpPacket) -> HostCommand:
    """Any host-to-drone commander packet (ports 3, 7, 8, 9), dispatched on port and
    channel; RangeError(field="port") for anything else."""
    p, c, d = packet.port, packet.channel, packet.data
    if p == Port.COMMANDER_GENERIC and c == CommanderGenericChannel.SETPOINT:
        return decode_setpoint(d)
    if p == Port.COMMANDER_GENERIC and c == CommanderGenericChannel.META:
        return decode_meta(d)
    if p == Port.COMMANDER and c == CommanderChannel.RPYT:
        return decode_rpyt(d)
    if p == Port.SETPOINT_HL and c == SetpointHlChannel.COMMAND:
        return decode_hl_command(d)
    if p == Port.SUPERVISOR and c == SupervisorChannel.COMMAND:
        return decode_supervisor_command(d)
    if p == Port.SUPERVISOR and c == SupervisorChannel.INFO:
        return decode_supervisor_info_request(d)
    raise RangeError(f"port {p} channel {c} is not a commander service", field="port", offset=0)


def decode_reply(packet: CrtpPacket) -> DroneReply:
    """Any drone-to-host commander packet (HL replies, supervisor replies)."""
    p, c, d = packet.port, packet.channel, packet.data
    if p == Port.SETPOINT_HL and c == SetpointHlChannel.COMMAND:
        return decode_hl_reply(d)
    if p == Port.SUPERVISOR and c == SupervisorChannel.COMMAND:
        return SupervisorCommandReply.decode(d)
    if p == Port.SUPERVISOR and c == SupervisorChannel.INFO:
        return SupervisorStateReply.decode(d)
    raise RangeError(f"port {p} channel {c} carries no commander reply", field="port", offset=0)
