"""Fuzz targets for the CRTP codecs (protocol.crtp, log, param, commander, platform).

Seeds are valid packets of every kind, built by the encoders; ``bench.fuzz`` mutates them
and checks that decoders raise nothing but DecodeError.
"""

from __future__ import annotations

from bench.fuzz import FuzzTarget
from protocol import commander as cmd
from protocol import log, param
from protocol import platform as pf
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError

POSE = log.BlockLayout([(f"stateEstimate.{n}", 7) for n in ("x", "y", "z", "roll", "pitch", "yaw")])
MIXED = log.BlockLayout(
    [("a", 7), ("b", 7), ("c", 3), ("d", 6), ("e", 8), ("f", 5), ("g", 2), ("h", 1), ("i", 4)]
)
LAYOUTS = {1: POSE, 2: MIXED}
FLOAT = param.ParamType(param.ParamTypeCode.FLOAT)


def _each(*decoders):
    """Run every decoder on the input (so each one sees every mutation); DecodeError only
    if all of them refused it, any other exception escapes and counts as a failure."""

    def run(raw: bytes) -> list[object]:
        out: list[object] = []
        last: DecodeError | None = None
        for decode in decoders:
            try:
                out.append(decode(raw))
            except DecodeError as e:
                last = e
        if not out and last is not None:
            raise last
        return out

    return run


