"""The C initialiser parser and the float literal writer/reader."""

from __future__ import annotations

import struct
from decimal import Decimal, getcontext
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard_model.cheaders import (
    CHeaderError,
    c_float_literal,
    decimal_to_float32,
    fraction_to_float32,
    parse_c_arrays,
)


def bits(x: np.ndarray | np.floating) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).view(np.uint32)


finite_f32_bits = st.integers(0, 2**32 - 1).filter(lambda b: (b >> 23) & 0xFF != 0xFF)


@settings(max_examples=500, deadline=None)
@given(finite_f32_bits)
def test_literal_round_trips_every_finite_bit_pattern(b: int) -> None:
    x = np.array([b], dtype=np.uint32).view(np.float32)[0]
    text = c_float_literal(x)
    assert text.endswith("f") and ("." in text or "e" in text)
    arrays = parse_c_arrays(f"float a[1] = {{ {text} }};")
    assert int(bits(arrays["a"].values)[0]) == b


@pytest.mark.parametrize(
    "value",
    [0.0, -0.0, 1e-45, -1e-45, 1.1754942e-38, 1.17549435e-38, 3.4028235e38, -3.4028235e38, 0.1],
)
def test_literal_special_values(value: float) -> None:
    x = np.float32(value)
    text = c_float_literal(x)
    back = parse_c_arrays(f"float a[] = {{{text}}};")["a"].values[0]
    assert bits(back) == bits(x)
    if value == 0.0 and np.signbit(x):
        assert text == "-0.0f"


@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
def test_non_finite_values_are_refused(value: float) -> None:
    with pytest.raises(ValueError, match="inf/NaN"):
        c_float_literal(value)


def test_shortest_digits() -> None:
    assert c_float_literal(0.8684) == "0.8684f"
    assert c_float_literal(2965.0) == "2965.0f"
    assert c_float_literal(1e-45) == "1.0e-45f"
    assert c_float_literal(np.float32(87039.425)) == "87039.42f"


def _exact_decimal(q: Fraction, digits: int = 60) -> str:
    getcontext().prec = digits
    return str(Decimal(q.numerator) / Decimal(q.denominator))


def test_double_rounding_of_unsuffixed_literals_follows_c() -> None:
    # A decimal just above the binary32 midpoint between 1.0 and 1 + 2^-23, closer than half a
    # binary64 ulp: as a double constant it rounds onto the midpoint, and the conversion to
    # float then ties to even (1.0). With an f suffix it rounds once, up.
    mid = Fraction(1) + Fraction(1, 2**24)
    text = _exact_decimal(mid + Fraction(1, 2**60))
    arrays = parse_c_arrays(f"float a[2] = {{ {text}, {text}f }};")
    a = arrays["a"].values
    assert a[0] == np.float32(1.0)
    assert a[1] == np.nextafter(np.float32(1.0), np.float32(2.0))
    assert decimal_to_float32(text) == a[1]


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 2**31 - 1), st.integers(-60, 29))
def test_decimal_to_float32_is_correctly_rounded(mantissa: int, exp10: int) -> None:
    q = Fraction(mantissa) * Fraction(10) ** exp10
    text = f"{mantissa}e{exp10}"
    f = decimal_to_float32(text)
    # reference: nearest binary32 by exact comparison with both neighbours
    assert f == fraction_to_float32(q)
    lo, hi = np.nextafter(f, np.float32(0)), np.nextafter(f, np.float32(np.inf))
    err = abs(Fraction(float(f)) - q)
    assert err <= abs(Fraction(float(lo)) - q) and err <= abs(Fraction(float(hi)) - q)


def test_parser_handles_comments_hex_octal_signs_and_trailing_commas() -> None:
    text = """
    /* a block comment with { braces } and ; semicolons */
    #include <stdint.h>
    #define ROWS 2
    #define COLS (3)
    // a line comment { ;
    static const uint16_t grid [ROWS][COLS] = {
        { 0x10, 010, 7u, },   /* hex, octal, suffix, trailing comma */
        { +1, 0X0a , 65535 },
    };
    extern int ignored[4];
    int function_body(void) { return 3; }
    float f[][2] = {{1, -2.5}, {0x1.8p1f, .5e1}, {-0x10},};
    """
    arrays = parse_c_arrays(text)
    assert set(arrays) == {"grid", "f"}
    assert arrays["grid"].values.dtype == np.uint16
    assert arrays["grid"].values.tolist() == [[16, 8, 7], [1, 10, 65535]]
    f = arrays["f"].values
    assert f.dtype == np.float32 and f.shape == (3, 2)
    assert f.tolist() == [[1.0, -2.5], [3.0, 5.0], [-16.0, 0.0]]


