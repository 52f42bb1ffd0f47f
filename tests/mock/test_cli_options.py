"""``groundstation mock`` options: image stream, GAP9, truth CSV, duration.

Parsing is checked in-process (the options land in MockDroneConfig / SimConfig); one short
subprocess run checks what the options do, and a killed mock leaves a truth file that
``groundstation.evaluate`` reads.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from groundstation.cli import build_parser
from groundstation.commands.mock import config_from_args
from groundstation.evaluate import read_truth
from groundstation.mock.drone import MockDrone, TruthWriter
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config


def _config(*argv: str):
    args = build_parser().parse_args(["mock", *argv])
    return config_from_args(args)


def _parse_error(*argv: str, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["mock", *argv])
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_defaults_are_the_simulators_defaults():
    config = _config()
    # one deliberate difference: the CLI draws objects so the ground detector sees them
    assert config.sim_options["camera"] == CameraConfig(object_style="patches")
    assert config.sim_options["gap9"] == Gap9Config()
    assert config.gap9_boot == "power" and config.truth_out is None


def test_image_and_gap9_options_reach_the_simulation():
    config = _config(
        "--image-format", "jpeg", "--image-size", "320x240", "--image-rate", "2.5",
        "--jpeg-quality", "60", "--gap9-particles", "1024", "--gap9-seed", "7",
        "--gap9-profile", "deployed", "--gap9-perturb", "--gap9-perturb-seed", "99",
        "--gap9-perturb-odometry", "0.1", "--gap9-boot", "link", "--truth-out", "t.csv",
    )  # fmt: skip
    camera, gap9 = config.sim_options["camera"], config.sim_options["gap9"]
    assert (camera.image_format, camera.width, camera.height) == ("jpeg", 320, 240)
    assert camera.rate_hz == 2.5 and camera.jpeg_quality == 60 and camera.render
    assert (gap9.particle_num, gap9.seed, gap9.profile) == (1024, 7, "deployed")
    assert gap9.perturbed and gap9.effective_seed == 99 and gap9.perturb_odometry_m == 0.1
    assert config.gap9_boot == "link" and config.truth_out == "t.csv"
    assert not _config("--gap9-no-mcl").sim_options["gap9"].mcl
    assert not _config("--no-render").sim_options["camera"].render
    assert not _config("--gap9-float-boxes").sim_options["gap9"].quantize_detections
    assert _config("--gap9-perturb").sim_options["gap9"].effective_seed == 14


def test_bad_options_are_refused(capsys):
    assert "WxH" in _parse_error("--image-size", "320", capsys=capsys)
    assert "out of range" in _parse_error("--image-size", "2x2", capsys=capsys)
    assert "invalid choice" in _parse_error("--image-format", "png", capsys=capsys)
    assert "invalid choice" in _parse_error("--gap9-profile", "x", capsys=capsys)
    assert ">= 1" in _parse_error("--gap9-particles", "0", capsys=capsys)
    assert ">= 0" in _parse_error("--duration", "-1", capsys=capsys)
    assert "not allowed" in _parse_error("--gap9-perturb", "--gap9-no-mcl", capsys=capsys)
    with pytest.raises(ValueError, match="jpeg-quality"):
        _config("--jpeg-quality", "0")


def test_the_simulation_uses_them():
    config = _config("--image-format", "jpeg", "--image-size", "160x120", "--gap9-particles",
                     "256", "--gap9-seed", "5", "--udp-port", "0", "--no-cpx")  # fmt: skip
    drone = MockDrone(config)
    assert drone.cpx is None
    assert drone.sim.gap9.mcl_running and drone.sim.gap9._mcl.particle_num == 256
    assert drone.sim.gap9._mcl.seed == 5
    events = drone.sim.advance_to(0.5)
    images = [e for e in events if type(e).__name__ == "CameraEvent"]
    assert images and all((e.width, e.height, e.image_format) == (160, 120, 1) for e in images)
    assert images[0].pixels[:2] == b"\xff\xd8"  # a JPEG


def test_truth_writer_rows_are_what_evaluate_reads(tmp_path):
    path = tmp_path / "truth.csv"
    writer = TruthWriter(path)
    writer.write(66, (1.0, -2.5, 0.9, 3.0))
    writer.write(133, (1.25, -2.5, 0.9, -3.0))
    # flushed as it goes: readable before close
    truth = read_truth(path)
    assert truth.tolist() == [[66, 1.0, -2.5, 0.9, 3.0], [133, 1.25, -2.5, 0.9, -3.0]]
    writer.close()
    assert path.read_text().splitlines()[0] == "tick_ms,x,y,z,yaw"


def _start(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation", "mock", "--udp-port", "0", "--no-cpx", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip


def test_a_short_run_writes_the_truth_and_a_killed_one_leaves_a_usable_file(tmp_path):
    path = tmp_path / "truth.csv"
    proc = _start(
        "--pattern", "tour", "--duration", "1.5", "--status-interval", "0.5",
        "--gap9-no-mcl", "--no-render", "--image-rate", "2", "--truth-out", str(path),
    )  # fmt: skip
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "camera 2 Hz no pixels; GAP9 without MCL" in out
    assert f"truth -> {path}" in out and out.rstrip().endswith("mock drone: stopped")
    truth = read_truth(path)
    # 15 Hz of STM32 time for 1.5 s, rising through the tour's take-off
    assert 18 <= len(truth) <= 25
    assert set(np.diff(truth[:, 0])) <= {66, 67}
    assert truth[0, 1:3] == pytest.approx([-1.0, 0.2]) and truth[-1, 3] > truth[0, 3]

    killed = tmp_path / "killed.csv"
    proc = _start("--pattern", "hover", "--gap9-no-mcl", "--no-render", "--truth-out",
                  str(killed))  # fmt: skip
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end and (
            not killed.exists() or len(killed.read_text().splitlines()) < 10
        ):
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    rows = read_truth(killed)
    assert len(rows) >= 9
    assert killed.read_text().endswith("\n")  # whole rows only
