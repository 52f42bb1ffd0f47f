"""``groundstation hil`` option parsing and its refusals (no drone needed)."""

from __future__ import annotations

import time

import pytest

from groundstation import cli
from groundstation.hil import HilError, load_frames
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording.recorder import McapRecorder
from protocol.appchannel import Fragmenter
from protocol.spi import Box, Pose, ResultsFrame

URI = "udp://127.0.0.1:9"


def _parse(*argv: str):
    return cli.build_parser().parse_args(["hil", *argv])


def _recording(path, packets: list[bytes]) -> None:
    rec = McapRecorder(path)
    t = time.monotonic_ns()
    for i, data in enumerate(packets):
        rec.write_raw(RawPacket(t + i * 1000, Link.CRTP, Direction.RX, data))
    rec.close()


def test_defaults_and_options(tmp_path):
    args = _parse("--uri", URI, "--recording", "r.mcap")
    assert args.uri == URI and str(args.recording) == "r.mcap"
    # no model option given: 4096 particles, seed 13, intended (or, with --check, the recorded)
    assert (args.rate, args.particles, args.seed, args.profile) == (1.0, None, None, None)
    assert (
        args.check is None
        and args.map is None
        and args.output is None
        and args.timestamps
        and args.settle == 0.0
    )
    assert args.window == 0.5
    args = _parse("--uri", URI, "--recording", "r.mcap", "--rate", "4", "--particles", "256",
                  "--seed", "7", "--profile", "deployed", "--map", "m.npz", "-o", "o.mcap",
                  "--no-timestamps", "--settle", "0.3")  # fmt: skip
    assert (args.rate, args.particles, args.seed, args.profile) == (4.0, 256, 7, "deployed")
    assert str(args.map) == "m.npz" and str(args.output) == "o.mcap"
    assert not args.timestamps and args.settle == 0.3


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--recording", "r.mcap"], "--uri is required"),
        (["--uri", URI], "--recording is required"),
        (["--check", "x.mcap", "--uri", URI], "no --uri or --recording"),
        (["--check", "missing.mcap"], "missing.mcap: no such recording"),
    ],
)
def test_uri_and_recording_are_required(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        cli.main(["hil", *argv])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_check_refuses_a_recording_that_is_not_a_hil_session(tmp_path, capsys):
    rec = tmp_path / "plain.mcap"
    _recording(rec, [bytes([0x52, 1, 2, 3, 4])])
    assert cli.main(["hil", "--check", str(rec)]) == 2
    assert "not a HIL session recording" in capsys.readouterr().err


def test_a_missing_recording_is_refused(tmp_path, capsys):
    missing = tmp_path / "nope.mcap"
    with pytest.raises(SystemExit) as exc:
        cli.main(["hil", "--uri", URI, "--recording", str(missing)])
    assert exc.value.code == 2
    assert f"{missing}: no such recording" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--rate", "0", "--rate must be positive"),
        ("--particles", "0", "--particles must be at least 1"),
        ("--settle", "-1", "--settle must not be negative"),
        ("--window", "0", "--window must be positive"),
    ],
)
def test_bad_numbers_are_refused(tmp_path, capsys, option, value, message):
    rec = tmp_path / "r.mcap"
    _recording(rec, [])
    with pytest.raises(SystemExit) as exc:
        cli.main(["hil", "--uri", URI, "--recording", str(rec), option, value])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_a_recording_without_tof_frames_gives_a_clear_error(tmp_path, capsys):
    # log data and a RESULTS frame on the app channel, but no TOF_MEASUREMENT frame
    results = ResultsFrame(tuple(Box(0, 0, 0, 0, 0, 0) for _ in range(5)), Pose(1.0, 2.0, 0.5))
    packets = [bytes([0x52, 1, 2, 3, 4])]
    packets += [bytes([0xD2]) + f for f in Fragmenter().fragment(results.encode())]
    rec = tmp_path / "no_tof.mcap"
    _recording(rec, packets)
    with pytest.raises(HilError, match="no TOF_MEASUREMENT frames"):
        load_frames(rec)
    assert cli.main(["hil", "--uri", URI, "--recording", str(rec)]) == 2
    err = capsys.readouterr().err
    assert "no TOF_MEASUREMENT frames on the app channel" in err


def test_a_file_that_is_not_a_recording_gives_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert cli.main(["hil", "--uri", URI, "--recording", str(bad)]) == 2
    assert "unreadable MCAP" in capsys.readouterr().err


def test_no_drone_at_the_uri_is_an_error(tmp_path, capsys):
    from protocol.spi import Odometry, TofMeasurementFrame

    fragmenter = Fragmenter()
    packets = []
    for k in range(3):
        tof = TofMeasurementFrame(100 + 67 * k, Odometry(0, 0, 0.9, 0, 0, 0), (1500,) * 88)
        packets += [bytes([0xD2]) + f for f in fragmenter.fragment(tof.encode())]
    rec = tmp_path / "tof.mcap"
    _recording(rec, packets)
    assert load_frames(rec).tof_frames == 3
    argv = ["hil", "--uri", "udp://127.0.0.1:1", "--recording", str(rec), "--connect-timeout", "1"]
    assert cli.main(argv) == 2
    assert "error: udp://127.0.0.1:1" in capsys.readouterr().err
