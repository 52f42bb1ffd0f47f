"""Raw CRTP packets of a log session (TOC, block creation, data) for the plan's blocks."""

from __future__ import annotations

from groundstation.nanosmcl import logplan
from groundstation.packets import Direction, Link, RawPacket
from protocol import log as plog
from protocol.crtp import CrtpPacket, LogChannel, Port


class RawLogSession:
    """Builds the packets a cflib session with the plan's log blocks exchanges."""

    def __init__(self, plan=None, t0_ns: int = 0) -> None:
        self.plan = tuple(plan or logplan.log_plan())
        self.t = t0_ns
        self.layouts = [
            plog.BlockLayout(tuple((v, logplan.VARIABLE_TYPES[v]) for v in s.variables))
            for s in self.plan
        ]

    def _pkt(self, direction, port, channel, data) -> RawPacket:
        self.t += 1_000_000
        return RawPacket(self.t, Link.CRTP, direction, CrtpPacket(port, channel, data).encode())

    def setup(self) -> list[RawPacket]:
        names = [v for s in self.plan for v in s.variables]
        out = []
        for i, full in enumerate(names):
            group, name = full.split(".")
            item = plog.LogTocItem(i, logplan.VARIABLE_TYPES[full], group, name)
            out.append(self._pkt(Direction.RX, Port.LOGGING, LogChannel.TOC, item.encode()))
        var_id = {v: i for i, v in enumerate(names)}
        ctl = (Port.LOGGING, LogChannel.CONTROL)
        for b, spec in enumerate(self.plan):
            entries = tuple(
                plog.LogBlockEntry(var_id[v], logplan.VARIABLE_TYPES[v]) for v in spec.variables
            )
            out.append(self._pkt(Direction.TX, *ctl, plog.LogCreateBlock(b, entries[:9]).encode()))
            ok = plog.LogControlReply(plog.LogCmd.CREATE_BLOCK_V2, b, 0)
            out.append(self._pkt(Direction.RX, *ctl, ok.encode()))
            if len(entries) > 9:
                app = plog.LogAppendBlock(b, entries[9:])
                out.append(self._pkt(Direction.TX, *ctl, app.encode()))
                ok = plog.LogControlReply(plog.LogCmd.APPEND_BLOCK_V2, b, 0)
                out.append(self._pkt(Direction.RX, *ctl, ok.encode()))
        return out

    def data(self, block: int, tick: int, values: dict) -> RawPacket:
        spec = self.plan[block]
        raw = self.layouts[block].encode(
            block, tick & 0xFFFFFF, [values[v] for v in spec.variables]
        )
        return self._pkt(Direction.RX, Port.LOGGING, LogChannel.DATA, raw)
