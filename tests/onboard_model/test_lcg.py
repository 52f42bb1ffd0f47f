"""The firmware LCG: golden draws, and jump-ahead against the plain sequential generator."""

from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_model import lcg

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"
states = st.integers(min_value=0, max_value=2**32 - 1)


def test_generate_random_float_golden():
    with np.load(GOLDEN / "units_scalar.npz") as d:
        values, st_after = lcg.stream(int(d["grf_seed"]), 10000)
        assert values.tobytes() == d["grf_values"].tobytes()
        assert st_after.tobytes() == d["grf_states"].tobytes()
        v1, s1 = lcg.stream(d["grf1_state_before"], 1)
        assert v1[:, 0].tobytes() == d["grf1_value"].tobytes()
        assert s1[:, 0].tobytes() == d["grf1_state_after"].tobytes()
        assert lcg.jump(int(d["grf_seed"]), 10000) == int(d["grf_states"][-1])


def _plain(state, k):
    for _ in range(k):
        state = (state * 1103515245 + 12345) % 2**32
    return state


@settings(max_examples=200, deadline=None)
@given(states, st.integers(min_value=0, max_value=500))
def test_jump_equals_k_plain_steps(s, k):
    assert lcg.jump(s, k) == _plain(s, k)


@settings(max_examples=200, deadline=None)
@given(states, st.integers(0, 2**40), st.integers(0, 2**40))
def test_jumps_compose(s, a, b):
    assert lcg.jump(lcg.jump(s, a), b) == lcg.jump(s, a + b)


@settings(max_examples=100, deadline=None)
@given(states, st.integers(min_value=1, max_value=400))
def test_stream_equals_sequential_stream(s, k):
    v, states_after = lcg.stream(s, k)
    v_ref, s_ref = lcg.sequential_stream(s, k)
    assert v.tobytes() == v_ref.tobytes()
    assert states_after.tobytes() == s_ref.tobytes()
    assert lcg.stream_values(s, k).tobytes() == v_ref.tobytes()
    assert int(states_after[-1]) == lcg.jump(s, k)


@settings(max_examples=100, deadline=None)
@given(st.lists(states, min_size=1, max_size=20), st.integers(1, 50))
def test_stream_from_many_states_is_row_wise(ss, k):
    v, s_after = lcg.stream(np.array(ss, dtype=np.uint32), k)
    assert v.shape == (len(ss), k)
    for i, s in enumerate(ss):
        ref_v, ref_s = lcg.sequential_stream(s, k)
        assert v[i].tobytes() == ref_v.tobytes()
        assert s_after[i].tobytes() == ref_s.tobytes()
    np.testing.assert_array_equal(lcg.jump(np.array(ss, dtype=np.uint32), k), s_after[:, -1])


@settings(max_examples=200, deadline=None)
@given(states)
def test_value_is_the_firmware_formula(s):
    value, new = lcg.draw(s)
    assert new == (s * 1103515245 + 12345) % 2**32
    assert value == np.float32(((new // 65536) % 32768) / 32768.0)
    assert 0.0 <= value < 1.0
    assert lcg.value_of(new) == value


def test_negative_jump_rejected():
    try:
        lcg.affine_power(-1)
    except ValueError:
        return
    raise AssertionError("negative jump accepted")
