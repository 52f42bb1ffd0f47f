"""export-firmware: a small recording -> odom.h / scan.h / sem_q.h -> re-import: same floats."""

from __future__ import annotations

import random

import numpy as np
import pytest

from groundstation.nanosmcl import logplan
from groundstation.packets import Direction, Link, RawPacket
from onboard_model.cheaders import import_inputs_headers
from onboard_model.mcl import detection_rows_from_results
from protocol import appchannel, spi
from protocol.crtp import CrtpPacket
from tests.nanosmcl.rawlog import RawLogSession

recorder = pytest.importorskip("groundstation.recording.recorder")
export = pytest.importorskip("groundstation.commands.export_firmware")
F32 = np.float32


def _frame(k: int) -> spi.TofMeasurementFrame:
    rng = random.Random(k)
    od = spi.Odometry(*(float(F32(rng.uniform(-3, 3))) for _ in range(6)))
    return spi.TofMeasurementFrame(
        5000 + 67 * k, od, tuple(rng.randrange(0, 4001) for _ in range(88))
    )


def _results(k: int) -> spi.ResultsFrame:
    boxes = tuple(spi.Box(10 + k, 20, 8, 9, 100, 1) if i < 2 else spi.Box(0, 0, 0, 0, 0, 0)
                  for i in range(5))  # fmt: skip
    return spi.ResultsFrame(boxes, spi.Pose(1.0, 2.0, 0.5))


def _bridge_recording(path, n=12):
    frag = appchannel.Fragmenter()
    t = 0
    with recorder.McapRecorder(path, background_flush=False) as rec:
        for k in range(n):
            msgs = [_frame(k).encode()]
            if k % 4 == 3:
                msgs.insert(0, _results(k).encode())  # forwarded before the TOF frame
            for m in msgs:
                for piece in frag.fragment(m):
                    t += 1_000_000
                    raw = CrtpPacket(13, 2, piece).encode()
                    rec.write_raw(RawPacket(t, Link.CRTP, Direction.RX, raw))


def test_bridge_recording_round_trips_through_the_headers(tmp_path):
    mcap = tmp_path / "bridge.mcap"
    _bridge_recording(mcap)
    result = export.inputs_from_recording(mcap)
    assert result.source == "frames" and result.rows == 12 and result.detection_rows == 3
    out = tmp_path / "headers"
    assert export.run(_args(mcap, out)) == 0
    back = import_inputs_headers(out)
    for key in ("odom", "scan", "detections"):
        assert back[key].dtype == np.float32
        assert back[key].tobytes() == result.inputs[key].tobytes()
    # and the values are the recording's, converted as the firmware intends
    f0 = _frame(0)
    assert back["odom"][0, 0] == 0.0 and back["odom"][3, 0] == F32(3 * 67)
    assert back["odom"][0, 1:].tolist() == list(f0.odometry.as_tuple())
    expect = np.asarray(f0.ranges_mm, dtype=F32) / F32(1000.0)
    assert back["scan"][0, 1:].tobytes() == expect.tobytes()
    # RESULTS of exchange 3 (sent before frame 3) are fused after frame 2's scan row
    det = back["detections"][0]
    assert det[0] == back["scan"][2, 0] and det[1] == 2.0
    rows = detection_rows_from_results(np.array([[13, 20, 8, 9, 100, 1]] * 2, dtype=np.int8))
    assert det[2:14].tobytes() == rows.reshape(-1).tobytes()


def _args(mcap, out, **kw):
    import argparse

    base = dict(recording=str(mcap), output=str(out), source="auto", profile="intended",
                angles_in_degrees=False, absolute_time=False)  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def test_log_recording_of_the_unmodified_firmware(tmp_path):
    mcap = tmp_path / "logs.mcap"
    session = RawLogSession()
    cycles = []
    with recorder.McapRecorder(mcap, background_flush=False) as rec:
        for p in session.setup():
            rec.write_raw(p)
        for k in range(16):  # 16 rounds of the default 30 ms, a new sensor cycle every 4
            rng = random.Random(k // 4)
            values = {v: rng.randrange(0, 4000) for v in logplan.RANGE_VARIABLES}
            values.update(
                {v: float(F32(0.1 * k + i)) for i, v in enumerate(logplan.ODOMETRY_VARIABLES)}
            )
            if k % 4 == 0:
                cycles.append(values)
            for b in range(len(session.plan)):
                rec.write_raw(session.data(b, 2000 + 30 * k + b, values))
    out = tmp_path / "h"
    assert export.run(_args(mcap, out, angles_in_degrees=True)) == 0
    back = import_inputs_headers(out)
    assert back["odom"].shape == (4, 7) and back["scan"].shape == (4, 89)
    for i, values in enumerate(cycles):
        mm = np.array([values[v] for v in logplan.RANGE_VARIABLES], dtype=F32)
        assert back["scan"][i, 1:].tobytes() == (mm / F32(1000.0)).tobytes()
        yaw_deg = values["stateEstimate.yaw"]
        assert back["odom"][i, 6] == F32(yaw_deg * np.pi / 180.0)
    assert back["odom"][:, 0].tolist() == [0.0, 120.0, 240.0, 360.0]
    # no RESULTS in such a recording: one empty detection row after the last scan
    assert back["detections"].shape == (1, 62) and back["detections"][0, 1] == 0.0
    assert back["detections"][0, 0] > back["scan"][-1, 0]


def test_empty_recording_is_an_error(tmp_path, capsys):
    mcap = tmp_path / "empty.mcap"
    with recorder.McapRecorder(mcap, background_flush=False):
        pass
    assert export.run(_args(mcap, tmp_path / "x")) == 1
    assert "no measurement rows" in capsys.readouterr().err
