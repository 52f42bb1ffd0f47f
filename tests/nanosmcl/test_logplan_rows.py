"""The log-block plan, row assembly from synthetic log streams, the model feeder."""

from __future__ import annotations

import random

import numpy as np
import pytest

from groundstation.decoding import SessionDecoder
from groundstation.messages import Decoded
from groundstation.nanosmcl import logplan
from groundstation.nanosmcl.rows import MeasurementRow, RowAssembler, RowFeeder, RowFlag, feed_row
from groundstation.packets import Direction, Link, RawPacket
from protocol import log as plog
from protocol.crtp import CrtpPacket, LogChannel, Port
from protocol.log import LOG_MAX_BLOCKS, LOG_MAX_OPS, LOG_MAX_PAYLOAD, BlockLayout, LogData
from protocol.spi import TofMeasurementFrame

PLAN = logplan.log_plan(20)  # the row tests use 20 ms rounds
DENSE = logplan.log_plan(entries_per_block=13)
LAYOUTS = [BlockLayout(tuple((v, logplan.VARIABLE_TYPES[v]) for v in s.variables)) for s in PLAN]


# ---- plan ---------------------------------------------------------------------------------


@pytest.mark.parametrize("plan", [logplan.log_plan(), DENSE])
def test_plan_requests_exactly_what_the_paper_recorded(plan):
    names = [v for s in plan for v in s.variables]
    assert len(names) == len(set(names)) == 94
    assert names[:6] == [f"stateEstimate.{n}" for n in ("x", "y", "z", "roll", "pitch", "yaw")]
    assert names[6:70] == [f"ToF_f_Data.ToF_{i}" for i in range(64)]
    # spi_send_data(front, right + 32, back + 32, left + 32): frame order right, back, left
    for k, group in enumerate(("ToF_r_Data", "ToF_b_Data", "ToF_l_Data")):
        assert names[70 + 8 * k : 78 + 8 * k] == [f"{group}.ToF_{i}" for i in range(32, 40)]


@pytest.mark.parametrize("plan", [logplan.log_plan(), DENSE])
def test_plan_respects_every_firmware_limit(plan):
    layouts = [BlockLayout(tuple((v, logplan.VARIABLE_TYPES[v]) for v in s.variables))
               for s in plan]  # fmt: skip
    assert len(plan) <= LOG_MAX_BLOCKS
    assert sum(len(s.variables) for s in plan) <= LOG_MAX_OPS
    for spec, layout in zip(plan, layouts, strict=True):
        # real type sizes: float 4 bytes, uint16 2 bytes; the data packet is id + 3 + values
        size = sum(4 if v.startswith("stateEstimate") else 2 for v in spec.variables)
        assert size == logplan.block_bytes(spec.variables) <= LOG_MAX_PAYLOAD
        assert layout.packet_size == 4 + size <= 30
    logplan.check_plan(plan)


