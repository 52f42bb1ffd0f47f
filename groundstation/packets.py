"""The one record every link produces and the core loop consumes (DESIGN 1).

Links only stamp and push :class:`RawPacket`; everything else (decoding, clock alignment,
the model, recording) happens downstream in one ordered stream. Replay rebuilds the same
records from the raw MCAP channels.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Link(StrEnum):
    CRTP = "crtp"  # radio (cflib), one CRTP packet: header byte + payload
    CPX = "cpx"  # NINA WiFi TCP: raw stream bytes as read from the socket
    SERIAL = "serial"  # serial console: raw bytes as read


class Direction(StrEnum):
    RX = "rx"  # drone -> host
    TX = "tx"  # host -> drone


@dataclass(frozen=True, slots=True)
class RawPacket:
    t_host_ns: int  # time.monotonic_ns() at receive (rx) or send (tx)
    link: Link
    direction: Direction
    data: bytes

    @property
    def topic(self) -> str:
        """The raw MCAP channel this packet is recorded on, e.g. ``/raw/crtp/rx``."""
        return f"/raw/{self.link}/{self.direction}"
