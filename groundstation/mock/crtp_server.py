"""The mock drone's CRTP face: a UDP server that real cflib (``udp://host:port``) talks to.

One datagram is one CRTP packet, header byte then 0..30 payload bytes, in both directions
(cflib's UdpDriver, facts §9.1). cflib ``connect()``s its socket, so every reply leaves from
the address the request went to: the server binds one socket and answers from it.

The services answer the way the firmware does (facts §1–5, §9.2): link control (echo,
source, sink, null), platform (protocol version 12, firmware version, device type), the log
service (TOC v2, block create/append/start/stop/delete/reset with the firmware's result
codes, 10 ms period units, 26-byte payload limit, u24 ms timestamps from the simulated
STM32 tick), the param service (TOC v2, read, write; a write to a read-only param gets no
reply), memory (no memories), the generic commander (exact length checks: a malformed
setpoint reboots the drone), the high-level commander (4-byte replies), the supervisor,
the legacy localization emergency stop and the app channel bridge of DESIGN 2.2.

The server knows nothing of physics: it calls a :class:`CrtpVehicle` (the simulation
adapter in :mod:`groundstation.mock.drone`, or a test double). Time comes in through
:meth:`CrtpServer.service`, which the drone's stepping thread calls every few ms to fire
log blocks and to run the firmware's "radio silent for 1 s" logging reset.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from groundstation.mock.faults import Direction, LinkFaults
from groundstation.mock.sim import commands as cmd
from protocol import commander as pc
from protocol.appchannel import Fragmenter, Reassembler
from protocol.errors import DecodeError
from protocol.log import LogControlReply, LogTocInfo, LogTocItem, LogTocOutOfRange

log = logging.getLogger(__name__)

CRTP_MAX_DATA = 30
PROTOCOL_VERSION = 12
FIRMWARE_VERSION = "2026.08 +2"
DEVICE_TYPE = "CF2.1"
SOURCE_REPLY = b"Bitcraze Crazyflie".ljust(CRTP_MAX_DATA, b"\x00")

# Ports (facts §1.2)
PORT_CONSOLE = 0
PORT_PARAM = 2
PORT_COMMANDER = 3
PORT_MEM = 4
PORT_LOG = 5
PORT_LOCALIZATION = 6
PORT_GENERIC = 7
PORT_HL = 8
PORT_SUPERVISOR = 9
PORT_PLATFORM = 13
PORT_LINKCTRL = 15

LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
LOG_MAX_PAYLOAD = 26
LINK_SILENT_RESET_S = 1.0  # FW: radio "connected" = a packet within 1000 ms
APP_REASSEMBLY_TIMEOUT_S = 0.2
TIMESTAMP_FORWARD_MIN_MS = 1000
LOG_CATCH_UP_PERIODS = 8

# the firmware's (newlib) errno values on the wire, whatever the host's errno says
ENOENT = 2
E2BIG = 7
ENOEXEC = 8
ENOMEM = 12
EACCES = 13
EBUSY = 16
EEXIST = 17
EINVAL = 22


def header(port: int, channel: int) -> int:
    """The header byte the firmware builds: link bits 2..3 left at 0."""
    return (port & 0x0F) << 4 | (channel & 0x03)


# --- log and param tables -------------------------------------------------------------

# log type ids (facts §2.4): id -> (struct code, size)
LOG_TYPES: dict[int, tuple[str, int]] = {
    1: ("B", 1),
    2: ("H", 2),
    3: ("I", 4),
    4: ("b", 1),
    5: ("h", 2),
    6: ("i", 4),
    7: ("f", 4),
    8: ("e", 2),
}
LOG_UINT8, LOG_UINT16, LOG_UINT32, LOG_INT8, LOG_INT16, LOG_INT32, LOG_FLOAT, LOG_FP16 = range(1, 9)


@dataclass(frozen=True, slots=True)
class LogVariable:
    group: str
    name: str
    type_id: int

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


# The order is the TOC order (ids). Real firmware names and types.
LOG_VARIABLES: tuple[LogVariable, ...] = (
    *(
        LogVariable("stateEstimate", n, LOG_FLOAT)
        for n in ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz")
    ),  # fmt: skip
    LogVariable("pm", "vbat", LOG_FLOAT),
    LogVariable("pm", "batteryLevel", LOG_UINT8),
    LogVariable("pm", "state", LOG_INT8),
    LogVariable("radio", "rssi", LOG_UINT8),
    LogVariable("radio", "isConnected", LOG_UINT8),
    LogVariable("supervisor", "info", LOG_UINT16),
    LogVariable("sys", "canfly", LOG_UINT8),
    LogVariable("sys", "isFlying", LOG_UINT8),
    LogVariable("sys", "isTumbled", LOG_UINT8),
    LogVariable("stabilizer", "thrust", LOG_FLOAT),
    LogVariable("range", "zrange", LOG_UINT16),
)


# param type byte (facts §3): low nibble type, 0x40 read-only
PARAM_INT8, PARAM_INT16, PARAM_INT32 = 0x00, 0x01, 0x02
PARAM_FLOAT = 0x06
PARAM_UINT8, PARAM_UINT16, PARAM_UINT32 = 0x08, 0x09, 0x0A
PARAM_RO = 0x40
PARAM_STRUCT: dict[int, str] = {
    0x00: "b", 0x01: "h", 0x02: "i", 0x03: "q", 0x05: "e", 0x06: "f", 0x07: "d",
    0x08: "B", 0x09: "H", 0x0A: "I", 0x0B: "Q",
}  # fmt: skip


@dataclass(frozen=True, slots=True)
class ParamSpec:
    group: str
    name: str
    type_byte: int
    default: float

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def read_only(self) -> bool:
        return bool(self.type_byte & PARAM_RO)

    @property
    def code(self) -> str:
        return "<" + PARAM_STRUCT[self.type_byte & 0x0F]


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("stabilizer", "estimator", PARAM_UINT8, 2),
    ParamSpec("stabilizer", "controller", PARAM_UINT8, 1),
    ParamSpec("stabilizer", "stop", PARAM_UINT8, 0),
    ParamSpec("commander", "enHighLevel", PARAM_UINT8, 1),
    ParamSpec("crtpsrv", "echoDelay", PARAM_UINT16, 0),
    ParamSpec("pm", "lowVoltage", PARAM_FLOAT, 3.2),
    ParamSpec("pm", "criticalLowVoltage", PARAM_FLOAT, 3.0),
    ParamSpec("supervisor", "prefltTimeout", PARAM_UINT16, 30000),
    ParamSpec("firmware", "revision0", PARAM_UINT32 | PARAM_RO, 0x2A18FC29),
    ParamSpec("firmware", "modified", PARAM_UINT8 | PARAM_RO, 0),
    ParamSpec("deck", "bcAI", PARAM_UINT8 | PARAM_RO, 1),
    ParamSpec("deck", "bcMultiranger", PARAM_UINT8 | PARAM_RO, 0),
)


def _toc_crc(entries: list[tuple[int, str]], salt: bytes) -> int:
    # Chained crc32 over (type, name) like the firmware; the salt keeps the log and param
    # CRCs apart because cflib's TOC cache is keyed by the CRC alone.
    crc = zlib.crc32(salt)
    for type_id, name in entries:
        crc = zlib.crc32(bytes([type_id]) + name.encode(), crc)
    return crc or 1


LOG_TOC_CRC = _toc_crc([(v.type_id, v.full_name) for v in LOG_VARIABLES], b"log")
PARAM_TOC_CRC = _toc_crc([(p.type_byte, p.full_name) for p in PARAMS], b"param")


def pack_log_value(value: float, type_id: int) -> bytes:
    """``value`` in the fetch type ``type_id``, converted the way C converts."""
    code, size = LOG_TYPES[type_id]
    if code == "f":
        return struct.pack("<f", float(value))
    if code == "e":
        try:
            return struct.pack("<e", float(value))
        except OverflowError:
            return struct.pack("<e", float("inf") if value > 0 else float("-inf"))
    # float -> integer: C truncates toward zero; keep the low bytes.
    as_int = int(value) & ((1 << (8 * size)) - 1)
    return as_int.to_bytes(size, "little")


# --- the vehicle interface ------------------------------------------------------------


class CrtpVehicle(Protocol):
    """What the CRTP server needs from the drone behind it.

    Calls come from the server's receive thread and from :meth:`CrtpServer.service`;
    the implementation serialises them with the simulation.
    """

    def stm32_tick_ms(self) -> int:
        """The STM32 ``xTaskGetTickCount()`` now (ms, not wrapped)."""
        ...

    def log_values(self) -> Mapping[str, float]:
        """Current values of the log variables, by full name (``stateEstimate.x``...)."""
        ...

    def apply(self, command: cmd.Command) -> int:
        """Execute a decoded command (setpoint, meta, high-level, supervisor, reboot);
        return the firmware's result code (0, EBUSY, ENOEXEC)."""
        ...

    def supervisor_bitfield(self) -> int:
        """The ``supervisor.info`` bitfield now."""
        ...

    def arm_state(self) -> tuple[bool, bool]:
        """(success, is armed) of the last arm request."""
        ...

    def recover_state(self) -> tuple[bool, bool]:
        """(success, is recovered) of the last recover request."""
        ...

    def param_written(self, name: str, value: float) -> None:
        """A param the vehicle may act on (``stabilizer.stop``...) has a new value."""
        ...

    def inject_frame(self, frame: bytes) -> None:
        """A complete frame sent up by the ground on the app channel (HIL)."""
        ...


