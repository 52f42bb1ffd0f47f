"""Fuzz targets for protocol.nanosmcl: console lines (as bytes) and the legacy port-1 stream."""

from __future__ import annotations

from bench.fuzz import FuzzTarget
from protocol import nanosmcl as ns
from protocol.errors import DecodeError


def _console(raw: bytes) -> object:
    return ns.parse_console_line(raw.decode("utf-8", errors="replace"))


def _legacy_stream(raw: bytes) -> list[object]:
    """Cut the input into packets (first byte = length) and reassemble them."""
    r = ns.LegacyReassembler(buffer_size=192)
    out: list[object] = []
    i = 0
    while i < len(raw):
        n = raw[i] % 32
        try:
            out += r.push(ns.decode_legacy_packet(raw[i + 1 : i + 1 + n]))
        except DecodeError:
            pass
        i += 1 + n
    return out + r.finish()


def targets() -> list[FuzzTarget]:
    lines = ns.format_results_lines([(1, 2, 3, 4, 100, 1), (0, 0, 0, 0, 90, 13)], (1.5, -2.0, 0.25))
    buf = bytes(range(192))
    stream = bytearray()
    for p in [ns.LegacyCommand(1, 7, b"\x01\x02\x03\x04").encode()] + [
        ns.LegacyData(i, buf[28 * i : 28 * i + 28]).encode() for i in range(7)
    ]:
        stream += bytes([len(p)]) + p
    return [
        FuzzTarget("nanosmcl.console_line", _console, [s.encode() for s in lines]),
        FuzzTarget(
            "nanosmcl.legacy_packet",
            ns.decode_legacy_packet,
            [ns.LegacyCommand(1, 7).encode(), ns.LegacyData(0, bytes(28)).encode()],
        ),  # fmt: skip
        FuzzTarget("nanosmcl.legacy_stream", _legacy_stream, [bytes(stream)]),
    ]
