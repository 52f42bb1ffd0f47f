"""End to end with real cflib: RadioLink + the log plan against a drone running the
unmodified firmware's log interface; rows at the firmware's rate with the ToF data intact."""

from __future__ import annotations

import time

import pytest

from groundstation.core import CoreLoop
from groundstation.links.radio import RadioLink
from groundstation.nanosmcl.logplan import log_plan
from groundstation.nanosmcl.rows import CycleSelector, MeasurementRow, RowAssembler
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


def test_mock_drone_persona_end_to_end():
    from groundstation.mock.drone import MockDroneConfig

    if not hasattr(MockDroneConfig, "firmware") and "firmware" not in getattr(
        MockDroneConfig, "__dataclass_fields__", {}
    ):
        pytest.skip(
            "MockDrone has no 'firmware' option yet: it must take "
            "groundstation.nanosmcl.persona.NanoSmclPersona (TOC + log values + console "
            "lines, no app channel) for `mock --firmware nano-smcl`"
        )
    from groundstation.mock.drone import MockDrone

    plan = log_plan()
    sink = _Rows()
    core = CoreLoop(sinks=[sink], processors=[RowAssembler(plan)])
    core.start()
    with MockDrone(udp_port=0, cpx_port=None, seed=2, firmware="nano-smcl") as drone:
        link = RadioLink(drone.crtp_uri, core.push, log_blocks=plan, reconnect=False)
        link.start()
        try:
            assert link.wait_connected(15.0)
            time.sleep(RUN_S)
        finally:
            link.stop()
    core.stop()
    assert [r for r in sink.rows if r.ok and r.new_cycle]
