"""The CRTP server's protocol behaviour, against real cflib and a raw UDP client.

The drone behind the server is a stub here (fixed values, recorded commands) so that each
test checks the wire, not the physics; tests/mock/test_drone.py flies the real simulator.
"""

from __future__ import annotations

import struct
import threading
import time

import pytest
from cflib.crazyflie.log import LogConfig

from groundstation.mock import crtp_server as cs
from groundstation.mock.crtp_server import CrtpServer
from groundstation.mock.faults import LinkFaults
from groundstation.mock.sim import commands as cmd
from tests.mock.conftest import StubVehicle, close_cflib, open_cflib, wait_for


class _Ticker:
    """Advances the stub's STM32 tick in real time and services the server, like the
    drone's stepping thread does."""

    def __init__(self, server: CrtpServer, vehicle: StubVehicle) -> None:
        self.server, self.vehicle = server, vehicle
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        base = self.vehicle.tick_ms
        while not self._stop.is_set():
            if not self.vehicle.commands or not isinstance(self.vehicle.commands[-1], cmd.Reboot):
                self.vehicle.tick_ms = base + int((time.monotonic() - t0) * 1000)
            self.server.service()
            time.sleep(0.002)

    def __enter__(self) -> _Ticker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture
def stub():
    vehicle = StubVehicle()
    server = CrtpServer(vehicle, port=0).start()
    with _Ticker(server, vehicle):
        yield server, vehicle
    server.stop()


def test_cflib_connects_and_reads_both_tocs(stub):
    server, _ = stub
    scf = open_cflib(server.uri)
    try:
        cf = scf.cf
        assert cf.platform.get_protocol_version() == cs.PROTOCOL_VERSION
        names = {f"{g}.{n}" for g, vs in cf.log.toc.toc.items() for n in vs}
        for axis in ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz"):
            assert f"stateEstimate.{axis}" in names
        assert {"pm.vbat", "radio.rssi", "supervisor.info"} <= names
        assert cf.log.toc.get_element_by_complete_name("radio.rssi").ctype == "uint8_t"
        assert cf.log.toc.get_element_by_complete_name("supervisor.info").ctype == "uint16_t"
        assert cf.log.toc.get_element_by_complete_name("pm.vbat").ctype == "float"
        assert cf.param.get_value("deck.bcAI") == "1"
        assert cf.param.get_value("firmware.revision0") == str(0x2A18FC29)
    finally:
        close_cflib(scf)


def test_cflib_param_set_and_read_back(stub):
    server, vehicle = stub
    scf = open_cflib(server.uri)
    try:
        scf.cf.param.set_value("pm.lowVoltage", 3.3)
        assert wait_for(lambda: server.params["pm.lowVoltage"] == pytest.approx(3.3, abs=1e-6))
        assert ("pm.lowVoltage", pytest.approx(3.3, abs=1e-6)) in vehicle.params
        assert float(scf.cf.param.get_value("pm.lowVoltage")) == pytest.approx(3.3, abs=1e-6)
        with pytest.raises(AttributeError):  # cflib refuses RO itself; see the raw test
            scf.cf.param.set_value("deck.bcAI", 0)
    finally:
        close_cflib(scf)


