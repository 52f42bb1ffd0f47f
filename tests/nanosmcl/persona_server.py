"""A stand-in "unmodified Nano-SMCL Crazyflie" for tests and the benchmark: the mock's CRTP
server, serving the persona's log TOC, with a thread running the app's ToF cycle.

The full mock (``MockDrone(firmware="nano-smcl")``) flies and sees a map; this bare server
is for the row-assembly tests and the benchmark, where traceable values matter more. Only the drone is fake: cflib, the RadioLink and the core loop are
the real ones. The ToF "measurements" are random (each sensor segment unique, so a row can
be traced back to the cycle each of its parts came from).
"""

from __future__ import annotations

import random
import struct
import threading
import time
from collections.abc import Mapping

from groundstation.mock.crtp_server import (
    LOG_MAX_BLOCKS,
    LOG_MAX_OPS,
    LOG_VARIABLES,
    PORT_LOG,
    CrtpServer,
    LogVariable,
)
from groundstation.nanosmcl.persona import NanoSmclPersona
from protocol.log import LogTocInfo, LogTocItem, LogTocOutOfRange

# the app: vTaskDelay(70 ms), then four sensor reads, then the frame
APP_DELAY_MS = 70

TOC: tuple[LogVariable, ...] = LOG_VARIABLES + NanoSmclPersona.log_variables()


class _PersonaCrtpServer(CrtpServer):
    """The mock's server with the firmware's larger log TOC."""

    def __init__(self, vehicle, **kw) -> None:
        super().__init__(vehicle, **kw)
        self._var_by_id = dict(enumerate(TOC))

    def _on_log_toc(self, data: bytes) -> None:
        if data[0] == 0x03:
            crc = sum(v.full_name.encode()[0] for v in TOC) & 0xFFFFFFFF
            self.send(PORT_LOG, 0, LogTocInfo(len(TOC), crc, LOG_MAX_BLOCKS, LOG_MAX_OPS).encode())
        elif data[0] == 0x02 and len(data) >= 3:
            (ident,) = struct.unpack_from("<H", data, 1)
            var = self._var_by_id.get(ident)
            if var is None:
                self.send(PORT_LOG, 0, LogTocOutOfRange().encode())
            else:
                self.send(PORT_LOG, 0, LogTocItem(ident, var.type_id, var.group, var.name).encode())


class PersonaDrone:
    """Start/stop a persona-serving CRTP server on a free loopback port."""

    def __init__(self, read_ms: int = 3, seed: int = 0) -> None:
        self.persona = NanoSmclPersona(read_ms=read_ms)
        self.read_ms = read_ms
        self.cycle_ms = APP_DELAY_MS + 4 * read_ms
        self._rng = random.Random(seed)
        self._t0 = time.monotonic()
        self.server = _PersonaCrtpServer(self, host="127.0.0.1", port=0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # CrtpVehicle -----------------------------------------------------------------------
    def stm32_tick_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000.0) + 5000

    def log_values(self) -> Mapping[str, float]:
        tick = self.stm32_tick_ms()
        with self._lock:
            values = self.persona.log_values(tick)
        t = tick / 1000.0
        values.update({"stateEstimate.x": t * 0.1, "stateEstimate.y": -t * 0.05,
                       "stateEstimate.z": 0.8, "stateEstimate.roll": 0.5,
                       "stateEstimate.pitch": -0.25, "stateEstimate.yaw": 10.0})  # fmt: skip
        return values

    def apply(self, command) -> int:
        return 0

    def supervisor_bitfield(self) -> int:
        return 0

    def arm_state(self) -> tuple[bool, bool]:
        return (True, False)

    def recover_state(self) -> tuple[bool, bool]:
        return (True, False)

    def param_written(self, name: str, value: float) -> None:
        return None

    def inject_frame(self, frame: bytes) -> None:
        return None  # the unmodified firmware has no app channel

    # lifecycle -------------------------------------------------------------------------
    @property
    def uri(self) -> str:
        return self.server.uri

    def start(self) -> PersonaDrone:
        self.server.start()
        self._thread = threading.Thread(target=self._run, name="persona-drone", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(2.0)
        self.server.stop()

    def __enter__(self) -> PersonaDrone:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        next_frame = self.stm32_tick_ms() + self.cycle_ms
        while not self._stop.wait(0.001):
            tick = self.stm32_tick_ms()
            if tick >= next_frame:
                ranges = [self._rng.randrange(1, 4000) for _ in range(88)]
                with self._lock:
                    self.persona.on_tof_frame(tick, ranges)
                next_frame += self.cycle_ms
            self.server.service()


def classify_rows(rows, truth, plan) -> dict[str, int]:
    """How many rows are intact (all ranges from one sensor cycle) or mixed (blocks from
    different cycles, or a sensor array caught between two block samples)."""
    slices, start = [], 0
    for spec in plan:
        n = sum(1 for v in spec.variables if v.startswith("ToF_"))
        if n:
            slices.append((start, start + n))
            start += n
    index: list[dict[tuple, set[int]]] = []
    for a, b in slices:
        table: dict[tuple, set[int]] = {}
        for i, (_, r) in enumerate(truth):
            table.setdefault(tuple(r[a:b]), set()).add(i)
        index.append(table)
    counts = {"intact": 0, "mixed": 0}
    for row in rows:
        common: set[int] | None = None
        for (a, b), table in zip(slices, index, strict=True):
            found = table.get(tuple(row.ranges_mm[a:b]), set())
            common = found if common is None else common & found
        counts["intact" if common else "mixed"] += 1
    return counts
