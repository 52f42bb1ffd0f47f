"""The live driver: intended == offline under the documented mapping; the deployed profile."""

from pathlib import Path

import numpy as np
import pytest

from onboard_model.mcl import (
    OnboardMcl,
    detection_rows_from_results,
    live_frames,
    offline_schedule,
)

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def _load(name):
    with np.load(GOLDEN / name) as d:
        return {k: np.array(d[k]) for k in d.files}


def feed_live(model, inputs, label_rows=True):
    """Feed offline inputs as live frames in the documented order (docs/onboard-model.md)."""
    mm = np.rint(inputs["scan"][:, 1:].astype(np.float64) * 1000.0).astype(np.int64)
    events = []
    for kind, i in offline_schedule(inputs):
        if kind == "tof":
            events += model.on_tof(int(inputs["odom"][i, 0]), inputs["odom"][i, 1:7], mm[i])
        else:
            row = inputs["detections"][i]
            n = int(row[1])
            boxes = row[2 : 2 + 6 * n].reshape(n, 6)
            events += model.on_detections(float(row[0]), boxes, det_row=i if label_rows else None)
    return events


@pytest.mark.parametrize("name", ["seq_b", "seq_a"])
def test_live_intended_reproduces_the_offline_trace(name):
    inputs = _load(f"{name}.inputs.npz")
    trace = _load(f"{name}.trace.npz")
    # the mm conversion is lossless on these data: float32(mm) / 1000.0f gives the metres back
    mm = np.rint(inputs["scan"][:, 1:].astype(np.float64) * 1000.0)
    assert (mm.astype(np.float32) / np.float32(1000)).tobytes() == inputs["scan"][:, 1:].tobytes()
    model = OnboardMcl(particle_num=int(trace["particle_num"]), seed=int(trace["seed"]))
    events = [model.init_event] + feed_live(model, inputs)
    assert len(events) == len(trace["event_kind"])
    # the packaged helper produces the same stream
    again = OnboardMcl(particle_num=int(trace["particle_num"]), seed=int(trace["seed"]))
    via_helper = [again.init_event]
    for frame in live_frames(inputs):
        via_helper += again.feed(frame)
    assert [(e.kind, e.row, e.det_row, e.rng) for e in via_helper] == [
        (e.kind, e.row, e.det_row, e.rng) for e in events
    ]
    assert via_helper[-1].sha256() == events[-1].sha256()
    for e, ev in enumerate(events):
        assert (ev.row, ev.det_row, ev.rng) == (
            trace["event_row"][e],
            trace["event_det_row"][e],
            trace["event_rng"][e],
        ), e
        if e in set(trace["checkpoint_event_idx"].tolist()) or e == len(events) - 1:
            assert ev.sha256() == trace["event_sha256"][e], e
    assert np.array(model.prediction, np.float32).tobytes() == trace["event_pred"][-1].tobytes()


def test_offline_schedule_skips_early_detection_rows():
    inputs = _load("seq_a.inputs.npz")
    trace = _load("seq_a.trace.npz")
    sched = offline_schedule(inputs)
    fused = [
        (i_prev, d) for (k0, i_prev), (k1, d) in zip(sched, sched[1:], strict=False) if k1 == "det"
    ]
    want = [(r, int(trace["row_fused"][r])) for r in np.flatnonzero(trace["row_fused"] >= 0)]
    assert fused == want
    assert fused[0][1] == 2  # rows 0 and 1 are stamped before the first scan


def _frame(z=0.9, x=0.0, y=0.0, yaw=0.0, roll=0.0):
    return [x, y, z, roll, 0.0, yaw]


def test_live_predict_and_correct_in_intended():
    model = OnboardMcl(particle_num=64, seed=3)
    ranges = [1500] * 88
    assert model.on_tof(0, _frame(z=0.2), ranges) == []  # below the gate, fusion not yet > 2
    assert model.on_tof(66, _frame(z=0.9), ranges) == []  # first gated row: p_prev only
    ev = model.on_tof(133, _frame(z=0.9, x=0.2), ranges)
    assert [e.kind for e in ev] == ["predict"]
    assert ev[0].cmd[0] == pytest.approx(0.2, abs=1e-6)
    fused = model.on_detections(150.0, np.zeros((0, 6), np.float32))
    assert [e.kind for e in fused] == ["fuse", "resample"]
    assert fused[0].aux == 0
    ev = model.on_tof(200, _frame(z=0.9, x=0.2), ranges)
    assert [e.kind for e in ev] == ["correct", "resample"]  # step == 1 and fusion == 3
    assert ev[0].aux == 0  # no masked beams at 1.5 m


