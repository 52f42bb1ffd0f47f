"""Fuzz every decoder: ``python -m bench.fuzz [-n N] [--seed S] [TARGET ...]``.

Each module ``bench/fuzz_*.py`` defines ``targets() -> list[FuzzTarget]``. A target is a
decode function plus valid example inputs. Every target gets N inputs: a third purely
random, the rest mutations of valid examples (bit flips, truncation, extension, length
field lies, byte splices). Any exception that is not a ``protocol.DecodeError`` counts as
a failure; the first few are printed with the input that caused them.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import random
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import bench
from protocol.errors import DecodeError


@dataclass
class FuzzTarget:
    name: str
    decode: Callable[[bytes], object]
    seeds: Sequence[bytes]
    # Byte offsets holding length fields, so mutations can lie about lengths on purpose.
    length_offsets: Sequence[int] = field(default_factory=tuple)
    max_random_len: int = 300


def mutate(rng: random.Random, data: bytes, length_offsets: Sequence[int]) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        kind = rng.randrange(6)
        if kind == 0 and buf:  # bit flips
            for _ in range(rng.randint(1, 4)):
                i = rng.randrange(len(buf))
                buf[i] ^= 1 << rng.randrange(8)
        elif kind == 1 and buf:  # truncation
            del buf[rng.randrange(len(buf)) :]
        elif kind == 2:  # extension
            buf += rng.randbytes(rng.randint(1, 64))
        elif kind == 3 and length_offsets:  # length-field lies
            off = rng.choice(list(length_offsets))
            if off + 1 < len(buf):
                lie = rng.choice([0, 1, 0xFF, 0xFFFF, rng.randrange(0x10000)])
                buf[off] = lie & 0xFF
                buf[off + 1] = (lie >> 8) & 0xFF
        elif kind == 4 and buf:  # overwrite a random byte with an edge value
            buf[rng.randrange(len(buf))] = rng.choice([0, 1, 0x7F, 0x80, 0xFF])
        elif kind == 5 and len(buf) > 2:  # splice: duplicate or drop a slice
            a = rng.randrange(len(buf))
            b = rng.randrange(a, len(buf))
            if rng.random() < 0.5:
                buf[a:a] = buf[a:b]
            else:
                del buf[a:b]
    return bytes(buf)


def run_target(t: FuzzTarget, n: int, rng: random.Random) -> tuple[int, int, int]:
    """Returns (inputs, decode errors, failures)."""
    errors = failures = 0
    seeds = list(t.seeds)
    for i in range(n):
        if i % 3 == 0 or not seeds:
            data = rng.randbytes(rng.randint(0, t.max_random_len))
        else:
            data = mutate(rng, rng.choice(seeds), t.length_offsets)
        try:
            t.decode(data)
        except DecodeError:
            errors += 1
        except Exception:  # noqa: BLE001 - counting exactly these is the point
            failures += 1
            if failures <= 3:
                print(f"  FAIL {t.name} on {data.hex()}")
                traceback.print_exc(limit=3)
    return n, errors, failures


def collect() -> list[FuzzTarget]:
    out: list[FuzzTarget] = []
    for m in sorted(pkgutil.iter_modules(bench.__path__), key=lambda m: m.name):
        if m.name.startswith("fuzz_"):
            out.extend(importlib.import_module(f"bench.{m.name}").targets())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=100_000, help="inputs per target")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("names", nargs="*", help="only these targets")
    args = ap.parse_args(argv)
    total_fail = 0
    for t in collect():
        if args.names and t.name not in args.names:
            continue
        t0 = time.perf_counter()
        n, errs, fails = run_target(t, args.n, random.Random(f"{args.seed}:{t.name}"))
        total_fail += fails
        dt = time.perf_counter() - t0
        print(
            f"{t.name:32s} inputs {n:7d}  DecodeError {errs:7d}  ok {n - errs - fails:7d}"
            f"  failures {fails}  ({dt:.1f} s)",
            flush=True,
        )
    print("fuzz:", "FAILED" if total_fail else "all decoders raised only DecodeError")
    return 1 if total_fail else 0


if __name__ == "__main__":
    sys.exit(main())
