"""The model in the loop: golden inputs sent as raw app-channel packets through the core loop
give the firmware's own predictions, bit for bit; RESULTS frames drive the HIL comparison."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.core import CoreLoop
from groundstation.messages import Decoded, HilDivergence, ModelPose, OnboardPose
from groundstation.model_stage import ModelConfig, ModelStage, occupied_boxes
from groundstation.packets import Direction, Link, RawPacket
from onboard_model.mcl import OnboardMcl, detection_rows_from_results, offline_schedule
from protocol import appchannel, spi

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def load(name):
    with np.load(GOLDEN / name) as d:
        return {k: np.array(d[k]) for k in d.files}


def app_packets(frame: bytes, seq: int, t_ns: int) -> list[RawPacket]:
    return [
        RawPacket(t_ns + i, Link.CRTP, Direction.RX, bytes([0xD2]) + frag)
        for i, frag in enumerate(appchannel.fragment_message(frame, seq))
    ]


def test_raw_app_channel_stream_reproduces_the_firmware_predictions_bit_exactly():
    inputs, trace = load("seq_b.inputs.npz"), load("seq_b.trace.npz")
    stage = ModelStage.create(
        config=ModelConfig(particle_num=int(trace["particle_num"]), seed=int(trace["seed"]))
    )
    loop = CoreLoop(processors=[stage])
    mm = np.rint(inputs["scan"][:, 1:].astype(np.float64) * 1000.0).astype(int)
    poses: list[tuple[float, float, float]] = []
    for n, (kind, i) in enumerate(offline_schedule(inputs)):
        t_ns = (n + 1) * 70_000_000
        if kind == "tof":
            od = inputs["odom"][i]
            frame = spi.TofMeasurementFrame(
                int(od[0]), spi.Odometry(*(float(v) for v in od[1:7])), tuple(int(v) for v in mm[i])
            )
            for pkt in app_packets(frame.encode(), n & 0xFF, t_ns):
                out = loop.process(pkt)
                poses += [
                    (m.payload.x, m.payload.y, m.payload.yaw)
                    for m in out
                    if isinstance(m.payload, ModelPose)
                ]
        else:
            row = inputs["detections"][i]
            k = int(row[1])
            msg = Decoded(t_ns, Link.CRTP, None)
            out = stage.fuse_detections(msg, row[2 : 2 + 6 * k].reshape(k, 6), float(row[0]))
            poses += [
                (m.payload.x, m.payload.y, m.payload.yaw)
                for m in out
                if isinstance(m.payload, ModelPose)
            ]
    has = trace["event_has_pred"]
    assert sum(loop.decode_errors.values()) == 0
    got = np.array(poses, dtype=np.float32)
    # last prediction of the run equals the firmware's last prediction bit for bit
    assert got[-1].tobytes() == trace["event_pred"][-1].tobytes()
    # every model pose is one of the firmware's predictions, in order (a frame that
    # predicts and corrects reports only its last prediction)
    want = trace["event_pred"][has]
    j = 0
    for p in got:
        while j < len(want) and want[j].tobytes() != p.tobytes():
            j += 1
        assert j < len(want), "a model pose the firmware never computed"
    assert stage.updates == len(poses)


def test_results_frames_are_fused_and_compared_with_the_onboard_pose():
    rng = np.random.default_rng(3)
    onboard = OnboardMcl(particle_num=256, seed=7)
    stage = ModelStage.create(config=ModelConfig(particle_num=256, seed=7))
    perturbed = ModelStage.create(config=ModelConfig(particle_num=256, seed=8))
    loop = CoreLoop(processors=[stage])
    other = CoreLoop(processors=[perturbed])
    ranges = tuple(int(v) for v in rng.integers(300, 3000, 88))
    boxes = np.zeros((5, 6), np.int8)
    boxes[0] = (30, 20, 10, 12, 60, 7)  # drawers, centre (124, 83) px
    boxes[1] = (40, 22, 6, 10, 40, 1)  # a door
    seq = 0
    divergences, other_div, onboard_poses = [], [], []
    for k in range(12):
        od = spi.Odometry(0.05 * k, 0.02 * k, 0.9, 0.0, 0.0, 0.01 * k)
        tof = spi.TofMeasurementFrame(1000 + 66 * k, od, ranges)
        onboard.on_tof(tof.tick_ms, od.as_tuple(), ranges)
        stream = app_packets(tof.encode(), seq, k * 10**8)
        seq += 1
        if k % 3 == 2:  # the GAP9 fuses its boxes, then answers RESULTS with its pose
            onboard.on_detections(0.0, detection_rows_from_results(occupied_boxes(boxes)))
            x, y, yaw = onboard.prediction
            res = spi.ResultsFrame(tuple(spi.Box(*map(int, b)) for b in boxes), spi.Pose(x, y, yaw))
            stream += app_packets(res.encode(), seq, k * 10**8 + 50)
            seq += 1
        for pkt in stream:
            for m in loop.process(pkt):
                if isinstance(m.payload, HilDivergence):
                    divergences.append(m.payload)
                elif isinstance(m.payload, OnboardPose):
                    onboard_poses.append(m.payload)
            other_div += [
                m.payload for m in other.process(pkt) if isinstance(m.payload, HilDivergence)
            ]
    assert [(p.x, p.y) for p in onboard_poses[-1:]] == [onboard.prediction[:2]]
    assert len(divergences) == 4
    assert all(d.bit_exact for d in divergences)
    assert stage.first_divergent_frame is None and stage.bit_exact_results == 4
    # a model with another seed is caught at the very first RESULTS frame
    assert not other_div[0].bit_exact and perturbed.first_divergent_frame == 0
