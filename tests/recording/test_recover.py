"""Salvaging truncated and damaged recordings, including a real kill -9 of a recorder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from groundstation.cli import main as cli_main
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording import (
    ClockAnchor,
    McapRecorder,
    RecordingError,
    iter_raw_packets,
    recover,
    scan,
    summarize,
)

ANCHOR = ClockAnchor(monotonic_ns=1_000_000_000, epoch_ns=1_750_000_000_000_000_000)
T0 = 2_000_000_000


def plain_messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [
            (c.topic, m.log_time, m.publish_time, m.data)
            for _s, c, m in reader.iter_messages(log_time_order=False)
        ]


def make_recording(path: Path, n: int = 2000) -> list[tuple[str, int, int, bytes]]:
    rng = np.random.default_rng(3)
    with McapRecorder(path, anchor=ANCHOR, chunk_size=8192, background_flush=False) as rec:
        rec.add_metadata("links", {"radio": "udp://127.0.0.1:19850"})
        for i in range(n):
            t = T0 + i * 1_000_000
            rec.write_raw(
                RawPacket(t, Link.CRTP, Direction.RX, rng.bytes(int(rng.integers(1, 32))))
            )
            if i % 50 == 0:
                rec.write_pose("/model/pose", t, i * 0.01, 0.0, 0.0)
                rec.write_json("/status", t, {"i": i, "drops": {"crtp": i // 100}})
    return plain_messages(path)


class Recording(tuple):
    """(path, messages) with a short repr (hypothesis prints the arguments of its tests)."""

    def __repr__(self) -> str:
        return f"Recording({self[0]}, {len(self[1])} messages)"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Recording:
    path = tmp_path_factory.mktemp("rec") / "full.mcap"
    return Recording((path, make_recording(path)))


def chunk_ends(path: Path) -> list[tuple[int, int]]:
    """(end offset, messages up to and including it) of each chunk of an intact file."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out, total = [], 0
    for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        total += _messages_in(path, c)
        out.append((c.chunk_start_offset + c.chunk_length, total))
    return out


def _messages_in(path: Path, chunk_index) -> int:
    from mcap.records import Chunk
    from mcap.stream_reader import ReadDataStream, breakup_chunk

    with open(path, "rb") as f:
        f.seek(chunk_index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(f))
    return sum(1 for r in breakup_chunk(chunk) if type(r).__name__ == "Message")


def test_recover_a_complete_file_keeps_everything(recording, tmp_path: Path) -> None:
    path, original = recording
    result = recover(path, tmp_path / "copy.mcap")
    assert result.complete and result.messages == len(original)
    assert plain_messages(tmp_path / "copy.mcap") == original
    assert "nothing lost" in result.describe_loss()


