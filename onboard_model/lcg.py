"""The firmware's 32-bit linear congruential generator, with jump-ahead.

``generate_random_float`` in MCL_utils.c updates ``random_int = random_int*1103515245 + 12345``
(mod 2^32) and returns ``((random_int / 65536) % 32768) / 32768.0f``. The value is exact in
binary32 (a 15-bit integer times a power of two).

One step is the affine map ``s -> a*s + c``. k steps compose to ``s -> A_k*s + C_k`` with
``A_k = a^k`` and ``C_k = c*(a^(k-1) + ... + 1)`` (mod 2^32). Tables of (A_k, C_k) give the
states of a whole stream at once (``stream``), and square-and-multiply gives any single jump
(``jump``). This is how the kernels draw K values for N particles in one numpy expression
while staying on exactly the firmware's sequence.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "LCG_A",
    "LCG_C",
    "MASK32",
    "next_state",
    "value_of",
    "draw",
    "affine_power",
    "jump",
    "stream",
    "stream_states",
    "stream_values",
    "sequential_stream",
]

LCG_A = 1103515245
LCG_C = 12345
MASK32 = 0xFFFFFFFF

_U64 = np.uint64


def next_state(state: int) -> int:
    """One plain LCG step (the reference the vectorised forms are tested against)."""
    return (state * LCG_A + LCG_C) & MASK32


def value_of(states) -> np.ndarray:
    """The binary32 value ``((s >> 16) % 32768) / 32768.0f`` of each state (after the step)."""
    s = np.asarray(states, dtype=np.uint32)
    return ((s >> np.uint32(16)) & np.uint32(0x7FFF)).astype(np.float32) / np.float32(32768.0)


def draw(state: int) -> tuple[np.float32, int]:
    """One ``generate_random_float`` call: returns (value, new state)."""
    s = next_state(state)
    return np.float32(((s >> 16) & 0x7FFF) / 32768.0), s


def affine_power(k: int) -> tuple[int, int]:
    """(A_k, C_k) such that k steps map s to (A_k*s + C_k) mod 2^32 (square and multiply)."""
    if k < 0:
        raise ValueError("jump length must be >= 0")
    acc_a, acc_c = 1, 0  # identity
    base_a, base_c = LCG_A, LCG_C
    while k:
        if k & 1:
            # apply acc first, then base: s -> base_a*(acc_a*s + acc_c) + base_c
            acc_a, acc_c = (base_a * acc_a) & MASK32, (base_a * acc_c + base_c) & MASK32
        base_a, base_c = (base_a * base_a) & MASK32, (base_a * base_c + base_c) & MASK32
        k >>= 1
    return acc_a, acc_c


def jump(state, k: int):
    """The state after k draws from ``state`` (int or uint32 array), in O(log k)."""
    a, c = affine_power(k)
    if isinstance(state, (int, np.integer)):
        return (a * int(state) + c) & MASK32
    s = np.asarray(state, dtype=_U64)
    return ((s * _U64(a) + _U64(c)) & _U64(MASK32)).astype(np.uint32)


class _Tables:
    """Lazily grown (A_k, C_k), k = 1..n, as uint32 (numpy uint32 arithmetic wraps mod 2^32)."""

    def __init__(self) -> None:
        self.a = np.zeros(0, dtype=np.uint32)
        self.c = np.zeros(0, dtype=np.uint32)

    def get(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        if n > self.a.size:
            size = max(n, 2 * self.a.size, 1024)
            # a^k by a wrapping uint64 cumulative product (mod 2^64, hence exact mod 2^32),
            # C_k = c * sum_{j<k} a^j by a wrapping cumulative sum.
            powers = np.full(size, LCG_A, dtype=_U64)
            with np.errstate(over="ignore"):
                a_k = np.cumprod(powers, dtype=_U64)
                a_prev = np.concatenate(([_U64(1)], a_k[:-1]))
                c_k = np.cumsum(a_prev * _U64(LCG_C), dtype=_U64)
            self.a = (a_k & _U64(MASK32)).astype(np.uint32)
            self.c = (c_k & _U64(MASK32)).astype(np.uint32)
        return self.a[:n], self.c[:n]


# The tables are a pure function of n (a cache of constants, not model state).
_TABLES = _Tables()


def stream_states(state, k: int) -> np.ndarray:
    """States after each of the next k draws. ``state`` int -> (k,); array (M,) -> (M, k)."""
    a, c = _TABLES.get(k)
    if isinstance(state, (int, np.integer)):
        out = a * np.uint32(int(state) & MASK32)
        out += c
        return out
    s = np.asarray(state, dtype=np.uint32)[..., None]
    return s * a + c


def stream_values(state: int, k: int) -> np.ndarray:
    """Only the next k values from an int state (the hot path of predict/init_uniform)."""
    v = stream_states(state, k)
    v >>= np.uint32(16)
    v &= np.uint32(0x7FFF)
    out = v.astype(np.float32)
    out *= np.float32(1.0 / 32768.0)  # exact: a power of two, as the C's / 32768.0f
    return out


def stream(state, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The next k values and states from ``state`` (vectorised; see ``stream_states``)."""
    states = stream_states(state, k)
    return value_of(states), states


def sequential_stream(state: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The same as ``stream`` for an int state, one plain step at a time (test reference)."""
    values = np.empty(k, dtype=np.float32)
    states = np.empty(k, dtype=np.uint32)
    s = state
    for i in range(k):
        values[i], s = draw(s)
        states[i] = s
    return values, states
