"""Replay through the mock link: a recording made live over real cflib/UDP and CPX/TCP is
served again by the ReplayDrone over real sockets, received by a Session's real RadioLink and
WifiLink, and decodes to the live stream (ReplayDigest: host times left out)."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

import pytest

from groundstation.commands.replay import replay_packets
from groundstation.commands.replay_mock import SessionConsumer, replay_through_mock
from groundstation.links.radio import DEFAULT_LOG_BLOCKS, LogBlockSpec
from groundstation.mock.crtp_server import LOG_FLOAT, LOG_UINT16, LogVariable
from groundstation.mock.drone import MockDrone
from groundstation.mock.replay_drone import (
    ReplayCrtpServer,
    ReplayDigest,
    ReplayDrone,
    ReplayVehicle,
    scan_recording,
)
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.model_stage import ModelConfig
from groundstation.session import Session, SessionConfig
from protocol.log import LogData

RECORD_S = 10.0


class LogDataSink:
    def __init__(self) -> None:
        self.items: list[LogData] = []

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        if isinstance(msg.payload, LogData):
            self.items.append(msg.payload)

    def close(self) -> None:
        pass


class Console:
    """A console on a TCP socket, which pyserial opens as ``socket://``: prints a numbered
    pose line every 50 ms, cut across writes so the serial link's line framing works."""

    def __init__(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.listener.getsockname()[1]}"

    def _run(self) -> None:
        conn, _ = self.listener.accept()
        with conn:
            i = 0
            while not self.stop.wait(0.05):
                line = f"prediction {i} x: {i * 0.01:.2f} y: 1.50 yaw: 0.25\n".encode()
                try:
                    conn.sendall(line[:7])
                    conn.sendall(line[7:])
                except OSError:
                    return
                i += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.listener.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "tour.mcap"
    options = {
        "gap9": Gap9Config(mcl=True, particle_num=256),
        "camera": CameraConfig(image_format="jpeg", width=160, height=120),
    }
    # the NINA drops the TCP client once: the live WifiLink reconnects mid-recording
    faults = "cpx.drop=0.3@6"
    with MockDrone(
        udp_port=0, cpx_port=0, pattern="tour", sim_options=options, faults=faults
    ) as drone:
        host, port = drone.cpx_address
        digest = ReplayDigest()
        logs = LogDataSink()
        console = Console()
        session = Session(
            SessionConfig(
                uri=drone.crtp_uri, wifi=f"{host}:{port}", serial=console.url, output=path
            ),
            sinks=[digest, logs],
        )
        session.start()
        assert session.radio.wait_connected(15), "radio link did not connect to the mock"
        time.sleep(RECORD_S)
        final = session.stop()
        console.close()
    assert sum(final["core"]["decode_errors"].values()) == 0
    return path, digest, logs


def test_the_scan_finds_the_recorded_blocks_and_downlink(recording):
    path, live, _ = recording
    scan = scan_recording(path)
    assert scan.log_blocks() == DEFAULT_LOG_BLOCKS  # the mock's TOC, the default blocks
    assert scan.toc is not None  # the whole TOC was fetched (and is the mock's)
    assert scan.crtp_downlink > 1000
    # the first connection, then the reconnects: the link also "connects" while the NINA
    # still refuses (accept, then close), and records each connection
    assert scan.cpx_connections >= 2


def test_plain_replay_gives_the_live_content_digest(recording):
    path, live, _ = recording
    replayed = ReplayDigest()
    session = Session(SessionConfig(), sinks=[replayed])
    replay_packets(session, path, rate=None, progress=None)
    session.loop.stop()
    assert replayed.counts == live.counts
    assert replayed.hexdigest == live.hexdigest


def test_through_the_mock_at_full_speed_gives_the_live_stream(recording):
    path, live, _ = recording
    replayed = ReplayDigest()
    result = replay_through_mock(path, rate=None, sinks=[replayed])
    core = result.final["core"]
    assert result.drained
    assert result.stats.log_unmapped == 0 and result.stats.cpx_lost == 0
    # the recorded reconnect is replayed as one: the link reconnects, the decoder restarts
    connections = result.scan.cpx_connections
    assert result.stats.cpx_restarts == connections - 1
    assert result.final["links"]["cpx"]["connects"] == connections
    assert replayed.counts["StreamRestart"] == live.counts["StreamRestart"] == connections
    assert sum(core["decode_errors"].values()) == 0 and not core["queue_drops"]
    for kind in ("TofMeasurementFrame", "LogData", "ImageBuffer", "TimeSyncBuffer"):
        assert live.counts[kind] > 0, kind
    assert live.links["serial"].counts["ConsoleLine"] > 50  # the console came along too
    assert replayed.counts == live.counts
    assert replayed.per_link == live.per_link
    assert replayed.hexdigest == live.hexdigest
    # the real links carried it: cflib and the TCP client
    assert result.final["links"]["crtp"]["packets_rx"] >= result.stats.crtp_sent
    assert result.final["links"]["cpx"]["bytes_rx"] == result.stats.cpx_bytes_sent
    assert result.final["links"]["serial"]["bytes_rx"] == result.stats.serial_bytes_sent > 0