def test_cflib_log_block_timestamps_and_values(stub):
    server, _ = stub
    scf = open_cflib(server.uri)
    got: list[tuple[int, dict]] = []
    try:
        conf = LogConfig("state", period_in_ms=10)
        for name in ("stateEstimate.x", "pm.vbat", "radio.rssi", "supervisor.info"):
            conf.add_variable(name)
        conf.data_received_cb.add_callback(lambda ts, data, _c: got.append((ts, data)))
        scf.cf.log.add_config(conf)
        conf.start()
        assert wait_for(lambda: len(got) >= 50, timeout=5)
        conf.stop()
    finally:
        close_cflib(scf)
    stamps = [ts for ts, _ in got]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert sorted(gaps)[len(gaps) // 2] == 10  # median period: 10 ms of STM32 time
    ts, data = got[-1]
    assert data["stateEstimate.x"] == pytest.approx(1.5)
    assert data["pm.vbat"] == pytest.approx(3.9, abs=1e-6)
    assert data["radio.rssi"] == 40 and data["supervisor.info"] == 9


def test_log_control_result_codes(stub, raw_client_factory):
    server, _ = stub
    c = raw_client_factory(server.address)
    assert c.request(5, 1, b"\x05") == b"\x05\x00\x00"  # reset
    x_id, vbat_id = 0, 9
    # create with 2 vars, append, duplicate create, unknown var, too big, unknown block
    assert c.request(5, 1, bytes([6, 1, 7]) + struct.pack("<H", x_id)) == bytes([6, 1, 0])
    assert c.request(5, 1, bytes([6, 1, 7]) + struct.pack("<H", x_id)) == bytes([6, 1, 17])
    assert c.request(5, 1, bytes([7, 1, 7]) + struct.pack("<H", vbat_id)) == bytes([7, 1, 0])
    assert c.request(5, 1, bytes([6, 2, 7]) + struct.pack("<H", 999)) == bytes([6, 2, 2])
    big = b"".join(bytes([7]) + struct.pack("<H", i) for i in range(7))  # 28 bytes
    assert c.request(5, 1, bytes([6, 3]) + big) == bytes([6, 3, 7])
    assert c.request(5, 1, bytes([3, 9, 1])) == bytes([3, 9, 2])  # start unknown
    assert c.request(5, 1, bytes([0x42, 1])) == bytes([0x42, 1, 8])  # ENOEXEC
    # fill the 16 blocks: the 17th is ENOMEM
    for block in range(2, 17):
        assert c.request(5, 1, bytes([6, block, 1]) + struct.pack("<H", 12)) == bytes([6, block, 0])
    assert c.request(5, 1, bytes([6, 40, 1]) + struct.pack("<H", 12)) == bytes([6, 40, 12])
    # start block 1 at 20 ms (period byte 2): data on channel 2 with u24 stamps
    assert c.request(5, 1, bytes([3, 1, 2])) == bytes([3, 1, 0])
    packets = [p for p in c.recv_all(0.3) if p[0] == 0x52]
    assert len(packets) >= 8
    stamps = [int.from_bytes(p[2:5], "little") for p in packets]
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert all(g > 0 and g % 20 == 0 for g in gaps) and sorted(gaps)[len(gaps) // 2] == 20
    body = packets[-1]
    assert body[1] == 1 and len(body) == 1 + 4 + 8
    assert struct.unpack_from("<ff", body, 5) == (pytest.approx(1.5), pytest.approx(3.9))
    assert c.request(5, 1, bytes([4, 1])) == bytes([4, 1, 0])  # stop
    assert c.request(5, 1, bytes([2, 1])) == bytes([2, 1, 0])  # delete
    assert c.request(5, 1, bytes([2, 1])) == bytes([2, 1, 2])


def test_log_type_conversion_float_to_int_truncates():
    assert cs.pack_log_value(3.9, cs.LOG_UINT8) == b"\x03"
    assert cs.pack_log_value(-1.5, cs.LOG_INT16) == struct.pack("<h", -1)
    assert cs.pack_log_value(300.0, cs.LOG_UINT8) == bytes([300 & 0xFF])
    assert cs.pack_log_value(1.0, cs.LOG_FP16) == struct.pack("<e", 1.0)


def test_readonly_param_write_gets_no_reply_and_rw_write_echoes(stub, raw_client_factory):
    server, _ = stub
    c = raw_client_factory(server.address)
    ro = next(i for i, p in enumerate(cs.PARAMS) if p.full_name == "deck.bcAI")
    rw = next(i for i, p in enumerate(cs.PARAMS) if p.full_name == "stabilizer.estimator")
    assert c.request(2, 2, struct.pack("<HB", ro, 0), timeout=0.3) is None
    assert c.request(2, 1, struct.pack("<H", ro)) == struct.pack("<HBB", ro, 0, 1)
    assert c.request(2, 2, struct.pack("<HB", rw, 1)) == struct.pack("<HB", rw, 1)
    assert c.request(2, 1, struct.pack("<H", rw)) == struct.pack("<HBB", rw, 0, 1)
    assert c.request(2, 1, struct.pack("<H", 500)) == struct.pack("<HB", 500, 2)


def test_link_control_platform_and_memory(stub, raw_client_factory):
    server, _ = stub
    c = raw_client_factory(server.address)
    source = c.request(15, 1, b"\x00")
    assert source is not None and len(source) == 30 and source.startswith(b"Bitcraze Crazyflie")
    assert source[18:] == bytes(12)
    assert c.request(15, 0, b"\x00hello") == b"\x00hello"
    assert c.request(13, 1, b"\x00") == b"\x00" + struct.pack("<i", 12)
    assert c.request(13, 1, b"\x01") == b"\x01" + cs.FIRMWARE_VERSION.encode()
    assert c.request(13, 1, b"\x02") == b"\x02CF2.1"
    assert c.request(4, 0, b"\x01") == b"\x01\x00"
    c.send_raw(b"\xff")  # null packet: answered with a null (cflib's UDP scan needs it)
    assert b"\xf3" in c.recv_all(0.2)


def test_malformed_setpoint_reboots_and_drops_log_blocks(stub, raw_client_factory):
    server, vehicle = stub
    c = raw_client_factory(server.address)
    assert c.request(5, 1, bytes([6, 1, 7, 0, 0])) == bytes([6, 1, 0])
    assert server.log_blocks == {1: ("stateEstimate.x",)}
    c.send(7, 0, bytes([8]) + struct.pack("<fff", 0, 0, 0))  # velocityWorld 12 of 16 bytes
    assert wait_for(lambda: server.stats.reboots == 1)
    assert isinstance(vehicle.commands[-1], cmd.Reboot)
    assert server.log_blocks == {}
    # the link still answers after the "reboot"
    assert c.request(13, 1, b"\x00") == b"\x00" + struct.pack("<i", 12)
    c.send(7, 0, b"")  # empty generic setpoint: assert -> reboot
    assert wait_for(lambda: server.stats.reboots == 2)
    c.send(7, 1, b"\x00\x01")  # meta with 1 byte instead of 4
    assert wait_for(lambda: server.stats.reboots == 3)


def test_generic_setpoints_decode_and_legacy_yaw_sign(stub, raw_client_factory):
    server, vehicle = stub
    c = raw_client_factory(server.address)
    c.send(7, 0, bytes([8]) + struct.pack("<ffff", 0.1, 0.2, 0.3, 10))
    c.send(7, 0, bytes([1]) + struct.pack("<ffff", 0.1, 0.2, 0.3, 10))
    c.send(7, 0, bytes([10]) + struct.pack("<ffff", 0.5, 0, 20, 0.4))
    c.send(7, 0, bytes([7]) + struct.pack("<ffff", 1, 2, 0.5, 90))
    c.send(7, 0, b"\x00")
    c.send(7, 1, b"\x00" + struct.pack("<I", 100))
    assert wait_for(lambda: len(vehicle.commands) == 6)
    v8, v1, hover, pos, stop, meta = vehicle.commands
    assert v8 == cmd.VelocityWorldSetpoint(
        *struct.unpack("<ffff", struct.pack("<ffff", 0.1, 0.2, 0.3, 10))
    )
    assert v1.yawrate_deg == -10.0  # legacy type 1 carries a negated yaw rate
    assert isinstance(hover, cmd.HoverSetpoint) and hover.z == pytest.approx(0.4)
    assert pos == cmd.PositionSetpoint(1.0, 2.0, 0.5, 90.0)
    assert isinstance(stop, cmd.StopSetpoint)
    assert meta == cmd.NotifySetpointsStop(100)


def test_high_level_commander_replies_are_four_bytes(stub, raw_client_factory):
    server, vehicle = stub
    c = raw_client_factory(server.address)
    takeoff = bytes([7]) + struct.pack("<Bff?f", 0, 0.5, 0.0, True, 2.0)
    assert c.request(8, 0, takeoff) == takeoff[:3] + b"\x00"
    vehicle.result = cs.EBUSY
    goto = bytes([12]) + struct.pack("<BBBfffff", 0, 0, 0, 1.0, 0.5, 0.5, 0.0, 3.0)
    assert c.request(8, 0, goto) == goto[:3] + bytes([16])
    assert c.request(8, 0, bytes([13, 0, 0, 0, 0, 0]) + b"\x00" * 4) == bytes([13, 0, 0, 8])
    assert c.request(8, 0, bytes([3, 0])) == bytes([3, 0, 0, 16])
    assert vehicle.commands[0] == cmd.HlTakeoff(0.5, 2.0, 0.0, True, 0)
    assert vehicle.commands[1] == cmd.HlGoTo(1.0, 0.5, 0.5, 0.0, 3.0, False, False, 0)
    assert vehicle.commands[2] == cmd.HlStop(0)


def test_supervisor_bitfield_flags_and_arm(stub, raw_client_factory):
    server, vehicle = stub
    c = raw_client_factory(server.address)
    assert c.request(9, 0, b"\x0c") == b"\x8c" + struct.pack("<H", 9)
    assert c.request(9, 0, b"\x01") == b"\x81\x01"  # canBeArmed
    assert c.request(9, 0, b"\x02") == b"\x82\x00"  # isArmed
    assert c.request(9, 1, b"\x01\x01") == b"\x81\x01\x01"
    c.send(9, 1, b"\x03")
    assert wait_for(lambda: any(isinstance(x, cmd.EmergencyStop) for x in vehicle.commands))


def test_silent_link_resets_logging_after_one_second(stub, raw_client_factory):
    server, _ = stub
    c = raw_client_factory(server.address)
    assert c.request(5, 1, bytes([6, 1, 7, 0, 0])) == bytes([6, 1, 0])
    assert c.request(5, 1, bytes([3, 1, 10])) == bytes([3, 1, 0])
    time.sleep(0.6)
    assert server.log_blocks  # still there after 0.6 s of silence
    assert wait_for(lambda: not server.log_blocks, timeout=1.5)
    assert server.stats.log_resets == 1


def test_app_channel_fragments_both_ways(stub, raw_client_factory):
    server, vehicle = stub
    c = raw_client_factory(server.address)
    c.request(13, 1, b"\x00")  # become the client
    frame = bytes([0x53, 1]) + bytes(range(207)) + b"\x45"
    for i in range(8):  # HIL injection: 8 fragments of <= 28 bytes
        c.send(13, 2, bytes([5, i << 4 | 7]) + frame[i * 28 : (i + 1) * 28])
    assert wait_for(lambda: vehicle.injected == [frame])
    assert server.forward_gap9_frame(frame)
    got = [p for p in c.recv_all(0.2) if p[0] == 0xD2]
    assert len(got) == 8 and b"".join(p[3:] for p in got) == frame
    assert [p[2] for p in got] == [i << 4 | 7 for i in range(8)]
    stamp = bytes([0x53, 0]) + bytes(207) + b"\x45"
    assert server.forward_gap9_frame(stamp)
    assert not server.forward_gap9_frame(stamp)  # TIMESTAMP at most once a second


def test_faults_drop_makes_the_link_dead(raw_client_factory):
    vehicle = StubVehicle()
    faults = LinkFaults("crtp")
    server = CrtpServer(vehicle, faults=faults).start()
    try:
        c = raw_client_factory(server.address)
        assert c.request(13, 1, b"\x00") is not None
        faults.drop_for(0.5, server.elapsed())
        assert c.request(13, 1, b"\x00", timeout=0.2) is None
        assert wait_for(lambda: c.request(13, 1, b"\x00", timeout=0.1) is not None, timeout=2)
        assert faults.counters.dropped_while_down >= 1
    finally:
        server.stop()
