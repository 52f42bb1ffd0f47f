"""Correctly rounded binary32 math against the oracle table, and the midpoint resolution."""

from pathlib import Path

import mpmath
import numpy as np
import pytest

from onboard_model import crmath

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


@pytest.fixture(scope="module")
def table():
    with np.load(GOLDEN / "units_math.npz") as d:
        return {k: np.array(d[k]) for k in ("math_fn", "math_x", "math_y", "math_out")}


FUNCS = {
    0: lambda x, y: crmath.sinf(x),
    1: lambda x, y: crmath.cosf(x),
    2: lambda x, y: crmath.tanf(x),
    3: lambda x, y: crmath.expf(x),
    4: lambda x, y: crmath.atan2f(x, y),  # math_x is the ordinate
    5: lambda x, y: crmath.powf(x, y),
}


@pytest.mark.parametrize("fn", sorted(FUNCS))
def test_every_row_of_units_math(table, fn):
    sel = table["math_fn"] == fn
    assert sel.sum() == 5000
    got = FUNCS[fn](table["math_x"][sel], table["math_y"][sel])
    assert got.dtype == np.float32
    want = table["math_out"][sel]
    bad = np.flatnonzero(got.view(np.uint32) != want.view(np.uint32))
    assert bad.size == 0, f"{bad.size} rows differ, first x={table['math_x'][sel][bad[0]]!r}"


def test_scalars_stay_scalars():
    assert crmath.sinf(np.float32(1.0)).shape == ()
    assert crmath.atan2f(np.float32(1.0), np.float32(2.0)).shape == ()
    assert crmath.cosf(np.ones((3, 4), np.float32)[:, 1]).shape == (3,)


def _mp_round(name, *args):
    with mpmath.workprec(300):
        v = crmath._MP_FUNCS[name](*(mpmath.mpf(float(a)) for a in args))
        return crmath._mp_to_f32(v, np.float32(float(v)))


@mpmath.workprec(200)
def test_resolver_picks_the_even_neighbour_on_an_exact_tie():
    one = np.float32(1.0)
    tie_down = mpmath.mpf(1) + mpmath.mpf(2) ** -24  # midpoint of 1 and 1 + 2^-23
    assert crmath._mp_to_f32(tie_down, one) == one
    tie_up = mpmath.mpf(1) + 3 * mpmath.mpf(2) ** -24  # midpoint of 1 + 2^-23 and 1 + 2^-22
    assert crmath._mp_to_f32(tie_up, one) == np.float32(1 + 2**-22)
    just_above = tie_down + mpmath.mpf(2) ** -80
    assert crmath._mp_to_f32(just_above, one) == np.nextafter(one, np.float32(2))


def test_exact_midpoint_results_round_to_even():
    # 2^-150 lies exactly between 0 and the smallest subnormal: ties to even gives 0;
    # 3 * 2^-150 lies between 2^-149 (odd) and 2^-148 (even).
    assert crmath.powf(np.float32(2), np.float32(-150)) == 0
    got = crmath.powf(np.float32(2), np.float32(-150)) + np.float32(0)
    assert got.view(np.uint32) == 0
    assert crmath.near_midpoint(np.array([2.0**-150, 3 * 2.0**-150])).all()


def test_inputs_near_a_midpoint_are_detected_and_resolved_exactly():
    rng = np.random.default_rng(7)
    x = rng.uniform(-6.3, 6.3, 400_000).astype(np.float32)
    y64 = np.sin(x.astype(np.float64))
    hard = np.flatnonzero(crmath.near_midpoint(y64))
    assert hard.size > 0  # about 2^-15 of random inputs fall in the window
    got = crmath.sinf(x[hard])
    want = np.array([_mp_round("sin", v) for v in x[hard]], dtype=np.float32)
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))


def test_wrong_side_binary64_value_is_corrected_by_the_exact_path():
    # Hand round_to_f32 a binary64 value just across the midpoint from the true result:
    # the float64 rounding alone would be wrong; the resolver must restore the right value.
    rng = np.random.default_rng(3)
    x = rng.uniform(-3, 3, 64).astype(np.float32)
    fixed = 0
    for xi in x:
        true32 = _mp_round("sin", xi)
        with mpmath.workprec(300):
            exact = mpmath.sin(mpmath.mpf(float(xi)))
            nb = np.nextafter(true32, np.float32(np.inf if exact > float(true32) else -np.inf))
            mid = (mpmath.mpf(float(true32)) + mpmath.mpf(float(nb))) / 2
            # 1 binary64 ulp past the midpoint, on the neighbour's side
            wrong = np.float64(float(mid))
            wrong = np.nextafter(wrong, float(nb))
        assert np.float32(wrong) == nb  # plain rounding would pick the neighbour
        got = crmath.round_to_f32("sin", np.array([wrong]), np.array([xi]))
        assert got[0] == true32
        fixed += 1
    assert fixed == 64


def test_special_values_follow_c():
    assert np.isnan(crmath.sinf(np.float32(np.inf)))
    assert crmath.expf(np.float32(-110.0)) == 0
    assert crmath.expf(np.float32(0.0)) == 1
    assert np.isinf(crmath.expf(np.float32(100.0)))
    assert crmath.atan2f(np.float32(0.0), np.float32(-1.0)) == np.float32(np.pi)
