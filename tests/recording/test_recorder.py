"""McapRecorder: files checked with the plain mcap reader and decoded with the Foxglove
protobuf classes (and mcap-protobuf-support's dynamic decoder), not with our own reader."""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording import (
    RAW_ENCODINGS,
    RAW_TOPICS,
    Box,
    ClockAnchor,
    McapRecorder,
    iter_raw_packets,
    scan,
)
from onboard_model.map import SemanticMap

ANCHOR = ClockAnchor(monotonic_ns=5_000_000_000, epoch_ns=1_700_000_000_000_000_000)
T0 = 6_000_000_000  # a host monotonic time after the anchor

KINDS = [(Link.CRTP, Direction.RX), (Link.CRTP, Direction.TX), (Link.CPX, Direction.RX),
         (Link.CPX, Direction.TX), (Link.SERIAL, Direction.RX)]  # fmt: skip


def read_all(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return summary, messages, metadata


def random_packets(n: int, seed: int) -> list[RawPacket]:
    rng = np.random.default_rng(seed)
    t = T0
    out = []
    for _ in range(n):
        t += int(rng.integers(0, 3_000_000))
        link, direction = KINDS[int(rng.integers(len(KINDS)))]
        data = rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        out.append(RawPacket(t, link, direction, data))
    return out


def test_raw_channels_with_the_plain_reader(tmp_path: Path) -> None:
    path = tmp_path / "raw.mcap"
    packets = random_packets(3000, seed=1)
    with McapRecorder(path, anchor=ANCHOR) as rec:
        for p in packets:
            rec.write_raw(p)
    summary, messages, metadata = read_all(path)
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(RAW_TOPICS) <= set(topics)
    for topic, (link, direction) in RAW_TOPICS.items():
        ch = topics[topic]
        assert ch.schema_id == 0
        assert ch.message_encoding == RAW_ENCODINGS[link]
        assert ch.metadata == {"link": str(link), "direction": str(direction)}
        expected = sum(1 for p in packets if p.topic == topic)
        assert summary.statistics.channel_message_counts.get(ch.id, 0) == expected
    assert len(messages) == len(packets)
    for (_schema, channel, msg), p in zip(messages, packets, strict=True):
        assert channel.topic == p.topic
        assert msg.publish_time == p.t_host_ns
        assert msg.log_time == ANCHOR.epoch_ns + (p.t_host_ns - ANCHOR.monotonic_ns)
        assert msg.data == p.data
    rec_meta = metadata["cf-groundstation.recording"]
    assert int(rec_meta["anchor_monotonic_ns"]) == ANCHOR.monotonic_ns
    assert int(rec_meta["anchor_epoch_ns"]) == ANCHOR.epoch_ns
    # zstd chunks
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(0, 10**12),
            st.sampled_from(KINDS),
            st.binary(max_size=300),
        ),
        max_size=60,
    )
)
def test_raw_round_trip_is_exact(tmp_path_factory, items) -> None:
    path = tmp_path_factory.mktemp("rt") / "rt.mcap"
    packets = [RawPacket(T0 + t, k[0], k[1], d) for t, k, d in items]
    with McapRecorder(path, anchor=ANCHOR, chunk_size=512, background_flush=False) as rec:
        for p in packets:
            rec.write_raw(p)
    back = list(iter_raw_packets(path))
    # Log-time order, ties in write order: exactly a stable sort of what was written.
    assert back == sorted(packets, key=lambda p: p.t_host_ns)
    assert list(iter_raw_packets(path, log_time_order=False)) == packets
    assert all(type(p.link) is Link and type(p.direction) is Direction for p in back)


def test_overlapping_chunks_come_back_in_log_time_order(tmp_path: Path) -> None:
    # Two writers whose stamps interleave, tiny chunks: chunk time ranges overlap.
    path = tmp_path / "overlap.mcap"
    a = [
        RawPacket(T0 + 2 * i * 1_000_000, Link.CRTP, Direction.RX, bytes([i % 256]))
        for i in range(500)
    ]
    b = [RawPacket(T0 + (2 * i + 1) * 1_000_000, Link.CPX, Direction.RX, bytes([i % 7])) for i in range(500)]  # fmt: skip
    with McapRecorder(path, anchor=ANCHOR, chunk_size=300, background_flush=False) as rec:
        for i in range(0, 500, 50):
            for p in a[i : i + 50]:
                rec.write_raw(p)
            for p in b[i : i + 50]:
                rec.write_raw(p)
    summary, _, _ = read_all(path)
    assert len(summary.chunk_indexes) > 10
    back = list(iter_raw_packets(path))
    assert back == sorted(a + b, key=lambda p: p.t_host_ns)
    # Time window and link filter.
    window = list(iter_raw_packets(path, start=0.1, end=0.3, links=[Link.CPX]))
    first = min(p.t_host_ns for p in a + b)
    expected = [p for p in b if 100_000_000 <= p.t_host_ns - first < 300_000_000]
    assert window == expected and window


@dataclass(frozen=True)
class Divergence:
    dx: float
    link: Link
    rows: np.ndarray


