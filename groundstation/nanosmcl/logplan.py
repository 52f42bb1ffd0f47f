"""The log-block plan for the unmodified Nano-SMCL firmware: exactly what the paper recorded.

What the app exchanges with its GAP9 in every TOF_MEASUREMENT frame (``spi_send_data`` in
``spi_comm.c``): ``stateEstimate.{x,y,z,roll,pitch,yaw}``, the whole front grid and the middle
row (indices 32..39 of the row-major 8x8 array: row 4) of the right, back and left sensors,
in that order. The app's log groups ``ToF_f_Data``, ``ToF_r_Data``, ``ToF_b_Data`` and
``ToF_l_Data`` expose the four arrays as ``ToF_0`` .. ``ToF_63`` (uint16, mm; 0 where the
sensor's target status was neither 5 nor 9). So the plan requests 6 floats + 88 uint16.

Firmware limits (crazyflie-firmware ``log.c``; :mod:`protocol.log`): at most 16 blocks and
128 variables in all, and 26 value bytes per block (30 bytes of CRTP payload minus the block
id and the 24-bit timestamp). 6 x 4 + 88 x 2 = 200 bytes need at least 8 blocks (the state
block, 24 bytes, then the ranges 13 to a block = 26 bytes): ``entries_per_block=13``.

The default plan puts at most 9 variables in a block, so that cflib creates each block with
one CREATE packet (9 entries of 3 bytes fill it) and never APPENDs: cflib sends CREATE and
APPEND back to back without waiting for the first reply, and the session decoder (which
learns log layouts from the raw stream, so recordings replay) currently keeps only the last
request per block, so a block with an APPEND decodes as garbage. The default is therefore
11 blocks (the state block, then 88 ranges in frame order, 9 to a block, the last one 7) and
94 variables; the dense 8-block plan is there for when the decoder queues its requests.

Packet budget. Each block sends one packet per period. cflib starts blocks with the v1 START
command, whose period is in units of 10 ms (1..254), so the choices are 10, 20, 30 ... ms.
The Crazyradio link carries about 1000 packets/s (DESIGN 2.2) for everything: log data,
console text, parameter and TOC traffic, the acks of the setpoints the operator streams, and
retries on a noisy channel. The plan keeps log data to half of it (:func:`fastest_period_ms`):
11 blocks at 20 ms would be 550 packets/s, at 30 ms they are 367 packets/s (37 %), so the
default plan runs at 30 ms; the dense plan's 8 blocks fit at 20 ms (400 packets/s, 40 %;
10 ms would be 800, nothing left for retries and the console). The
firmware's log task copies each block when its own timer fires; 400 copies of at most 26
bytes a second are nothing for it (the real limit is the radio and the 120-packet CRTP TX
queue, which drops log packets when the link falls behind).

At 20-30 ms the app's ToF cycle (about 70 ms of delay plus four sensor reads, ~12-15 Hz)
is sampled two to four times: see :mod:`groundstation.nanosmcl.rows` for how samples become
rows and the timing caveat.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from groundstation.links.radio import LogBlockSpec
from protocol.log import LOG_MAX_BLOCKS, LOG_MAX_OPS, LOG_MAX_PAYLOAD, LOG_TYPE_SIZE, LogType

RADIO_PACKETS_PER_S = 1000  # DESIGN 2.2: what the Crazyradio link carries in all
LOG_SHARE = 0.5  # the part of it the plan lets log data use
PERIOD_UNIT_MS = 10  # cflib's START_LOGGING period unit
ONE_PACKET_ENTRIES = 9  # log entries a single CREATE packet holds (cflib never APPENDs then)

ODOMETRY_VARIABLES: tuple[str, ...] = tuple(
    f"stateEstimate.{n}" for n in ("x", "y", "z", "roll", "pitch", "yaw")
)
# Log groups of test_tof.c, in TOF_MEASUREMENT order: front, right, back, left.
TOF_GROUPS: tuple[str, ...] = ("ToF_f_Data", "ToF_r_Data", "ToF_b_Data", "ToF_l_Data")
MIDDLE_ROW: tuple[int, ...] = tuple(range(32, 40))  # row 4 of the row-major 8x8 array
RANGE_VARIABLES: tuple[str, ...] = (
    *(f"ToF_f_Data.ToF_{i}" for i in range(64)),
    *(f"{g}.ToF_{i}" for g in TOF_GROUPS[1:] for i in MIDDLE_ROW),
)
VARIABLE_TYPES: dict[str, int] = {
    **{v: LogType.FLOAT for v in ODOMETRY_VARIABLES},
    **{v: LogType.UINT16 for v in RANGE_VARIABLES},
}
# log types of the stock status variables (crazyflie-firmware), for the limit checks
STATUS_TYPES: dict[str, int] = {
    "pm.vbat": LogType.FLOAT,
    "radio.rssi": LogType.UINT8,
    "supervisor.info": LogType.UINT16,
}
KNOWN_TYPES: dict[str, int] = {**VARIABLE_TYPES, **STATUS_TYPES}
BLOCK_PREFIX = "smcl"


@dataclass(frozen=True, slots=True)
class PacketBudget:
    blocks: int
    period_ms: int
    packets_per_s: float  # log data packets per second of this plan
    radio_share: float  # of RADIO_PACKETS_PER_S
    variables: int
    max_block_bytes: int


def block_bytes(variables: Sequence[str], types: dict[str, int] = KNOWN_TYPES) -> int:
    """Value bytes of a block in a data packet (from the real log type sizes)."""
    return sum(LOG_TYPE_SIZE[int(types[v])] for v in variables)


def fastest_period_ms(
    blocks: int, radio_pps: float = RADIO_PACKETS_PER_S, share: float = LOG_SHARE
) -> int:
    """The shortest period (a multiple of 10 ms) at which ``blocks`` blocks stay within
    ``share`` of the radio's packet rate."""
    if blocks <= 0 or radio_pps <= 0 or not 0 < share <= 1:
        raise ValueError("blocks, radio_pps and share must be positive (share <= 1)")
    minimum = blocks * 1000.0 / (radio_pps * share)
    return max(PERIOD_UNIT_MS, PERIOD_UNIT_MS * math.ceil(minimum / PERIOD_UNIT_MS - 1e-9))


