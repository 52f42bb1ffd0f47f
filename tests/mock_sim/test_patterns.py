"""Scripted flight patterns stay in free space; trajectory files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.mock.sim import (
    CameraConfig,
    Gap9Config,
    SimConfig,
    Simulation,
    SupervisorBit,
    TrajectoryPattern,
    make_pattern,
)
from groundstation.mock.sim.patterns import LAB_START, LAB_TOUR, WaypointLoop, pattern_clearance
from onboard_model.map import SemanticMap


@pytest.fixture(scope="module")
def lab() -> SemanticMap:
    return SemanticMap.lab()


def sample(pattern, t_end, dt=0.02):
    ts = np.arange(0.0, t_end, dt)
    return ts, np.array([pattern.pose_at(float(t)) for t in ts])


@pytest.mark.parametrize("name", ["tour", "square", "hover"])
def test_patterns_keep_clear_of_walls_for_two_laps(lab, name):
    p = make_pattern(name, lab, LAB_START)
    lap = getattr(p, "lap_s", 30.0)
    t_end = 3.0 + 2 * lap
    assert pattern_clearance(lab, p, t_end, dt=0.02) >= 0.2
    ts, poses = sample(p, t_end)
    # take-off to 0.9 m (inside the MCL's 0.5..1.3 m gate), then level flight
    assert poses[0, 2] == 0.0
    assert np.all(np.abs(poses[ts > 3.0, 2] - 0.9) < 1e-9)
    # bounded speed and acceleration (smooth legs and turns)
    v = np.diff(poses[:, :2], axis=0) / 0.02
    speed = np.hypot(v[:, 0], v[:, 1])
    assert speed.max() < 1.0
    yawrate = np.abs(np.diff(poses[:, 3])) / 0.02
    assert yawrate.max() < 2.5


def test_tour_is_a_loop_through_the_lab(lab):
    p = make_pattern("tour", lab, LAB_START)
    assert np.all(lab.is_free(np.array(LAB_TOUR)[:, 0], np.array(LAB_TOUR)[:, 1]))
    a = np.array(p.pose_at(3.0))
    b = np.array(p.pose_at(3.0 + p.lap_s))
    np.testing.assert_allclose(a[:3], b[:3], atol=1e-9)
    assert math.cos(a[3] - b[3]) == pytest.approx(1.0)
    _, poses = sample(p, 3.0 + p.lap_s, dt=0.1)
    span = poses[:, :2].max(axis=0) - poses[:, :2].min(axis=0)
    assert span[0] > 4.0 and span[1] > 4.0  # visits corridor and rooms


def test_scripted_tour_flies_without_crashing(lab):
    sim = Simulation(
        lab,
        SimConfig(pattern="tour", gap9=Gap9Config(mcl=False), camera=CameraConfig(render=False)),
    )
    sim.advance_to(25.0)
    info = sim.supervisor_info
    assert not info & (1 << SupervisorBit.IS_CRASHED)
    assert info & (1 << SupervisorBit.IS_FLYING)
    st = sim.true_state()
    want = sim.vehicle.script.pose_at(25.0)
    assert (st.x, st.y, st.z) == pytest.approx(want[:3], abs=1e-9)
    # the state estimate drifts from the truth (and lives in its own frame)
    e = sim.state_estimate()
    assert math.hypot(e.x - (st.x - LAB_START[0]), e.y - (st.y - LAB_START[1])) > 0.005


def test_trajectory_csv_round_trip(tmp_path, lab):
    path = tmp_path / "traj.csv"
    path.write_text(
        "t,x,y,z,yaw\n0,-1.0,0.2,0.0,0.0\n2,-1.0,0.2,0.9,0.0\n6,0.5,0.2,0.9,3.0\n8,0.5,0.2,0.9,-3.0\n"
    )
    p = TrajectoryPattern.from_csv(path)
    assert p.pose_at(1.0) == pytest.approx((-1.0, 0.2, 0.45, 0.0))
    assert p.pose_at(4.0) == pytest.approx((-0.25, 0.2, 0.9, 1.5))
    # yaw unwrapped: 3.0 -> -3.0 is a short turn through pi
    assert p.pose_at(7.0)[3] == pytest.approx(math.pi, abs=0.01)
    assert p.pose_at(100.0)[:3] == pytest.approx((0.5, 0.2, 0.9))
    sim = Simulation(lab, SimConfig(gap9=Gap9Config(mcl=False), camera=CameraConfig(render=False)))
    sim.start_trajectory(str(path))
    sim.advance_to(4.0)
    assert sim.true_state().x == pytest.approx(-0.25, abs=1e-3)
    bad = tmp_path / "bad.csv"
    bad.write_text("0,1,2,3,4\n1,1,2,3\n")
    with pytest.raises(ValueError):
        TrajectoryPattern.from_csv(bad)
    with pytest.raises(ValueError):
        TrajectoryPattern(np.array([[0, 0, 0, 0, 0], [0, 1, 1, 1, 1]]))


def test_unknown_pattern_fails_and_an_open_path_ends_at_its_last_point(lab):
    with pytest.raises(ValueError):
        make_pattern("zigzag", lab, LAB_START)
    loop = WaypointLoop(np.array([(0.0, 0.0), (1.0, 0.0)]), loop=False)
    assert loop.pose_at(1e6)[:2] == pytest.approx((1.0, 0.0))