def test_brace_elision_and_short_rows_zero_fill() -> None:
    arrays = parse_c_arrays(
        "unsigned char a[2][3] = {1, 2, 3, 4};\n"
        "short b[3][2] = {{1}, 2, 3, {4}};\n"
        "double c[2] = {1e-300};"
    )
    assert arrays["a"].values.dtype == np.uint8
    assert arrays["a"].values.tolist() == [[1, 2, 3], [4, 0, 0]]
    assert arrays["b"].values.tolist() == [[1, 0], [2, 3], [4, 0]]
    assert arrays["c"].values.dtype == np.float64 and arrays["c"].values[0] == 1e-300


def test_unsized_first_dimension_counts_rows() -> None:
    arrays = parse_c_arrays("float rows[][3] = {{1, 2, 3}, {4}, {5, 6}};")
    assert arrays["rows"].values.shape == (3, 3)
    assert arrays["rows"].values[2].tolist() == [5.0, 6.0, 0.0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("uint8_t a[2] = {1, 256};", "does not fit uint8"),
        ("uint8_t a[2] = {1, -1};", "does not fit uint8"),
        ("uint16_t a[2] = {1, 2.5};", "integer array but holds '2.5'"),
        ("uint16_t a[1] = {1, 2};", "too many initializers"),
        ("float a[2] = {1, x};", "unsupported initializer element 'x'"),
        ("float a[2] = {1 2};", "expected ',' or '}'"),
        ("float a[2] = {1, 2}", "expected ';'"),
        ("float a[2] = {1, 2", "unterminated initializer"),
        ("float a[N] = {1};", "macro that is not defined"),
        ("float a[2] = {1e39f};", "overflows float"),
        ("float a[2] = {1e39};", "overflows float"),
        ("uint8_t a[2] = {09};", "invalid octal"),
        ("float a[1] = {8f};", "not a numeric literal: '8f'"),
        ("float a[1] = {1.5u};", "not a numeric literal: '1.5u'"),
        ("/* never closed", "unterminated"),
        ("float a[1] = {1} ; @", "unexpected character '@'"),
    ],
)
def test_parser_errors_are_clear(text: str, message: str) -> None:
    with pytest.raises(CHeaderError, match=message):
        parse_c_arrays(text)


def test_dimension_from_defines_argument() -> None:
    arrays = parse_c_arrays("uint8_t a[N][2] = {{1, 2}};", defines={"N": 1})
    assert arrays["a"].values.tolist() == [[1, 2]]


def test_float_struct_bits_helper_sanity() -> None:
    # -0.0 written and read keeps its sign bit (guards the bits() helper used above)
    v = parse_c_arrays("float a[1] = {-0.0f};")["a"].values
    assert struct.pack("<f", float(v[0])) == b"\x00\x00\x00\x80"


C_PIECES = st.sampled_from(
    [
        "float", "uint8_t", "uint16_t", "PI_L2", "a", "b", "[", "]", "[2]", "[]", "[3]", "=",
        "{", "}", "{", "}", ",", ";", "-", "+", "1", "0x1F", "07", "09", "1.5", "1e400", ".5f",
        "0x1p-3", "8f", "/*", "*/", "//", "\n", " ", "#define N 2\n", "N", "(", ")", "@", "'x'",
        '"s"', "1e39f", "2.5e-50f", "65536",
    ]
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(st.lists(C_PIECES, max_size=40))
def test_parser_raises_only_cheadererror_on_any_text(pieces: list[str]) -> None:
    text = " ".join(pieces)
    try:
        arrays = parse_c_arrays(text)
    except CHeaderError:
        return
    for arr in arrays.values():
        assert arr.values.shape == arr.dims


def test_deep_nesting_is_an_error_not_a_crash() -> None:
    with pytest.raises(CHeaderError, match="nested"):
        parse_c_arrays("float a[1] = " + "{" * 5000 + "1" + "}" * 5000 + ";")


def test_float_max_boundary_is_decided_exactly() -> None:
    flt_max = np.finfo(np.float32).max
    mid = Fraction(2**128 - 2**103)  # halfway between FLT_MAX and 2^128
    below = _exact_decimal(mid - Fraction(2**40), 60)
    assert decimal_to_float32(below) == flt_max
    assert fraction_to_float32(-(mid - 1)) == -flt_max
    with pytest.raises(CHeaderError, match="overflows"):
        decimal_to_float32(_exact_decimal(mid, 60))
    with pytest.raises(CHeaderError, match="overflows"):
        fraction_to_float32(mid)
