"""``groundstation decode``: through a real subprocess and through ``cli.main``."""

from __future__ import annotations

import hashlib
import json
import struct
import subprocess
import sys
import zlib

import pytest

from groundstation.cli import main
from protocol.aideck import AideckFormat, AideckImageHeader, encode_image
from protocol.appchannel import fragment_message
from protocol.cpx import CpxFunction, CpxPacket, CpxTarget, encode_tcp
from protocol.streamer import ImageBuffer, ImageFormat, TimeSyncBuffer, encode_message


def timestamp_hex(tick: int) -> str:
    body = struct.pack("<I", tick)
    return (b"S\x00" + body + struct.pack("<I", sum(body)) + bytes(199) + b"E").hex()


def tof_frame(tick: int) -> bytes:
    body = struct.pack("<I6f88H", tick, 0.5, 1.0, 0.25, 0.0, -2.0, 90.0, *range(100, 188))
    return b"S\x01" + body + struct.pack("<H", sum(body)) + b"\x00E"


def results_frame() -> bytes:
    boxes = [10, 20, 5, 6, 90, 2] + [0] * 24
    return b"S\x02" + struct.pack("<30b3f", *boxes, 1.5, 2.5, 0.125) + bytes(166)


def run_cli(args: list[str], stdin: bytes | None = None) -> tuple[int, list[dict]]:
    proc = subprocess.run(
        [sys.executable, "-m", "groundstation", "decode", *args],
        input=stdin,
        capture_output=True,
        timeout=60,
    )
    assert b"Traceback" not in proc.stderr, proc.stderr.decode()
    return proc.returncode, [json.loads(line) for line in proc.stdout.decode().splitlines()]


def run_main(args: list[str], capsys) -> tuple[int, list[dict]]:
    status = main(["decode", *args])
    out = capsys.readouterr().out
    return status, [json.loads(line) for line in out.splitlines()]


# --- spi -----------------------------------------------------------------------------------


def test_spi_timestamp_subprocess():
    assert run_cli(["spi", timestamp_hex(0xDEADBEEF)]) == (
        0,
        [{"type": "timestamp", "tick_ms": 0xDEADBEEF}],
    )


def test_spi_tof_and_results_in_process(capsys):
    status, [tof] = run_main(["spi", tof_frame(77).hex()], capsys)
    assert status == 0
    assert tof == {
        "type": "tof_measurement",
        "tick_ms": 77,
        "odometry": {"x": 0.5, "y": 1.0, "z": 0.25, "roll": 0.0, "pitch": -2.0, "yaw": 90.0},
        "ranges_mm": list(range(100, 188)),
    }
    # Hex with separators, as sniffers print it.
    spaced = " ".join(f"{b:02X}" for b in results_frame())
    status, [res] = run_main(["spi", spaced], capsys)
    assert status == 0
    assert res["type"] == "results"
    assert res["boxes"][0] == {"x": 10, "y": 20, "w": 5, "h": 6, "confidence": 90, "class_id": 2}
    assert len(res["boxes"]) == 5
    assert res["pose"] == {"x": 1.5, "y": 2.5, "yaw": 0.125}


def test_spi_float32_values_are_printed_exactly(capsys):
    body = struct.pack("<I6f88H", 1, 0.1, 0, 0, 0, 0, 0, *([0] * 88))
    frame = b"S\x01" + body + struct.pack("<H", sum(body)) + b"\x00E"
    _, [tof] = run_main(["spi", frame.hex()], capsys)
    assert tof["odometry"]["x"] == struct.unpack("<f", struct.pack("<f", 0.1))[0]


@pytest.mark.parametrize(
    ("hex_text", "error", "field", "offset"),
    [
        ("53zz", "HexError", "hex", 2),
        ("530", "HexError", "hex", 3),
        ("5300", "TruncatedError", "frame", 2),
        (timestamp_hex(5)[:12] + "0b" + timestamp_hex(5)[14:], "ChecksumError", "checksum", 6),
    ],
)
def test_spi_bad_input(capsys, hex_text, error, field, offset):
    status, [line] = run_main(["spi", hex_text], capsys)
    assert status == 2
    assert set(line) == {"error", "field", "offset", "message"}
    assert (line["error"], line["field"], line["offset"]) == (error, field, offset)


