"""Kinematics against the firmware's setpoint semantics (facts §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.mock.sim import (
    CameraConfig,
    Gap9Config,
    OdometryConfig,
    SimConfig,
    Simulation,
    SupervisorBit,
)
from groundstation.mock.sim import commands as c
from groundstation.mock.sim.patterns import LAB_START


def make_sim(**kw) -> Simulation:
    kw.setdefault("gap9", Gap9Config(mcl=False))
    kw.setdefault("camera", CameraConfig(render=False))
    return Simulation(config=SimConfig(**kw))


def bit(sim: Simulation, b: SupervisorBit) -> bool:
    return bool(sim.supervisor_info & (1 << int(b)))


def stream(sim: Simulation, setpoint, duration: float, rate_hz: float = 20.0) -> None:
    """Send ``setpoint`` at ``rate_hz`` for ``duration`` seconds (the last one at the end)."""
    n = round(duration * rate_hz)
    for _ in range(n):
        sim.apply(setpoint)
        sim.step(1.0 / rate_hz)


def est_xyz(sim: Simulation) -> np.ndarray:
    e = sim.state_estimate()
    return np.array([e.x, e.y, e.z])


def test_boots_on_the_floor_motors_off_until_steered():
    sim = make_sim()
    sim.advance_to(3.0)
    assert sim.true_state().z == 0.0
    assert not sim.vehicle.motors_on
    assert not bit(sim, SupervisorBit.IS_FLYING)
    assert bit(sim, SupervisorBit.IS_ARMED) and bit(sim, SupervisorBit.CAN_FLY)
    assert bit(sim, SupervisorBit.AUTO_ARM)
    e = sim.state_estimate()
    assert (e.x, e.y, e.z, e.yaw) == (0.0, 0.0, 0.0, 0.0)


def test_hl_takeoff_goto_land_follows_commands_within_5cm():
    sim = make_sim()
    sim.advance_to(0.2)
    assert sim.apply(c.HlTakeoff(height=0.8, duration_s=2.0)) == 0
    climb = []
    while sim.t < 2.2 + 0.5:
        sim.step(0.01)
        climb.append(est_xyz(sim))
    climb = np.array(climb)
    # straight up: never more than 5 cm off the vertical line, never overshooting
    assert np.max(np.hypot(climb[:, 0], climb[:, 1])) < 0.05
    assert np.max(climb[:, 2]) < 0.85
    assert abs(climb[-1, 2] - 0.8) < 0.05
    assert bit(sim, SupervisorBit.IS_FLYING)

    start = est_xyz(sim)
    goal = np.array([1.0, 0.5, 0.8])
    assert sim.apply(c.HlGoTo(1.0, 0.5, 0.8, math.radians(30), duration_s=3.0)) == 0
    t_end = sim.t + 3.0
    path = []
    while sim.t < t_end - 1e-9:
        sim.step(0.01)
        path.append(est_xyz(sim))
    path = np.array(path)
    # arrives within 5 cm by the end of its duration ...
    assert np.linalg.norm(path[-1] - goal) < 0.05
    # ... along the commanded segment
    seg = goal - start
    s = np.clip((path - start) @ seg / (seg @ seg), 0, 1)
    off_line = np.linalg.norm(path - (start + s[:, None] * seg), axis=1)
    assert off_line.max() < 0.05
    assert abs(sim.state_estimate().yaw - 30.0) < 3.0
    # a relative go_to is relative to where the planner is
    assert sim.apply(c.HlGoTo(-0.5, 0.0, 0.0, 0.0, duration_s=2.0, relative=True)) == 0
    sim.step(2.0)
    assert np.linalg.norm(est_xyz(sim) - np.array([0.5, 0.5, 0.8])) < 0.05
    # holding after the go_to: no watchdog trip
    sim.step(3.0)
    assert not sim.vehicle.levelled_out and not bit(sim, SupervisorBit.IS_LOCKED)
    assert np.linalg.norm(est_xyz(sim) - np.array([0.5, 0.5, 0.8])) < 0.05

    assert sim.apply(c.HlLand(height=0.0, duration_s=2.0)) == 0
    sim.step(2.5)
    assert sim.true_state().z == 0.0
    assert not sim.vehicle.motors_on  # the planner goes idle after a landing
    assert not bit(sim, SupervisorBit.IS_FLYING)


def test_setpoint_stream_stops_level_out_after_half_second_then_lock_after_two():
    sim = make_sim()
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.8), 2.0)
    assert abs(sim.true_state().z - 0.8) < 0.05
    stream(sim, c.VelocityWorldSetpoint(0.3, 0.0, 0.0, 0.0), 1.0)
    t_last = sim.t - 0.05  # the last setpoint was applied one period before the step ended
    v_before = math.hypot(sim.true_state().vx, sim.true_state().vy)
    assert v_before > 0.25
    sim.advance_to(t_last + 0.45)
    assert not sim.vehicle.levelled_out
    assert math.hypot(sim.true_state().vx, sim.true_state().vy) > 0.25  # still commanded
    sim.advance_to(t_last + 0.55)
    assert sim.vehicle.levelled_out
    st = sim.true_state()
    assert (st.roll_deg, st.pitch_deg) == (0.0, 0.0)
    z_level = st.z
    speeds = []
    while sim.t + 0.05 < t_last + 1.9:
        sim.step(0.05)
        speeds.append(math.hypot(sim.true_state().vx, sim.true_state().vy))
        assert abs(sim.true_state().z - z_level) < 0.02  # z kept
        assert not bit(sim, SupervisorBit.IS_LOCKED)
    assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:], strict=False))  # slowing
    assert speeds[-1] < 0.5 * v_before
    sim.advance_to(t_last + 2.05)
    assert bit(sim, SupervisorBit.IS_LOCKED)
    assert not sim.vehicle.motors_on
    sim.step(1.0)
    assert sim.true_state().z == 0.0
    # locked: nothing flies it any more, until a reboot
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.8), 1.0)
    assert sim.true_state().z == 0.0
    assert sim.apply(c.HlTakeoff(0.8, 2.0)) == c.EBUSY
    tick_before = sim.stm32_tick_ms()
    sim.apply(c.Reboot("test"))
    assert not bit(sim, SupervisorBit.IS_LOCKED)
    assert sim.stm32_tick_ms() < tick_before and sim.stm32_tick_ms() <= 1
    assert sim.apply(c.HlTakeoff(0.5, 1.0)) == 0
    sim.step(1.5)
    assert abs(sim.true_state().z - 0.5) < 0.05


def test_fresh_setpoints_bring_it_back_from_level_out():
    sim = make_sim()
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.6), 2.0)
    sim.step(1.0)
    assert sim.vehicle.levelled_out
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.6), 0.5)
    assert not sim.vehicle.levelled_out and not bit(sim, SupervisorBit.IS_LOCKED)


def test_emergency_stop_latches_until_reboot():
    sim = make_sim()
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 2.0)
    sim.apply(c.EmergencyStop())
    sim.step(1.0)
    assert sim.true_state().z == 0.0
    assert bit(sim, SupervisorBit.IS_LOCKED) and not bit(sim, SupervisorBit.CAN_FLY)
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 1.0)
    assert sim.true_state().z == 0.0
    assert sim.apply(c.NotifySetpointsStop()) == 0
    assert sim.apply(c.HlTakeoff(0.7, 1.0)) == c.EBUSY
    sim.apply(c.Arm(True))
    assert sim.last_arm_result == (False, True)  # refused while locked
    sim.step(5.0)
    assert bit(sim, SupervisorBit.IS_LOCKED)
    sim.apply(c.Reboot())
    assert not bit(sim, SupervisorBit.IS_LOCKED)


def test_emergency_stop_watchdog_must_be_repeated():
    sim = make_sim()
    sim.apply(c.EmergencyStopWatchdog())
    for _ in range(20):  # repeated every 0.5 s: fine
        stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 0.5)
        sim.apply(c.EmergencyStopWatchdog())
    assert sim.vehicle.motors_on and not bit(sim, SupervisorBit.IS_LOCKED)
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 1.2)  # no watchdog ping for 1.2 s
    assert bit(sim, SupervisorBit.IS_LOCKED)
    assert sim.vehicle.emergency


def test_wall_makes_a_crash_state_not_an_exception():
    sim = make_sim(odometry=OdometryConfig.perfect())
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 2.0)
    # the corridor wall is about 0.7 m to the left (+y) of the lab start
    stream(sim, c.VelocityWorldSetpoint(0.0, 0.5, 0.0, 0.0), 3.0)
    assert bit(sim, SupervisorBit.IS_CRASHED)
    assert not bit(sim, SupervisorBit.CAN_FLY)
    st = sim.true_state()
    assert st.z == 0.0
    assert sim.map.is_free(st.x, st.y)
    assert 0.4 < st.y - LAB_START[1] < 0.8
    assert sim.apply(c.HlTakeoff(0.7, 1.0)) == c.EBUSY
    sim.apply(c.Recover())
    assert sim.last_recover_result == (True, True)
    assert not bit(sim, SupervisorBit.IS_CRASHED)


def test_stop_setpoint_drops_the_drone():
    sim = make_sim()
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 1.0), 2.5)
    sim.apply(c.StopSetpoint())
    sim.step(0.2)
    assert sim.true_state().z < 0.95 and sim.true_state().vz < -1.0  # free fall
    sim.step(0.5)
    assert sim.true_state().z == 0.0 and not bit(sim, SupervisorBit.IS_LOCKED)


def test_low_level_setpoint_locks_out_hl_until_notify_stop():
    sim = make_sim()
    stream(sim, c.PositionSetpoint(0.0, 0.0, 0.6, 0.0), 2.0)
    assert bit(sim, SupervisorBit.HL_DISABLED)
    # the planner accepts the go_to but its setpoints lose against the CRTP priority
    assert sim.apply(c.HlGoTo(0.5, 0.0, 0.6, 0.0, 1.0)) == 0
    sim.step(0.3)
    assert abs(sim.state_estimate().x) < 0.02
    sim.step(2.0)  # the last position setpoint ages: watchdog, level out, then locked
    assert bit(sim, SupervisorBit.IS_LOCKED)

    sim = make_sim()
    stream(sim, c.PositionSetpoint(0.0, 0.0, 0.6, 0.0), 2.0)
    sim.apply(c.NotifySetpointsStop(100))
    assert not bit(sim, SupervisorBit.HL_DISABLED)
    assert sim.apply(c.HlGoTo(0.5, 0.0, 0.6, 0.0, 1.5)) == 0
    sim.step(1.6)
    assert np.linalg.norm(est_xyz(sim) - [0.5, 0.0, 0.6]) < 0.05
    sim.step(3.0)
    assert not bit(sim, SupervisorBit.IS_LOCKED)  # HL holding refreshes the setpoint

    # notify-stop without a following HL command: the idle planner's null setpoint stops
    sim = make_sim()
    stream(sim, c.PositionSetpoint(0.0, 0.0, 0.6, 0.0), 2.0)
    sim.apply(c.NotifySetpointsStop())
    sim.step(0.1)
    assert not sim.vehicle.motors_on


def test_position_yaw_in_degrees_and_hover_in_body_frame():
    sim = make_sim(odometry=OdometryConfig.perfect())
    stream(sim, c.PositionSetpoint(0.0, 0.0, 0.7, 90.0), 3.0)
    assert abs(sim.state_estimate().yaw - 90.0) < 1.0
    # body-frame forward while facing +90 deg moves along +y of the odometry frame
    y0 = sim.state_estimate().y
    x0 = sim.state_estimate().x
    stream(sim, c.HoverSetpoint(0.2, 0.0, 0.0, 0.7), 1.5)
    e = sim.state_estimate()
    assert e.y - y0 > 0.2 and abs(e.x - x0) < 0.03
    assert abs(e.z - 0.7) < 0.03


def test_odometry_starts_at_zero_and_drifts_from_truth():
    sim = make_sim()  # default odometry errors
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 2.0)
    stream(sim, c.VelocityWorldSetpoint(1.0, 0.0, 0.0, 0.0), 3.0)  # along the corridor (+x)
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 1.0)
    e, t = sim.state_estimate(), sim.true_state()
    moved_est = math.hypot(e.x, e.y)
    moved_true = math.hypot(t.x - LAB_START[0], t.y - LAB_START[1])
    assert moved_est > 2.0
    assert abs(moved_est - moved_true) > 0.02  # the scale error shows
    assert abs(moved_est / moved_true - 1.02) < 0.01

    perfect = make_sim(odometry=OdometryConfig.perfect())
    stream(perfect, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 2.0)
    stream(perfect, c.VelocityWorldSetpoint(1.0, 0.0, 0.0, 0.0), 3.0)
    e, t = perfect.state_estimate(), perfect.true_state()
    assert e.x == pytest.approx(t.x - LAB_START[0], abs=1e-9)
    assert e.y == pytest.approx(t.y - LAB_START[1], abs=1e-9)
    assert e.z == pytest.approx(t.z, abs=1e-12)


def test_scripted_mode_ignores_setpoints_except_stop_and_emergency():
    sim = make_sim(pattern="hover")
    sim.advance_to(4.0)
    assert abs(sim.true_state().z - 0.9) < 1e-6
    stream(sim, c.HoverSetpoint(0.5, 0.0, 0.0, 0.3), 1.0)
    assert abs(sim.true_state().z - 0.9) < 1e-6
    assert sim.apply(c.HlLand(0.0, 1.0)) == c.EBUSY
    sim.apply(c.StopSetpoint())
    sim.step(1.0)
    assert sim.true_state().z == 0.0 and not sim.scripted

    sim = make_sim(pattern="hover")
    sim.advance_to(4.0)
    sim.apply(c.EmergencyStop())
    sim.step(1.0)
    assert sim.true_state().z == 0.0 and bit(sim, SupervisorBit.IS_LOCKED)


def test_malformed_rpyt_close_link_zero_thrust_stops_motors():
    sim = make_sim()
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.5), 2.0)
    sim.apply(c.RpytSetpoint(0.0, 0.0, 0.0, 0))  # what cflib's close_link sends
    sim.step(0.1)
    assert not sim.vehicle.motors_on


def test_estimated_velocity_is_smooth_and_scaled_like_the_position():
    sim = make_sim()  # default odometry noise
    stream(sim, c.HoverSetpoint(0.0, 0.0, 0.0, 0.7), 2.0)
    speeds = []
    for _ in range(40):
        sim.apply(c.HoverSetpoint(0.0, 0.0, 0.0, 0.7))
        sim.step(0.01)
        e = sim.state_estimate()
        speeds.append(math.hypot(e.vx, e.vy))
    assert max(speeds) < 0.01  # hovering: no per-step noise in the velocity
    stream(sim, c.VelocityWorldSetpoint(0.5, 0.0, 0.0, 0.0), 1.5)
    e = sim.state_estimate()
    assert e.vx == pytest.approx(0.5, abs=0.02) and abs(e.vy) < 0.02
