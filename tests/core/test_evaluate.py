"""Convergence, success and ATE on hand-made trajectories with known answers."""

import numpy as np
import pytest

from groundstation.evaluate import Trajectories, evaluate, read_truth, truth_at, write_truth


def traj(errors, dt_ms=100):
    n = len(errors)
    ticks = np.arange(n) * dt_ms + 5000
    model = np.stack([np.asarray(errors, float), np.zeros(n), np.zeros(n)], axis=1)
    truth = np.stack([ticks, np.zeros(n), np.zeros(n), np.full(n, 0.9), np.zeros(n)], axis=1)
    return Trajectories(ticks, model, np.zeros((n, 3))), truth


def test_converges_when_the_error_stays_low_for_two_seconds():
    # 3 s lost, a 1 s dip (not convergence), 1 s lost, then 10 s tracked at 0.2 m
    errors = [3.0] * 30 + [0.3] * 10 + [2.0] * 10 + [0.2] * 100
    t, truth = traj(errors)
    r = evaluate(t, truth)
    assert r.converged and r.convergence_time_s == pytest.approx(5.0)
    assert r.success
    assert r.ate_m == pytest.approx(0.2)
    assert r.share_below_threshold == pytest.approx(110 / 150)


def test_losing_track_for_more_than_two_seconds_is_not_success():
    errors = [0.1] * 40 + [1.0] * 25 + [0.1] * 40
    t, truth = traj(errors)
    r = evaluate(t, truth)
    assert r.converged and r.convergence_time_s == 0.0
    assert not r.success
    # a 1.5 s loss is tolerated
    r2 = evaluate(*traj([0.1] * 40 + [1.0] * 15 + [0.1] * 40))
    assert r2.success


def test_never_converged():
    r = evaluate(*traj([1.0] * 50))
    assert not r.converged and not r.success and r.ate_m is None


def test_truth_csv_round_trip_and_interpolation(tmp_path):
    path = tmp_path / "truth.csv"
    write_truth(path, [(1000, (0.0, 1.0, 0.9, 3.1)), (1100, (1.0, 1.0, 0.9, -3.1))])
    truth = read_truth(path)
    mid = truth_at(truth, np.array([1050.0]))[0]
    assert mid[0] == pytest.approx(0.5)
    # yaw is interpolated across the wrap, not through zero
    assert abs(abs(mid[3]) - np.pi) < 0.1
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="columns"):
        read_truth(tmp_path / "bad.csv")
