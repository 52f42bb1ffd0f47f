"""Fuzz the ground-side decoding stack: arbitrary raw packets on every link must come back
as counted DecodeFailures, never as an exception out of SessionDecoder.decode."""

from __future__ import annotations

import struct

from bench.fuzz import FuzzTarget
from groundstation.decoding import SessionDecoder
from groundstation.packets import Direction, Link, RawPacket
from protocol import appchannel, cpx, spi, streamer


def _seeds_crtp() -> list[bytes]:
    tof = spi.TofMeasurementFrame(1234, spi.Odometry(0.1, 0.2, 0.9, 0, 0, 0.3), tuple(range(88)))
    frags = [b"\xd2" + f for f in appchannel.fragment_message(tof.encode(), 3)]
    toc = b"\x50" + struct.pack("<BHB", 2, 0, 7) + b"stateEstimate\0x\0"
    data = b"\x52" + bytes([1]) + (77).to_bytes(3, "little") + struct.pack("<f", 1.0)
    return frags + [toc, data, b"\x00hello\n", b"\xdd\x00\x0c\x00\x00\x00"]


def _seeds_cpx() -> list[bytes]:
    sync = streamer.TimeSyncBuffer(100, 5000)
    return [b"".join(cpx.encode_tcp(p) for p in streamer.encode_message(sync))]


def targets() -> list[FuzzTarget]:
    out = []
    for link, seeds in (
        (Link.CRTP, _seeds_crtp()),
        (Link.CPX, _seeds_cpx()),
        (Link.SERIAL, [b"prediction x: 1.0 y: 2.0 yaw: 0.1\n"]),
    ):
        # one decoder per target keeps state across inputs, as a live session does
        decoder = SessionDecoder()
        counter = iter(range(1 << 62))

        def decode(data: bytes, decoder=decoder, link=link, counter=counter) -> object:
            t = next(counter) * 1_000_000
            return decoder.decode(RawPacket(t, link, Direction.RX, data))

        out.append(FuzzTarget(f"session.{link}", decode, seeds, length_offsets=(0,)))
    return out
