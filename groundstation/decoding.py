"""Turns the ordered RawPacket stream into decoded messages (the core loop's first stage).

All state needed to decode is learned from the raw stream itself, so a replay of the raw
channels decodes exactly like the live session did:

- log data layouts come from the TOC item replies (rx) and the CREATE/APPEND block
  requests (tx) that cflib sends, confirmed by their OK replies;
- app-channel fragments are reassembled into the 210-byte GAP9 frames (DESIGN 2.2), with
  time taken from the packets' host stamps, never from a clock;
- the CPX byte stream runs through the incremental decoder; an empty rx packet marks a new
  TCP connection (see :mod:`groundstation.links.wifi`);
- console text (CRTP port 0, or serial lines) is cut into lines.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator

from groundstation.clock import ClockModel
from groundstation.messages import ConsoleLine, Decoded, DecodeFailure, StreamRestart
from groundstation.packets import Direction, Link, RawPacket
from protocol import aideck, appchannel, cpx, log, spi, streamer
from protocol.crtp import CrtpPacket, LogChannel, PlatformChannel, Port
from protocol.errors import DecodeError
from protocol.platform import ProtocolVersionReply, decode_version_reply

Item = Decoded | DecodeFailure
MAX_CONSOLE_LINE = 1024


EARLY_REPLIES_KEPT = 4  # per block: replies still waiting for their request


class SessionDecoder:
    def __init__(self, clock: ClockModel | None = None) -> None:
        self.clock = clock or ClockModel()
        # log service
        self._toc: dict[int, tuple[str, int]] = {}  # var id -> (group.name, type id)
        # block id -> requests not yet answered, oldest first: cflib sends a block's CREATE and
        # its APPENDs back to back, before the first reply arrives
        self._pending: dict[int, deque[tuple[int, list[log.LogBlockEntry]]]] = {}
        # block id -> (command, result) of CREATE/APPEND replies captured before their request:
        # cflib reports a sent packet only after the link sent it, so on a fast link (the
        # mock on loopback) the reply can be stamped first; it is applied when the request
        # shows up
        self._early: dict[int, deque[tuple[int, int]]] = {}
        self.layouts: dict[int, log.BlockLayout] = {}
        self._unwrap = log.Timestamp24Unwrapper()
        self.protocol_version: int | None = None
        # app channel bridge
        self._frames = appchannel.Reassembler()
        # NINA stream
        self._cpx = cpx.CpxStreamDecoder()
        self._streamer = streamer.StreamerReassembler()
        self._aideck = aideck.AideckReassembler()
        # consoles
        self._console = {"crtp": bytearray(), "serial": bytearray()}

    # entry point --------------------------------------------------------------------------
    def decode(self, pkt: RawPacket) -> list[Item]:
        if pkt.link == Link.CRTP:
            gen = self._crtp_rx(pkt) if pkt.direction == Direction.RX else self._crtp_tx(pkt)
        elif pkt.link == Link.CPX:
            gen = self._cpx_rx(pkt) if pkt.direction == Direction.RX else iter(())
        else:
            gen = self._serial_rx(pkt) if pkt.direction == Direction.RX else iter(())
        return list(gen)

    # CRTP ---------------------------------------------------------------------------------
    def _crtp_rx(self, pkt: RawPacket) -> Iterator[Item]:
        t = pkt.t_host_ns
        try:
            crtp = CrtpPacket.decode(pkt.data)
        except DecodeError as exc:
            yield DecodeFailure(t, pkt.link, exc, "crtp")
            return
        if crtp.is_null:
            return
        try:
            if crtp.port == Port.LOGGING:
                yield from self._log_rx(t, crtp)
            elif crtp.port == Port.PLATFORM and crtp.channel == PlatformChannel.APPCHANNEL:
                yield from self._app_rx(t, crtp.data)
            elif crtp.port == Port.PLATFORM and crtp.channel == PlatformChannel.VERSION:
                reply = decode_version_reply(crtp.data)
                if isinstance(reply, ProtocolVersionReply):
                    self.protocol_version = reply.version
                yield Decoded(t, pkt.link, reply, via="platform")
            elif crtp.port == Port.CONSOLE:
                # Console bytes are passed on as text even when not ASCII: a debug line
                # with a stray byte must not be lost.
                yield from self._console_text(t, pkt.link, "crtp", crtp.data)
        except DecodeError as exc:
            yield DecodeFailure(t, pkt.link, exc, f"port{crtp.port}")

    def _log_rx(self, t: int, crtp: CrtpPacket) -> Iterator[Item]:
        if crtp.channel == LogChannel.TOC:
            reply = log.decode_toc_reply(crtp.data)
            if isinstance(reply, log.LogTocItem):
                self._toc[reply.index] = (f"{reply.group}.{reply.name}", reply.type_id)
            return
        if crtp.channel == LogChannel.CONTROL:
            reply = log.decode_control_reply(crtp.data)
            self._confirm(reply)
            return
        if crtp.channel == LogChannel.DATA:
            data = log.decode_data(crtp.data, self.layouts)
            tick = self._unwrap.feed(data.timestamp_ms)
            self.clock.observe_tick(t, tick)
            yield Decoded(t, Link.CRTP, data, self.clock.tick_to_host_ns(tick), tick, "log")

    def _confirm(self, reply: log.LogControlReply) -> None:
        cmd = reply.command
        if cmd == log.LogCmd.RESET:
            self.layouts.clear()
            self._pending.clear()
            self._early.clear()
            return
        bid = reply.block_id
        if cmd in (log.LogCmd.CREATE_BLOCK_V2, log.LogCmd.APPEND_BLOCK_V2):
            queue = self._pending.get(bid)
            entries = None
            while queue:
                req_cmd, req_entries = queue.popleft()
                if req_cmd == cmd:
                    entries = req_entries
                    break
            if entries is None:  # the request may still come (captured late)
                early = self._early.setdefault(bid, deque(maxlen=EARLY_REPLIES_KEPT))
                early.append((cmd, reply.result))
                return
            self._apply(cmd, bid, reply.result, entries)
        elif cmd == log.LogCmd.DELETE_BLOCK and reply.result == log.LogResult.OK:
            self.layouts.pop(bid, None)

    def _apply(self, cmd: int, bid: int, result: int, entries: list[log.LogBlockEntry]) -> None:
        """A CREATE or APPEND request and its reply, matched: the block's layout follows."""
        ok = result == log.LogResult.OK or (
            cmd == log.LogCmd.CREATE_BLOCK_V2 and result == log.LogResult.EEXIST
        )
        if not ok:
            if cmd == log.LogCmd.CREATE_BLOCK_V2:
                self.layouts.pop(bid, None)
            return
        old = (
            self.layouts[bid].variables
            if cmd == log.LogCmd.APPEND_BLOCK_V2 and bid in self.layouts
            else ()
        )
        new = tuple(
            (self._toc.get(e.var_id, (f"var{e.var_id}", e.fetch_type))[0], e.fetch_type)
            for e in entries
        )
        try:
            self.layouts[bid] = log.BlockLayout(old + new)
        except ValueError:
            self.layouts.pop(bid, None)

    def _crtp_tx(self, pkt: RawPacket) -> Iterator[Item]:
        try:
            crtp = CrtpPacket.decode(pkt.data)
        except DecodeError:
            return  # our own malformed sends are refused by the encoders; nothing to learn
        if crtp.port != Port.LOGGING or crtp.channel != LogChannel.CONTROL:
            return
        try:
            req = log.decode_control_request(crtp.data)
        except DecodeError:
            return
        if isinstance(req, log.LogCreateBlock | log.LogAppendBlock):
            early = self._early.get(req.block_id)
            if early:
                for i, (cmd, result) in enumerate(early):
                    if cmd == req.COMMAND:  # its reply came first
                        del early[i]
                        self._apply(cmd, req.block_id, result, list(req.entries))
                        yield from ()
                        return
            queue = self._pending.setdefault(req.block_id, deque())
            if isinstance(req, log.LogCreateBlock):
                queue.clear()  # a new create starts the block over
            queue.append((req.COMMAND, list(req.entries)))
        elif isinstance(req, log.LogReset):
            self._unwrap.reset()
        yield from ()

    # app channel ----------------------------------------------------------------------------
    def _app_rx(self, t: int, payload: bytes) -> Iterator[Item]:
        now = t / 1e9
        for err in self._frames.expire(now):
            yield DecodeFailure(t, Link.CRTP, err, "appchannel")
        for message in self._frames.push(payload, now):
            try:
                frame = spi.decode_frame(message)
            except DecodeError as exc:
                yield DecodeFailure(t, Link.CRTP, exc, "appchannel")
                continue
            yield self._stamp_frame(t, Link.CRTP, frame, "appchannel")

    def _stamp_frame(self, t: int, link: Link, frame: object, via: str) -> Decoded:
        tick = getattr(frame, "tick_ms", None)
        if tick is None:
            return Decoded(t, link, frame, via=via)
        if link == Link.CRTP:
            self.clock.observe_tick(t, tick)
        return Decoded(t, link, frame, self.clock.tick_to_host_ns(tick), tick, via)

    # CPX --------------------------------------------------------------------------------------
    def _cpx_rx(self, pkt: RawPacket) -> Iterator[Item]:
        t = pkt.t_host_ns
        if not pkt.data:  # new TCP connection
            dropped = self._cpx.buffered
            for err in self._cpx.finish() + self._streamer.finish() + self._aideck.finish():
                yield DecodeFailure(t, pkt.link, err, "cpx")
            self._cpx = cpx.CpxStreamDecoder()
            yield Decoded(t, pkt.link, StreamRestart(dropped), via="cpx")
            return
        for item in self._cpx.feed(pkt.data):
            if isinstance(item, DecodeError):
                yield DecodeFailure(t, pkt.link, item, "cpx")
                continue
            if item.function == cpx.CpxFunction.STREAMER:
                yield from self._streamer_packet(t, item)
            elif item.function == cpx.CpxFunction.APP:
                for out in self._aideck.push(item):
                    if isinstance(out, DecodeError):
                        yield DecodeFailure(t, pkt.link, out, "aideck")
                    else:
                        yield Decoded(t, pkt.link, out, via="aideck")

    def _streamer_packet(self, t: int, packet: cpx.CpxPacket) -> Iterator[Item]:
        for out in self._streamer.push(packet):
            if isinstance(out, DecodeError):
                yield DecodeFailure(t, Link.CPX, out, "streamer")
                continue
            try:
                msg = streamer.decode_buffer(out)
            except DecodeError as exc:
                yield DecodeFailure(t, Link.CPX, exc, "streamer")
                continue
            if isinstance(msg, streamer.TimeSyncBuffer):
                self.clock.observe_time_sync(msg.tick_ms, msg.t_gap9_us)
                yield Decoded(
                    t,
                    Link.CPX,
                    msg,
                    self.clock.tick_to_host_ns(msg.tick_ms),
                    msg.tick_ms,
                    "streamer",
                )
            elif isinstance(msg, streamer.ImageBuffer):
                if msg.sync_t_gap9_us:
                    self.clock.observe_time_sync(msg.sync_tick_ms, msg.sync_t_gap9_us)
                yield Decoded(
                    t, Link.CPX, msg, self.clock.gap9_to_host_ns(msg.t_gap9_us), via="streamer"
                )
            else:  # ResultsBuffer
                yield Decoded(
                    t, Link.CPX, msg, self.clock.gap9_to_host_ns(msg.t_gap9_us), via="streamer"
                )

    # consoles ---------------------------------------------------------------------------------
    def _serial_rx(self, pkt: RawPacket) -> Iterator[Item]:
        yield from self._console_text(pkt.t_host_ns, pkt.link, "serial", pkt.data)

    def _console_text(self, t: int, link: Link, source: str, data: bytes) -> Iterator[Item]:
        buf = self._console[source]
        buf += data
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > MAX_CONSOLE_LINE:
                    nl = MAX_CONSOLE_LINE - 1
                else:
                    break
            line = bytes(buf[:nl]).rstrip(b"\r").decode("utf-8", errors="replace")
            del buf[: nl + 1]
            yield Decoded(t, link, ConsoleLine(source, line), via=source)

    # counters ---------------------------------------------------------------------------------
    def status(self) -> dict[str, object]:
        return {
            "log_blocks": len(self.layouts),
            "appchannel": _asdict(self._frames.stats),
            "cpx": _asdict(self._cpx.stats),
            "streamer": _asdict(self._streamer.stats),
            "aideck": _asdict(self._aideck.stats),
            "clock": self.clock.status(),
        }


def _asdict(obj: object) -> dict[str, object]:
    fields = getattr(obj, "__dataclass_fields__", None)
    if fields is None:
        return {}
    return {k: getattr(obj, k) for k in fields}
