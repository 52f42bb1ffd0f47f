"""Run every benchmark module ``bench/bench_*.py`` (each has ``main() -> None``) and print
its numbers and wall time, each in a fresh interpreter. Benchmarks measure; they never
assert.

    python -m bench.run                 # all, short settings (about 5-6 minutes on 2 cores)
    python -m bench.run core bridge     # only these (``core`` or ``bench_core``)
    python -m bench.run --long          # the figures of docs/performance.md (about 25 minutes)
    python -m bench.run --list

The short settings shorten the long benchmarks through their environment variables; a
variable already set in the environment wins over both settings. ``BENCH_LONG=1`` is the
same as ``--long``. A benchmark that fails is reported and the others still run; the exit
status is then 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import subprocess
import sys
import time
import traceback

import bench

# variable: (short, long)
SETTINGS: dict[str, tuple[str, str]] = {
    "BENCH_CORE_MINUTES": ("1", "10"),  # bench_core: the replayed recording's length
    "BENCH_BRIDGE_SECONDS": ("30", "60"),  # bench_bridge: latency window per mock mode
    "BENCH_BRIDGE_IDLE_SECONDS": ("10", "30"),  # bench_bridge: idle CPU window per case
    "MOCK_BENCH_SECONDS": ("60", "600"),  # bench_mock: the mock's long-run health
    "BENCH_DETECTOR_SECONDS": ("30", "120"),  # bench_detector_live/_run: ground detector live
}


def bench_names() -> list[str]:
    return sorted(
        m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_")
    )


def run_one(name: str, *, isolated: bool = True) -> bool:
    """Runs ``bench.<name>.main()``; False if it failed. ``isolated``: in a fresh interpreter,
    so that no benchmark sees another's leftovers (threads, cflib drivers, logging levels,
    numba and onnxruntime thread pools, a fragmented heap)."""
    if isolated:
        code = f"import bench.{name} as m; m.main()"
        root = os.path.dirname(os.path.abspath(bench.__path__[0]))  # where ``bench`` imports from
        proc = subprocess.run([sys.executable, "-c", code], cwd=root, check=False)
        return proc.returncode == 0
    try:
        importlib.import_module(f"bench.{name}").main()
    except Exception:  # noqa: BLE001 - one broken benchmark must not hide the others
        traceback.print_exc()
        return False
    finally:
        sys.stdout.flush()
    return True


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.run",
        description="Run the benchmarks (bench/bench_*.py) and print their figures.",
    )
    p.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    p.add_argument("--long", action="store_true", help="the long settings (docs figures)")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--same-process", action="store_true",
                   help="run them all in this interpreter (default: each in a fresh one)")  # fmt: skip
    args = p.parse_args(argv)
    names = bench_names()
    if args.list:
        print("\n".join(names))
        return 0
    wanted = set(args.names)
    unknown = {w for w in wanted if w not in names and f"bench_{w}" not in names}
    if unknown:
        p.error(f"unknown benchmark(s): {', '.join(sorted(unknown))} (see --list)")
    long = args.long or os.environ.get("BENCH_LONG", "") not in ("", "0")
    for var, (short, full) in SETTINGS.items():
        os.environ.setdefault(var, full if long else short)
    print(
        f"settings ({'long' if long else 'short'}): "
        + ", ".join(f"{var}={os.environ[var]}" for var in SETTINGS),
        flush=True,
    )
    failed: list[str] = []
    t_all = time.perf_counter()
    for name in names:
        if wanted and name.removeprefix("bench_") not in wanted and name not in wanted:
            continue
        print(f"== {name}", flush=True)
        t = time.perf_counter()
        if not run_one(name, isolated=not args.same_process):
            failed.append(name)
        print(f"-- {name}: {time.perf_counter() - t:.1f} s", flush=True)
    print(
        f"== all: {time.perf_counter() - t_all:.1f} s"
        + (f"; FAILED: {', '.join(failed)}" if failed else "")
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