# --- cpx-stream ----------------------------------------------------------------------------


def stream_bytes() -> tuple[bytes, bytes, bytes]:
    pixels = bytes(i % 251 for i in range(64 * 48))
    image = ImageBuffer(64, 48, 1, ImageFormat.RAW_BAYER_BGGR, 9, 1_000_000, 950, 990_000, pixels)
    results = results_frame() + struct.pack("<Q", 1_234_567)
    aideck_pixels = bytes(range(256)) * 10
    packets = (
        encode_message(image)
        + encode_message(TimeSyncBuffer(950, 990_000))
        + [CpxPacket(CpxTarget.HOST, CpxTarget.STM32, CpxFunction.CRTP, b"\x52abc")]
        + [
            CpxPacket(CpxTarget.HOST, CpxTarget.GAP, CpxFunction.STREAMER, d, True)
            for d in [struct.pack("<BBII2x", 0x10, 3, len(results), zlib.crc32(results)) + results]
        ]
        + encode_image(AideckImageHeader(32, 80, 1, AideckFormat.RAW, 2560), aideck_pixels)
    )
    return b"".join(encode_tcp(p) for p in packets), pixels, aideck_pixels


def expected_messages(pixels: bytes, aideck_pixels: bytes) -> list[dict]:
    return [
        {
            "type": "image",
            "frame_id": 9,
            "width": 64,
            "height": 48,
            "bpp": 1,
            "format": 0,
            "t_gap9_us": 1_000_000,
            "sync_tick_ms": 950,
            "sync_t_gap9_us": 990_000,
            "size": len(pixels),
            "sha256": hashlib.sha256(pixels).hexdigest(),
        },
        {"type": "time_sync", "tick_ms": 950, "t_gap9_us": 990_000},
        {
            "type": "results",
            "boxes": [{"x": 10, "y": 20, "w": 5, "h": 6, "confidence": 90, "class_id": 2}]
            + [{"x": 0, "y": 0, "w": 0, "h": 0, "confidence": 0, "class_id": 0}] * 4,
            "pose": {"x": 1.5, "y": 2.5, "yaw": 0.125},
            "t_gap9_us": 1_234_567,
        },
        {
            "type": "aideck_image",
            "width": 32,
            "height": 80,
            "depth": 1,
            "format": 0,
            "size": 2560,
            "sha256": hashlib.sha256(aideck_pixels).hexdigest(),
        },
    ]


def test_cpx_stream_file_subprocess(tmp_path):
    stream, pixels, aideck_pixels = stream_bytes()
    path = tmp_path / "nina.bin"
    path.write_bytes(stream)
    assert run_cli(["cpx-stream", str(path)]) == (0, expected_messages(pixels, aideck_pixels))


def test_cpx_stream_stdin_with_garbage_subprocess():
    stream, pixels, aideck_pixels = stream_bytes()
    # Garbage between two frames, and a stream cut inside a frame at the end.
    cut = stream.index(encode_tcp(encode_message(TimeSyncBuffer(950, 990_000))[0]))
    noisy = stream[:cut] + b"\xff\xfe\x00garbage" + stream[cut:] + stream[:7]
    status, lines = run_cli(["cpx-stream", "-"], stdin=noisy)
    assert status == 2
    messages = [m for m in lines if "type" in m]
    errors = [m for m in lines if "error" in m]
    assert messages == expected_messages(pixels, aideck_pixels)
    assert [e["error"] for e in errors] == ["LengthError", "TruncatedError"]
    assert errors[0]["offset"] == cut
    assert all(set(e) == {"error", "field", "offset", "message"} for e in errors)


