"""The fault specification language and the per-packet fault decisions."""

from __future__ import annotations

import pytest

from groundstation.mock.faults import (
    ClockStep,
    Direction,
    FaultPlan,
    FaultRule,
    Faults,
    FaultSpecError,
    LinkFaults,
)


def test_parse_every_kind_and_round_trip():
    spec = (
        "crtp.loss=0.05,crtp.dup=0.02,crtp.reorder=0.1,crtp.corrupt=0.01,crtp.loss=0.5@10+5,"
        "crtp.drop=3@10,cpx.loss=0.01,cpx.stall=3@10,cpx.drop=2@20,clock.stm32.step=50@5,"
        "clock.gap9.step=-20@5"
    )
    plan = FaultPlan.parse(spec)
    assert len(plan.rules) == 11
    assert plan.rules[4] == FaultRule("crtp", "loss", 0.5, 10.0, 5.0)
    assert plan.rules[5] == FaultRule("crtp", "drop", 3.0, 10.0, 3.0)
    assert plan.rules[7] == FaultRule("cpx", "stall", 3.0, 10.0, 3.0)
    assert FaultPlan.parse(str(plan)) == plan
    assert plan.clock_steps() == [ClockStep(5.0, "stm32", 50.0), ClockStep(5.0, "gap9", -20.0)]
    assert FaultPlan.parse("") == FaultPlan() == FaultPlan.parse(None)


@pytest.mark.parametrize(
    "spec",
    [
        "crtp.loss",  # no value
        "crtp.loss=1.5",  # not a probability
        "crtp.loss=abc",
        "crtp.drop=3",  # a window needs @START
        "crtp.drop=3@1+2",  # the value is the duration
        "crtp.stall=1@2",  # UDP has no peer to stall
        "radio.loss=0.1",
        "crtp.jitter=0.1",
        "clock.stm32.step=5",  # needs a time
        "clock.host.step=5@1",
        "crtp.loss=0.1@-1",
        "crtp.loss=0.1@1+0",
        "crtp.loss=nan",
    ],
)
def test_bad_specs_are_refused_with_a_reason(spec):
    with pytest.raises(FaultSpecError):
        FaultPlan.parse(spec)


def test_windows_open_and_close():
    rule = FaultRule("crtp", "loss", 0.5, 10.0, 5.0)
    assert (
        not rule.active(9.99) and rule.active(10.0) and rule.active(14.9) and not rule.active(15.0)
    )
    faults = Faults.from_spec("crtp.drop=1@2,cpx.stall=1@3")
    assert (
        not faults.crtp.is_down(1.9) and faults.crtp.is_down(2.5) and not faults.crtp.is_down(3.0)
    )
    assert faults.cpx.is_stalled(3.5) and not faults.cpx.is_stalled(4.1)
    assert faults.crtp.apply(b"x", Direction.DOWN, 2.5) == []
    assert faults.crtp.counters.dropped_while_down == 1


def test_same_seed_same_decisions_and_rates_roughly_right():
    def run(seed: int) -> list[list[bytes]]:
        link = LinkFaults.from_plan(FaultPlan.parse("crtp.loss=0.2,crtp.dup=0.1"), "crtp", seed)
        return [link.apply(bytes([i % 256]), Direction.DOWN, 0.0) for i in range(4000)]

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    lost = sum(1 for out in a if not out)
    duplicated = sum(1 for out in a if len(out) == 2)
    assert 0.17 < lost / 4000 < 0.23
    assert 0.06 < duplicated / 4000 < 0.10


def test_reorder_swaps_with_the_next_packet_and_corrupt_flips_one_bit():
    link = LinkFaults("crtp", seed=0)
    link.set_rate("reorder", 1.0)
    assert link.apply(b"a", Direction.DOWN, 0.0) == []  # held back for 1..4 packets
    link.set_rate("reorder", 0.0)
    out = []
    for p in (b"b", b"c", b"d", b"e"):
        out += link.apply(p, Direction.DOWN, 0.0)
    assert sorted(out) == [b"a", b"b", b"c", b"d", b"e"] and out[0] == b"b" and out != sorted(out)
    link.set_rate("reorder", 1.0)
    assert link.apply(b"x", Direction.UP, 0.0) == []  # directions are independent
    assert link.flush(Direction.UP, 0.01) == []  # not held long enough yet
    assert link.flush(Direction.UP, 0.06) == [b"x"]  # late, not lost
    link.set_rate("reorder", 0.0)
    link.set_rate("corrupt", 1.0)
    (out,) = link.apply(b"\x00" * 8, Direction.DOWN, 0.0)
    assert bin(int.from_bytes(out, "little")).count("1") == 1
    assert link.counters.corrupted == 1 and link.counters.reordered == 2


def test_run_time_control_validates():
    link = LinkFaults("crtp")
    with pytest.raises(ValueError):
        link.set_rate("drop", 0.5)
    with pytest.raises(ValueError):
        link.stall_for(1.0, 0.0)
    with pytest.raises(ValueError):
        link.drop_for(0.0, 0.0)
    with pytest.raises(ValueError):
        LinkFaults("radio")


def test_latency_delays_every_packet_in_order_until_flushed():
    plan = FaultPlan.parse("crtp.latency=3,cpx.latency=1.5@2+1")
    assert plan.rules == (
        FaultRule("crtp", "latency", 3.0),
        FaultRule("cpx", "latency", 1.5, 2.0, 1.0),
    )
    assert FaultPlan.parse(str(plan)) == plan
    for bad in ("crtp.latency=-1", "crtp.latency=20000", "crtp.latency=x"):
        with pytest.raises(FaultSpecError):
            FaultPlan.parse(bad)
    link = LinkFaults.from_plan(plan, "crtp")
    assert link.apply(b"a", Direction.DOWN, 1.000) == []
    assert link.apply(b"b", Direction.DOWN, 1.001) == []
    assert link.apply(b"u", Direction.UP, 1.001) == [b"u"]  # only what the drone sends
    assert link.flush(Direction.DOWN, 1.0029) == []
    assert link.flush(Direction.DOWN, 1.0035) == [b"a"]
    assert link.flush(Direction.DOWN, 1.010) == [b"b"]
    assert link.flush(Direction.UP, 1.010) == []
    # switching it off never lets a new packet overtake one still on its way
    assert link.apply(b"c", Direction.DOWN, 2.0) == []
    link.set_latency(0.0)
    assert link.apply(b"d", Direction.DOWN, 2.001) == []
    assert link.flush(Direction.DOWN, 2.0031) == [b"c", b"d"]
    assert link.apply(b"e", Direction.DOWN, 2.004) == [b"e"]
    assert link.counters.delayed == 4
    link.set_latency(2.0, now=5.0, duration=1.0)
    assert link.apply(b"f", Direction.DOWN, 4.9) == [b"f"]  # before the window
    assert link.apply(b"g", Direction.DOWN, 5.0) == []
    link.drop_for(1.0, 5.001)
    assert link.apply(b"h", Direction.DOWN, 5.0015) == []  # the link died: g is gone too
    assert link.flush(Direction.DOWN, 5.01) == []
    with pytest.raises(ValueError):
        link.set_latency(-1.0)