# --- server state -----------------------------------------------------------------------


@dataclass
class _LogBlock:
    block_id: int
    ops: list[tuple[LogVariable, int]] = field(default_factory=list)  # (variable, fetch type)
    period_ms: int = 0
    running: bool = False
    next_due_ms: int = 0

    def payload_size(self) -> int:
        return sum(LOG_TYPES[t][1] for _, t in self.ops)


@dataclass
class CrtpStats:
    rx_packets: int = 0
    tx_packets: int = 0
    log_packets: int = 0
    app_frames_tx: int = 0
    app_frames_rx: int = 0
    app_incomplete: int = 0
    reboots: int = 0
    log_resets: int = 0
    malformed: int = 0
    unsupported: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class CrtpServer:
    """A CRTP-over-UDP server for one ground client at a time (the last one that spoke).

    ``clock`` gives host seconds (monotonic) and is only used for link-silence detection,
    fault windows (seconds since :meth:`start`) and app-channel reassembly timeouts.
    """

    def __init__(
        self,
        vehicle: CrtpVehicle,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        faults: LinkFaults | None = None,
        clock: Callable[[], float] = time.monotonic,
        firmware_version: str = FIRMWARE_VERSION,
        device_type: str = DEVICE_TYPE,
        log_variables: tuple[LogVariable, ...] = LOG_VARIABLES,
        log_toc_crc: int | None = None,
    ) -> None:
        """``log_variables`` is the log TOC served (a firmware persona's, or a recorded
        one); ``log_toc_crc`` its CRC (default: computed from the entries; cflib caches TOCs
        by CRC alone, so two different TOCs must not share one)."""
        self.vehicle = vehicle
        self.log_variables = tuple(log_variables)
        if log_toc_crc is None:
            log_toc_crc = (
                LOG_TOC_CRC
                if self.log_variables == LOG_VARIABLES
                else _toc_crc([(v.type_id, v.full_name) for v in self.log_variables], b"log")
            )
        self.log_toc_crc = log_toc_crc
        self.faults = faults if faults is not None else LinkFaults("crtp")
        self.clock = clock
        self.firmware_version = firmware_version
        self.device_type = device_type
        self.stats = CrtpStats()
        self.params: dict[str, float] = {p.full_name: p.default for p in PARAMS}
        self._requested = (host, port)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._blocks: dict[int, _LogBlock] = {}
        self._client: tuple[str, int] | Callable[[bytes], None] | None = None
        self._last_rx = 0.0
        self._t0 = clock()
        self._fragmenter = Fragmenter()
        self._reassembler = Reassembler(APP_REASSEMBLY_TIMEOUT_S)
        self._last_timestamp_forward_ms: int | None = None
        self._var_by_id = dict(enumerate(self.log_variables))

    # lifecycle ----------------------------------------------------------------------
    def start(self) -> CrtpServer:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(self._requested)
        sock.settimeout(0.1)
        self._sock = sock
        self._t0 = self.clock()
        self._stop.clear()
        self._thread = threading.Thread(target=self._rx_loop, name="mock-crtp-rx", daemon=True)
        self._thread.start()
        log.info("CRTP server listening on %s", self.uri)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> CrtpServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("server not started")
        host, port = self._sock.getsockname()[:2]
        return host, port

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def uri(self) -> str:
        host, port = self.address
        return f"udp://{host}:{port}"

    @property
    def client(self) -> tuple[str, int] | str | None:
        """The UDP address of the current client, ``"cpx"`` when CRTP comes over CPX."""
        client = self._client
        return "cpx" if callable(client) else client

    def elapsed(self) -> float:
        """Seconds since start: the time base of the fault windows."""
        return self.clock() - self._t0

    def link_connected(self) -> bool:
        """The firmware's radio "connected": a packet in the last second."""
        return self._client is not None and self.clock() - self._last_rx < LINK_SILENT_RESET_S

    @property
    def log_blocks(self) -> dict[int, tuple[str, ...]]:
        """Block id -> variable names (what a test may check after a reset)."""
        with self._lock:
            return {b.block_id: tuple(v.full_name for v, _ in b.ops) for b in self._blocks.values()}

    # sending ------------------------------------------------------------------------
    def send(self, port: int, channel: int, data: bytes) -> None:
        """Send one packet to the current client (through the faults)."""
        if len(data) > CRTP_MAX_DATA:
            raise ValueError(f"CRTP payload of {len(data)} bytes > {CRTP_MAX_DATA}")
        self._send_raw(bytes([header(port, channel)]) + data)

    def _send_raw(self, datagram: bytes) -> None:
        client, sock = self._client, self._sock
        if client is None or sock is None:
            return
        for out in self.faults.apply(datagram, Direction.DOWN, self.elapsed()):
            self._deliver(out, client)

    def _deliver(self, datagram: bytes, client: tuple[str, int] | Callable[[bytes], None]) -> None:
        try:
            if callable(client):  # CRTP over CPX: the bridge wraps it for the TCP client
                client(datagram)
            elif self._sock is not None:
                self._sock.sendto(datagram, client)
            self.stats.tx_packets += 1
        except OSError as exc:  # the client went away; a new one may come
            log.debug("CRTP send failed: %s", exc)

    def handle_bridged(self, packet: bytes, reply: Callable[[bytes], None]) -> None:
        """A CRTP packet that came over CPX (cflib ``tcp://``): answers go to ``reply``.

        Like the firmware after ``CPX_ENABLE_CRTP_BRIDGE``, the CPX link is then the CRTP
        link until a packet arrives over the radio (UDP) again.
        """
        self.handle_datagram(packet, reply)  # type: ignore[arg-type]

    def drop_bridged_client(self, reply: Callable[[bytes], None]) -> None:
        """The CPX client that carried CRTP left."""
        with self._lock:
            if self._client is reply:
                self._client = None

    # receiving ----------------------------------------------------------------------
    def _rx_loop(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                datagram, addr = sock.recvfrom(64)
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    break
                log.debug("CRTP receive error: %s", exc)
                continue
            for packet in self.faults.apply(datagram, Direction.UP, self.elapsed()):
                self.handle_datagram(packet, addr)

    def handle_datagram(self, datagram: bytes, addr: tuple[str, int]) -> None:
        """Dispatch one received datagram (public so tests can drive the server directly)."""
        if not datagram or len(datagram) > 1 + CRTP_MAX_DATA:
            self.stats.malformed += 1  # no radio carries these
            return
        with self._lock:
            self.stats.rx_packets += 1
            self._client = addr
            self._last_rx = self.clock()
            head, data = datagram[0], datagram[1:]
            port, channel = head >> 4, head & 0x03
            try:
                handler = self._handlers.get(port)
                if handler is not None:
                    handler(self, head, channel, data)
            except Exception:  # a bug in a handler must not kill the server
                log.exception("CRTP handler for port %d failed on %s", port, datagram.hex())

    # link control, port 15 ----------------------------------------------------------
    def _on_linkctrl(self, head: int, channel: int, data: bytes) -> None:
        if channel == 0:  # echo: unaltered, host's header bits kept
            self._send_raw(bytes([head]) + data)
        elif channel == 1:
            self.send(PORT_LINKCTRL, 1, SOURCE_REPLY)
        elif channel == 3:
            # A null packet: the nRF would ACK it with a null; cflib's UDP scan needs a reply.
            self._send_raw(b"\xf3")

    # platform, port 13 --------------------------------------------------------------
    def _on_platform(self, head: int, channel: int, data: bytes) -> None:
        if channel == 1 and data:
            cmd = data[0]
            if cmd == 0:
                self.send(PORT_PLATFORM, 1, b"\x00" + struct.pack("<i", PROTOCOL_VERSION))
            elif cmd == 1:
                self.send(PORT_PLATFORM, 1, b"\x01" + self.firmware_version.encode()[:29])
            elif cmd == 2:
                self.send(PORT_PLATFORM, 1, b"\x02" + self.device_type.encode()[:29])
        elif channel == 0 and data:
            if data[0] == 0:  # continuous wave: echo
                self.send(PORT_PLATFORM, 0, data)
            elif data[0] == 3:  # user notification: empty reply
                self.send(PORT_PLATFORM, 0, b"")
        elif channel == 2:
            self._on_app_fragment(data)

    # memory, port 4 -----------------------------------------------------------------
    def _on_mem(self, head: int, channel: int, data: bytes) -> None:
        if channel == 0 and data[:1] == b"\x01":
            self.send(PORT_MEM, 0, b"\x01\x00")  # no memories

    # log, port 5 ---------------------------------------------------------------------
    def _on_log(self, head: int, channel: int, data: bytes) -> None:
        if not data:
            return
        if channel == 0:
            self._on_log_toc(data)
        elif channel == 1:
            self._on_log_control(data)

    def _on_log_toc(self, data: bytes) -> None:
        command = data[0]
        if command == 0x03:
            info = LogTocInfo(
                len(self.log_variables), self.log_toc_crc, LOG_MAX_BLOCKS, LOG_MAX_OPS
            )
            self.send(PORT_LOG, 0, info.encode())
        elif command == 0x02 and len(data) >= 3:
            (ident,) = struct.unpack_from("<H", data, 1)
            var = self._var_by_id.get(ident)
            if var is None:
                self.send(PORT_LOG, 0, LogTocOutOfRange().encode())
            else:
                item = LogTocItem(ident, var.type_id, var.group, var.name)
                self.send(PORT_LOG, 0, item.encode())

    def _log_reply(self, command: int, block_id: int, result: int) -> None:
        self.send(PORT_LOG, 1, LogControlReply(command, block_id & 0xFF, result).encode())

    def _parse_ops(self, data: bytes) -> list[tuple[LogVariable, int]] | int:
        ops: list[tuple[LogVariable, int]] = []
        for offset in range(0, len(data) - len(data) % 3, 3):
            log_type, ident = data[offset], int.from_bytes(data[offset + 1 : offset + 3], "little")
            var = self._var_by_id.get(ident)
            fetch = log_type & 0x0F
            if var is None or fetch not in LOG_TYPES:
                # 0xFFFF (raw memory) is refused too: the mock has no memory to read.
                return ENOENT
            ops.append((var, fetch))
        return ops

    def _add_ops(self, block: _LogBlock, ops: list[tuple[LogVariable, int]]) -> int:
        used = sum(len(b.ops) for b in self._blocks.values())
        if used + len(ops) > LOG_MAX_OPS:
            return ENOMEM
        size = block.payload_size() + sum(LOG_TYPES[t][1] for _, t in ops)
        if size > LOG_MAX_PAYLOAD:
            return E2BIG
        block.ops.extend(ops)
        return 0

    def _on_log_control(self, data: bytes) -> None:
        command = data[0]
        block_id = data[1] if len(data) > 1 else 0
        if command == 0x05:  # RESET
            self._blocks.clear()
            self._log_reply(command, 0, 0)
        elif command == 0x06:  # CREATE_BLOCK_V2
            if block_id in self._blocks:
                self._log_reply(command, block_id, EEXIST)
                return
            if len(self._blocks) >= LOG_MAX_BLOCKS:
                self._log_reply(command, block_id, ENOMEM)
                return
            ops = self._parse_ops(data[2:])
            if isinstance(ops, int):
                self._log_reply(command, block_id, ops)
                return
            block = _LogBlock(block_id)
            result = self._add_ops(block, ops)
            if result == 0:
                self._blocks[block_id] = block
            self._log_reply(command, block_id, result)
        elif command == 0x07:  # APPEND_BLOCK_V2
            block = self._blocks.get(block_id)
            if block is None:
                self._log_reply(command, block_id, ENOENT)
                return
            ops = self._parse_ops(data[2:])
            result = ops if isinstance(ops, int) else self._add_ops(block, ops)
            self._log_reply(command, block_id, result)
        elif command in (0x03, 0x08):  # START_BLOCK (x10 ms) / START_BLOCK_V2 (ms)
            block = self._blocks.get(block_id)
            if block is None:
                self._log_reply(command, block_id, ENOENT)
                return
            if command == 0x03:
                period = 10 * data[2] if len(data) > 2 else 0
            else:
                period = int.from_bytes(data[2:4], "little") if len(data) > 3 else 0
            block.period_ms = period
            block.running = True
            block.next_due_ms = self.vehicle.stm32_tick_ms() + period
            if period == 0:  # single shot, sent right away
                block.next_due_ms = self.vehicle.stm32_tick_ms()
            self._log_reply(command, block_id, 0)
        elif command == 0x04:  # STOP_BLOCK
            block = self._blocks.get(block_id)
            if block is None:
                self._log_reply(command, block_id, ENOENT)
                return
            block.running = False
            self._log_reply(command, block_id, 0)
        elif command == 0x02:  # DELETE_BLOCK
            if self._blocks.pop(block_id, None) is None:
                self._log_reply(command, block_id, ENOENT)
            else:
                self._log_reply(command, block_id, 0)
        else:
            self._log_reply(command, block_id, ENOEXEC)

    def reset_logging(self) -> None:
        """Drop every log block silently, like the firmware's ``logReset()``."""
        with self._lock:
            if self._blocks:
                self.stats.log_resets += 1
            self._blocks.clear()

    # param, port 2 -------------------------------------------------------------------
    def _on_param(self, head: int, channel: int, data: bytes) -> None:
        if channel == 0:
            self._on_param_toc(data)
        elif channel == 1 and len(data) >= 2:
            (ident,) = struct.unpack_from("<H", data)
            spec = PARAMS[ident] if ident < len(PARAMS) else None
            if spec is None:
                self.send(PORT_PARAM, 1, data[:2] + bytes([ENOENT]))
            else:
                value = struct.pack(spec.code, self._coerce(spec, self.params[spec.full_name]))
                self.send(PORT_PARAM, 1, data[:2] + b"\x00" + value)
        elif channel == 2 and len(data) >= 2:
            (ident,) = struct.unpack_from("<H", data)
            spec = PARAMS[ident] if ident < len(PARAMS) else None
            if spec is None:
                self.send(PORT_PARAM, 2, data[:2] + bytes([ENOENT]))
                return
            if spec.read_only:
                return  # the firmware does not answer a write to a read-only param
            size = struct.calcsize(spec.code)
            if len(data) < 2 + size:
                self.stats.malformed += 1
                return
            (value,) = struct.unpack_from(spec.code, data, 2)
            self._set_param(spec, value)
            self.send(PORT_PARAM, 2, data[: 2 + size])
        elif channel == 3 and data:
            self._on_param_misc(data)

    def _on_param_toc(self, data: bytes) -> None:
        if not data:
            return
        if data[0] == 0x03:
            self.send(PORT_PARAM, 0, struct.pack("<BHI", 0x03, len(PARAMS), PARAM_TOC_CRC))
        elif data[0] == 0x02 and len(data) >= 3:
            (ident,) = struct.unpack_from("<H", data, 1)
            if ident >= len(PARAMS):
                self.send(PORT_PARAM, 0, b"\x02")
                return
            spec = PARAMS[ident]
            item = (
                struct.pack("<BHB", 0x02, ident, spec.type_byte)
                + spec.group.encode()
                + b"\x00"
                + spec.name.encode()
                + b"\x00"
            )
            self.send(PORT_PARAM, 0, item)

    def _on_param_misc(self, data: bytes) -> None:
        cmd = data[0]
        if cmd == 0x00:  # SET_BY_NAME
            parts = data[1:].split(b"\x00", 2)
            if len(parts) < 3 or not parts[2]:
                self.stats.malformed += 1
                return
            group, name, rest = parts
            echo = b"\x00" + group + b"\x00" + name + b"\x00"
            full = f"{group.decode(errors='replace')}.{name.decode(errors='replace')}"
            spec = next((p for p in PARAMS if p.full_name == full), None)
            if spec is None:
                self.send(PORT_PARAM, 3, echo + bytes([ENOENT]))
            elif spec.read_only:
                self.send(PORT_PARAM, 3, echo + bytes([EACCES]))
            elif rest[0] != (spec.type_byte & 0x0F) or len(rest) < 1 + struct.calcsize(spec.code):
                self.send(PORT_PARAM, 3, echo + bytes([EINVAL]))
            else:
                (value,) = struct.unpack_from(spec.code, rest, 1)
                self._set_param(spec, value)
                self.send(PORT_PARAM, 3, echo + b"\x00")
            return
        if len(data) < 3:
            return
        ident = int.from_bytes(data[1:3], "little")
        spec = PARAMS[ident] if ident < len(PARAMS) else None
        prefix = data[:3]
        if cmd == 0x07:  # GET_EXTENDED_TYPE_V2: none of ours is extended
            self.send(PORT_PARAM, 3, prefix + (bytes([ENOENT]) if spec is None else b"\x00\x00"))
        elif cmd == 0x08:  # GET_DEFAULT_VALUE_V2
            if spec is None:
                self.send(PORT_PARAM, 3, prefix + bytes([ENOENT]))
            else:
                value = struct.pack(spec.code, self._coerce(spec, spec.default))
                self.send(PORT_PARAM, 3, prefix + b"\x00" + value)
        elif cmd in (0x03, 0x05):  # PERSISTENT_STORE / CLEAR: nothing is persistent
            self.send(PORT_PARAM, 3, prefix + bytes([ENOENT if spec is None else EINVAL]))
        elif cmd == 0x04:  # PERSISTENT_GET_STATE
            self.send(PORT_PARAM, 3, prefix + bytes([ENOENT if spec is None else EINVAL]))

    @staticmethod
    def _coerce(spec: ParamSpec, value: float) -> float | int:
        return float(value) if spec.code[1] in "efd" else int(value)

    def _set_param(self, spec: ParamSpec, value: float) -> None:
        self.params[spec.full_name] = value
        self.vehicle.param_written(spec.full_name, value)

    def set_param(self, name: str, value: float) -> None:
        """Change a param from the drone side and tell the client (VALUE_UPDATED)."""
        with self._lock:
            ident, spec = next((i, p) for i, p in enumerate(PARAMS) if p.full_name == name)
            self.params[name] = value
            packed = struct.pack(spec.code, self._coerce(spec, value))
            if self.link_connected():
                self.send(PORT_PARAM, 3, b"\x01" + struct.pack("<H", ident) + packed)

    # commanders, ports 3, 7, 8 -------------------------------------------------------
    def reboot(self, reason: str) -> None:
        """The firmware's assert path: motors off, reset. The link stays (cflib over UDP
        has no notion of the radio going away); log blocks and params are gone."""
        with self._lock:
            log.warning("mock drone reboots: %s", reason)
            self.stats.reboots += 1
            self._blocks.clear()
            self._reassembler = Reassembler(APP_REASSEMBLY_TIMEOUT_S)
            self._last_timestamp_forward_ms = None
            self.params = {p.full_name: p.default for p in PARAMS}
            self.vehicle.apply(cmd.Reboot(reason))

    @staticmethod
    def _to_command(setpoint: pc.Setpoint) -> cmd.Command | None:
        if isinstance(setpoint, pc.StopSetpoint):
            return cmd.StopSetpoint()
        if isinstance(setpoint, pc.VelocityWorldSetpoint):
            return cmd.VelocityWorldSetpoint(
                setpoint.vx, setpoint.vy, setpoint.vz, setpoint.yawrate
            )
        if isinstance(setpoint, pc.ZDistanceSetpoint):
            s = setpoint
            return cmd.ZDistanceSetpoint(s.roll, s.pitch, s.yawrate, s.z_distance)
        if isinstance(setpoint, pc.HoverSetpoint):
            s = setpoint
            return cmd.HoverSetpoint(s.vx, s.vy, s.yawrate, s.z_distance)
        if isinstance(setpoint, pc.PositionSetpoint):
            return cmd.PositionSetpoint(setpoint.x, setpoint.y, setpoint.z, setpoint.yaw)
        kind, payload = setpoint.type, setpoint.payload
        if kind in (1, 2, 5):  # legacy: the yaw rate travels negated
            a, b, c, d = struct.unpack("<ffff", payload)
            if kind == 1:  # vx, vy, vz, yawrate
                return cmd.VelocityWorldSetpoint(a, b, c, -d)
            if kind == 2:
                return cmd.ZDistanceSetpoint(a, b, -c, d)
            return cmd.HoverSetpoint(a, b, -c, d)
        if kind == 6:  # full state: positions in mm; flown as a position setpoint
            x, y, z = struct.unpack_from("<3h", payload)
            return cmd.PositionSetpoint(x / 1000.0, y / 1000.0, z / 1000.0, 0.0)
        if kind == 11:  # manual attitude; thrust 0 is motors off
            roll, pitch, yawrate, thrust = struct.unpack_from("<fffH", payload)
            return cmd.RpytSetpoint(roll, pitch, yawrate, thrust)
        return None  # cppm emulation (3) and altHold (4) are not simulated

    def _on_generic(self, head: int, channel: int, data: bytes) -> None:
        if channel == 1:
            if not data:
                self.reboot("empty commander meta packet")
                return
            try:
                meta = pc.decode_meta(data)
            except pc.FirmwareAssertError as exc:
                self.reboot(f"commander meta: {exc}")
                return
            except DecodeError:
                self.stats.malformed += 1  # unknown meta command: ignored
                return
            self.vehicle.apply(cmd.NotifySetpointsStop(meta.remain_valid_ms))
            return
        if channel != 0:
            return
        try:
            setpoint = pc.decode_setpoint(data)
        except pc.FirmwareAssertError as exc:
            self.reboot(f"generic setpoint: {exc}")
            return
        except DecodeError:
            if data[0] > pc.SetpointType.MANUAL:  # unknown type: the firmware zeroes it
                self.vehicle.apply(cmd.StopSetpoint())
            elif data[0] == pc.SetpointType.POSITION and len(data) > 17:
                self.vehicle.apply(self._to_command(pc.PositionSetpoint.decode(data[:17])))
            else:  # a short position setpoint: unchecked in the firmware, unreadable here
                self.stats.malformed += 1
            return
        command = self._to_command(setpoint)
        if command is None:
            self.stats.unsupported += 1
        else:
            self.vehicle.apply(command)

    def _on_rpyt(self, head: int, channel: int, data: bytes) -> None:
        if channel != 0 or len(data) != 14:
            self.stats.malformed += 1
            return
        roll, pitch, yawrate, thrust = struct.unpack("<fffH", data)
        self.vehicle.apply(cmd.RpytSetpoint(roll, -pitch, -yawrate, thrust))

    # high-level command id -> payload struct after the command byte
    _HL_STRUCT: dict[int, str] = {
        0: "<B", 1: "<Bff", 2: "<Bff", 3: "<B", 4: "<BBfffff", 7: "<Bff?f", 8: "<Bff?f",
        12: "<BBBfffff",
    }  # fmt: skip

    def _decode_hl(self, command: int, data: bytes) -> cmd.Command | None:
        f = struct.unpack_from(self._HL_STRUCT[command], data, 1)
        if command in (1, 2):  # v1 takeoff/land: mask, height, duration
            cls = cmd.HlTakeoff if command == 1 else cmd.HlLand
            return cls(height=f[1], duration_s=f[2], group_mask=f[0])
        if command in (7, 8):
            cls = cmd.HlTakeoff if command == 7 else cmd.HlLand
            return cls(height=f[1], duration_s=f[4], yaw_rad=f[2], use_current_yaw=f[3],
                       group_mask=f[0])  # fmt: skip
        if command == 3:
            return cmd.HlStop(group_mask=f[0])
        if command == 4:
            return cmd.HlGoTo(f[2], f[3], f[4], f[5], f[6], relative=bool(f[1]), group_mask=f[0])
        if command == 12:
            return cmd.HlGoTo(f[3], f[4], f[5], f[6], f[7], relative=bool(f[1]),
                              linear=bool(f[2]), group_mask=f[0])  # fmt: skip
        return None  # 0: set group mask; the mock is in every group

    def _on_hl(self, head: int, channel: int, data: bytes) -> None:
        if channel != 0 or not data:
            return
        command = data[0]
        code = self._HL_STRUCT.get(command)
        if code is None:
            result = ENOEXEC  # trajectories and spirals are not simulated
        elif len(data) - 1 < struct.calcsize(code):
            self.stats.malformed += 1
            result = EINVAL
        else:
            decoded = self._decode_hl(command, data)
            result = 0 if decoded is None else self.vehicle.apply(decoded)
        # The reply reuses the request buffer: cmd and two payload bytes, then the result.
        reply = (data[:3] + b"\x00\x00")[:3] + bytes([result & 0xFF])
        self.send(PORT_HL, 0, reply)

    # supervisor, port 9; localization, port 6 ---------------------------------------
    def _on_supervisor(self, head: int, channel: int, data: bytes) -> None:
        if not data:
            return
        command = data[0]
        if channel == 0:
            bits = self.vehicle.supervisor_bitfield()
            if command == 0x0C:
                self.send(PORT_SUPERVISOR, 0, b"\x8c" + struct.pack("<H", bits & 0xFFFF))
            elif 0x01 <= command <= 0x0B:
                self.send(PORT_SUPERVISOR, 0, bytes([command | 0x80, (bits >> (command - 1)) & 1]))
        elif channel == 1:
            if command == 0x01 and len(data) >= 2:
                self.vehicle.apply(cmd.Arm(bool(data[1])))
                success, armed = self.vehicle.arm_state()
                self.send(PORT_SUPERVISOR, 1, bytes([0x81, int(success), int(armed)]))
            elif command == 0x02:
                self.vehicle.apply(cmd.Recover())
                success, recovered = self.vehicle.recover_state()
                self.send(PORT_SUPERVISOR, 1, bytes([0x82, int(success), int(recovered)]))
            elif command == 0x03:
                self.vehicle.apply(cmd.EmergencyStop())
            elif command == 0x04:
                self.vehicle.apply(cmd.EmergencyStopWatchdog())

    def _on_localization(self, head: int, channel: int, data: bytes) -> None:
        if channel == 1 and data:  # legacy (protocol < 12) emergency stop path
            if data[0] == 0x03:
                self.vehicle.apply(cmd.EmergencyStop())
            elif data[0] == 0x04:
                self.vehicle.apply(cmd.EmergencyStopWatchdog())

    _handlers: dict[int, Callable[[Any, int, int, bytes], None]] = {
        PORT_LINKCTRL: _on_linkctrl,
        PORT_PLATFORM: _on_platform,
        PORT_MEM: _on_mem,
        PORT_LOG: _on_log,
        PORT_PARAM: _on_param,
        PORT_COMMANDER: _on_rpyt,
        PORT_GENERIC: _on_generic,
        PORT_HL: _on_hl,
        PORT_SUPERVISOR: _on_supervisor,
        PORT_LOCALIZATION: _on_localization,
    }

    # app channel bridge, port 13 ch 2 -----------------------------------------------
    def _on_app_fragment(self, data: bytes) -> None:
        try:
            messages = self._reassembler.push(bytes(data), self.clock())
        except DecodeError:
            self.stats.malformed += 1
            return
        for message in messages:
            self.stats.app_frames_rx += 1
            self.vehicle.inject_frame(message)

    def send_app_message(self, message: bytes) -> None:
        """Fragment ``message`` (at most 16 x 28 bytes) onto the app channel (DESIGN 2.2)."""
        with self._lock:
            for fragment in self._fragmenter.fragment(message):
                self.send(PORT_PLATFORM, 2, fragment)
            self.stats.app_frames_tx += 1

    def forward_gap9_frame(self, frame: bytes) -> bool:
        """The Crazyflie app's bridge: forward a frame exchanged with the GAP9.

        TOF_MEASUREMENT and RESULTS always go down; TIMESTAMP frames at most once a second
        (STM32 time). Returns whether the frame was sent. Nothing is sent while the link is silent.
        """
        if len(frame) < 2:
            raise ValueError("a GAP9 frame has at least 2 bytes")
        if not self.link_connected():  # nobody listening: the radio drops them
            return False
        if frame[1] == 0:  # TIMESTAMP
            tick = self.vehicle.stm32_tick_ms()
            last = self._last_timestamp_forward_ms
            if last is not None and tick - last < TIMESTAMP_FORWARD_MIN_MS:
                return False
            self._last_timestamp_forward_ms = tick
        self.send_app_message(frame)
        return True

    # the clock-driven part ----------------------------------------------------------
    def service(self) -> None:
        """Fire due log blocks and apply the link-silence reset. Call every few ms."""
        with self._lock:
            now = self.clock()
            for direction in (Direction.UP, Direction.DOWN):
                for packet in self.faults.flush(direction, self.elapsed()):
                    if direction is Direction.DOWN and self._client:
                        self._deliver(packet, self._client)
                    elif direction is Direction.UP and self._client:
                        self.handle_datagram(packet, self._client)
            if not self._blocks:
                return
            if self._client is None or now - self._last_rx > LINK_SILENT_RESET_S:
                log.info("radio silent for %.1f s: log blocks reset", LINK_SILENT_RESET_S)
                self.reset_logging()
                return
            tick = self.vehicle.stm32_tick_ms()
            values: Mapping[str, float] | None = None
            for block in list(self._blocks.values()):
                if block.running and block.next_due_ms - tick > max(block.period_ms, 1):
                    block.next_due_ms = tick + block.period_ms  # the tick stepped back
                # A late service call (the simulation took a while) sends the few periods
                # it missed with their own stamps (carrying current values), as the
                # firmware's timer would have; a clock step or a long stall resynchronises.
                behind = tick - block.next_due_ms
                if block.period_ms and behind >= LOG_CATCH_UP_PERIODS * block.period_ms:
                    block.next_due_ms = tick
                for _ in range(LOG_CATCH_UP_PERIODS):
                    if not block.running or tick < block.next_due_ms:
                        break
                    if values is None:
                        values = self.vehicle.log_values()
                    stamp = block.next_due_ms if block.period_ms else tick
                    payload = bytearray([block.block_id])
                    payload += (stamp & 0xFFFFFF).to_bytes(3, "little")
                    for var, fetch in block.ops:
                        payload += pack_log_value(values.get(var.full_name, 0.0), fetch)
                    self.send(PORT_LOG, 2, bytes(payload))
                    self.stats.log_packets += 1
                    if block.period_ms == 0:
                        block.running = False
                        break
                    block.next_due_ms += block.period_ms
                if block.running and block.next_due_ms <= tick:
                    block.next_due_ms = tick + block.period_ms