def test_through_the_mock_at_the_recorded_pace(recording):
    path, live, _ = recording
    replayed = ReplayDigest()
    result = replay_through_mock(path, rate=4.0, sinks=[replayed])
    assert result.drained
    # paced, not as fast as possible: 10 s at 4x takes at least ~2.5 s of wall time
    assert result.stats.wall_s >= 0.9 * result.stats.duration_s / 4.0
    assert replayed.hexdigest == live.hexdigest


def test_the_model_on_the_ground_sees_the_same_inputs_through_the_mock(recording):
    """The bit-exact model runs on the replayed stream: its poses, particles and HIL
    comparison come out the same through the mock as in the plain replay."""
    path, _, _ = recording
    model = ModelConfig(particle_num=256, seed=13)
    plain = ReplayDigest()
    session = Session(SessionConfig(model=model), sinks=[plain])
    replay_packets(session, path, rate=None, progress=None)
    session.loop.stop()
    mocked = ReplayDigest()
    replay_through_mock(path, rate=None, sinks=[mocked], model=model)
    assert plain.counts["ModelPose"] > 50
    assert mocked.counts == plain.counts
    assert mocked.hexdigest == plain.hexdigest


def test_block_ids_are_remapped_to_the_new_clients_blocks(recording):
    """A client that creates the blocks in the other order gets other ids: the replayed log
    data carries the client's ids, with the recorded values."""
    path, _, live_logs = recording
    logs = LogDataSink()
    with ReplayDrone(path, serial_port=None) as drone:  # no console: not needed here
        host, port = drone.cpx_address
        session = Session(
            SessionConfig(
                uri=drone.crtp_uri,
                wifi=f"{host}:{port}",
                log_blocks=tuple(reversed(DEFAULT_LOG_BLOCKS)),
            ),
            sinks=[logs],
        )
        session.start()
        try:
            assert drone.wait_for_client(20)
            consumer = SessionConsumer(session)
            stats = drone.replay(rate=None, consumer=consumer)
            assert drone.drain(consumer, stats)
        finally:
            session.stop()
    assert stats.log_unmapped == 0
    live_ids = {d.names: d.block_id for d in live_logs.items}
    new_ids = {d.names: d.block_id for d in logs.items}
    assert set(live_ids) == set(new_ids)
    assert live_ids != new_ids  # the ids really were swapped
    assert [(d.names, d.timestamp_ms, d.values) for d in logs.items] == [
        (d.names, d.timestamp_ms, d.values) for d in live_logs.items
    ]


def test_cli_through_mock_prints_the_live_content_digest(recording):
    path, live, _ = recording
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "replay", str(path)]
        + ["--through-mock", "--max", "--digest"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert f"content digest {live.hexdigest}" in out.stdout
    assert "replayed through the mock link" in out.stderr


def test_a_recorded_toc_that_is_not_the_mocks_is_served():
    """A real drone's recording has its own log TOC: the replay drone serves it, so cflib
    finds the recorded variables and creates the recorded blocks with them."""
    toc = (
        LogVariable("stateEstimate", "x", LOG_FLOAT),
        LogVariable("deck", "tofFront", LOG_UINT16),
        LogVariable("gap9", "poseX", LOG_FLOAT),
    )
    with ReplayCrtpServer(ReplayVehicle(), toc=toc, toc_crc=0x5EC0DE) as server:
        blocks = (LogBlockSpec("deck", 100, ("deck.tofFront", "gap9.poseX")),)
        session = Session(SessionConfig(uri=server.uri, log_blocks=blocks))
        session.start()
        try:
            assert session.radio.wait_connected(15)
            deadline = time.monotonic() + 5
            while not server.log_blocks and time.monotonic() < deadline:
                time.sleep(0.02)
            cf = session.radio.crazyflie
            assert cf is not None
            assert cf.log.toc.get_element_by_complete_name("gap9.poseX") is not None
        finally:
            session.stop()
    assert list(server.log_blocks.values()) == [("deck.tofFront", "gap9.poseX")]
