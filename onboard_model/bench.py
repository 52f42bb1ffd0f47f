"""Benchmark of the onboard model: ``python -m onboard_model.bench``.

Replays seq_a (4096 particles) through ``OnboardMcl.offline`` and prints the median time per
kernel call by event kind next to the C reference (REFERENCE_RESULTS.md, single core,
x86-64, glibc libm build), and the whole replay time (file loading and hashing excluded).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from .mcl import OnboardMcl

# REFERENCE_RESULTS.md, "median µs, same code with glibc libm" (the realistic C cost) and the
# oracle build with correctly rounded binary128 math.
C_GLIBC_US = {
    "init": 294.2,
    "predict": 324.6,
    "correct": 1372.3,
    "fuse": 297.8,
    "resample": 19.9,
    "get_prediction": 31.5,
}
C_ORACLE_US = {
    "init": 281.7,
    "predict": 5735.7,
    "correct": 11057.7,
    "fuse": 9472.5,
    "resample": 20.5,
    "get_prediction": 5526.3,
}
KINDS = ("init", "predict", "correct", "fuse", "resample", "get_prediction")


def default_inputs() -> Path:
    here = Path(__file__).resolve().parent.parent
    return here / "tests" / "data" / "golden" / "seq_a.inputs.npz"


def c_reference_total_us(counts: dict[str, int]) -> float:
    """The C glibc-build total for these call counts (sum over its calls)."""
    return sum(C_GLIBC_US[k] * counts.get(k, 0) for k in KINDS)


def _collector(store: dict[str, list[int]]):
    def record(kind: str, ns: int) -> None:
        store[kind].append(ns)

    return record


def run(inputs_path: Path, particle_num: int, seed: int, repeats: int) -> dict:
    with np.load(inputs_path) as d:
        inputs = {k: np.array(d[k]) for k in ("odom", "scan", "detections")}
    samples: dict[str, list[int]] = defaultdict(list)
    # warm-up: numba compilation or cache load, and the LCG tables
    t0 = time.perf_counter()
    list(OnboardMcl(particle_num=particle_num, seed=seed).offline(inputs))
    first_s = time.perf_counter() - t0
    replay_s = []
    counts: dict[str, int] = {}
    for _ in range(repeats):
        # no per-event particle snapshots: they exist for hashing, which is excluded
        model = OnboardMcl(particle_num=particle_num, seed=seed, snapshots=False)
        t0 = time.perf_counter()
        list(model.offline(inputs))
        replay_s.append(time.perf_counter() - t0)
        per_run: dict[str, list[int]] = defaultdict(list)
        timed = OnboardMcl(particle_num=particle_num, seed=seed, timer=_collector(per_run))
        per_run.clear()  # the constructor's own init is not part of the replay
        list(timed.offline(inputs))
        for k, v in per_run.items():
            samples[k].extend(v)
        counts = {k: len(v) for k, v in per_run.items()}
    return {"samples": samples, "replay_s": replay_s, "counts": counts, "first_s": first_s}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m onboard_model.bench", description=__doc__)
    ap.add_argument("--inputs", type=Path, default=default_inputs())
    ap.add_argument("--particles", type=int, default=4096)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    res = run(args.inputs, args.particles, args.seed, args.repeats)
    samples, counts = res["samples"], res["counts"]
    print(f"onboard_model benchmark: {args.inputs.name}, N={args.particles}, seed {args.seed}")
    print(
        f"{'kind':<16}{'calls':>7}{'model µs':>12}{'C glibc µs':>12}{'ratio':>8}{'C oracle µs':>13}"
    )
    for k in KINDS:
        if k not in samples:
            continue
        med = statistics.median(samples[k]) / 1000.0
        ratio = med / C_GLIBC_US[k]
        print(
            f"{k:<16}{counts.get(k, 0):>7}{med:>12.1f}{C_GLIBC_US[k]:>12.1f}{ratio:>7.2f}x"
            f"{C_ORACLE_US[k]:>13.1f}"
        )
    replay = statistics.median(res["replay_s"])
    c_total = c_reference_total_us(counts) / 1e6
    print(
        f"whole replay: {replay:.3f} s (median of {args.repeats}), C glibc reference total "
        f"{c_total:.3f} s, ratio {replay / c_total:.2f}x (required <= 3x)"
    )
    print(
        f"first replay in this process (numba cache load, or compilation when the cache is "
        f"cold): {res['first_s']:.2f} s"
    )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
