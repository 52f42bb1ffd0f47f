"""End to end with real cflib: RadioLink + the log plan against a drone running the
unmodified firmware's log interface; rows at the firmware's rate with the ToF data intact."""

from __future__ import annotations

import time

import pytest

from groundstation.core import CoreLoop
from groundstation.links.radio import RadioLink
from groundstation.messages import OnboardPose
from groundstation.nanosmcl.console import ConsoleProcessor, OnboardDetection
from groundstation.nanosmcl.logplan import log_plan, nano_smcl_log_blocks
from groundstation.nanosmcl.rows import CycleSelector, MeasurementRow, RowAssembler
from protocol.nanosmcl import format_prediction_line, parse_console_line
from tests.nanosmcl.persona_server import PersonaDrone, classify_rows

RUN_S = 3.0


class _Rows:
    def __init__(self) -> None:
        self.rows: list[MeasurementRow] = []

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        if isinstance(msg.payload, MeasurementRow):
            self.rows.append(msg.payload)

    def close(self) -> None:
        pass


def test_log_plan_rows_against_the_persona_with_real_cflib():
    plan = log_plan()
    sink = _Rows()
    asm = RowAssembler(plan)
    core = CoreLoop(sinks=[sink], processors=[asm])
    core.start()
    with PersonaDrone(read_ms=3, seed=4) as drone:
        link = RadioLink(drone.uri, core.push, log_blocks=plan, connect_timeout=10.0,
                         reconnect=False)  # fmt: skip
        link.start()
        try:
            assert link.wait_connected(15.0), f"no link: {link.stats.last_error}"
            deadline = time.monotonic() + 5.0
            while len(drone.server.log_blocks) < len(plan) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(drone.server.log_blocks) == len(plan)  # every block accepted
            time.sleep(RUN_S)
        finally:
            link.stop()
        truth = list(drone.persona.truth)
    core.stop()
    rows = [r for r in sink.rows if r.round > 2]  # after the blocks all started
    assert rows, "no rows"
    ok = [r for r in rows if r.ok]
    assert len(ok) >= 0.9 * len(rows)
    # every sampling round gives a row: 1000 / 30 ms = 33 rows/s
    span_s = (rows[-1].tick_ms - rows[0].tick_ms) / 1000.0
    assert len(rows) / span_s == pytest.approx(1000.0 / plan[0].period_ms, rel=0.15)
    # new sensor cycles reach the log at the app's rate (82 ms: 12.2 Hz), plus the rows that
    # caught the app between two sensor reads (each of those is a "new" mixed row)
    new = [r for r in ok if r.new_cycle]
    cycle_hz = 1000.0 / drone.cycle_ms
    assert cycle_hz * 0.85 <= len(new) / span_s <= cycle_hz * 2.0
    # rows after the first cycle had reached all four arrays
    ok = [r for r in ok if r.tick_ms > truth[0][0] + 4 * drone.read_ms + 2 * plan[0].period_ms]
    counts = classify_rows(ok, truth, plan)
    assert counts["intact"] >= 0.7 * len(ok)
    # an intact row holds exactly the ranges the sensors measured in one cycle
    truth_by_front = {r[:64]: r for _, r in truth}
    intact = [r for r in ok if tuple(r.ranges_mm[:64]) in truth_by_front
              and tuple(r.ranges_mm) == truth_by_front[tuple(r.ranges_mm[:64])]]  # fmt: skip
    assert len(intact) == counts["intact"]
    # one row per cycle, confirmed by the next round: the app's rate, and no mixed rows
    selector = CycleSelector()
    chosen = [c for r in sink.rows for c in selector.push(r)]
    chosen = [
        r for r in chosen if r.tick_ms > truth[0][0] + 4 * drone.read_ms + 2 * plan[0].period_ms
    ]
    assert len(chosen) / span_s == pytest.approx(cycle_hz, rel=0.15)
    assert classify_rows(chosen, truth, plan)["mixed"] <= 0.05 * len(chosen)