def test_decoded_channels_decode_with_foxglove(tmp_path: Path) -> None:
    path = tmp_path / "decoded.mcap"
    grid = np.zeros((20, 30), dtype=np.uint16)
    grid[:, :] = 1
    grid[0, 0] = 1 << 2  # top-left cell: class 1 (door), occupied
    edt = np.full((20, 30), 200, dtype=np.uint8)
    smap = SemanticMap(grid=grid, edt=edt, resolution=0.05, origin_x=-1.0, origin_y=-0.5)
    pts = np.array([[0.5, 0.0, 0.1], [1.0, -0.2, 0.0]], dtype=np.float32)
    jpeg = b"\xff\xd8\xff" + bytes(range(200)) + b"\xff\xd9"
    with McapRecorder(path, anchor=ANCHOR) as rec:
        t = T0
        rec.write_pose("/model/pose", t, 1.5, -2.0, math.pi / 2)
        rec.write_pose("/cf/onboard/pose", t, 1.0, 2.0, 0.0)
        rec.write_odometry(t, 0.1, 0.2, 0.3, 0.0, 0.0, 1.0, velocity=(1.0, 0.0, 0.0))
        rec.write_tof_points(t, pts, extra={"range": np.array([0.51, 1.02])})
        rec.write_image(t, jpeg)
        rec.write_image(t, bytes(4 * 3 * 2), width=4, height=3, encoding="mono16")
        rec.write_detections(t, [Box(10, 20, 50, 60, "door", 0.9)])
        rec.write_particles(t, np.arange(5.0), np.zeros(5), np.zeros(5), np.full(5, 0.2))
        rec.write_map(smap)
        rec.write_tf(t, "map", "base_link", 1.0, 2.0, 0.5, yaw=0.25)
        rec.write_json("/status", t, {"drops": {"crtp": 2}, "rate": np.float32(1.5)})
        rec.write_json("/hil/divergence", t, Divergence(0.01, Link.CRTP, np.arange(2)))
    summary, messages, metadata = read_all(path)
    by_topic = {}
    for schema, channel, msg in messages:
        by_topic.setdefault(channel.topic, []).append((schema, channel, msg))
    expect = {
        "/model/pose": PoseInFrame,
        "/cf/onboard/pose": PoseInFrame,
        "/cf/odometry": Odometry,
        "/cf/tof": PointCloud,
        "/cf/image": CompressedImage,
        "/cf/image/raw": RawImage,
        "/cf/detections": ImageAnnotations,
        "/model/particles": PointCloud,
        "/map": Grid,
        "/tf": FrameTransforms,
    }
    decoded = {}
    for topic, cls in expect.items():
        ((schema, channel, msg),) = by_topic[topic]
        assert channel.message_encoding == "protobuf"
        assert schema.encoding == "protobuf" and schema.name == cls.DESCRIPTOR.full_name
        decoded[topic] = cls.FromString(msg.data)
        assert msg.publish_time == T0 or topic == "/map"
    epoch = ANCHOR.to_epoch_ns(T0)
    pose = decoded["/model/pose"]
    assert pose.frame_id == "map"
    assert pose.timestamp.seconds * 10**9 + pose.timestamp.nanos == epoch
    assert (pose.pose.position.x, pose.pose.position.y) == (1.5, -2.0)
    q = pose.pose.orientation
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(math.pi / 2)
    odo = decoded["/cf/odometry"]
    assert odo.frame_id == "odom" and odo.body_frame_id == "base_link"
    assert odo.pose.position.z == pytest.approx(0.3) and odo.linear_velocity.x == 1.0
    tof = decoded["/cf/tof"]
    assert [f.name for f in tof.fields] == ["x", "y", "z", "range"] and tof.point_stride == 16
    cloud = np.frombuffer(tof.data, dtype="<f4").reshape(-1, 4)
    np.testing.assert_array_equal(cloud[:, :3], pts)
    np.testing.assert_allclose(cloud[:, 3], [0.51, 1.02], rtol=1e-6)
    assert decoded["/cf/image"].data == jpeg and decoded["/cf/image"].format == "jpeg"
    raw = decoded["/cf/image/raw"]
    assert (raw.width, raw.height, raw.encoding, raw.step) == (4, 3, "mono16", 8)
    det = decoded["/cf/detections"]
    assert len(det.points) == 1 and len(det.points[0].points) == 4
    assert det.texts[0].text == "door 0.90"
    part = decoded["/model/particles"]
    assert [f.name for f in part.fields] == ["x", "y", "z", "yaw", "weight"]
    cells = np.frombuffer(part.data, dtype="<f4").reshape(-1, 5)
    np.testing.assert_array_equal(cells[:, 0], np.arange(5.0))
    g = decoded["/map"]
    assert g.column_count == 30 and g.cell_stride == 5 and len(g.data) == 20 * 30 * 5
    # Grid row 0 is the bottom of the plan: the map's top-left cell is the last row's first.
    last_row = np.frombuffer(g.data, dtype=np.uint8).reshape(20, 30, 5)[19, 0]
    assert struct.unpack("<H", bytes(last_row[:2]))[0] == 1 << 2
    assert last_row[3] == 0 and last_row[4] == 2  # occupied, class 1 (+1)
    # The corner is half a cell below-left of the bottom-left cell centre.
    cx, cy = smap.cell_to_world(0, smap.max_y - 1)
    assert g.pose.position.x == pytest.approx(cx - 0.025)
    assert g.pose.position.y == pytest.approx(cy - 0.025)
    tf = decoded["/tf"].transforms[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "base_link")
    assert tf.translation.z == 0.5
    (_, status_ch, status_msg) = by_topic["/status"][0]
    assert status_ch.message_encoding == "json" and status_ch.schema_id == 0
    assert json.loads(status_msg.data) == {"drops": {"crtp": 2}, "rate": 1.5}
    assert json.loads(by_topic["/hil/divergence"][0][2].data) == {
        "dx": 0.01,
        "link": "crtp",
        "rows": [0, 1],
    }
    assert metadata["map"]["id"] == smap.sha256
    # The schemas are self-contained: mcap-protobuf-support decodes every channel from them.
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = 0
        for _schema, channel, _msg, obj in reader.iter_decoded_messages(topics=list(expect)):
            assert type(obj).DESCRIPTOR.full_name == expect[channel.topic].DESCRIPTOR.full_name
            n += 1
    assert n == len(expect)


