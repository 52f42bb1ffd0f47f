"""Nano-SMCL log-block capture against a persona drone through real cflib: row rate, new-cycle
rate, mixed-cycle rate and the plan's packet budget."""

from __future__ import annotations

import time

from groundstation.core import CoreLoop
from groundstation.links.radio import RadioLink
from groundstation.nanosmcl.logplan import log_plan, packet_budget
from groundstation.nanosmcl.rows import CycleSelector, MeasurementRow, RowAssembler
from tests.nanosmcl.persona_server import PersonaDrone, classify_rows


class _Rows:
    def __init__(self) -> None:
        self.rows: list[MeasurementRow] = []

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        if isinstance(msg.payload, MeasurementRow):
            self.rows.append(msg.payload)

    def close(self) -> None:
        pass


def measure(plan, seconds: float = 10.0, read_ms: int = 3) -> dict[str, float]:
    sink = _Rows()
    core = CoreLoop(sinks=[sink], processors=[RowAssembler(plan)])
    core.start()
    with PersonaDrone(read_ms=read_ms, seed=1) as drone:
        link = RadioLink(drone.uri, core.push, log_blocks=plan, reconnect=False)
        link.start()
        try:
            link.wait_connected(15.0)
            t0 = time.monotonic()
            time.sleep(seconds)
            log_packets = drone.server.stats.log_packets
            elapsed = time.monotonic() - t0
        finally:
            link.stop()
        truth = list(drone.persona.truth)
        cycle_ms = drone.cycle_ms
    core.stop()
    rows = [r for r in sink.rows if r.tick_ms > truth[0][0] + 4 * read_ms + 2 * plan[0].period_ms]
    ok = [r for r in rows if r.ok]
    new = [r for r in ok if r.new_cycle]
    span = (rows[-1].tick_ms - rows[0].tick_ms) / 1000.0
    c_all, c_new = classify_rows(ok, truth, plan), classify_rows(new, truth, plan)
    selector = CycleSelector()
    chosen = [c for r in rows for c in selector.push(r)]
    c_chosen = classify_rows(chosen, truth, plan)
    return {
        "period_ms": plan[0].period_ms,
        "blocks": len(plan),
        "app_cycle_hz": 1000.0 / cycle_ms,
        "rows_per_s": len(rows) / span,
        "ok_share": len(ok) / len(rows),
        "new_cycle_rows_per_s": len(new) / span,
        "mixed_share_all_rows": c_all["mixed"] / max(1, len(ok)),
        "mixed_share_new_cycle_rows": c_new["mixed"] / max(1, len(new)),
        "confirmed_rows_per_s": len(chosen) / span,
        "mixed_share_confirmed_rows": c_chosen["mixed"] / max(1, len(chosen)),
        "log_packets_per_s_sent": log_packets / elapsed,
        "budget_packets_per_s": packet_budget(plan).packets_per_s,
    }


def main() -> None:
    for name, plan in (("default", log_plan()), ("dense@20ms", log_plan(entries_per_block=13))):
        if name.startswith("dense"):
            # needs the session decoder to queue pipelined CREATE/APPEND requests
            print(f"{name}: skipped (blocks need APPEND; see docs/nano-smcl-firmware.md)")
            continue
        for key, value in measure(plan).items():
            print(f"nanosmcl {name} {key}: {value:.3f}")


if __name__ == "__main__":
    main()
