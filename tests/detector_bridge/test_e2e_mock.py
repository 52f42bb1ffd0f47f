"""End to end: the mock drone streams rendered camera images over CPX/TCP into a Session
with the ground detector; its detections land in the MCAP file and feed the model."""

from __future__ import annotations

import argparse

import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.reader import make_reader

from groundstation.detector_stage import add_detector_arguments, detector_stages
from groundstation.mock.drone import MockDrone
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.model_stage import ModelConfig
from groundstation.recording_sink import GROUND_DETECTIONS_TOPIC
from groundstation.session import Session, SessionConfig
from onboard_model.map import CLASS_NAMES

from .conftest import wait_for

pytestmark = pytest.mark.timeout(90)


def test_mock_images_over_cpx_give_recorded_ground_detections(tmp_path, detector):
    parser = argparse.ArgumentParser()
    add_detector_arguments(parser)
    args = parser.parse_args(["--detector", "ground"])
    det = detector_stages(args, detector=detector)
    options = {
        "gap9": Gap9Config(mcl=False),  # the drone's own MCL is not under test here
        # facing the lab's first objects from the tour's start (take-off at (-1, 0.2))
        "camera": CameraConfig(object_style="patches"),
    }
    out = tmp_path / "ground.mcap"
    with MockDrone(udp_port=0, cpx_port=0, pattern="tour", sim_options=options) as drone:
        host, port = drone.cpx_address
        cfg = SessionConfig(wifi=f"{host}:{port}", output=out,
                            model=det.model_config(ModelConfig(particle_num=256)))  # fmt: skip
        session = Session(cfg, sinks=det.sinks, processors=det.processors)
        det.attach(session.loop, session.model)
        assert session.model is not None and session.model.config.fuse_results is False
        session.start()
        try:
            stage = det.stage
            assert stage is not None
            assert wait_for(lambda: stage.counters.boxes >= 3 and stage.counters.fused >= 3, 40.0)
        finally:
            session.stop()
    summary = stage.summary()
    assert summary["inferred"] >= 3 and summary["errors"] == 0
    assert summary["frames_in"] == summary["submitted"] + summary["dropped"]
    with out.open("rb") as f:
        reader = make_reader(f)
        image_times = set()
        ground = []
        for _, channel, message in reader.iter_messages():
            if channel.topic == "/cf/image/raw":
                image_times.add(message.log_time)
            elif channel.topic == GROUND_DETECTIONS_TOPIC:
                ground.append((message.log_time, ImageAnnotations.FromString(message.data)))
    # every result was recorded, but for one still in flight when the loop stopped
    assert summary["inferred"] - 1 <= len(ground) <= summary["inferred"]
    # each result sits at its image's log time, and names the mock's classes
    assert {t for t, _ in ground} <= image_times
    labels = [t.text.split()[0] for _, a in ground for t in a.texts]
    assert len(labels) == summary["boxes"] and set(labels) <= set(CLASS_NAMES)