def test_metadata_records(tmp_path: Path) -> None:
    path = tmp_path / "meta.mcap"
    with McapRecorder(path, anchor=ANCHOR, metadata={"links": {"radio": "udp://127.0.0.1"}}) as rec:
        rec.add_metadata("firmware", {"protocol_version": 8, "git": "abc123", "dirty": False})
        rec.add_metadata("model", {"particles": 4096, "profile": "intended", "seed": [1, 2]})
    _, _, metadata = read_all(path)
    assert metadata["links"] == {"radio": "udp://127.0.0.1"}
    assert metadata["firmware"] == {"protocol_version": "8", "git": "abc123", "dirty": "false"}
    assert json.loads(metadata["model"]["seed"]) == [1, 2]


def test_a_topic_keeps_its_type(tmp_path: Path) -> None:
    with McapRecorder(tmp_path / "t.mcap", anchor=ANCHOR) as rec:
        rec.write_pose("/model/pose", T0, 0, 0, 0)
        with pytest.raises(ValueError):
            rec.write_json("/model/pose", T0, {})
        with pytest.raises(ValueError):
            rec.write_image(T0, b"x", topic="/model/pose")
    with pytest.raises(RuntimeError):
        rec.write_raw(RawPacket(T0, Link.CRTP, Direction.RX, b""))
    assert rec.closed and rec.bytes_written == (tmp_path / "t.mcap").stat().st_size


def test_flushed_chunks_are_on_disk_before_close(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path, anchor=ANCHOR, background_flush=False)
    try:
        for i in range(100):
            rec.write_raw(RawPacket(T0 + i, Link.CRTP, Direction.RX, bytes([i])))
        rec.flush()
        result = scan(path)  # the file as another process sees it now
        assert not result.complete and result.messages == 100 and result.chunks_ok == 1
    finally:
        rec.close()


def test_background_flusher_closes_chunks_without_writes(tmp_path: Path) -> None:
    path = tmp_path / "idle.mcap"
    with McapRecorder(path, anchor=ANCHOR, flush_interval_s=0.1) as rec:
        rec.write_raw(RawPacket(T0, Link.SERIAL, Direction.RX, b"hello\n"))
        deadline = time.monotonic() + 10.0
        while scan(path).messages == 0:
            assert time.monotonic() < deadline, "the idle chunk was never flushed"
            time.sleep(0.05)
        assert rec.flushes >= 1


def test_concurrent_writers(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    per_thread = 2000
    with McapRecorder(path, anchor=ANCHOR, chunk_size=4096, flush_interval_s=0.05) as rec:

        def work(k: int) -> None:
            link, direction = KINDS[k]
            for i in range(per_thread):
                rec.write_raw(RawPacket(T0 + i, link, direction, struct.pack("<HI", k, i)))
                if i % 100 == 0:
                    rec.write_json("/status", T0 + i, {"k": k, "i": i})

        threads = [threading.Thread(target=work, args=(k,)) for k in range(len(KINDS))]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    summary, messages, _ = read_all(path)
    seen: dict[int, list[int]] = {}
    for _s, channel, msg in messages:
        if channel.topic.startswith("/raw/"):
            k, i = struct.unpack("<HI", msg.data)
            assert channel.topic == "/raw/{}/{}".format(*KINDS[k])
            seen.setdefault(k, []).append(i)
    # Every thread's packets, each exactly once and in that thread's order.
    assert {k: v for k, v in seen.items()} == {
        k: list(range(per_thread)) for k in range(len(KINDS))
    }
    assert summary.statistics.message_count == len(KINDS) * (per_thread + per_thread // 100)
