"""Smoke tests of the benchmarks' helpers (bench/run.py, bench_core, bench_bridge): they
select, label and match what they should. Nothing here times anything."""

from __future__ import annotations

import os
import time

import pytest

from bench import bench_bridge, bench_core
from bench import run as bench_run
from bench.make_recording import RecordingSpec, TourGenerator
from groundstation.messages import Decoded, ModelPose
from groundstation.packets import Direction, Link, RawPacket
from protocol.spi import Odometry, TofMeasurementFrame


def test_run_lists_every_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_run.main(["--list"]) == 0
    names = capsys.readouterr().out.split()
    assert {"bench_core", "bench_bridge", "bench_recorder", "bench_zenoh"} <= set(names)
    assert names == sorted(names)


def test_run_refuses_an_unknown_name() -> None:
    with pytest.raises(SystemExit):
        bench_run.main(["no_such_bench"])


@pytest.mark.parametrize("flags", [[], ["--same-process"]])
def test_run_short_settings_keep_what_the_environment_says(
    flags: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for var in bench_run.SETTINGS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.delenv("BENCH_LONG", raising=False)
    monkeypatch.setenv("BENCH_CORE_MINUTES", "0.5")
    # A benchmark that fails is reported and the run goes on: exit status 1.
    monkeypatch.setattr(bench_run, "bench_names", lambda: ["bench_broken"])
    assert bench_run.main(flags) == 1
    out = capsys.readouterr().out
    assert "BENCH_CORE_MINUTES=0.5" in out
    assert os.environ["BENCH_BRIDGE_SECONDS"] == bench_run.SETTINGS["BENCH_BRIDGE_SECONDS"][0]
    assert "FAILED: bench_broken" in out


def test_core_bench_labels_every_packet_of_the_mix() -> None:
    packets = list(TourGenerator(RecordingSpec(duration_s=2.0)))
    kinds = {bench_core.kind_of(p) for p in packets}
    assert {"crtp app-channel fragment", "crtp log data", "cpx stream bytes"} <= kinds
    assert "cpx reconnect marker" in kinds and "crtp tx (requests)" in kinds
    assert bench_core.kind_of(RawPacket(0, Link.SERIAL, Direction.RX, b"x")) == "serial"


def _tof(tick: int) -> TofMeasurementFrame:
    return TofMeasurementFrame(tick, Odometry(0.0, 0.0, 0.5, 0.0, 0.0, 0.0), (1000,) * 88)


def test_frame_probe_keeps_arrival_and_pose_by_tick() -> None:
    probe = bench_bridge.FrameProbe()
    probe.on_message(Decoded(123, Link.CRTP, _tof(40)))
    probe.on_message(Decoded(124, Link.CRTP, ModelPose(0.1, 0.2, 0.3, "predict", 40)))
    probe.on_message(Decoded(125, Link.CRTP, ModelPose(0.1, 0.2, 0.3, "fuse", None)))
    assert probe.frames[40][0] == 123  # the frame's host stamp, not the probe's own time
    assert set(probe.poses) == {40}  # a pose without a tick (a RESULTS fuse) is not matched
    assert probe.frames[40][1] <= probe.poses[40]


def test_stats_line_handles_no_samples() -> None:
    assert bench_bridge._stats([]) == "no samples"
    assert "p99" in bench_bridge._stats([1.0, 2.0, 3.0])


def test_mock_subprocess_says_where_it_listens_and_stops() -> None:
    with bench_bridge.mock_subprocess() as mock:
        assert mock.uri.startswith("udp://127.0.0.1:")
        host, port = mock.wifi.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        assert mock.pid is not None
        time.sleep(0.2)
        assert bench_bridge.process_cpu_s(mock.pid) is not None
        pid = mock.pid
    # terminated and reaped: no such process any more
    assert bench_bridge.process_cpu_s(pid) is None


def test_latency_bench_matches_every_pose_it_published(capsys: pytest.CaptureFixture[str]) -> None:
    # A short window against the in-process mock: the wiring works end to end (radio, core
    # loop, model, publisher, a second zenoh session), whatever the times are.
    result = bench_bridge.bench_latency("in this process", bench_bridge.mock_in_process, 2.0)
    assert result["frames"] >= 20  # 15 Hz ToF frames arrived and were decoded
    assert result["errors"] == 0 and result["drops"] == 0
    # Every frame whose pose reached the sinks has that pose at the subscriber, by its tick.
    assert result["matched"] == result["with_pose"]
    assert "ToF frame -> model pose" in capsys.readouterr().out
