"""The stages record/run --firmware nano-smcl add, wired with the model stage in a core loop:
raw log packets -> rows -> frames -> model poses; console lines -> onboard pose -> comparison."""

from __future__ import annotations

import random

from groundstation.core import CoreLoop
from groundstation.messages import ModelPose, OnboardPose
from groundstation.model_stage import ModelConfig, ModelStage
from groundstation.nanosmcl import logplan, session_stages
from groundstation.nanosmcl.console import ConsoleDivergence
from groundstation.packets import Direction, Link, RawPacket
from protocol.platform import ConsoleText
from protocol.spi import TofMeasurementFrame
from tests.nanosmcl.rawlog import RawLogSession


def test_stages_feed_the_model_and_compare_the_console_pose():
    stages = session_stages()
    assert len(stages.log_blocks) == 12  # the plan's 11 + the stock status block
    plan = logplan.log_plan()
    model = ModelStage.create(config=ModelConfig(particle_num=128, seed=3, particles_every=0))
    loop = CoreLoop(sinks=stages.sinks,
                    processors=[*stages.before_model, model, *stages.after_model])  # fmt: skip
    session = RawLogSession(plan)
    out = []
    for p in session.setup():
        out += loop.process(p)
    period = plan[0].period_ms
    for k in range(24):  # 8 sensor cycles of 3 rounds; the drone moves 0.3 m per cycle
        cycle = k // 3
        rng = random.Random(cycle)
        values = {v: rng.randrange(300, 3000) for v in logplan.RANGE_VARIABLES}
        values.update(dict(zip(logplan.ODOMETRY_VARIABLES,
                               (0.3 * cycle, 0.0, 0.8, 0.0, 0.0, 0.0), strict=True)))  # fmt: skip
        for b in range(len(plan)):
            out += loop.process(session.data(b, 4000 + period * k + b, values))
    for chunk in ConsoleText.chunks("prediction x: 1.000000 y: 2.000000 yaw: 0.500000\n"):
        raw = RawPacket(session.t + 1, Link.CRTP, Direction.RX, chunk.to_packet().encode())
        out += loop.process(raw)
    frames = [d.payload for d in out if isinstance(d.payload, TofMeasurementFrame)]
    poses = [d.payload for d in out if isinstance(d.payload, ModelPose)]
    onboard = [d.payload for d in out if isinstance(d.payload, OnboardPose)]
    divs = [d.payload for d in out if isinstance(d.payload, ConsoleDivergence)]
    assert len(frames) == 8  # one per cycle, each confirmed by the round after it
    assert poses and model.updates >= 1
    assert onboard == [OnboardPose(1.0, 2.0, 0.5, "console")]
    (div,) = divs
    m = poses[-1]
    assert div.dx == 1.0 - m.x and div.dy == 2.0 - m.y and not div.within_print
