"""Correctly rounded binary32 math: sinf, cosf, tanf, expf, atan2f, powf over numpy arrays.

The golden oracle was built with math functions that round the exact result once to binary32
(FORMAT.md §1), so the model needs the same: the binary32 value nearest to f(x) for binary32
inputs x, ties to even.

How: evaluate f in binary64 (numpy float64 ufuncs, a few binary64 ulps of error at most) and
round to binary32. That is the correct answer unless the exact result lies so close to the
midpoint between two adjacent binary32 values that the binary64 error could put it on the
wrong side. Those near-midpoint inputs are detected (the binary64 result lies within
``MIDPOINT_TOLERANCE`` relative distance of a midpoint, i.e. thousands of binary64 ulps, far
more than any float64 libm error) and only they are re-evaluated with mpmath at
``MP_PRECISION`` bits, which decides the side of the midpoint exactly. A random input lands in
that window with a probability of about 2^-15, so the slow path costs nothing in practice.
The screen is one compiled pass over the binary64 results (``_screen``, on the bits: the
midpoint is where the 29 dropped mantissa bits read 2^28); results outside the binary32
normal range (0, subnormal, inf, NaN) take the generic neighbour test ``near_midpoint``.

numpy's float32 ufuncs (np.sin on float32 arrays, ...) are not correctly rounded and must not
be used anywhere in the model.
"""

from __future__ import annotations

from collections.abc import Callable

import mpmath
import numpy as np
from numba import njit

__all__ = [
    "sinf",
    "cosf",
    "tanf",
    "expf",
    "atan2f",
    "powf",
    "round_to_f32",
    "near_midpoint",
    "resolve_exact",
    "MIDPOINT_TOLERANCE",
    "MP_PRECISION",
]

#: Relative half-width of the window around a binary32 midpoint in which the binary64 value
#: is not trusted: 2^-40 is ~8000 binary64 ulps, while float64 libm errors are <= 4 ulps.
MIDPOINT_TOLERANCE = 2.0**-40
#: Working precision (bits) of the exact re-evaluation.
MP_PRECISION = 256

_F32 = np.float32
_F64 = np.float64

_MP_FUNCS: dict[str, Callable[..., mpmath.mpf]] = {
    "sin": lambda x: mpmath.sin(x),
    "cos": lambda x: mpmath.cos(x),
    "tan": lambda x: mpmath.tan(x),
    "exp": lambda x: mpmath.exp(x),
    "atan2": lambda y, x: mpmath.atan2(y, x),
    "pow": lambda x, y: mpmath.power(x, y),
}


def near_midpoint(y64: np.ndarray) -> np.ndarray:
    """True where the binary64 value lies within the tolerance window of a binary32 midpoint.

    The midpoint that matters is the one between the binary32 rounding ``r`` of ``y64`` and
    the binary32 neighbour of ``r`` on the side of ``y64``. Values that are exactly
    representable (``y64 == r``) are never ambiguous.
    """
    y64 = np.asarray(y64, dtype=_F64)
    with np.errstate(over="ignore", invalid="ignore"):
        r = y64.astype(_F32)
        toward = np.where(y64 >= r.astype(_F64), _F32(np.inf), _F32(-np.inf)).astype(_F32)
        neighbour = np.nextafter(r, toward)
        mid = (r.astype(_F64) + neighbour.astype(_F64)) * 0.5
        window = np.maximum(np.abs(y64) * MIDPOINT_TOLERANCE, 2.0**-1074 * 2**20)
        hard = np.abs(y64 - mid) <= window
    return hard & np.isfinite(y64) & np.isfinite(r) & (y64 != r.astype(_F64))


def _mp_to_f32(value: mpmath.mpf, guess: np.float32) -> np.float32:
    """Round an mpmath value to binary32 (nearest, ties to even) given a close binary32 guess."""
    lo = guess
    # Walk to the pair (lo, hi) of adjacent binary32 values with lo <= value <= hi.
    while mpmath.mpf(float(lo)) > value:
        lo = np.nextafter(lo, _F32(-np.inf))
    while mpmath.mpf(float(np.nextafter(lo, _F32(np.inf)))) < value:
        lo = np.nextafter(lo, _F32(np.inf))
    hi = np.nextafter(lo, _F32(np.inf))
    if mpmath.mpf(float(lo)) == value:
        return _F32(lo)
    mid = (mpmath.mpf(float(lo)) + mpmath.mpf(float(hi))) / 2
    if value < mid:
        return _F32(lo)
    if value > mid:
        return _F32(hi)
    lo_even = (np.array(lo, dtype=_F32).view(np.uint32) & 1) == 0
    return _F32(lo) if lo_even else _F32(hi)


