"""``MockDrone(firmware="nano-smcl")``: the published Nano-SMCL firmware's face (the persona of
``groundstation.nanosmcl.persona``): its log TOC, the ToF arrays in the log values, the
GAP9's RESULTS as console text on CRTP port 0, nothing on the app channel, no HIL."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from groundstation.cli import build_parser
from groundstation.commands.mock import config_from_args
from groundstation.mock.crtp_server import LOG_TOC_CRC, LOG_VARIABLES
from groundstation.mock.drone import MockDrone, nano_smcl_sim_defaults
from groundstation.mock.sim import commands as cmd
from groundstation.mock.sim.camera import CameraConfig
from groundstation.mock.sim.gap9 import Gap9Config
from groundstation.nanosmcl.persona import NanoSmclPersona
from protocol.spi import Odometry, TimestampFrame, TofMeasurementFrame

N_STOCK = len(LOG_VARIABLES)


def _options(**extra: object) -> dict[str, object]:
    options: dict[str, object] = {
        "gap9": Gap9Config(particle_num=256, profile="deployed"),
        "camera": CameraConfig(render=False),
    }
    options.update(extra)
    return options


def _drone(**kw: object) -> MockDrone:
    kw.setdefault("sim_options", _options())
    return MockDrone(udp_port=0, cpx_port=None, firmware="nano-smcl", **kw)


def test_the_firmware_option_is_checked_and_the_defaults_follow_the_published_app():
    with pytest.raises(ValueError, match="firmware"):
        MockDrone(udp_port=0, cpx_port=None, firmware="crazyflie")
    assert nano_smcl_sim_defaults({}, read_ms=3) == {
        "tof_rate_hz": 1000.0 / 82,
        "frame_angle_unit": "deg",
        "gap9": Gap9Config(profile="deployed"),
    }
    assert nano_smcl_sim_defaults({"tof_rate_hz": 15.0, "gap9": Gap9Config()}) == {
        "frame_angle_unit": "deg"
    }
    drone = _drone()
    assert drone.firmware == "nano-smcl" and isinstance(drone.persona, NanoSmclPersona)
    assert drone.sim.config.tof_rate_hz == pytest.approx(1000.0 / 82)
    assert drone.sim.config.frame_angle_unit == "deg"
    assert MockDrone(udp_port=0, cpx_port=None, sim_options=_options()).persona is None


def test_cli_firmware_option():
    def config(*argv: str):
        return config_from_args(build_parser().parse_args(["mock", *argv]))

    persona = config("--firmware", "nano-smcl")
    assert persona.firmware == "nano-smcl"
    assert persona.sim_options["gap9"].profile == "deployed"
    assert persona.sim_options["tof_rate_hz"] == pytest.approx(1000.0 / 82)
    assert persona.sim_options["frame_angle_unit"] == "deg"
    chosen = config(
        "--firmware", "nano-smcl", "--gap9-profile", "intended", "--gap9-particles", "8"
    )
    assert chosen.sim_options["gap9"].profile == "intended"
    assert chosen.sim_options["gap9"].particle_num == 8
    bridge = config()
    assert bridge.firmware == "bridge" and "tof_rate_hz" not in bridge.sim_options


def test_tof_arrays_reach_the_log_values_in_the_apps_read_order_and_survive_a_reboot():
    drone = _drone(pattern="hover")
    vehicle = drone.crtp.vehicle
    t = 0.0
    while t < 1.0:
        t += 0.002
        drone.step_once(t)
    persona = drone.persona
    assert 11 <= persona.frames <= 13  # 12.2 Hz of STM32 time
    tick, ranges = persona.truth[-1]
    values = vehicle.log_values()
    assert drone.sim.stm32_tick_ms() >= tick + 3 * persona.read_ms  # every array read
    assert [values[f"ToF_f_Data.ToF_{i}"] for i in range(64)] == list(ranges[:64])
    for group, start in (("ToF_r_Data", 64), ("ToF_b_Data", 72), ("ToF_l_Data", 80)):
        assert [values[f"{group}.ToF_{i}"] for i in range(32, 40)] == list(
            ranges[start : start + 8]
        )
        assert values[f"{group}.ToF_0"] == 0.0  # rows the frame does not carry
    assert "stateEstimate.x" in values and "pm.vbat" in values  # the stock variables stay
    # the STM32 reboots: the app starts again with zeroed arrays and its ticks from 0
    vehicle.apply(cmd.Reboot("test"))
    before = drone.persona
    while t < 1.2:
        t += 0.002
        drone.step_once(t)
    assert drone.persona is not before and 1 <= drone.persona.frames <= 3
    assert drone.persona.truth[-1][0] < 200


def test_no_app_channel_and_no_hil_injection():
    drone = _drone()
    frame = TofMeasurementFrame(5, Odometry(0, 0, 0.5, 0, 0, 0), (1000,) * 88).encode()
    before = drone.sim.gap9.tof_frames
    drone.crtp.vehicle.inject_frame(frame)
    drone.crtp.vehicle.inject_frame(TimestampFrame(5).encode())
    assert drone.schedule.rejected_frames == 2 and drone.schedule.injected_frames == 0
    assert drone.sim.gap9.tof_frames == before


def test_log_toc_and_console_lines_over_udp(raw_client_factory):
    with _drone(pattern="tour", seed=4) as drone:
        client = raw_client_factory(drone.crtp.address)
        info = client.request(5, 0, b"\x03")
        assert info is not None and info[0] == 0x03
        count, crc = struct.unpack_from("<HI", info, 1)
        assert count == N_STOCK + 256 and crc != LOG_TOC_CRC  # cflib caches TOCs by CRC
        item = client.request(5, 0, b"\x02" + struct.pack("<H", N_STOCK))
        assert item is not None
        assert item[3] == 2 and item[4:].split(b"\0")[:2] == [b"ToF_f_Data", b"ToF_0"]
        last = client.request(5, 0, b"\x02" + struct.pack("<H", N_STOCK + 255))
        assert last is not None and last[4:].split(b"\0")[:2] == [b"ToF_r_Data", b"ToF_63"]
        assert client.request(5, 0, b"\x02" + struct.pack("<H", N_STOCK + 256)) == b"\x02"
        packets: list[bytes] = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:  # keep the link alive, as cflib's pings do
            client.send(15, 3)
            packets += client.recv_all(0.05)
    console = b"".join(p[1:] for p in packets if p[0] >> 4 == 0 and p[0] & 3 == 0).decode()
    lines = console.splitlines()
    predictions = [line for line in lines if line.startswith("prediction x: ")]
    assert len(predictions) >= 6  # 5 Hz of RESULTS
    assert all(len(p) <= 31 and p[0] >> 4 == 0 for p in packets if p[0] >> 4 == 0)
    assert not [p for p in packets if p[0] >> 4 == 13 and p[0] & 3 == 2]  # no app channel
    assert drone.schedule.console_results >= len(predictions)
    assert drone.crtp.stats.app_frames_tx == 0
    assert np.isfinite([float(predictions[-1].split()[2])]).all()
