"""The console processor (CRTP console and serial lines) and the legacy port-1 tap."""

from __future__ import annotations

from groundstation.core import CoreLoop
from groundstation.messages import ConsoleLine, Decoded, OnboardPose
from groundstation.nanosmcl.console import ConsoleProcessor, LegacyStreamTap, OnboardDetection
from groundstation.packets import Direction, Link, RawPacket
from protocol import nanosmcl as ns
from protocol.crtp import CrtpPacket
from protocol.platform import ConsoleText


def _crtp_console_packets(lines: list[str], t0: int = 0) -> list[RawPacket]:
    # the firmware's console sends a packet per line end or per 30 characters
    out = []
    for line in lines:
        for chunk in ConsoleText.chunks(line):
            t0 += 1000
            out.append(RawPacket(t0, Link.CRTP, Direction.RX, chunk.to_packet().encode()))
    return out


def test_crtp_console_lines_become_pose_and_detections_through_the_core_loop():
    lines = ns.format_results_lines(
        [(10, 20, 5, 6, 100, 1), (0, 0, 0, 0, 120, 13), (0, 0, 0, 0, 90, 4)], (1.25, -3.5, 0.75)
    )
    proc = ConsoleProcessor()
    loop = CoreLoop(processors=[proc])
    out = []
    for pkt in _crtp_console_packets(
        ["SYS: hello\n", *lines, "prediction x: 2.0 y: 1.0 yaw: 0.0\n"]
    ):
        out += loop.process(pkt)
    poses = [d.payload for d in out if isinstance(d.payload, OnboardPose)]
    dets = [d.payload for d in out if isinstance(d.payload, OnboardDetection)]
    assert poses == [
        OnboardPose(1.25, -3.5, 0.75, "console"),
        OnboardPose(2.0, 1.0, 0.0, "console"),
    ]
    assert [(d.class_id, d.name, round(d.confidence, 6)) for d in dets] == [
        (1, "door", 0.787402),
        (None, None, 0.944882),  # class 13: the firmware prints no class line
        (4, "table", 0.708661),  # 0.70866180f, digits truncated
    ]
    assert all(d.source == "crtp" for d in dets)
    assert proc.predictions == 2 and proc.detections == 3 and not proc.malformed


def test_serial_lines_and_malformed_lines():
    proc = ConsoleProcessor()
    msgs = [
        ConsoleLine("serial", "prediction x: 0.500000 y: 0.250000 yaw: -1.0"),
        ConsoleLine("serial", "prediction x: oops"),
        ConsoleLine("serial", "class: door"),  # no confidence before it
        ConsoleLine("serial", "just some text"),
    ]
    out = []
    for m in msgs:
        out += proc.on_message(Decoded(0, Link.SERIAL, m, via="serial"))
    assert [d.payload for d in out] == [OnboardPose(0.5, 0.25, -1.0, "console")]
    assert sum(proc.malformed.values()) == 2


def test_legacy_tap_reassembles_port1_buffers_from_raw_packets():
    buf = bytes(range(192))
    cmd = ns.LegacyCommand(1, 7, (4242).to_bytes(4, "little"))
    pkts = [cmd.encode()] + [ns.LegacyData(i, buf[28 * i : 28 * i + 28]).encode() for i in range(7)]
    pkts.insert(3, b"Z")  # not a legacy packet: counted, nothing else
    tap = LegacyStreamTap(buffer_size=192)
    loop = CoreLoop(sinks=[tap])
    for i, p in enumerate(pkts):
        loop.process(RawPacket(i, Link.CRTP, Direction.RX, CrtpPacket(1, 0, p).encode()))
    loop.process(RawPacket(99, Link.CRTP, Direction.RX, CrtpPacket(1, 1, b"D\x00x").encode()))
    assert [b.data for _, b in tap.buffers] == [buf]
    assert tap.buffers[0][1].tick_ms == 4242
    assert dict(tap.errors) == {"MagicError/magic": 1}
