"""Ground detections recorded (/cf/detections/ground) and published (cf/<name>/detections)."""

from __future__ import annotations

import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.reader import make_reader

from groundstation.detector_stage import DetectorStage, GroundDetections
from groundstation.messages import Decoded
from groundstation.packets import Link
from groundstation.recording.recorder import McapRecorder
from groundstation.recording_sink import GROUND_DETECTIONS_TOPIC, RecordingSink
from groundstation.zenoh_bridge.publisher import ZenohPublisher
from protocol.spi import Box, Pose, ResultsFrame
from tests.zenoh_bridge.conftest import Collector, wait_matched

from .conftest import image_msg

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def ground(detector) -> Decoded:
    stage = DetectorStage(detector, synchronous=True)
    (msg,) = stage.on_message(image_msg(4, t_ns=2_000_000_000))
    assert isinstance(msg.payload, GroundDetections) and msg.payload.detections
    return msg


def _empty(ground: Decoded) -> Decoded:
    p = ground.payload
    none = GroundDetections((), p.rows[:0], 5, 5, 1, 256, 256, 1.0, 0.75)
    return Decoded(ground.t_host_ns + 200_000_000, Link.CPX, none, None, None, "detector")


def test_recorded_as_image_annotations_at_the_images_time(tmp_path, ground):
    path = tmp_path / "g.mcap"
    sink = RecordingSink(McapRecorder(path))
    sink.on_message(ground)
    sink.on_message(_empty(ground))  # an image with no box is recorded too
    sink.close()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = summary.schemas
        schema_of = {c.topic: schemas[c.schema_id].name for c in summary.channels.values()
                     if c.schema_id in schemas}  # fmt: skip
        msgs = [(m.log_time, m.data) for _, ch, m in reader.iter_messages()
                if ch.topic == GROUND_DETECTIONS_TOPIC]  # fmt: skip
    assert schema_of[GROUND_DETECTIONS_TOPIC] == "foxglove.ImageAnnotations"
    assert len(msgs) == 2
    first = ImageAnnotations.FromString(msgs[0][1])
    dets = ground.payload.detections
    assert len(first.points) == len(dets) == len(first.texts)
    labels = [t.text.split()[0] for t in first.texts]
    assert labels == [ground.payload.class_name(d.class_id) for d in dets]
    pts = first.points[0].points
    assert pts[0].x == pytest.approx(dets[0].x1) and pts[2].y == pytest.approx(dets[0].y2)
    assert len(ImageAnnotations.FromString(msgs[1][1]).points) == 0
    assert msgs[1][0] - msgs[0][0] == 200_000_000  # log times are the images' host times


def test_published_with_source_ground_next_to_onboard_ones(zenoh_pair, ground):
    bridge, client, _ = zenoh_pair
    got = Collector()
    sub = client.declare_subscriber("cf/g1/**", got)
    pub = ZenohPublisher(bridge, "g1")
    try:
        assert wait_matched(bridge, "cf/g1/detections")
        frame = ResultsFrame((Box(30, 25, 10, 20, 100, 7),) + (Box(0, 0, 0, 0, 0, 0),) * 4,
                             Pose(0.0, 0.0, 0.0))  # fmt: skip
        pub.on_message(Decoded(ground.t_host_ns, Link.CRTP, frame, via="appchannel"))
        pub.on_message(ground)
        assert got.wait("cf/g1/detections", 2)
    finally:
        pub.close()
        sub.undeclare()
    onboard, gnd = got.json("cf/g1/detections")
    assert onboard["source"] == "appchannel" and "frame_id" not in onboard
    assert set(onboard) == {"t", "source", "image_size", "boxes", "t_gap9_us"}
    assert gnd["source"] == "ground" and gnd["image_size"] == 256
    assert gnd["frame_id"] == 4 and gnd["t_gap9_us"] == 1_800_000
    assert set(gnd["boxes"][0]) == set(onboard["boxes"][0])
    d0 = ground.payload.detections[0]
    assert gnd["boxes"][0]["cx"] == pytest.approx(d0.cx) and gnd["boxes"][0]["class_id"] == 7
    assert gnd["t"] == pytest.approx(pub.t_of(ground))