def plan_variables(entries_per_block: int = ONE_PACKET_ENTRIES) -> tuple[tuple[str, ...], ...]:
    """The variables of each block: the state block, then ranges ``entries_per_block`` to a
    block (at most 13: 26 bytes of uint16)."""
    per_block = int(entries_per_block)
    if not 1 <= per_block <= LOG_MAX_PAYLOAD // LOG_TYPE_SIZE[LogType.UINT16]:
        raise ValueError("entries_per_block must be 1..13")
    ranges = [RANGE_VARIABLES[i : i + per_block] for i in range(0, len(RANGE_VARIABLES), per_block)]
    return (ODOMETRY_VARIABLES, *ranges)


def log_plan(
    period_ms: int | None = None, *, entries_per_block: int = ONE_PACKET_ENTRIES
) -> tuple[LogBlockSpec, ...]:
    """The LogBlockSpec list for :class:`~groundstation.links.radio.RadioLink`.

    ``period_ms`` defaults to :func:`fastest_period_ms` for the plan's block count (30 ms
    for the default 11 blocks, 20 ms for ``entries_per_block=13``).
    Add :data:`groundstation.links.radio.DEFAULT_LOG_BLOCKS`' status block beside it if
    wanted; the plan's state block replaces the default state block.
    """
    groups = plan_variables(entries_per_block)
    period = fastest_period_ms(len(groups)) if period_ms is None else int(period_ms)
    if period % PERIOD_UNIT_MS or not PERIOD_UNIT_MS <= period <= 254 * PERIOD_UNIT_MS:
        raise ValueError(f"period must be a multiple of 10 ms in 10..2540, got {period}")
    specs = tuple(
        LogBlockSpec(f"{BLOCK_PREFIX}{i}", period, tuple(v)) for i, v in enumerate(groups)
    )
    check_plan(specs)
    return specs


def nano_smcl_log_blocks(period_ms: int | None = None) -> tuple[LogBlockSpec, ...]:
    """What ``record``/``run --firmware nano-smcl`` give the RadioLink: the default plan plus
    the stock status block (pm.vbat, radio.rssi, supervisor.info at 500 ms). The row
    assembler ignores the status block; it must be built with the same plan
    (``RowAssembler(log_plan(period_ms))``)."""
    from groundstation.links.radio import DEFAULT_LOG_BLOCKS

    status = tuple(s for s in DEFAULT_LOG_BLOCKS if s.name == "status")
    specs = log_plan(period_ms) + status
    check_plan(specs)
    return specs


def check_plan(specs: Sequence[LogBlockSpec], types: dict[str, int] = KNOWN_TYPES) -> None:
    """ValueError unless ``specs`` fits the firmware's log limits."""
    if len(specs) > LOG_MAX_BLOCKS:
        raise ValueError(f"{len(specs)} blocks > {LOG_MAX_BLOCKS}")
    count = sum(len(s.variables) for s in specs)
    if count > LOG_MAX_OPS:
        raise ValueError(f"{count} variables > {LOG_MAX_OPS}")
    for s in specs:
        size = block_bytes(s.variables, types)
        if size > LOG_MAX_PAYLOAD:
            raise ValueError(f"block {s.name}: {size} bytes > {LOG_MAX_PAYLOAD}")


def packet_budget(
    specs: Sequence[LogBlockSpec], radio_pps: float = RADIO_PACKETS_PER_S
) -> PacketBudget:
    pps = sum(1000.0 / s.period_ms for s in specs if s.period_ms > 0)
    periods = {s.period_ms for s in specs}
    return PacketBudget(
        blocks=len(specs),
        period_ms=min(periods) if periods else 0,
        packets_per_s=pps,
        radio_share=pps / radio_pps,
        variables=sum(len(s.variables) for s in specs),
        max_block_bytes=max((block_bytes(s.variables) for s in specs), default=0),
    )
