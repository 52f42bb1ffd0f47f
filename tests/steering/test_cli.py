"""The steer, teleop and subscribe commands as real processes against the mock drone."""

from __future__ import annotations

import json
import math
import os
import pty
import select
import signal
import subprocess
import sys
import time

import pytest

from groundstation.commands.steer import parse_steps
from groundstation.mock.drone import MockDrone
from groundstation.zenoh_bridge.config import loopback_config
from tests.mock.conftest import fast_options
from tests.zenoh_bridge.conftest import free_port, wait_for

pytestmark = pytest.mark.timeout(90)
FLYING = 1 << 4
LOCKED = 1 << 6
CMD = [sys.executable, "-m", "groundstation"]


@pytest.fixture
def drone():
    with MockDrone(udp_port=0, cpx_port=None, seed=5, sim_options=fast_options()) as d:
        yield d


def test_parse_steps():
    steps = parse_steps(
        "takeoff --height 0.4 goto 1 -0.5 0.6 0.3 --relative then velocity -0.1 0 0 0 "
        "--for 2 land".split()
    )
    assert [s.command for s in steps] == ["takeoff", "goto", "velocity", "land"]
    assert steps[0].flags == {"--height": 0.4}
    assert steps[1].values == {"x": 1.0, "y": -0.5, "z": 0.6, "yaw": 0.3}
    assert steps[1].switches == {"--relative"}
    assert steps[2].values["vx"] == -0.1 and steps[2].flags == {"--for": 2.0}
    for bad, why in (("goto 1 2", "needs X Y Z"), ("fly", "unknown command"),
                     ("takeoff --height", "needs a value"), ("land --fast", "unknown option"),
                     ("stop 3", "unexpected"), ("", "no command")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            parse_steps(bad.split())


def test_steer_holds_after_takeoff_and_lands_on_ctrl_c(drone):
    proc = subprocess.Popen(
        [*CMD, "steer", "--uri", drone.crtp_uri, "takeoff", "--height", "0.4", "--duration", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert wait_for(lambda: drone.supervisor_info() & FLYING, 20.0), "never took off"
        time.sleep(1.5)
        assert drone.true_state().z == pytest.approx(0.4, abs=0.05)
        assert proc.poll() is None  # still holding the link while the drone flies
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 130, err[-2000:]
    assert "takeoff: ok" in out and "land:" in out
    assert not drone.supervisor_info() & FLYING
    assert drone.true_state().z < 0.05
    assert not drone.supervisor_info() & LOCKED


def test_steer_refusal_exits_nonzero(drone):
    # goto before takeoff: refused, nothing flies
    proc = subprocess.run([*CMD, "steer", "--uri", drone.crtp_uri, "goto", "1", "0", "0.5"],
                          capture_output=True, text=True, timeout=40)  # fmt: skip
    assert proc.returncode == 1
    assert "goto: REFUSED: not flying" in proc.stdout
    assert not drone.supervisor_info() & FLYING


def _read_until(fd: int, text: str, timeout: float) -> str:
    buf = b""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            if text.encode() in buf:
                break
    return buf.decode(errors="replace")


def test_teleop_flies_from_keys_and_lands_when_the_terminal_goes(drone):
    pid, fd = pty.fork()
    if pid == 0:  # child: the teleop process on the pty
        try:
            os.environ["TERM"] = "xterm"
            os.execv(sys.executable, [*CMD, "teleop", "--uri", drone.crtp_uri, "--key-time", "0.7"])
        finally:
            os._exit(127)  # never return into pytest in the child
    try:
        screen = _read_until(fd, "ready", 25.0)
        assert "teleop" in screen, screen[-500:]
        os.write(fd, b"t")
        assert wait_for(lambda: drone.supervisor_info() & FLYING, 5.0), "t did not take off"
        time.sleep(2.5)
        z0 = drone.true_state().z
        for _ in range(8):  # r: climb while the key "repeats"
            os.write(fd, b"r")
            time.sleep(0.1)
        time.sleep(0.3)
        assert drone.true_state().z > z0 + 0.05
        # the terminal goes away: the kernel hangs up the session (SIGHUP) -> land
        os.close(fd)
        fd = -1
        assert wait_for(lambda: not drone.supervisor_info() & FLYING, 15.0), "did not land"
        assert drone.true_state().z < 0.05
        assert not drone.supervisor_info() & LOCKED
        _, status = os.waitpid(pid, 0)
        pid = 0
    finally:
        if fd >= 0:
            os.close(fd)
        if pid:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)


def test_subscribe_prints_what_arrives():
    import zenoh

    port = free_port()
    session = zenoh.open(loopback_config(listen=[f"tcp/127.0.0.1:{port}"]))
    proc = subprocess.Popen(
        [*CMD, "subscribe", "cf/cf/pose", "--count", "3", "--raw",
         "--zenoh-connect", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        pub = session.declare_publisher("cf/cf/pose", encoding=zenoh.Encoding.APPLICATION_JSON)
        end = time.monotonic() + 20
        k = 0
        while proc.poll() is None and time.monotonic() < end:
            pub.put(json.dumps({"t": 1.0, "x": k, "y": 0.0, "yaw": 0.0, "frame": "map"}))
            k += 1
            time.sleep(0.05)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        session.close()
    lines = out.strip().splitlines()
    assert proc.returncode == 0, err[-1000:]
    assert len(lines) == 3
    key, _, body = lines[0].partition(": ")
    assert key == "cf/cf/pose" and json.loads(body)["frame"] == "map"


def test_teleop_keys_map_to_commands():
    import argparse
    import curses

    from groundstation.commands.teleop import ESC, _Lost, handle_key
    from groundstation.steering import Mode, SteeringController
    from protocol.commander import EmergencyStop, HlLand, HlTakeoff, VelocityWorldSetpoint
    from tests.steering.test_steering import FakeLink, FakeState

    link = FakeLink()
    state = FakeState(yaw=math.pi / 2)  # facing +y: body forward is world +y
    ctl = SteeringController(link.send, state)
    args = argparse.Namespace(speed=0.3, vz=0.2, yaw_rate=45.0, height=0.5, key_time=0.7)
    assert "REFUSED" in handle_key(ctl, ord("w"), args)  # not flying yet
    handle_key(ctl, ord("T"), args)
    assert link.of(HlTakeoff)
    state.pose = (0.0, 0.0, 0.5, math.pi / 2)
    assert wait_for(lambda: ctl.mode == Mode.HOLDING, 5.0)  # takeoff's planned time passed
    link.clear()
    handle_key(ctl, curses.KEY_UP, args)
    ((_, sp),) = link.of(VelocityWorldSetpoint)
    assert (sp.vx, sp.vy) == pytest.approx((0.0, 0.3), abs=1e-6)
    link.clear()
    handle_key(ctl, ord("q"), args)
    ((_, sp),) = link.of(VelocityWorldSetpoint)
    assert sp.yawrate == pytest.approx(45.0, rel=1e-5)
    assert handle_key(ctl, ord("?"), args) is None
    handle_key(ctl, ord("l"), args)
    assert link.of(HlLand) and ctl.mode == Mode.LANDING
    handle_key(ctl, ESC, args)
    assert link.of(EmergencyStop)
    with pytest.raises(_Lost):
        handle_key(ctl, ord("x"), args)
