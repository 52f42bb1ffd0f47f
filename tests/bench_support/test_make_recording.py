"""The synthetic recording generator of the benchmarks (bench/make_recording.py) stays in
step with the decoder: a short generated recording replays with no decode error and exactly
the messages the generator says it encoded."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bench.make_recording import RecordingSpec, TourGenerator, write_recording
from groundstation.commands.replay import replay_packets
from groundstation.core import CoreLoop
from groundstation.recording.reader import iter_raw_packets
from groundstation.session import Session, SessionConfig
from protocol.log import LogData
from protocol.spi import TofMeasurementFrame

SPEC = RecordingSpec(duration_s=10.0)


@pytest.fixture(scope="module")
def raw_recording(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("gen") / "tour10.mcap"
    return path, write_recording(path, SPEC)


def test_replay_decodes_every_generated_message(raw_recording) -> None:
    path, result = raw_recording
    session = Session(SessionConfig())
    replay = replay_packets(session, path, rate=None, progress=None)
    loop = session.loop
    assert replay.packets == sum(result.packets.values())
    assert dict(loop.decode_errors) == {}
    assert dict(loop.sink_errors) == {}
    assert Counter(loop.messages) == result.expected
    # The decoder had to learn both log layouts from the recorded connect exchange.
    assert session.decoder.status()["log_blocks"] == 2


def test_message_rates_are_those_of_a_live_session(raw_recording) -> None:
    _, result = raw_recording
    e = result.expected
    # 10 s of the mock's schedule: ToF 15 Hz, images 5 Hz, state log 20 Hz
    # plus status 2 Hz, TIMESTAMP forwarded once a second; one connect.
    assert 145 <= e["TofMeasurementFrame"] <= 151
    assert 48 <= e["ImageBuffer"] <= 51
    assert 45 <= e["ResultsBuffer"] <= 51
    assert 45 <= e["ResultsFrame"] <= 51
    assert 85 <= e["TimeSyncBuffer"] <= 101  # 10 Hz, gated on jittered TIMESTAMPs
    assert 210 <= e["LogData"] <= 221
    assert 9 <= e["TimestampFrame"] <= 11
    assert e["StreamRestart"] == 1 and e["ProtocolVersionReply"] == 1
    assert 9.9 <= result.duration_s <= 10.1


def test_decoded_values_follow_the_simulated_flight(raw_recording) -> None:
    path, _ = raw_recording
    loop = CoreLoop()
    z_values: list[float] = []
    ranges_seen = 0
    for pkt in iter_raw_packets(path, log_time_order=False):
        for msg in loop.process(pkt):
            p = msg.payload
            if isinstance(p, LogData) and "stateEstimate.z" in p.names:
                z_values.append(float(p.as_dict()["stateEstimate.z"]))
            elif isinstance(p, TofMeasurementFrame):
                ranges_seen += sum(1 for r in p.ranges_mm if r > 0)
    # The tour takes off to about 0.9 m within the first seconds.
    assert z_values[0] < 0.1
    assert 0.6 < max(z_values) < 1.3
    assert ranges_seen > 150 * 20  # walls in view: most zones return


def test_generation_is_deterministic() -> None:
    spec = RecordingSpec(duration_s=2.0, seed=3)
    a = [(p.t_host_ns, p.link, p.direction, p.data) for p in TourGenerator(spec)]
    b = [(p.t_host_ns, p.link, p.direction, p.data) for p in TourGenerator(spec)]
    assert a == b
    stamps = [t for t, *_ in a]
    assert stamps == sorted(stamps)
    cpx = [d for _, link, _, d in a if link == "cpx"]
    # The WiFi link's "new connection" marker comes first, and only once.
    assert cpx[0] == b"" and all(cpx[1:])


def test_decoded_flavour_has_foxglove_channels(tmp_path: Path) -> None:
    path = tmp_path / "tour2.mcap"
    result = write_recording(path, RecordingSpec(duration_s=2.0), decoded=True)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
    raw = sum(n for topic, n in counts.items() if topic.startswith("/raw/"))
    assert raw == sum(result.packets.values())
    e = result.expected
    assert counts["/cf/tof"] == e["TofMeasurementFrame"]
    assert counts["/cf/image"] == e["ImageBuffer"]
    assert counts["/cf/detections"] == e["ResultsFrame"] + e["ResultsBuffer"]
    assert counts["/cf/odometry"] > 0 and counts["/map"] == 1
