"""Helpers for the mock-drone tests: real cflib with timeouts, a raw UDP CRTP client.

cflib has no timeouts in its connect chain (a missing reply blocks ``open_link`` forever),
so every connect here runs in a thread and fails the test after a deadline instead.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from groundstation.mock.sim import commands as cmd

_drivers_ready = threading.Lock()
_drivers_done = False


def init_cflib() -> None:
    global _drivers_done
    with _drivers_ready:
        if not _drivers_done:
            cflib.crtp.init_drivers()
            _drivers_done = True


def fast_options(**overrides: object) -> dict[str, object]:
    """SimConfig options for tests that need neither the MCL nor rendered images."""
    from groundstation.mock.sim.camera import CameraConfig
    from groundstation.mock.sim.gap9 import Gap9Config

    options: dict[str, object] = {
        "gap9": Gap9Config(mcl=False),
        "camera": CameraConfig(render=False),
    }
    options.update(overrides)
    return options


def wait_for(cond: Callable[[], object], timeout: float = 5.0, step: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


def open_cflib(uri: str, timeout: float = 10.0) -> SyncCrazyflie:
    """A connected SyncCrazyflie whose params are all read (``fully_connected`` fired)."""
    init_cflib()
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=None))
    fully = threading.Event()
    scf.cf.fully_connected.add_callback(lambda _uri: fully.set())
    errors: list[BaseException] = []

    def connect() -> None:
        try:
            scf.open_link()
        except BaseException as exc:  # reported below
            errors.append(exc)

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive() or errors or not fully.wait(timeout):
        try:
            scf.cf.close_link()
        except Exception:
            pass
        raise AssertionError(f"cflib did not connect to {uri}: {errors or 'timeout'}")
    return scf


def close_cflib(scf: SyncCrazyflie, timeout: float = 5.0) -> None:
    thread = threading.Thread(target=scf.close_link, daemon=True)
    thread.start()
    thread.join(timeout)


class RawCrtpClient:
    """A bare UDP CRTP client: send (port, channel, data), read replies by port/channel."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(address)
        self.sock.settimeout(0.05)

    def close(self) -> None:
        self.sock.close()

    def send(self, port: int, channel: int, data: bytes = b"") -> None:
        self.sock.send(bytes([port << 4 | 0x0C | channel]) + data)

    def send_raw(self, datagram: bytes) -> None:
        self.sock.send(datagram)

    def recv_all(self, duration: float) -> list[bytes]:
        out: list[bytes] = []
        end = time.monotonic() + duration
        while time.monotonic() < end:
            try:
                out.append(self.sock.recv(64))
            except TimeoutError:
                pass
        return out

    def request(self, port: int, channel: int, data: bytes = b"",
                timeout: float = 1.0) -> bytes | None:  # fmt: skip
        """Send and return the payload of the first reply on the same port/channel."""
        self.send(port, channel, data)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                packet = self.sock.recv(64)
            except TimeoutError:
                continue
            if packet and packet[0] >> 4 == port and packet[0] & 3 == channel:
                return packet[1:]
        return None


@dataclass
class StubVehicle:
    """A minimal drone for server-level protocol tests: records commands, fixed values."""

    tick_ms: int = 1000
    values: dict[str, float] = field(
        default_factory=lambda: {
            "stateEstimate.x": 1.5,
            "pm.vbat": 3.9,
            "radio.rssi": 40.0,
            "supervisor.info": 0x0009,
        }  # fmt: skip
    )
    commands: list[object] = field(default_factory=list)
    injected: list[bytes] = field(default_factory=list)
    params: list[tuple[str, float]] = field(default_factory=list)
    result: int = 0

    def stm32_tick_ms(self) -> int:
        return self.tick_ms

    def log_values(self) -> Mapping[str, float]:
        return self.values

    def apply(self, command: object) -> int:
        self.commands.append(command)
        if isinstance(command, cmd.Reboot):
            self.tick_ms = 0
        return self.result

    def supervisor_bitfield(self) -> int:
        return int(self.values["supervisor.info"])

    def arm_state(self) -> tuple[bool, bool]:
        return True, True

    def recover_state(self) -> tuple[bool, bool]:
        return False, False

    def param_written(self, name: str, value: float) -> None:
        self.params.append((name, value))

    def inject_frame(self, frame: bytes) -> None:
        self.injected.append(frame)


@pytest.fixture
def raw_client_factory() -> Iterator[Callable[[tuple[str, int]], RawCrtpClient]]:
    clients: list[RawCrtpClient] = []

    def make(address: tuple[str, int]) -> RawCrtpClient:
        client = RawCrtpClient(address)
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.close()


def unpack_f32(data: bytes, offset: int) -> float:
    return struct.unpack_from("<f", data, offset)[0]
