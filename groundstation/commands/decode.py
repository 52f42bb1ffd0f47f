"""``groundstation decode``: turn raw bytes from a sniffer or a log into JSON lines.

- ``decode spi HEX``: one 210-byte GAP9 <-> STM32 frame.
- ``decode cpx-stream FILE`` (``-`` = stdin): a raw CPX TCP byte stream as the NINA sends
  it; streamer buffers (IMAGE, TIME_SYNC, RESULTS) and stock AI-deck images come out.
- ``decode appchannel FILE``: one hex CRTP app-channel payload per line, reassembled into
  210-byte frames.

One JSON object per decoded message on stdout. Every failure is a line
``{"error": "<ErrorClass>", "field": ..., "offset": ..., "message": ...}`` and decoding
goes on; the exit status is 2 if anything failed, else 0.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import sys
from collections.abc import Iterable, Iterator
from typing import IO, Any

from protocol.aideck import AideckImage, AideckReassembler
from protocol.appchannel import Reassembler
from protocol.cpx import CpxFunction, CpxPacket, CpxStreamDecoder
from protocol.errors import DecodeError
from protocol.spi import ResultsFrame, SpiFrame, TimestampFrame, TofMeasurementFrame, decode_frame
from protocol.streamer import (
    ImageBuffer,
    ResultsBuffer,
    StreamerBuffer,
    StreamerReassembler,
    TimeSyncBuffer,
    decode_buffer,
)

READ_SIZE = 65536
CRTP_APPCHANNEL_HEADER_MASK = 0xF3  # port and channel bits; the link bits vary
CRTP_APPCHANNEL_HEADER = 13 << 4 | 2


class HexError(DecodeError):
    """Input text that is not hexadecimal."""


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "decode",
        help="decode raw GAP9/NINA bytes (SPI frames, CPX streams, app-channel fragments)",
        description=(
            "Decode raw bytes into one JSON object per line. Failures are printed as "
            '{"error", "field", "offset", "message"} lines and decoding goes on; the exit '
            "status is 2 if anything failed, else 0."
        ),
        epilog=(
            "examples:\n"
            "  groundstation decode spi 5300d2040000d6000000...45\n"
            "  groundstation decode cpx-stream capture.bin\n"
            "  nc 192.168.4.1 5000 | groundstation decode cpx-stream -\n"
            "  groundstation decode appchannel --crtp-header sniffed.txt"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)

    spi = sub.add_parser("spi", help="one 210-byte SPI frame given as hex")
    spi.add_argument("hex", nargs="+", help="the frame in hex (spaces and colons allowed)")
    spi.set_defaults(func=run_spi)

    cpx = sub.add_parser("cpx-stream", help="a raw CPX TCP byte stream (file or - for stdin)")
    cpx.add_argument("file", help="file holding the stream, - for stdin")
    cpx.set_defaults(func=run_cpx_stream)

    app = sub.add_parser("appchannel", help="hex app-channel payloads, one per line")
    app.add_argument("file", help="text file, - for stdin; blank lines and # comments skipped")
    app.add_argument(
        "--crtp-header",
        action="store_true",
        help="each line starts with the CRTP header byte (port 13 channel 2), strip it",
    )
    app.add_argument(
        "--line-interval",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="time between lines for the 200 ms expiry (default 0: nothing expires "
        "until the end of the input)",
    )
    app.set_defaults(func=run_appchannel)


# --- output ----------------------------------------------------------------------------------


class _Printer:
    def __init__(self, out: IO[str]) -> None:
        self.out = out
        self.failed = False

    def message(self, obj: dict[str, Any]) -> None:
        self.out.write(json.dumps(_json_safe(obj), allow_nan=False) + "\n")

    def error(self, exc: DecodeError, context: str = "") -> None:
        self.failed = True
        d = exc.to_dict()
        if context:
            d["message"] = f"{context}: {d['message']}"
        self.out.write(json.dumps(d) + "\n")

    def io_error(self, name: str, exc: OSError) -> int:
        self.failed = True
        d = {"error": type(exc).__name__, "field": "file", "offset": 0}
        d["message"] = f"cannot open {name}: {exc.strerror or exc}"
        self.out.write(json.dumps(d) + "\n")
        return self.status

    @property
    def status(self) -> int:
        return 2 if self.failed else 0


def _json_safe(value: Any) -> Any:
    # float32 NaN/inf are legal in frames but not in JSON: spell them as strings.
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if value != value else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def frame_json(frame: SpiFrame) -> dict[str, Any]:
    """The JSON object of one SPI frame (issue #2 item 3)."""
    if isinstance(frame, TimestampFrame):
        return {"type": "timestamp", "tick_ms": frame.tick_ms}
    if isinstance(frame, TofMeasurementFrame):
        o = frame.odometry
        return {
            "type": "tof_measurement",
            "tick_ms": frame.tick_ms,
            "odometry": {
                "x": o.x,
                "y": o.y,
                "z": o.z,
                "roll": o.roll,
                "pitch": o.pitch,
                "yaw": o.yaw,
            },
            "ranges_mm": list(frame.ranges_mm),
        }
    assert isinstance(frame, ResultsFrame)
    return {
        "type": "results",
        "boxes": [
            {
                "x": b.x,
                "y": b.y,
                "w": b.w,
                "h": b.h,
                "confidence": b.confidence,
                "class_id": b.class_id,
            }
            for b in frame.boxes
        ],
        "pose": {"x": frame.pose.x, "y": frame.pose.y, "yaw": frame.pose.yaw},
    }


def streamer_json(message: ImageBuffer | TimeSyncBuffer | ResultsBuffer) -> dict[str, Any]:
    if isinstance(message, ImageBuffer):
        return {
            "type": "image",
            "frame_id": message.frame_id,
            "width": message.width,
            "height": message.height,
            "bpp": message.bpp,
            "format": int(message.format),
            "t_gap9_us": message.t_gap9_us,
            "sync_tick_ms": message.sync_tick_ms,
            "sync_t_gap9_us": message.sync_t_gap9_us,
            "size": len(message.pixels),
            "sha256": hashlib.sha256(message.pixels).hexdigest(),
        }
    if isinstance(message, TimeSyncBuffer):
        return {"type": "time_sync", "tick_ms": message.tick_ms, "t_gap9_us": message.t_gap9_us}
    d = frame_json(message.frame)
    d["t_gap9_us"] = message.t_gap9_us
    return d


def aideck_json(image: AideckImage) -> dict[str, Any]:
    h = image.header
    return {
        "type": "aideck_image",
        "width": h.width,
        "height": h.height,
        "depth": h.depth,
        "format": int(h.format),
        "size": len(image.data),
        "sha256": hashlib.sha256(image.data).hexdigest(),
    }


def parse_hex(text: str) -> bytes:
    """Hex with optional whitespace, ``:`` or ``-`` separators and a ``0x`` prefix."""
    s = text.strip()
    if s[:2].lower() == "0x":
        s = s[2:]
    cleaned = []
    for i, ch in enumerate(s):
        if ch in " \t:-":
            continue
        if ch not in "0123456789abcdefABCDEF":
            raise HexError(f"{ch!r} is not a hex digit", field="hex", offset=i)
        cleaned.append(ch)
    if len(cleaned) % 2:
        raise HexError("odd number of hex digits", field="hex", offset=len(s))
    return bytes.fromhex("".join(cleaned))


# --- subcommands -------------------------------------------------------------------------------


def run_spi(args: argparse.Namespace) -> int:
    p = _Printer(sys.stdout)
    try:
        p.message(frame_json(decode_frame(parse_hex(" ".join(args.hex)))))
    except DecodeError as exc:
        p.error(exc)
    return p.status


def _open_binary(name: str) -> IO[bytes]:
    return sys.stdin.buffer if name == "-" else open(name, "rb")  # noqa: SIM115


def _open_text(name: str) -> IO[str]:
    return sys.stdin if name == "-" else open(name, encoding="utf-8", errors="replace")  # noqa: SIM115


def _chunks(stream: IO[bytes]) -> Iterator[bytes]:
    while True:
        data = stream.read1(READ_SIZE) if hasattr(stream, "read1") else stream.read(READ_SIZE)
        if not data:
            return
        yield data


def decode_cpx_stream(chunks: Iterable[bytes], p: _Printer) -> None:
    """Feed raw TCP bytes through the CPX decoder and both image reassemblers."""
    cpx = CpxStreamDecoder()
    streamer = StreamerReassembler()
    aideck = AideckReassembler()

    def emit_streamer(items: list[StreamerBuffer | DecodeError]) -> None:
        for item in items:
            if isinstance(item, DecodeError):
                p.error(item, "streamer")
                continue
            try:
                p.message(streamer_json(decode_buffer(item)))
            except DecodeError as exc:
                p.error(exc, f"streamer buffer type {item.buffer_type}")

    def emit_aideck(items: list[AideckImage | DecodeError]) -> None:
        for item in items:
            if isinstance(item, DecodeError):
                p.error(item, "aideck stream")
            else:
                p.message(aideck_json(item))

    def handle(items: list[CpxPacket | DecodeError]) -> None:
        for item in items:
            if isinstance(item, DecodeError):
                p.error(item, "cpx stream")
            elif item.function == CpxFunction.STREAMER:
                emit_streamer(streamer.push(item))
            elif item.function == CpxFunction.APP:
                emit_aideck(aideck.push(item))
            # Other functions (CRTP, console, WiFi control...) carry no images.

    for chunk in chunks:
        handle(cpx.feed(chunk))
    handle(list(cpx.finish()))
    for err in streamer.finish():
        p.error(err, "streamer")
    for err in aideck.finish():
        p.error(err, "aideck stream")


def run_cpx_stream(args: argparse.Namespace) -> int:
    p = _Printer(sys.stdout)
    try:
        stream = _open_binary(args.file)
    except OSError as exc:
        return p.io_error(args.file, exc)
    with stream if args.file != "-" else contextlib.nullcontext(stream):
        decode_cpx_stream(_chunks(stream), p)
    return p.status


def decode_appchannel_lines(
    lines: Iterable[str], p: _Printer, *, crtp_header: bool = False, line_interval: float = 0.0
) -> None:
    reassembler = Reassembler()
    now = 0.0
    for lineno, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        now = lineno * line_interval
        for err in reassembler.expire(now):
            p.error(err, f"line {lineno}")
        try:
            payload = parse_hex(text)
            if crtp_header:
                if (
                    not payload
                    or payload[0] & CRTP_APPCHANNEL_HEADER_MASK != CRTP_APPCHANNEL_HEADER
                ):
                    got = f"0x{payload[0]:02x}" if payload else "nothing"
                    raise HexError(
                        f"CRTP header {got} is not port 13 channel 2", field="crtp_header", offset=0
                    )
                payload = payload[1:]
            messages = reassembler.push(payload, now)
        except DecodeError as exc:
            p.error(exc, f"line {lineno}")
            continue
        for message in messages:
            try:
                p.message(frame_json(decode_frame(message)))
            except DecodeError as exc:
                p.error(exc, f"message completed by line {lineno}")
    for err in reassembler.flush():
        p.error(err, "end of input")


def run_appchannel(args: argparse.Namespace) -> int:
    p = _Printer(sys.stdout)
    try:
        stream = _open_text(args.file)
    except OSError as exc:
        return p.io_error(args.file, exc)
    with stream if args.file != "-" else contextlib.nullcontext(stream):
        decode_appchannel_lines(
            stream, p, crtp_header=args.crtp_header, line_interval=args.line_interval
        )
    return p.status
