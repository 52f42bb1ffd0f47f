"""ZenohPublisher over real zenoh on loopback: keys, payloads, the pose rate."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import zenoh

from groundstation.messages import (
    Decoded,
    HilDivergence,
    ModelParticles,
    ModelPose,
    OnboardPose,
    Status,
)
from groundstation.packets import Link
from groundstation.zenoh_bridge.config import config_dict, loopback_config
from groundstation.zenoh_bridge.publisher import KEYS, ZenohPublisher
from protocol.log import LogData
from protocol.spi import Box, Odometry, Pose, ResultsFrame, TofMeasurementFrame
from protocol.streamer import ImageBuffer, ImageFormat

from .conftest import Collector, wait_matched

pytestmark = pytest.mark.timeout(60)


def _msg(payload: object, t_ns: int | None = None, **kw: object) -> Decoded:
    return Decoded(time.monotonic_ns() if t_ns is None else t_ns, Link.CRTP, payload, **kw)


def test_default_config_is_loopback_with_scouting_off():
    d = config_dict()
    assert d["mode"] == "peer"
    assert d["listen"] == {"endpoints": ["tcp/127.0.0.1:7447"]}
    assert d["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    conf = loopback_config(listen=[], connect=["tcp/127.0.0.1:7447"])
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == []


def test_pose_arrives_at_5hz_or_more_between_slow_model_updates(zenoh_pair):
    bridge, client, _ = zenoh_pair
    got = Collector()
    sub = client.declare_subscriber("cf/cf/**", got)
    pub = ZenohPublisher(bridge, "cf", pose_rate_hz=5.0)
    try:
        assert wait_matched(bridge, "cf/cf/pose")
        t_start = time.monotonic()
        # the model updates only at 2 Hz here; the publisher must fill in to >= 5 Hz
        for k in range(6):
            pub.on_message(_msg(ModelPose(1.0 + k, -2.0, 0.5, "predict", 1000 + k)))
            time.sleep(0.5)
        t_end = time.monotonic()
    finally:
        pub.close()
        sub.undeclare()
    poses = [(t, json.loads(p)) for t, _, p, _, _ in got.on("cf/cf/pose") if t >= t_start]
    stamps = [t for t, _ in poses]
    assert (len(stamps) - 1) / (stamps[-1] - stamps[0]) >= 5.0
    assert max(b - a for a, b in zip(stamps, stamps[1:], strict=False)) <= 0.25
    assert stamps[-1] > t_end - 0.6
    fresh = [b for _, b in poses if not b.get("repeat")]
    assert [b["x"] for b in fresh] == [1.0 + k for k in range(6)]
    first = fresh[0]
    assert set(first) >= {"t", "x", "y", "yaw", "frame"}
    assert first["frame"] == "map" and first["yaw"] == 0.5 and first["tick_ms"] == 1000
    assert abs(first["t"] - time.time()) < 60  # epoch seconds
    enc = {e for _, _, _, _, e in got.on("cf/cf/pose")}
    assert enc == {"application/json"}


def test_pose_not_repeated_while_disconnected(zenoh_pair):
    bridge, client, _ = zenoh_pair
    got = Collector()
    sub = client.declare_subscriber("cf/d1/pose", got)
    pub = ZenohPublisher(bridge, "d1", connected=lambda: False)
    try:
        assert wait_matched(bridge, "cf/d1/pose")
        pub.on_message(_msg(ModelPose(1.0, 2.0, 0.0, "init")))
        # delivery is asynchronous (slow on a loaded machine): the fresh pose first, then
        # four repeat periods in which nothing more may come
        assert got.wait("cf/d1/pose", 1, timeout=5.0)
        time.sleep(0.8)
    finally:
        pub.close()
        sub.undeclare()
    assert len(got.on("cf/d1/pose")) == 1


def test_every_key_and_payload(zenoh_pair):
    bridge, client, _ = zenoh_pair
    got = Collector()
    sub = client.declare_subscriber("cf/drone7/**", got)
    pub = ZenohPublisher(bridge, "drone7", particles_rate_hz=100.0)
    try:
        for key in ("odometry", "particles"):
            assert wait_matched(bridge, f"cf/drone7/{key}")
        names = tuple(f"stateEstimate.{n}" for n in ("x", "y", "z", "roll", "pitch", "yaw"))
        pub.on_message(_msg(LogData(1, 5, names, (0.5, -0.25, 0.4, 90.0, -45.0, 180.0)),
                            tick_ms=5))  # fmt: skip
        pub.on_message(_msg(LogData(2, 5, ("pm.vbat", "radio.rssi", "supervisor.info"),
                                    (3.9, 40, 0x0019))))  # fmt: skip
        ranges = tuple(range(100, 188))
        ranges = (0,) + ranges[1:]
        pub.on_message(_msg(TofMeasurementFrame(77, Odometry(1, 2, 0.3, 0, 0, 10), ranges)))
        empty = Box(0, 0, 0, 0, -128, 0)
        boxes = (Box(30, 31, 10, 12, 100, 4),) + (empty,) * 4
        pub.on_message(_msg(ResultsFrame(boxes, Pose(1.5, 2.5, 0.1)), via="appchannel"))
        pub.on_message(_msg(OnboardPose(1.5, 2.5, 0.1, "results")))
        image = ImageBuffer(4, 2, 1, ImageFormat.RAW_BAYER_BGGR, 9, 123456, 100, 1000, bytes(8))
        pub.on_message(Decoded(time.monotonic_ns(), Link.CPX, image, via="streamer"))
        parts = np.arange(40, dtype=np.float32).reshape(10, 4)
        pub.on_message(_msg(ModelParticles(parts)))
        pub.on_message(_msg(HilDivergence(3, 0.0, 0.0, 0.0, True, None)))
        pub.on_message(_msg(Status({"packets": {"crtp/rx": 5}})))
        assert got.wait("cf/drone7/status", 2)
        assert got.wait("cf/drone7/hil/divergence")
    finally:
        pub.close()
        sub.undeclare()
    keys = {k for _, k, _, _, _ in got.samples}
    assert keys == {f"cf/drone7/{k}" for k in KEYS if k != "pose"}

    (odo,) = got.json("cf/drone7/odometry")
    assert (odo["x"], odo["y"], odo["z"]) == (0.5, -0.25, 0.4)
    assert odo["roll"] == pytest.approx(math.pi / 2)  # the log's degrees -> radians
    assert odo["pitch"] == pytest.approx(-math.pi / 4)
    assert odo["yaw"] == pytest.approx(math.pi)
    assert odo["tick_ms"] == 5

    (tof,) = got.json("cf/drone7/tof")
    assert tof["tick_ms"] == 77
    assert tof["front"][0][0] is None  # 0 mm = invalid zone
    assert tof["front"][0][1] == pytest.approx(0.101)
    assert tof["front"][7][7] == pytest.approx(0.163)
    assert tof["right"][0] == pytest.approx(0.164) and tof["left"][7] == pytest.approx(0.187)

    (det,) = got.json("cf/drone7/detections")
    assert len(det["boxes"]) == 1
    box = det["boxes"][0]
    assert box["class"] == "table" and box["class_id"] == 4
    assert box["cx"] == pytest.approx(30 * 4.14939484, rel=1e-6)

    (onb,) = got.json("cf/drone7/onboard/pose")
    assert onb["frame"] == "map" and onb["x"] == 1.5 and onb["source"] == "results"

    ((_, _, pixels, att, enc),) = got.on("cf/drone7/image")
    meta = json.loads(att)
    assert pixels == bytes(8)
    assert meta["width"] == 4 and meta["height"] == 2 and meta["format"] == "raw_bayer_bggr"
    assert meta["frame_id"] == 9 and meta["size"] == 8
    assert enc == "application/octet-stream"

    ((_, _, raw, att, _),) = got.on("cf/drone7/particles")
    meta = json.loads(att)
    assert meta["n"] == 10 and meta["fields"] == ["x", "y", "yaw", "w"]
    assert np.array_equal(np.frombuffer(raw, dtype=meta["dtype"]).reshape(-1, 4), parts)

    (hil,) = got.json("cf/drone7/hil/divergence")
    assert hil["frame_index"] == 3 and hil["bit_exact"] is True

    statuses = got.json("cf/drone7/status")
    assert statuses[0]["drone"]["vbat"] == pytest.approx(3.9, rel=1e-6)
    assert statuses[0]["drone"]["flying"] is True and statuses[0]["drone"]["can_fly"] is True
    assert statuses[-1]["counters"] == {"packets": {"crtp/rx": 5}}


def test_particles_are_rate_limited(zenoh_pair):
    bridge, client, _ = zenoh_pair
    got = Collector()
    sub = client.declare_subscriber("cf/cf/particles", got)
    pub = ZenohPublisher(bridge, particles_rate_hz=2.0)
    try:
        assert wait_matched(bridge, "cf/cf/particles")
        parts = np.zeros((8, 4), dtype=np.float32)
        for _ in range(15):  # 15 updates in ~0.75 s at 20 Hz
            pub.on_message(_msg(ModelParticles(parts)))
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        pub.close()
        sub.undeclare()
    assert 1 <= len(got.on("cf/cf/particles")) <= 2


def test_bad_name_is_refused(zenoh_pair):
    bridge, _, _ = zenoh_pair
    with pytest.raises(Exception, match="invalid name"):
        ZenohPublisher(bridge, "a/b")


def test_session_with_scouting_off_sees_nobody_without_endpoints():
    # Two sessions with no endpoints in common must not find each other (no scouting).
    a = zenoh.open(loopback_config(listen=[]))
    b = zenoh.open(loopback_config(listen=[]))
    try:
        time.sleep(0.5)
        assert list(a.info.peers_zid()) == []
        assert list(b.info.peers_zid()) == []
    finally:
        a.close()
        b.close()