def test_cpx_stream_reports_streamer_faults_in_process(tmp_path, capsys):
    pixels = bytes(3000)
    image = ImageBuffer(100, 30, 1, ImageFormat.RAW_BAYER_BGGR, 1, 2, 3, 4, pixels)
    packets = encode_message(image)
    # Corrupt a pixel byte: the buffer's crc32 no longer matches.
    bad = CpxPacket(
        packets[1].destination,
        packets[1].source,
        packets[1].function,
        packets[1].data[:50] + b"\x01" + packets[1].data[51:],
        True,
    )
    stream = b"".join(encode_tcp(p) for p in [packets[0], bad, *packets[2:], *packets])
    path = tmp_path / "s.bin"
    path.write_bytes(stream)
    status, lines = run_main(["cpx-stream", str(path)], capsys)
    assert status == 2
    assert lines[0]["error"] == "ChecksumError"
    assert lines[1]["type"] == "image" and lines[1]["sha256"] == hashlib.sha256(pixels).hexdigest()


def test_missing_file(capsys, tmp_path):
    status, [line] = run_main(["cpx-stream", str(tmp_path / "nope")], capsys)
    assert status == 2 and line["error"] == "FileNotFoundError"


# --- appchannel ----------------------------------------------------------------------------


def test_appchannel_reassembles_out_of_order_lines_subprocess(tmp_path):
    a = fragment_message(tof_frame(5), 254)
    b = fragment_message(results_frame(), 255)
    c = fragment_message(bytes.fromhex(timestamp_hex(9)), 0)  # across the wrap
    lines = ["# captured on the app channel"]
    lines += [f.hex() for f in a[::-1]] + [""] + [f.hex() for f in b[:4]]
    lines += [c[0].hex()] + [f.hex() for f in b[4:]] + [b[2].hex()]  # duplicate
    lines += [f.hex() for f in c[1:]]
    path = tmp_path / "app.txt"
    path.write_text("\n".join(lines) + "\n")
    status, out = run_cli(["appchannel", str(path)])
    assert status == 0
    assert [o["type"] for o in out] == ["tof_measurement", "results", "timestamp"]
    assert out[0]["tick_ms"] == 5 and out[2] == {"type": "timestamp", "tick_ms": 9}


def test_appchannel_bad_lines_and_incomplete_messages(tmp_path, capsys):
    frags = fragment_message(tof_frame(5), 3)
    text = "\n".join(
        [frags[0].hex(), "zz", "01", frags[1].hex(), "de" + frags[2].hex()]
        + [f.hex() for f in frags[3:]]
        + [fragment_message(tof_frame(6), 4)[0].hex()]
    )
    path = tmp_path / "app.txt"
    path.write_text(text)
    status, out = run_main(["appchannel", str(path)], capsys)
    assert status == 2
    kinds = [o.get("error", o.get("type")) for o in out]
    # Line 2 is not hex, line 3 too short, line 5 has a stray CRTP header byte in front
    # (31 bytes: too long); so seq 3 misses fragment 2 and seq 4 has only fragment 0.
    assert kinds == ["HexError", "TruncatedError", "LengthError", "SequenceError", "SequenceError"]
    assert out[0]["message"].startswith("line 2:")
    assert "seq 3" in out[3]["message"] and "missing [2]" in out[3]["message"]
    assert all(set(o) == {"error", "field", "offset", "message"} for o in out if "error" in o)


def test_appchannel_with_crtp_headers_and_expiry(tmp_path, capsys):
    frags = fragment_message(tof_frame(5), 7)
    lines = ["de" + f.hex() for f in frags[:3]] + ["d2" + f.hex() for f in frags[3:]]
    path = tmp_path / "app.txt"
    path.write_text("\n".join(lines))
    status, out = run_main(["appchannel", "--crtp-header", str(path)], capsys)
    assert status == 0 and out[0]["type"] == "tof_measurement"  # link bits ignored
    # 100 ms between lines: the message takes 800 ms, so it expires.
    status, out = run_main(
        ["appchannel", "--crtp-header", "--line-interval", "0.1", str(path)], capsys
    )
    assert status == 2
    assert all(o["error"] == "SequenceError" for o in out) and "expired" in out[0]["message"]
    path.write_text("5c" + frags[0].hex())
    status, [line] = run_main(["appchannel", "--crtp-header", str(path)], capsys)
    assert status == 2 and line["field"] == "crtp_header"