class _Messages(_Rows):
    def __init__(self) -> None:
        super().__init__()
        self.poses: list[OnboardPose] = []
        self.detections: list[OnboardDetection] = []
        self.app_packets = 0

    def on_raw(self, pkt) -> None:
        if pkt.data and pkt.data[0] >> 4 == 13 and pkt.data[0] & 3 == 2:
            self.app_packets += 1

    def on_message(self, msg) -> None:
        super().on_message(msg)
        if isinstance(msg.payload, OnboardPose):
            self.poses.append(msg.payload)
        elif isinstance(msg.payload, OnboardDetection):
            self.detections.append(msg.payload)


def test_mock_drone_persona_end_to_end():
    """``MockDrone(firmware="nano-smcl")`` through RadioLink with the record/run log blocks:
    rows at the app's cycle holding what the simulated sensors measured, the GAP9's RESULTS
    as console lines (parsed to the printed poses), nothing on the app channel."""
    from groundstation.mock.drone import MockDrone
    from groundstation.mock.sim.camera import CameraConfig
    from groundstation.mock.sim.gap9 import Gap9Config

    plan = log_plan()
    blocks = nano_smcl_log_blocks()
    sink = _Messages()
    core = CoreLoop(sinks=[sink], processors=[RowAssembler(plan), ConsoleProcessor()])
    core.start()
    options = {
        "gap9": Gap9Config(particle_num=512, profile="deployed"),
        "camera": CameraConfig(width=160, height=120),
    }
    # A radio's few ms of latency: over loopback the mock answers a log CREATE before cflib's
    # packet_sent hook has put the request into the raw stream, and the ground's decoder
    # then has no layout for that block (a ground-side race, reported).
    with MockDrone(udp_port=0, cpx_port=None, seed=2, pattern="tour", firmware="nano-smcl",
                   faults="crtp.latency=2", sim_options=options) as drone:  # fmt: skip
        link = RadioLink(drone.crtp_uri, core.push, log_blocks=blocks, reconnect=False)
        link.start()
        try:
            assert link.wait_connected(15.0), f"no link: {link.stats.last_error}"
            deadline = time.monotonic() + 5.0
            while len(drone.crtp.log_blocks) < len(blocks) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(drone.crtp.log_blocks) == len(blocks)  # the firmware's TOC has them all
            time.sleep(RUN_S)
            with drone.lock:  # what was printed while the link was up
                results = [r for _, r in drone.results_truth]
                console_sent = drone.schedule.console_results
        finally:
            link.stop()
        truth = list(drone.persona.truth)
        app_tx = drone.crtp.stats.app_frames_tx
    core.stop()
    assert app_tx == 0 and sink.app_packets == 0  # the published app forwards nothing
    rows = [r for r in sink.rows if r.round > 2]
    assert rows and len([r for r in rows if r.ok]) >= 0.9 * len(rows)
    # one confirmed row per app cycle (70 + 4 x 3 ms), each holding one cycle's ranges
    cycle_ms = 70 + 4 * drone.persona.read_ms
    selector = CycleSelector()
    chosen = [c for r in sink.rows for c in selector.push(r)]
    chosen = [r for r in chosen if r.tick_ms > truth[0][0] + 2 * cycle_ms]
    span_s = (chosen[-1].tick_ms - chosen[0].tick_ms) / 1000.0
    assert len(chosen) / span_s == pytest.approx(1000.0 / cycle_ms, rel=0.15)
    measured = {ranges for _, ranges in truth}
    intact = [r for r in chosen if tuple(r.ranges_mm) in measured]
    assert len(intact) >= 0.9 * len(chosen)
    assert any(any(v for v in r.ranges_mm) for r in intact)  # it sees walls
    # the console: one prediction line per RESULTS the GAP9 answered (5 Hz), as printed
    printed = [
        parse_console_line(format_prediction_line(*(float(v) for v in r.pose))) for r in results
    ]
    assert len(sink.poses) >= 0.6 * 5 * RUN_S
    assert len(sink.poses) >= console_sent - 1  # one may be under way at the end
    expected = [(p.x, p.y, p.yaw) for p in printed]
    got = [(p.x, p.y, p.yaw) for p in sink.poses]
    start = len(expected) - console_sent  # the RESULTS before the link were not printed
    assert got[:console_sent] == expected[start:]
    assert all(p.source == "console" for p in sink.poses)
