"""Both golden sequences end to end through the offline driver (FORMAT.md §5-6)."""

from pathlib import Path

import numpy as np
import pytest

from onboard_model.mcl import EVENT_KINDS, OnboardMcl, particles_sha256

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def _load(name):
    with np.load(GOLDEN / name) as d:
        return {k: np.array(d[k]) for k in d.files}


@pytest.fixture(scope="module", params=["seq_a", "seq_b"])
def case(request):
    inputs = _load(f"{request.param}.inputs.npz")
    trace = _load(f"{request.param}.trace.npz")
    model = OnboardMcl(particle_num=int(trace["particle_num"]), seed=int(trace["seed"]))
    return request.param, inputs, trace, list(model.offline(inputs))


def test_every_event_is_bit_exact(case):
    name, _, t, events = case
    assert len(events) == len(t["event_kind"]), name
    for e, ev in enumerate(events):
        where = f"{name} event {e}"
        assert EVENT_KINDS.index(ev.kind) == t["event_kind"][e], where
        assert ev.row == t["event_row"][e], where
        assert ev.det_row == t["event_det_row"][e], where
        assert ev.rng == t["event_rng"][e], where
        assert ev.aux == t["event_aux"][e], where
        assert ev.sha256() == t["event_sha256"][e], where
        if t["event_has_pred"][e]:
            assert np.array(ev.prediction, np.float32).tobytes() == t["event_pred"][e].tobytes()
        else:
            assert ev.prediction is None, where
        if ev.kind == "predict":
            assert np.array(ev.cmd, np.float32).tobytes() == t["event_cmd"][e].tobytes(), where
        else:
            assert ev.cmd is None and np.isnan(t["event_cmd"][e]).all(), where


def test_checkpoints_are_bit_identical(case):
    name, _, t, events = case
    for k, e in enumerate(t["checkpoint_event_idx"]):
        got = events[int(e)].particles
        assert got.dtype == np.float32 and got.shape == t["checkpoint_particles"][k].shape
        assert got.tobytes() == t["checkpoint_particles"][k].tobytes(), f"{name} event {e}"
        assert particles_sha256(got) == t["event_sha256"][e]


def test_event_counts_match_the_reference_results(case):
    name, _, _, events = case
    counts = [sum(ev.kind == kind for ev in events) for kind in EVENT_KINDS]
    assert counts == {"seq_a": [1, 135, 132, 80, 212], "seq_b": [1, 53, 40, 39, 79]}[name]


def test_events_are_frozen_snapshots(case):
    _, _, _, events = case
    ev = events[-1]
    with pytest.raises((AttributeError, TypeError)):
        ev.rng = 0  # type: ignore[misc]
    with pytest.raises(ValueError):
        ev.particles[0, 0] = 1.0  # read-only view of the snapshot


def test_offline_restarts_from_the_seed():
    inputs = _load("seq_b.inputs.npz")
    trace = _load("seq_b.trace.npz")
    model = OnboardMcl(particle_num=int(trace["particle_num"]), seed=int(trace["seed"]))
    first = [ev.rng for ev in model.offline(inputs)]
    second = [ev.rng for ev in model.offline(inputs)]
    assert first == second == list(trace["event_rng"])
    assert model.rng_state == int(trace["event_rng"][-1])
    assert model.particles.shape == (int(trace["particle_num"]), 4)
    assert np.array(model.prediction, np.float32).tobytes() == trace["event_pred"][-1].tobytes()


def test_configuration_is_validated():
    with pytest.raises(ValueError):
        OnboardMcl(particle_num=0)
    with pytest.raises(ValueError):
        OnboardMcl(particle_num=16, profile="parallel")


def test_row_log_matches_the_trace_rows():
    from onboard_model.mcl import RowLog

    inputs = _load("seq_b.inputs.npz")
    trace = _load("seq_b.trace.npz")
    model = OnboardMcl(particle_num=int(trace["particle_num"]), seed=int(trace["seed"]))
    rows = RowLog.empty(inputs["odom"].shape[0])
    list(model.offline(inputs, rows))
    for name in ("gate", "trigger", "masked", "fused"):
        np.testing.assert_array_equal(getattr(rows, name), trace[f"row_{name}"], err_msg=name)


def test_event_without_snapshot_cannot_be_hashed():
    from onboard_model.mcl import Event

    ev = Event("init", -1, -1, 13, None, None, 0)
    with pytest.raises(ValueError):
        ev.sha256()


def test_snapshots_can_be_switched_off():
    inputs = _load("seq_b.inputs.npz")
    trace = _load("seq_b.trace.npz")
    model = OnboardMcl(
        particle_num=int(trace["particle_num"]), seed=int(trace["seed"]), snapshots=False
    )
    events = list(model.offline(inputs))
    assert [ev.rng for ev in events] == list(trace["event_rng"])
    with pytest.raises(ValueError):
        events[-1].sha256()
    assert particles_sha256(model.particles) == trace["event_sha256"][-1]
