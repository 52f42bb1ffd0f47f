"""Commands over real zenoh reach a SteeringController and every one gets a reply."""

from __future__ import annotations

import json
import time

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.steering import Alignment, Geofence, Mode, SteeringController
from groundstation.zenoh_bridge.commands import (
    COMMANDS,
    CommandError,
    ZenohCommandServer,
    dispatch,
    parse_command,
)
from onboard_model.map import SemanticMap
from protocol.commander import EmergencyStop, HlGoTo, HlLand, HlTakeoff, VelocityWorldSetpoint
from tests.steering.test_steering import FakeLink, FakeState, _free_point, _wall_point

from .conftest import Collector, wait_for, wait_matched

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def lab() -> SemanticMap:
    return SemanticMap.lab()


@pytest.fixture
def rig(zenoh_pair, lab):
    bridge, client, _ = zenoh_pair
    link = FakeLink()
    state = FakeState()
    fence = Geofence(lab, margin_m=0.2)
    start = _free_point(lab, fence)
    steering = SteeringController(link.send, state, geofence=fence,
                                  alignment=Alignment.from_start_pose(*start, 0.0)).start()  # fmt: skip
    server = ZenohCommandServer(bridge, steering, "cf")
    replies = Collector()
    sub = client.declare_subscriber("cf/cf/cmd/reply", replies)
    assert wait_matched(bridge, "cf/cf/cmd/reply")
    assert wait_matched(client, "cf/cf/cmd/takeoff")
    yield client, link, state, steering, replies, start
    sub.undeclare()
    server.close()
    steering.close()


def _send(client, replies: Collector, command: str, body: object | None = None,
          raw: bytes | None = None) -> dict:  # fmt: skip
    n = len(replies.on("cf/cf/cmd/reply"))
    payload = raw if raw is not None else (b"" if body is None else json.dumps(body).encode())
    # as docs/zenoh.md advises a commander: never dropped, ahead of bulk data
    client.put(f"cf/cf/cmd/{command}", payload, congestion_control=zenoh.CongestionControl.BLOCK,
               priority=zenoh.Priority.INTERACTIVE_HIGH)  # fmt: skip
    # generous: on a loaded machine a zenoh round trip can take a second
    assert replies.wait("cf/cf/cmd/reply", n + 1, timeout=10.0), f"no reply to {command}"
    return replies.json("cf/cf/cmd/reply")[n]


def test_takeoff_goto_land_with_replies(rig, lab):
    client, link, state, steering, replies, start = rig
    r = _send(client, replies, "takeoff", {"height": 0.4, "duration": 0.3, "id": 7})
    assert r["accepted"] is True and r["command"] == "takeoff" and r["id"] == 7
    assert set(r) >= {"command", "accepted", "reason", "t"}
    ((_, takeoff),) = link.of(HlTakeoff)
    assert takeoff.height == pytest.approx(0.4)
    state.pose = (0.0, 0.0, 0.4, 0.0)
    assert wait_for(lambda: steering.mode == Mode.HOLDING, 2.0)
    r = _send(client, replies, "goto", {"x": 0.05, "y": 0.0})  # z, yaw, duration defaulted
    assert r["accepted"], r["reason"]
    ((_, goto),) = link.of(HlGoTo)
    assert (goto.x, goto.y, goto.z) == pytest.approx((0.05, 0.0, 0.4), abs=1e-6)
    assert goto.duration >= 1.0
    wall = _wall_point(lab, start)
    r = _send(client, replies, "goto", {"x": wall[0], "y": wall[1], "frame": "map"})
    assert r["accepted"] is False and "wall" in r["reason"]
    r = _send(client, replies, "goto", {"x": 100.0, "y": 0.0, "z": 0.5, "relative": True})
    assert r["accepted"] is False and "outside the map bounds" in r["reason"]
    assert len(link.of(HlGoTo)) == 1
    r = _send(client, replies, "land", {})
    assert r["accepted"]
    assert link.of(HlLand)


def test_refusals_have_reasons(rig):
    client, link, _, _, replies, _ = rig
    r = _send(client, replies, "goto", {"x": 1.0, "y": 0.0})
    assert r["accepted"] is False and "not flying" in r["reason"]
    r = _send(client, replies, "takeoff", raw=b"{not json")
    assert r["accepted"] is False and "invalid JSON" in r["reason"]
    r = _send(client, replies, "takeoff", {"hieght": 1})
    assert r["accepted"] is False and "unknown field" in r["reason"]
    r = _send(client, replies, "dance", {})
    assert r["accepted"] is False and "unknown command" in r["reason"]
    r = _send(client, replies, "velocity", {"vx": "fast"})
    assert r["accepted"] is False and "number" in r["reason"]
    assert link.sent == []


def test_velocity_heartbeat_then_silence_lands_and_emergency(rig):
    client, link, state, steering, replies, _ = rig
    assert _send(client, replies, "takeoff", {"height": 0.5, "duration": 0.2})["accepted"]
    state.pose = (0.0, 0.0, 0.5, 0.0)
    assert wait_for(lambda: steering.mode == Mode.HOLDING, 2.0)
    for _ in range(10):  # re-sent every 0.1 s (well inside the 1 s silence): keeps streaming
        assert _send(client, replies, "velocity", {"vx": 0.1, "yaw_rate": 0.2})["accepted"]
        time.sleep(0.1)
    assert steering.mode == Mode.VELOCITY
    assert len(link.of(VelocityWorldSetpoint)) >= 10
    # the remote operator goes silent: it counts as lost, the drone lands
    assert wait_for(lambda: link.of(HlLand), 3.0)
    assert "operator lost" in steering.last_reason
    r = _send(client, replies, "emergency")
    assert r["accepted"]
    assert link.of(EmergencyStop)
    assert _send(client, replies, "takeoff")["accepted"] is False


def test_parse_command_defaults_and_types():
    assert parse_command("stop", b"") == {}
    assert parse_command("velocity", b'{"vx": 1, "for": null}') == {"vx": 1, "for": None}
    with pytest.raises(CommandError, match="x and y"):
        parse_command("goto", b'{"x": 1}')
    with pytest.raises(CommandError, match="true or false"):
        parse_command("goto", b'{"x": 1, "y": 2, "relative": 1}')
    with pytest.raises(CommandError, match="object"):
        parse_command("land", b"[1]")


def test_regressions_found_by_fuzzing():
    for command, payload in (("goto", b""), ("goto", b'{"x": null, "y": 1}'),
                             ("velocity", b'{"vx": 1' + b"0" * 400 + b"}"),
                             ("land", b"[" * 2000 + b"]" * 2000)):  # fmt: skip
        with pytest.raises(CommandError):
            parse_command(command, payload)


_values = st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True), st.integers(),
                    st.text(max_size=5), st.lists(st.integers(), max_size=2))  # fmt: skip
_fields = st.sampled_from(("x", "y", "z", "yaw", "duration", "relative", "frame", "vx", "vy",
                           "vz", "yaw_rate", "for", "body", "height", "id", "other"))  # fmt: skip


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(COMMANDS), st.dictionaries(_fields, _values, max_size=6))
def test_any_command_object_is_answered_not_raised(command, body):
    link = FakeLink()
    ctl = SteeringController(link.send, FakeState(z=0.5))  # airborne: every command reachable
    try:
        parsed = parse_command(command, json.dumps(body).encode())
    except CommandError:
        return
    result = dispatch(ctl, command, parsed)
    assert isinstance(result.accepted, bool) and isinstance(result.reason, str)
    if not result.accepted:
        assert result.reason
