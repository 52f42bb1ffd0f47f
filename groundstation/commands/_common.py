"""Pieces shared by the long-running commands: options, stop signals, the status line."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from groundstation.model_stage import ModelConfig


def add_link_options(p: argparse.ArgumentParser, *, uri_required: bool = False) -> None:
    p.add_argument(
        "--uri",
        required=uri_required,
        help="cflib URI of the drone (radio://0/80/2M/E7E7E7E7E7, udp://127.0.0.1:19850)",
    )
    p.add_argument(
        "--wifi", metavar="HOST:PORT", help="the AI-deck NINA's CPX stream (e.g. 192.168.4.1:5000)"
    )
    p.add_argument("--serial", metavar="URL", help="a console on a pyserial URL")


def add_firmware_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--firmware",
        choices=("bridge", "nano-smcl"),
        default="bridge",
        help="what the drone runs: our bridge app (default) or the published "
        "Nano-SMCL firmware (log-block capture, console poses)",
    )


def add_model_options(p: argparse.ArgumentParser, *, default_on: bool) -> None:
    p.add_argument("--map", type=Path, help="semantic map .npz (default: the lab map)")
    p.add_argument("--particles", type=int, default=4096, help="particle count (default 4096)")
    p.add_argument("--seed", type=int, default=13, help="the MCL's RNG seed (default 13)")
    p.add_argument(
        "--profile",
        choices=("intended", "deployed"),
        default="intended",
        help="live driver profile (docs/onboard-model.md)",
    )
    if default_on:
        p.add_argument(
            "--no-model", dest="model", action="store_false", help="do not run the onboard model"
        )
    else:
        p.add_argument("--model", action="store_true", help="run the onboard model")


def model_config(args: argparse.Namespace) -> ModelConfig | None:
    if not getattr(args, "model", False):
        return None
    if args.particles < 1:
        raise SystemExit("--particles must be at least 1")
    return ModelConfig(particle_num=args.particles, seed=args.seed, profile=args.profile)


class StopSignal:
    """SIGINT/SIGTERM (and an optional duration) end a command cleanly instead of raising."""

    def __init__(self, duration: float | None = None) -> None:
        self.event = threading.Event()
        self.reason = ""
        self.deadline = None if duration is None else time.monotonic() + duration
        self._old: dict[int, object] = {}

    def __enter__(self) -> StopSignal:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)  # type: ignore[arg-type]

    def _handle(self, signum: int, frame: object) -> None:
        self.reason = signal.Signals(signum).name
        self.event.set()

    def wait(self, timeout: float) -> bool:
        """True once the command should stop."""
        if self.deadline is not None:
            left = self.deadline - time.monotonic()
            if left <= 0:
                self.reason = self.reason or "duration reached"
                return True
            timeout = min(timeout, left)
        return self.event.wait(timeout)


class StatusPrinter:
    """Prints a status line in place on a terminal, one per period otherwise."""

    def __init__(self, make_line: Callable[[], str], stream=None) -> None:
        self.make_line = make_line
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self._width = 0

    def update(self) -> None:
        line = self.make_line()
        if self.tty:
            pad = max(0, self._width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