def targets() -> list[FuzzTarget]:
    log_toc_req = [log.LogTocInfoRequest().encode(), log.LogTocItemRequest(7).encode()]
    log_toc_rep = [
        log.LogTocInfo(42, 0x12345678).encode(),
        log.LogTocItem(7, 7, "stateEstimate", "x").encode(),
        log.LogTocOutOfRange().encode(),
    ]
    entries = tuple(log.LogBlockEntry(i, 7, 7) for i in range(9))
    log_ctl_req = [
        log.LogReset().encode(),
        log.LogCreateBlock(1, entries).encode(),
        log.LogCreateBlock(1, entries).encode() + b"\x77",  # what cflib sends when full
        log.LogAppendBlock(1, entries[:2]).encode(),
        log.LogStartBlock(1, 10).encode(),
        log.LogStopBlock(1).encode(),
        log.LogDeleteBlock(1).encode(),
        log.LogStartBlockV2(1, 100).encode(),
    ]
    log_ctl_rep = [log.LogControlReply(6, 1, 17).encode(), log.LogControlReply(5, 0, 0).encode()]
    log_data = [
        POSE.encode(1, 0x123456, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
        MIXED.encode(2, 5, [1.0, 2.0, 3, -4, 0.5, -6, 7, 8, -9]),
    ]
    p_toc = [
        param.ParamTocInfo(3, 0xDEADBEEF).encode(),
        param.ParamTocItem(1, param.ParamType(6, extended=True), "pid_rate", "roll_kp").encode(),
        param.ParamTocOutOfRange().encode(),
        param.ParamTocItemRequest(1).encode(),
        param.ParamTocInfoRequest().encode(),
    ]
    p_rw = [
        param.ParamReadRequest(7).encode(),
        param.ParamReadReply.of(7, FLOAT, 2.5).encode(),
        param.ParamReadReply(7, 2).encode(),
        param.ParamWrite.of(7, FLOAT, 1.0).encode(),
    ]
    p_misc = [
        param.ParamGetExtendedTypeRequest(1).encode(),
        param.ParamGetExtendedTypeReply(1, 0, 1).encode(),
        param.ParamGetExtendedTypeReply(1, 2).encode(),
        param.ParamValueUpdated(5, b"\x00\x00\x80\x3f").encode(),
    ]
    setpoints = [
        cmd.StopSetpoint().encode(),
        cmd.VelocityWorldSetpoint(0.5, 0, 0, 10).encode(),
        cmd.HoverSetpoint(0.1, 0.2, 0, 0.5).encode(),
        cmd.ZDistanceSetpoint(1, 2, 3, 0.4).encode(),
        cmd.PositionSetpoint(1, 2, 0.5, 90).encode(),
        cmd.OtherSetpoint(6, bytes(28)).encode(),
        cmd.OtherSetpoint(3, b"\x02" + bytes(12)).encode(),
    ]
    hl = [
        cmd.HlTakeoff(0.5, 2.0).encode(),
        cmd.HlLand(0.0, 2.0, use_current_yaw=True).encode(),
        cmd.HlGoTo(1, 2, 0.5, 0.1, 3.0, relative=True).encode(),
        cmd.HlStop().encode(),
        cmd.HlSetGroupMask(3).encode(),
    ]
    sv = [
        cmd.SupervisorArm(True).encode(),
        cmd.EmergencyStop().encode(),
        cmd.EmergencyStopWatchdog().encode(),
        cmd.SupervisorRecover().encode(),
        cmd.SupervisorStateRequest().encode(),
    ]
    sv_rep = [
        cmd.SupervisorCommandReply(1, True, True).encode(),
        cmd.SupervisorStateReply(0x081B).encode(),
    ]
    host_packets = [
        m.to_packet(3).encode()
        for m in (
            log.LogReset(),
            log.LogTocItemRequest(3),
            param.ParamReadRequest(2),
            cmd.HlTakeoff(0.5, 1.0),
            cmd.VelocityWorldSetpoint(1, 0, 0, 0),
            cmd.NotifySetpointStop(),
            cmd.RpytSetpoint(0, 0, 0, 0),
            pf.LinkSourceRequest(),
            pf.VersionRequest(0),
            pf.LinkEcho(b"\x00" * 9),
        )
    ] + [b"\xff"]
    drone_packets = [
        m.to_packet().encode()
        for m in (
            pf.LinkSourceReply(),
            pf.ProtocolVersionReply(12),
            pf.FirmwareVersionReply("2026.08 +2"),
            pf.ConsoleText("SYS: hello\n"),
            cmd.HlReply(7, 0),
            cmd.SupervisorStateReply(0x1B),
            log.LogControlReply(5, 0, 0),
            param.ParamReadReply.of(1, FLOAT, 1.0),
        )
    ] + [b"\x52" + log_data[0]]

    def any_host(raw: bytes) -> object:
        pkt = CrtpPacket.decode(raw)
        if pkt.is_null:
            return None
        for module in (pf, log, param, cmd):
            try:
                return module.decode_request(pkt)
            except DecodeError as e:  # only "not my port" falls through to the next module
                if e.field != "port":
                    raise
        return None

    def any_drone(raw: bytes) -> object:
        pkt = CrtpPacket.decode(raw)
        if pkt.is_null:
            return None
        if pkt.port == 5:
            return log.decode_reply(pkt, LAYOUTS)
        if pkt.port == 2:
            return param.decode_reply(pkt)
        if pkt.port in (8, 9):
            return cmd.decode_reply(pkt)
        return pf.decode_reply(pkt)

    return [
        FuzzTarget(
            "crtp.packet", CrtpPacket.decode, host_packets + drone_packets, max_random_len=40
        ),
        FuzzTarget("crtp.any_host_packet", any_host, host_packets, max_random_len=40),
        FuzzTarget("crtp.any_drone_packet", any_drone, drone_packets, max_random_len=40),
        FuzzTarget("log.toc_request", log.decode_toc_request, log_toc_req, (1,), 40),
        FuzzTarget("log.toc_reply", log.decode_toc_reply, log_toc_rep, (1, 3), 40),
        FuzzTarget("log.control_request", log.decode_control_request, log_ctl_req, (3,), 40),
        FuzzTarget("log.control_reply", log.decode_control_reply, log_ctl_rep, (), 40),
        FuzzTarget("log.data", lambda b: log.decode_data(b, LAYOUTS), log_data, (1,), 40),
        FuzzTarget(
            "param.toc",
            _each(param.decode_toc_reply, param.decode_toc_request),
            p_toc,
            (1, 3),
            40,
        ),
        FuzzTarget(
            "param.read_write",
            _each(
                param.ParamReadRequest.decode, param.ParamReadReply.decode, param.ParamWrite.decode
            ),
            p_rw,
            (0,),
            40,
        ),
        FuzzTarget(
            "param.misc",
            _each(param.decode_misc_reply, param.decode_misc_request),
            p_misc,
            (1,),
            40,
        ),
        FuzzTarget("commander.setpoint", cmd.decode_setpoint, setpoints, (), 40),
        FuzzTarget(
            "commander.meta", cmd.decode_meta, [cmd.NotifySetpointStop(5).encode()], (1,), 40
        ),
        FuzzTarget(
            "commander.rpyt",
            cmd.decode_rpyt,
            [cmd.RpytSetpoint(1, 2, 3, 40000).encode()],
            (12,),
            40,
        ),
        FuzzTarget("commander.hl_command", cmd.decode_hl_command, hl, (), 40),
        FuzzTarget(
            "commander.hl_reply", cmd.decode_hl_reply, [cmd.HlReply(7, 16).encode()], (), 40
        ),
        FuzzTarget("commander.supervisor", cmd.decode_supervisor_command, sv, (), 40),
        FuzzTarget(
            "commander.supervisor_reply",
            _each(cmd.SupervisorCommandReply.decode, cmd.SupervisorStateReply.decode),
            sv_rep,
            (1,),
            40,
        ),
        FuzzTarget(
            "platform.source_reply",
            pf.LinkSourceReply.decode,
            [pf.LinkSourceReply().encode()],
            (),
            40,
        ),
        FuzzTarget(
            "platform.version_reply",
            pf.decode_version_reply,
            [pf.ProtocolVersionReply(12).encode(), pf.DeviceTypeReply("CF2.1").encode()],
            (1,),
            40,
        ),
        FuzzTarget(
            "platform.console", pf.ConsoleText.decode, [pf.ConsoleText("hello\n").encode()], (), 40
        ),
    ]
