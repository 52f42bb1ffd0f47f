"""Record a mock flight over real cflib/UDP and CPX/TCP, read it with the plain mcap reader,
and replay it: the decoded message stream is identical to the live one."""

from __future__ import annotations

import subprocess
import sys
import time
from collections import Counter

import pytest
from mcap.reader import make_reader

from groundstation.commands.replay import replay_packets
from groundstation.digest import DigestSink
from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.session import Session, SessionConfig

RECORD_S = 20.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "flight.mcap"
    options = {
        "gap9": Gap9Config(mcl=True, particle_num=256),
        "camera": CameraConfig(image_format="jpeg", width=160, height=120),
    }
    with MockDrone(udp_port=0, cpx_port=0, pattern="tour", sim_options=options) as drone:
        host, port = drone.cpx_address
        digest = DigestSink()
        session = Session(
            SessionConfig(uri=drone.crtp_uri, wifi=f"{host}:{port}", output=path), sinks=[digest]
        )
        session.start()
        assert session.radio.wait_connected(15), "radio link did not connect to the mock"
        time.sleep(RECORD_S)
        final = session.stop()
    return path, digest, final


def test_plain_mcap_reader_sees_raw_and_decoded_channels(recording):
    path, digest, final = recording
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.id: ch.topic for ch in summary.channels.values()}
        counts = Counter()
        schemas = {}
        for schema, channel, _message in reader.iter_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = schema.name if schema else ""
    assert set(topics.values()) >= {
        "/raw/crtp/rx",
        "/raw/crtp/tx",
        "/raw/cpx/rx",
        "/cf/odometry",
        "/cf/tof",
        "/cf/image",
        "/map",
    }
    assert schemas["/cf/odometry"] == "foxglove.Odometry"
    assert schemas["/cf/tof"] == "foxglove.PointCloud"
    assert schemas["/cf/image"] == "foxglove.CompressedImage"
    assert schemas["/cf/detections"] == "foxglove.ImageAnnotations"
    # rates: ToF frames at 15 Hz, images at 5 Hz, state at 20 Hz over the recording
    span = RECORD_S
    assert counts["/cf/tof"] >= 0.8 * 15 * (span - 3)
    assert counts["/cf/image"] >= 0.8 * 5 * (span - 3)
    assert counts["/cf/odometry"] >= 0.8 * 20 * (span - 3)
    assert counts["/cf/tof"] == digest.counts["TofMeasurementFrame"]
    assert sum(final["core"]["decode_errors"].values()) == 0


def test_replay_yields_the_live_decoded_stream(recording):
    path, live, _ = recording
    replayed = DigestSink()
    session = Session(SessionConfig(), sinks=[replayed])
    result = replay_packets(session, path, rate=None, progress=None)
    session.loop.stop()
    assert result.packets > 1000
    assert replayed.counts == live.counts
    assert replayed.hexdigest == live.hexdigest


def test_replay_cli_prints_the_same_digest(recording):
    path, live, _ = recording
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "replay", str(path), "--max", "--digest"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert f"digest {live.hexdigest}" in out.stdout