def test_default_blocks_fit_one_create_packet_and_dense_is_minimal():
    default = logplan.log_plan()
    assert len(default) == 11 and max(len(s.variables) for s in default) <= 9
    # 200 value bytes cannot go in fewer than 8 blocks of 26
    assert len(DENSE) == -(-(6 * 4 + 88 * 2) // LOG_MAX_PAYLOAD) == 8


def test_check_plan_rejects_what_the_firmware_would():
    too_big = [logplan.LogBlockSpec("x", 20, logplan.RANGE_VARIABLES[:14])]
    with pytest.raises(ValueError, match="bytes"):
        logplan.check_plan(too_big)
    many = [logplan.LogBlockSpec(f"b{i}", 20, (logplan.RANGE_VARIABLES[i],)) for i in range(17)]
    with pytest.raises(ValueError, match="blocks"):
        logplan.check_plan(many)
    ops = [logplan.LogBlockSpec(f"b{i}", 20, logplan.RANGE_VARIABLES[:13]) for i in range(10)]
    with pytest.raises(ValueError, match="variables"):
        logplan.check_plan(ops)


def test_packet_budget_and_fastest_period():
    default = logplan.packet_budget(logplan.log_plan())
    assert default.blocks == 11 and default.period_ms == 30
    assert default.packets_per_s == pytest.approx(1000 * 11 / 30)
    budget = logplan.packet_budget(DENSE)
    assert budget.blocks == 8 and budget.period_ms == 20
    assert budget.packets_per_s == pytest.approx(400.0)
    assert budget.radio_share == pytest.approx(0.4)
    # 10 ms would be 800 packets/s, more than half of the ~1000 the radio carries
    assert logplan.fastest_period_ms(8) == 20
    assert logplan.fastest_period_ms(8, share=0.8) == 10
    assert logplan.fastest_period_ms(16) == 40
    with pytest.raises(ValueError):
        logplan.log_plan(15)


# ---- synthetic log streams ----------------------------------------------------------------


def _cycle_values(n: int) -> dict[str, int | float]:
    rng = random.Random(n)
    values: dict[str, int | float] = {v: rng.randrange(0, 4000) for v in logplan.RANGE_VARIABLES}
    for i, v in enumerate(logplan.ODOMETRY_VARIABLES):
        values[v] = float(np.float32(n * 0.01 + i))
    return values


def _sample(block: int, tick: int, values) -> LogData:
    spec = PLAN[block]
    return LogData(block, tick & 0xFFFFFF, spec.variables, tuple(values[v] for v in spec.variables))


def _stream(rounds: int, *, t0: int = 1000, phases=None, cycle_of=lambda k: k):
    """(tick, block, LogData) in time order; block b of round k is stamped t0 + 20k + phase."""
    phases = phases or [b for b in range(len(PLAN))]
    out = []
    for k in range(rounds):
        values = _cycle_values(cycle_of(k))
        for b in range(len(PLAN)):
            tick = t0 + 20 * k + phases[b]
            out.append((tick, b, _sample(b, tick, values)))
    out.sort(key=lambda x: x[0])
    return out


def _run(asm: RowAssembler, stream, unwrapped=True) -> list[MeasurementRow]:
    rows = []
    for tick, _b, data in stream:
        msg = Decoded(tick * 1_000_000, Link.CRTP, data, tick_ms=tick if unwrapped else None)
        rows += [d.payload for d in asm.on_message(msg)]
    return rows + asm.flush()


def _expected(n: int) -> tuple[tuple, tuple]:
    v = _cycle_values(n)
    return (tuple(v[x] for x in logplan.ODOMETRY_VARIABLES),
            tuple(v[x] for x in logplan.RANGE_VARIABLES))  # fmt: skip


def test_complete_cycles_become_rows_with_the_right_values():
    rows = _run(RowAssembler(PLAN), _stream(6))
    assert len(rows) == 6
    for k, row in enumerate(rows):
        assert row.ok and row.flags == RowFlag.NONE and row.new_cycle
        assert (row.odometry, row.ranges_mm) == _expected(k)
        assert row.tick_ms == 1000 + 20 * k + 10 and row.spread_ms == 10
    frame = rows[0].as_frame()
    assert isinstance(frame, TofMeasurementFrame) and frame.ranges_mm == _expected(0)[1]


def test_rows_do_not_depend_on_the_blocks_phases():
    phases = [13, 19, 0, 4, 18, 2, 11, 7, 16, 1, 9]  # START commands arrived at arbitrary moments
    rows = _run(RowAssembler(PLAN), _stream(5, phases=phases))
    # the first stamp anchors rounds; each row holds one sample of every block
    assert all(r.ok and r.spread_ms < 20 for r in rows)
    assert len(rows) >= 4


def test_missing_block_flags_the_row():
    stream = [x for x in _stream(4) if x[1] != 3]  # block 3 never arrives (not in the TOC)
    rows = _run(RowAssembler(PLAN), stream)
    assert len(rows) == 4
    for row in rows:
        assert row.flags == RowFlag.MISSING and not row.ok
        assert row.missing == ("smcl3",)
        assert row.ranges_mm[9 * 2 : 9 * 3] == (None,) * 9
        with pytest.raises(ValueError):
            row.as_frame()


def test_lost_packet_gives_a_stale_row_with_the_older_sample():
    stream = _stream(4)
    lost = next(i for i, x in enumerate(stream) if x[1] == 5 and x[0] == 1000 + 40 + 5)
    del stream[lost]  # block 5 of round 2
    rows = _run(RowAssembler(PLAN), stream)
    assert [r.flags for r in rows] == [RowFlag.NONE, RowFlag.NONE, RowFlag.STALE, RowFlag.NONE]
    stale = rows[2]
    assert stale.stale == ("smcl5",)
    assert stale.block_ticks[5] == 1000 + 20 + 5  # the round-1 sample, older tick
    # block 5's ranges come from cycle 1, the rest from cycle 2: a mixed row, flagged
    _, r1 = _expected(1)
    _, r2 = _expected(2)
    s5 = slice(9 * 4, 9 * 5)
    assert stale.ranges_mm[s5] == r1[s5]
    assert stale.ranges_mm[:10] == r2[:10]


def test_late_or_duplicated_sample_never_rewrites_a_row():
    stream = _stream(4)
    dup = stream[10]
    stream.insert(30, dup)  # a duplicate of a round-1 packet during round 3
    asm = RowAssembler(PLAN)
    rows = _run(asm, stream)
    assert len(rows) == 4 and all(r.ok for r in rows)
    assert asm.stats.late_samples == 1


def test_reordered_packets_within_the_slack_still_complete_rows():
    stream = _stream(5)
    i = next(i for i, x in enumerate(stream) if x[1] == 7 and x[0] == 1000 + 20 + 7)
    late = stream.pop(i)
    stream.insert(i + 3, late)  # arrives after round 2's first blocks
    rows = _run(RowAssembler(PLAN), stream)
    assert len(rows) == 5 and all(r.ok for r in rows)
    assert rows[1].ranges_mm == _expected(1)[1]


def test_24_bit_wrap():
    t0 = (1 << 24) - 50
    stream = _stream(6, t0=t0)
    rows = _run(RowAssembler(PLAN), stream, unwrapped=False)
    assert len(rows) == 6 and all(r.ok for r in rows)
    assert [r.tick_ms for r in rows] == [t0 + 20 * k + 10 for k in range(6)]
    assert rows[-1].tick_ms > 1 << 24


def test_repeated_rounds_of_one_sensor_cycle_are_not_new_cycles():
    # the app's cycle (~80 ms) spans four 20 ms rounds: rows repeat the same ranges
    rows = _run(RowAssembler(PLAN), _stream(12, cycle_of=lambda k: k // 4))
    assert [r.new_cycle for r in rows] == [k % 4 == 0 for k in range(12)]


def test_feeder_gives_good_new_rows_to_the_model_exactly_like_frames():
    from onboard_model.mcl import OnboardMcl

    stream = _stream(12, cycle_of=lambda k: k // 4)
    stream = [x for x in stream if not (x[1] == 2 and 1000 + 20 * 5 <= x[0] < 1000 + 20 * 6)]
    asm, feeder = RowAssembler(PLAN), RowFeeder()
    frames = []
    for tick, _b, data in stream:
        for d in asm.on_message(Decoded(tick * 10**6, Link.CRTP, data, tick_ms=tick)):
            frames += [f.payload for f in feeder.on_message(d)]
    assert all(isinstance(f, TofMeasurementFrame) for f in frames)
    assert len(frames) == 3 and feeder.skipped == 9  # 12 rounds, 3 sensor cycles
    # feed_row and the frame path give the model identical events
    a = OnboardMcl(particle_num=256, seed=5)
    b = OnboardMcl(particle_num=256, seed=5)
    rows = _run(RowAssembler(PLAN), _stream(3))
    for row in rows:
        fa = feed_row(a, row)
        fr = row.as_frame()
        fb = b.on_tof(fr.tick_ms, fr.odometry.as_tuple(), fr.ranges_mm)
        assert [e.sha256 for e in fa] == [e.sha256 for e in fb]


def test_foreign_blocks_are_ignored():
    asm = RowAssembler(PLAN)
    other = LogData(9, 100, ("pm.vbat",), (3.9,))
    assert asm.on_message(Decoded(0, Link.CRTP, other, tick_ms=100)) == []
    assert asm.stats.foreign_samples == 1


def test_rows_through_the_session_decoder_from_raw_packets():
    """TOC, block creation and data as raw CRTP packets, decoded by SessionDecoder."""
    dec = SessionDecoder()
    asm = RowAssembler(PLAN)
    t = 0

    def rx(port, channel, data):
        nonlocal t
        t += 1000
        return RawPacket(t, Link.CRTP, Direction.RX, CrtpPacket(port, channel, data).encode())

    def tx(port, channel, data):
        nonlocal t
        t += 1000
        return RawPacket(t, Link.CRTP, Direction.TX, CrtpPacket(port, channel, data).encode())

    names = [v for s in PLAN for v in s.variables]
    packets = []
    for i, full in enumerate(names):
        group, name = full.split(".")
        item = plog.LogTocItem(i, logplan.VARIABLE_TYPES[full], group, name)
        packets.append(rx(Port.LOGGING, LogChannel.TOC, item.encode()))
    var_id = {v: i for i, v in enumerate(names)}
    for b, spec in enumerate(PLAN):
        entries = tuple(plog.LogBlockEntry(var_id[v], logplan.VARIABLE_TYPES[v])
                        for v in spec.variables)  # fmt: skip
        packets.append(tx(Port.LOGGING, LogChannel.CONTROL,
                          plog.LogCreateBlock(b, entries[:9]).encode()))  # fmt: skip
        packets.append(rx(Port.LOGGING, LogChannel.CONTROL,
                          plog.LogControlReply(plog.LogCmd.CREATE_BLOCK_V2, b, 0).encode()))  # fmt: skip
        if len(entries) > 9:
            packets.append(tx(Port.LOGGING, LogChannel.CONTROL,
                              plog.LogAppendBlock(b, entries[9:]).encode()))  # fmt: skip
            packets.append(rx(Port.LOGGING, LogChannel.CONTROL,
                              plog.LogControlReply(plog.LogCmd.APPEND_BLOCK_V2, b, 0).encode()))  # fmt: skip
    t0 = (1 << 24) - 30  # across the 24-bit wrap
    for tick, b, data in _stream(4, t0=t0):
        raw = LAYOUTS[b].encode(b, tick & 0xFFFFFF, data.values)
        packets.append(rx(Port.LOGGING, LogChannel.DATA, raw))
    rows = []
    for p in packets:
        for item in dec.decode(p):
            assert isinstance(item, Decoded), item
            rows += [d.payload for d in asm.on_message(item)]
    assert len(rows) == 4 and all(r.ok for r in rows)
    assert [r.ranges_mm for r in rows] == [_expected(k)[1] for k in range(4)]
    assert rows[-1].tick_ms == t0 + 60 + 10


def test_cycle_selector_drops_rounds_that_caught_the_app_between_sensor_reads():
    from groundstation.nanosmcl.rows import CycleSelector

    # round 4 sees cycle 1 in the first blocks only (the app was still reading sensors),
    # round 5 completes it; rounds 6, 7 repeat it
    stream = []
    for k in range(10):
        full = _cycle_values(k // 4)
        prev = _cycle_values(max(0, k // 4 - 1))
        for b in range(len(PLAN)):
            values = prev if (k == 4 and b >= 5) else full
            tick = 1000 + 20 * k + b
            stream.append((tick, b, _sample(b, tick, values)))
    rows = _run(RowAssembler(PLAN), stream)
    assert [r.new_cycle for r in rows][:6] == [True, False, False, False, True, True]
    confirming, passing = CycleSelector(), CycleSelector(confirm=False)
    chosen = [c for r in rows for c in confirming.push(r)]
    assert [c.round for c in chosen] == [0, 5, 8]
    assert confirming.unconfirmed == 1
    assert chosen[1].ranges_mm == _expected(1)[1]
    unconfirmed = [c for r in rows for c in passing.push(r)]
    assert [c.round for c in unconfirmed] == [0, 4, 5, 8]  # the mixed round 4 passes
