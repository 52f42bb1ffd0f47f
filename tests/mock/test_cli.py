"""``groundstation mock`` as a user runs it: a subprocess, free ports, Ctrl-C."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

from tests.mock.conftest import close_cflib, open_cflib


def _start(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "groundstation",
            "mock",
            "--udp-port",
            "0",
            "--cpx-port",
            "0",
            *args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _read_until(proc: subprocess.Popen[str], pattern: str, timeout: float = 20.0) -> list[str]:
    lines: list[str] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip("\n"))
        if re.search(pattern, line):
            return lines
    raise AssertionError(f"no line matching {pattern!r} in {lines}")


def test_cli_prints_where_it_listens_and_stops_on_ctrl_c():
    proc = _start("--seed", "3", "--status-interval", "0.3")
    try:
        lines = _read_until(proc, r"^mock drone: map")
        uri = re.search(r"(udp://127\.0\.0\.1:\d+)", "\n".join(lines)).group(1)
        assert re.search(r"CPX  tcp://127\.0\.0\.1:\d+", "\n".join(lines))
        scf = open_cflib(uri, timeout=15)
        try:
            assert scf.cf.param.get_value("deck.bcAI") == "1"
        finally:
            close_cflib(scf)
        status = _read_until(proc, r"^t=\s*\d")
        assert "landed" in status[-1] and "crtp=" in status[-1]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert out.rstrip().endswith("mock drone: stopped")


def test_cli_duration_and_bad_fault_spec():
    proc = _start("--duration", "0.6", "--status-interval", "0.2", "--faults", "crtp.loss=0.1")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "mock drone: faults crtp.loss=0.1" in out
    assert "faults lost=" in out
    bad = _start("--faults", "crtp.loss=2")
    out, err = bad.communicate(timeout=30)
    assert bad.returncode == 2 and "probability" in err