@pytest.mark.parametrize("fraction", [0.0005, 0.1, 0.33, 0.5, 0.77, 0.999])
def test_truncated_file_salvages_every_complete_chunk(recording, tmp_path, fraction) -> None:
    path, original = recording
    data = path.read_bytes()
    cut = max(int(len(data) * fraction), 9)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[:cut])
    with pytest.raises(RecordingError):
        list(iter_raw_packets(broken))
    fixed = tmp_path / "fixed.mcap"
    result = recover(broken, fixed)
    salvaged = plain_messages(fixed)  # the plain reader accepts the new file
    expected = max([n for end, n in chunk_ends(path) if end <= cut], default=0)
    assert len(salvaged) == result.messages == expected
    assert salvaged == original[:expected]  # a clean prefix, nothing altered
    if cut < len(data) - 100:
        assert not result.complete and result.tail_bytes > 0
    with open(fixed, "rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    assert "cf-groundstation.recovered" in names
    if cut > 400:
        assert "cf-groundstation.recording" in names


def test_a_corrupt_chunk_is_skipped_and_counted(recording, tmp_path: Path) -> None:
    path, original = recording
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    victim = chunks[len(chunks) // 2]
    data[victim.chunk_start_offset + victim.chunk_length - 20] ^= 0xFF  # inside its data
    broken = tmp_path / "corrupt.mcap"
    broken.write_bytes(bytes(data))
    result = recover(broken, tmp_path / "fixed.mcap")
    assert result.chunks_bad == 1 and result.chunks_ok == len(chunks) - 1
    lost = _messages_in(path, victim)
    assert result.messages == len(original) - lost
    assert set(plain_messages(tmp_path / "fixed.mcap")) < set(original)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_damage_still_yields_a_readable_file(recording, tmp_path_factory, data) -> None:
    """A cut anywhere plus a flipped byte anywhere after the magic: recover never crashes and
    its output always opens with the plain reader."""
    path, original = recording
    raw = bytearray(path.read_bytes())
    cut = data.draw(st.integers(9, len(raw)), label="cut")
    pos = data.draw(st.integers(8, len(raw) - 1), label="flip at")
    raw[pos] ^= data.draw(st.integers(1, 255), label="xor")
    d = tmp_path_factory.mktemp("fuzz")
    (d / "in.mcap").write_bytes(bytes(raw[:cut]))
    result = recover(d / "in.mcap", d / "out.mcap")
    salvaged = plain_messages(d / "out.mcap")
    assert len(salvaged) == result.messages
    # A flip inside CRC-protected chunk data cannot leak out: when the record framing is
    # intact, whatever was salvaged is original.
    if result.chunks_bad or not result.tail_kind.startswith("corrupt"):
        assert len(salvaged) <= len(original)


def test_not_an_mcap_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(ValueError):
        scan(bad)
    with pytest.raises(ValueError):
        recover(bad, bad)


def test_info_and_recover_commands(recording, tmp_path: Path, capsys) -> None:
    path, original = recording
    assert cli_main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "duration:  1.999 s" in out
    assert "/raw/crtp/rx" in out and " 2000 " in out
    assert "foxglove.PoseInFrame" in out and "links:" in out
    assert '"drops": {"crtp": 19}' in out  # the last status message
    assert cli_main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["complete"] and info["message_count"] == len(original)
    broken = tmp_path / "b.mcap"
    broken.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert cli_main(["info", str(broken)]) == 0
    assert "TRUNCATED" in capsys.readouterr().out
    assert cli_main(["recover", str(broken), "-o", str(tmp_path / "f.mcap")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("saved: ") and "lost: " in out
    assert cli_main(["info", str(tmp_path / "b-missing.mcap")]) == 1


CHILD = r"""
import os, sys, time
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording import McapRecorder

rec = McapRecorder(sys.argv[1])
rec.add_metadata("links", {"radio": "udp://127.0.0.1:19850"})
i = 0
last_report = 0.0
sys.stdout.write("ready\n"); sys.stdout.flush()
while True:
    t = time.monotonic_ns()
    rec.write_raw(RawPacket(t, Link.CRTP, Direction.RX, i.to_bytes(4, "little") + bytes(26)))
    if i % 20 == 0:
        rec.write_image(t, b"\xff\xd8" + os.urandom(20_000) + b"\xff\xd9")  # ~JPEG-sized
    i += 1
    if time.monotonic() - last_report > 0.05:
        # Reported only after write_raw returned: the recorder holds everything up to t.
        sys.stdout.write(f"{t}\n"); sys.stdout.flush()
        last_report = time.monotonic()
    time.sleep(0.0005)
"""


def test_kill_9_loses_at_most_the_last_second(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True, env=env
    )
    reported: list[int] = []
    try:
        assert proc.stdout.readline().strip() == "ready"

        def read() -> None:
            for line in proc.stdout:
                reported.append(int(line))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        time.sleep(3.0)
        last_reported = reported[-1]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        reader.join(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(RecordingError):
        list(iter_raw_packets(path))  # truncated: no summary
    fixed = tmp_path / "fixed.mcap"
    result = recover(path, fixed)
    msgs = plain_messages(fixed)
    raw = [(pub, data) for topic, _log, pub, data in msgs if topic == "/raw/crtp/rx"]
    seqs = [int.from_bytes(d[:4], "little") for _, d in raw]
    assert seqs == list(range(len(seqs))), "salvaged packets are a gap-free prefix"
    assert len(seqs) > 100
    last_saved = max(pub for pub, _ in raw)
    lost_s = (last_reported - last_saved) / 1e9
    assert lost_s <= 1.0, f"lost {lost_s:.3f} s"
    assert any(topic == "/cf/image" for topic, *_ in msgs)
    assert result.messages == len(msgs)
    # Replay reads the recovered file.
    back = list(iter_raw_packets(fixed))
    assert [p.t_host_ns for p in back] == sorted(pub for pub, _ in raw)
    s = summarize(fixed)
    assert s.complete and "links" in s.metadata