def resolve_exact(name: str, args: tuple[float, ...], guess: np.float32) -> np.float32:
    """Correctly rounded binary32 value of ``name(*args)`` computed with mpmath."""
    with mpmath.workprec(MP_PRECISION):
        value = _MP_FUNCS[name](*(mpmath.mpf(float(a)) for a in args))
        if isinstance(value, mpmath.mpc):  # pow of a negative base: NaN in C
            return _F32(np.nan)
        return _mp_to_f32(value, _F32(guess))


@njit(cache=True, nogil=True)
def _screen(y64, out, idx):
    """Round y64 to binary32 into ``out`` and list the suspicious positions in ``idx``.

    For a result in the binary32 normal range the rounding drops the low 29 of binary64's 52
    mantissa bits, and the midpoint is exactly 2^28 there: a result within 2^12 binary64
    ulps of it (relative 2^-40, MIDPOINT_TOLERANCE) is suspicious. Results outside that range
    (0, subnormal, inf, NaN) are suspicious too and get the generic test.
    """
    bits = y64.view(np.uint64)
    count = 0
    for i in range(y64.size):
        out[i] = np.float32(y64[i])
        b = bits[i]
        low = b & np.uint64(0x1FFFFFFF)
        exponent = (b >> np.uint64(52)) & np.uint64(0x7FF)
        near = low >= np.uint64(2**28 - 2**12) and low <= np.uint64(2**28 + 2**12)
        outside = exponent < np.uint64(1023 - 126) or exponent > np.uint64(1023 + 127)
        if near or outside:
            idx[count] = i
            count += 1
    return count


def round_to_f32(name: str, y64: np.ndarray, *args: np.ndarray) -> np.ndarray:
    """Round binary64 results of ``name`` to binary32, fixing the near-midpoint cases exactly."""
    y64 = np.array(y64, dtype=_F64, copy=None, order="C")  # keeps 0-d arrays 0-d
    out = np.empty(y64.shape, dtype=_F32)
    idx = np.empty(y64.size, dtype=np.int64)
    count = _screen(y64.reshape(-1), out.reshape(-1), idx)
    if count:
        idx = idx[:count]
        hard = idx[near_midpoint(y64.reshape(-1)[idx])]
        if hard.size:
            flat_out = out.reshape(-1)
            flat_args = [np.broadcast_to(a, y64.shape).reshape(-1) for a in args]
            for k in hard:
                flat_out[k] = resolve_exact(name, tuple(a[k] for a in flat_args), flat_out[k])
    return out


def _as_f32(x) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype != _F32:
        a = a.astype(_F32)
    return a


def _unary(name: str, f64: Callable[[np.ndarray], np.ndarray], x) -> np.ndarray:
    x32 = _as_f32(x)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        y64 = f64(x32.astype(_F64))
    return round_to_f32(name, y64, x32)


def sinf(x) -> np.ndarray:
    """Correctly rounded binary32 sin of binary32 ``x`` (array or scalar)."""
    return _unary("sin", np.sin, x)


def cosf(x) -> np.ndarray:
    """Correctly rounded binary32 cos."""
    return _unary("cos", np.cos, x)


def tanf(x) -> np.ndarray:
    """Correctly rounded binary32 tan."""
    return _unary("tan", np.tan, x)


def expf(x) -> np.ndarray:
    """Correctly rounded binary32 exp (underflows to subnormals and 0 like the C)."""
    return _unary("exp", np.exp, x)


def atan2f(y, x) -> np.ndarray:
    """Correctly rounded binary32 atan2(y, x) (y is the ordinate, as in C)."""
    y32, x32 = np.broadcast_arrays(_as_f32(y), _as_f32(x))
    y64 = np.arctan2(y32.astype(_F64), x32.astype(_F64))
    return round_to_f32("atan2", y64, y32, x32)


def powf(x, y) -> np.ndarray:
    """Correctly rounded binary32 pow(x, y)."""
    x32, y32 = np.broadcast_arrays(_as_f32(x), _as_f32(y))
    with np.errstate(over="ignore", under="ignore", invalid="ignore", divide="ignore"):
        y64 = np.power(x32.astype(_F64), y32.astype(_F64))
    return round_to_f32("pow", y64, x32, y32)