def test_deployed_height_gate_reads_roll_and_correct_never_runs():
    model = OnboardMcl(particle_num=64, seed=3, profile="deployed")
    assert model.init_event.prediction is None and model.prediction == (0.0, 0.0, 0.0)
    ranges = [1500] * 88
    kinds = []
    for t in range(10):  # level flight at a good height: roll 0 keeps the gate shut
        kinds += [e.kind for e in model.on_tof(t * 66, _frame(z=0.9, x=0.2 * t), ranges)]
        if t % 3 == 2:
            kinds += [e.kind for e in model.on_detections(t * 66.0, np.zeros((0, 6)))]
    assert "predict" not in kinds and "correct" not in kinds
    assert kinds.count("fuse") == 3
    # roll inside [0.5, 1.3] opens the gate; x is read from y and y from z; yaw from a slot
    # that is never written (0)
    model.on_tof(1000, _frame(z=0.9, y=0.0, roll=0.9), ranges)
    ev = model.on_tof(1066, _frame(z=0.9, y=0.3, roll=0.9, yaw=2.0), ranges)
    assert [e.kind for e in ev] == ["predict"]
    assert ev[0].cmd[0] == pytest.approx(0.3, abs=1e-6) and ev[0].cmd[2] == 0.0


def test_deployed_ranges_are_shifted_millimetres():
    model = OnboardMcl(particle_num=16, seed=1, profile="deployed")
    mm = np.arange(1, 89) * 10
    model.on_tof(0, _frame(), mm)
    want = np.zeros(88, np.float32)
    want[:87] = mm[1:]
    assert model.last_ranges.tobytes() == want.tobytes()
    intended = OnboardMcl(particle_num=16, seed=1)
    intended.on_tof(0, _frame(), mm)
    assert intended.last_ranges.tobytes() == (mm.astype(np.float32) / np.float32(1000)).tobytes()


def test_deployed_keeps_stale_detections_when_no_box():
    model = OnboardMcl(particle_num=32, seed=9, profile="deployed")
    model.on_tof(0, _frame(), [1000] * 88)
    box = np.array([[1, 100, 50, 140, 120, 0.9]], np.float32)
    assert model.on_detections(0.0, box)[0].aux == 1
    assert model.on_detections(1.0, np.zeros((0, 6)))[0].aux == 1  # the old box again
    intended = OnboardMcl(particle_num=32, seed=9)
    intended.on_tof(0, _frame(), [1000] * 88)
    assert intended.on_detections(0.0, box)[0].aux == 1
    assert intended.on_detections(1.0, np.zeros((0, 6)))[0].aux == 0


def test_detection_rows_from_results():
    boxes = np.array([[30, 20, 10, 8, 50, 3]], dtype=np.int8)
    s = np.float32(4.14939484)
    x, y, w, h = (s * np.float32(v) for v in (30, 20, 10, 8))
    conf = np.float32(0.00787402) * np.float32(50)
    dep = detection_rows_from_results(boxes, "deployed")[0]
    assert (
        dep.tobytes()
        == np.array(
            [3, x - w / np.float32(2), y - w / np.float32(2), w, h, conf], np.float32
        ).tobytes()
    )
    hw, hh = w / np.float32(2), h / np.float32(2)
    intended = detection_rows_from_results(boxes)[0]
    assert (
        intended.tobytes()
        == np.array([3, x - hw, y - hh, x + hw, y + hh, conf], np.float32).tobytes()
    )
    with pytest.raises(ValueError):
        detection_rows_from_results(boxes, "other")


def test_on_tof_validates_its_frame():
    model = OnboardMcl(particle_num=8, seed=1)
    with pytest.raises(ValueError):
        model.on_tof(0, _frame(), [0] * 87)
    with pytest.raises(ValueError):
        model.on_tof(0, _frame()[:5], [0] * 88)
    with pytest.raises(ValueError):
        model.on_tof(0, _frame(), [-1] * 88)


def test_on_tof_rejects_non_integral_or_nan_ranges():
    model = OnboardMcl(particle_num=8, seed=1)
    with pytest.raises(ValueError):
        model.on_tof(0, _frame(), [1.5] * 88)
    with pytest.raises(ValueError):
        model.on_tof(0, _frame(), [float("nan")] * 88)
    assert model.on_tof(7, _frame(), np.full(88, 65535, np.uint16)) == []
    assert model.last_tof_tick_ms == 7
