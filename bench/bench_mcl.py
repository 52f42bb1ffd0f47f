"""`make bench` entry for the onboard MCL model (see onboard_model/bench.py)."""

from __future__ import annotations


def main() -> None:
    from onboard_model.bench import main as bench_main

    bench_main([])


if __name__ == "__main__":
    main()
