"""Console text and the legacy port-1 stream of the unmodified firmware, in the core loop.

:class:`ConsoleProcessor` turns :class:`~groundstation.messages.ConsoleLine` messages (CRTP
console or serial, whichever carried them) into :class:`~groundstation.messages.OnboardPose`
(``source="console"``; x, y, yaw exactly as printed: map metres and radians, decimals of
six fraction digits) and :class:`OnboardDetection` (a ``confidence:`` line paired with the
``class:`` line that follows it). Lines that are not the firmware's pass untouched; a line
that looks like one but is malformed is counted (``malformed``) and logged once.

:class:`LegacyStreamTap` is a core-loop *sink* (the session decoder does not decode port 1):
it decodes the 'C'/'D' packets of older ETH-PBL apps from the raw CRTP stream and keeps the
reassembled buffers and the counters.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

from groundstation.messages import ConsoleLine, Decoded, ModelPose, OnboardPose
from groundstation.packets import Direction, Link, RawPacket
from protocol import nanosmcl
from protocol.crtp import CrtpPacket
from protocol.errors import DecodeError

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class OnboardDetection:
    """One box the firmware printed: class id and name, and its confidence (> 0.5).
    ``class_id`` is None when a confidence line came without a class line (class id
    outside 0..12: the firmware prints no name for it)."""

    class_id: int | None
    name: str | None
    confidence: float
    source: str  # the console it came on: "crtp" | "serial"


class ConsoleProcessor:
    """Core-loop processor: the firmware's console lines -> onboard pose and detections."""

    def __init__(self) -> None:
        self.predictions = 0
        self.detections = 0
        self.malformed: Counter[str] = Counter()  # DecodeError type/field -> count
        self._pending: dict[str, tuple[Decoded, float]] = {}  # source -> confidence line

    def on_message(self, msg: Decoded) -> list[Decoded]:
        line = msg.payload
        if not isinstance(line, ConsoleLine):
            return []
        try:
            parsed = nanosmcl.parse_console_line(line.text)
        except DecodeError as exc:
            key = f"{type(exc).__name__}/{exc.field}"
            if key not in self.malformed:
                log.warning("malformed Nano-SMCL console line %r: %s", line.text[:80], exc)
            self.malformed[key] += 1
            return self._drop_pending(line.source)
        if parsed is None:
            return []
        out: list[Decoded] = []
        if isinstance(parsed, nanosmcl.OnboardClass):
            pending = self._pending.pop(line.source, None)
            if pending is None:
                self.malformed["SequenceError/class"] += 1
                return out
            first, conf = pending
            self.detections += 1
            out.append(self._derived(first, OnboardDetection(parsed.class_id, parsed.name, conf,
                                                             line.source)))  # fmt: skip
            return out
        out += self._drop_pending(line.source)
        if isinstance(parsed, nanosmcl.OnboardConfidence):
            self._pending[line.source] = (msg, parsed.value)
        else:
            self.predictions += 1
            out.append(self._derived(msg, OnboardPose(parsed.x, parsed.y, parsed.yaw, "console")))
        return out

    def _drop_pending(self, source: str) -> list[Decoded]:
        # A confidence line not followed by a class line: the class id was outside 0..12.
        pending = self._pending.pop(source, None)
        if pending is None:
            return []
        first, conf = pending
        self.detections += 1
        return [self._derived(first, OnboardDetection(None, None, conf, source))]

    @staticmethod
    def _derived(msg: Decoded, payload: object) -> Decoded:
        return Decoded(msg.t_host_ns, msg.link, payload, msg.t_device_host_ns, msg.tick_ms,
                       "console")  # fmt: skip


@dataclass(frozen=True, slots=True)
class ConsoleDivergence:
    """A printed onboard pose against the ground model's latest pose (metres, radians).

    ``within_print`` is True when the difference is within what six printed decimals can
    hide (the console never gives bit patterns). The model only matches when it ran on the
    same inputs: the bridge's frames with the onboard detections fused, or the GAP9's
    RUN_FROM_FILE build of exported headers; on log rows without detections it is expected
    to differ.
    """

    index: int
    dx: float
    dy: float
    dyaw: float
    within_print: bool
    model_event: str | None


PRINT_RESOLUTION = 1.5e-6  # truncation to 6 decimals + float32 rounding of the fraction


class ConsoleModelComparison:
    """Core-loop processor (after the model stage): console OnboardPose vs the latest
    ModelPose -> :class:`ConsoleDivergence`. Nothing before the model's first pose."""

    def __init__(self) -> None:
        self._model: ModelPose | None = None
        self.compared = 0
        self.within_print = 0

    def on_message(self, msg: Decoded) -> list[Decoded]:
        p = msg.payload
        if isinstance(p, ModelPose):
            self._model = p
            return []
        if not isinstance(p, OnboardPose) or p.source != "console" or self._model is None:
            return []
        m = self._model
        dx, dy = p.x - m.x, p.y - m.y
        dyaw = (p.yaw - m.yaw + math.pi) % (2 * math.pi) - math.pi
        ok = all(abs(d) <= PRINT_RESOLUTION * max(1.0, abs(v))
                 for d, v in ((dx, m.x), (dy, m.y), (dyaw, m.yaw)))  # fmt: skip
        div = ConsoleDivergence(self.compared, dx, dy, dyaw, ok, m.event)
        self.compared += 1
        self.within_print += ok
        return [Decoded(msg.t_host_ns, msg.link, div, msg.t_device_host_ns, msg.tick_ms,
                        "console")]  # fmt: skip


class LegacyStreamTap:
    """Core-loop sink: port-1 channel-0 packets -> commands and reassembled buffers."""

    def __init__(self, buffer_size: int | None = None, keep: int = 1000) -> None:
        self.reassembler = nanosmcl.LegacyReassembler(buffer_size)
        self.keep = keep
        self.buffers: list[tuple[int, nanosmcl.LegacyBuffer]] = []  # (t_host_ns, buffer)
        self.commands: list[tuple[int, nanosmcl.LegacyCommand]] = []
        self.errors: Counter[str] = Counter()

    def on_raw(self, pkt: RawPacket) -> None:
        if pkt.link != Link.CRTP or pkt.direction != Direction.RX:
            return
        try:
            crtp = CrtpPacket.decode(pkt.data)
        except DecodeError:
            return  # the session decoder counts bad CRTP packets
        if crtp.port != nanosmcl.LEGACY_PORT or crtp.channel != nanosmcl.LEGACY_CHANNEL:
            return
        try:
            items = self.reassembler.push(nanosmcl.decode_legacy_packet(crtp.data))
        except DecodeError as exc:
            items = [exc]
        self._take(pkt.t_host_ns, items)

    def _take(self, t: int, items: list) -> None:
        for item in items:
            if isinstance(item, DecodeError):
                self.errors[f"{type(item).__name__}/{item.field}"] += 1
            elif isinstance(item, nanosmcl.LegacyBuffer):
                self.buffers.append((t, item))
                del self.buffers[: -self.keep]
            else:
                self.commands.append((t, item))
                del self.commands[: -self.keep]

    def on_message(self, msg: Decoded) -> None:
        return None

    def close(self) -> None:
        self._take(0, list(self.reassembler.finish()))
