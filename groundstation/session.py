"""One ground-station session: links -> core loop -> processors -> sinks, wired once.

``record``, ``run`` and ``replay`` all build a :class:`Session`; they differ only in which
links feed it (live links, or a recording) and which stages are on (model, Zenoh, steering).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from groundstation.clock import ClockModel
from groundstation.core import CoreLoop, Processor, Sink
from groundstation.decoding import SessionDecoder
from groundstation.links.base import LinkStats
from groundstation.links.radio import DEFAULT_LOG_BLOCKS, LogBlockSpec, RadioLink
from groundstation.links.serial import SerialLink
from groundstation.links.wifi import WifiLink, parse_host_port
from groundstation.messages import Decoded, Status
from groundstation.model_stage import ModelConfig, ModelStage
from groundstation.packets import Link
from groundstation.recording.recorder import ClockAnchor, McapRecorder
from groundstation.recording_sink import RecordingSink
from onboard_model.map import SemanticMap

if TYPE_CHECKING:
    from groundstation.detector_stage import DetectorStages

log = logging.getLogger(__name__)


@dataclass
class SessionConfig:
    uri: str | None = None  # cflib URI of the radio link
    wifi: str | None = None  # HOST[:PORT] of the NINA CPX stream
    serial: str | None = None  # pyserial URL of a console
    output: Path | None = None  # MCAP file to record to
    model: ModelConfig | None = None  # None: the model is off
    map_path: Path | None = None  # None: the lab map
    log_blocks: tuple[LogBlockSpec, ...] = DEFAULT_LOG_BLOCKS
    status_period_s: float = 1.0
    anchor: ClockAnchor | None = None  # re-recording a replay keeps the original times
    metadata: dict[str, dict[str, object]] = field(default_factory=dict)

    def load_map(self) -> SemanticMap:
        if self.map_path is None:
            return SemanticMap.lab()
        return SemanticMap.from_npz(self.map_path)


class Session:
    def __init__(
        self,
        config: SessionConfig,
        *,
        sinks: Iterable[Sink] = (),
        processors: Iterable[Processor] = (),
        pre_processors: Iterable[Processor] = (),
    ) -> None:
        """``pre_processors`` run before the model (they may derive the frames it eats, e.g.
        the Nano-SMCL row assembler), ``processors`` after it (they see its poses)."""
        self.config = config
        self.map = config.load_map()
        self.clock = ClockModel()
        self.decoder = SessionDecoder(self.clock)
        self.recorder: McapRecorder | None = None
        all_sinks: list[Sink] = []
        if config.output is not None:
            self.recorder = McapRecorder(
                config.output, anchor=config.anchor, metadata=self._metadata()
            )
            self.recorder.write_map(self.map)
            all_sinks.append(RecordingSink(self.recorder))
        all_sinks += list(sinks)
        self.model: ModelStage | None = None
        procs: list[Processor] = list(pre_processors)
        if config.model is not None:
            self.model = ModelStage.create(self.map, config.model)
            procs.append(self.model)
        procs += list(processors)
        self.loop = CoreLoop(all_sinks, self.decoder, processors=procs)
        self.links: dict[str, RadioLink | WifiLink | SerialLink] = {}
        if config.uri:
            self.links["crtp"] = RadioLink(config.uri, self.loop.push, log_blocks=config.log_blocks)
        if config.wifi:
            host, port = parse_host_port(config.wifi)
            self.links["cpx"] = WifiLink(host, port, self.loop.push)
        if config.serial:
            self.links["serial"] = SerialLink(config.serial, self.loop.push)
        self.detector: DetectorStages | None = None  # run/replay: the ground detector's stages
        self.tracker = StatusTracker(self)
        self._stop = threading.Event()
        self._status_thread: threading.Thread | None = None
        self.started_ns = time.monotonic_ns()

    def _metadata(self) -> dict[str, dict[str, object]]:
        cfg = self.config
        meta: dict[str, dict[str, object]] = {
            "links": {"radio": cfg.uri or "", "wifi": cfg.wifi or "", "serial": cfg.serial or ""},
            "map": {"name": self.map.name, "sha256": self.map.sha256},
        }
        if cfg.model is not None:
            meta["model"] = cfg.model.as_metadata()
        meta.update(cfg.metadata)
        return meta

    @property
    def radio(self) -> RadioLink | None:
        link = self.links.get("crtp")
        return link if isinstance(link, RadioLink) else None

    def start(self) -> None:
        self.loop.start()
        for link in self.links.values():
            link.start()
        self._status_thread = threading.Thread(target=self._status_loop, name="status", daemon=True)
        self._status_thread.start()

    def _status_loop(self) -> None:
        while not self._stop.wait(self.config.status_period_s):
            self.loop.post(Decoded(time.monotonic_ns(), Link.CRTP, Status(self.tracker.sample())))

    def stop(self) -> dict[str, object]:
        """Stops links, drains the loop, closes the recording; returns the final status."""
        self._stop.set()
        for link in self.links.values():
            link.stop()
        if self._status_thread:
            self._status_thread.join(2)
        final = self.tracker.sample()
        if self.recorder is not None:
            self.recorder.write_json("/status", time.monotonic_ns(), final)
        self.loop.stop()
        return final


class StatusTracker:
    """Counters and per-second rates for the status line and the status channel."""

    RATE_WINDOW_S = 1.0

    def __init__(self, session: Session) -> None:
        self.session = session
        # Several readers sample (the status channel, the status line): rates are taken over
        # the last second of snapshots, not since the previous call, or two readers a few
        # milliseconds apart would each see a rate of zero.
        self._history: deque[tuple[float, dict[str, int], int]] = deque(maxlen=64)
        self._lock = threading.Lock()

    def link_stats(self) -> dict[str, LinkStats]:
        return {name: link.stats for name, link in self.session.links.items()}

    def sample(self) -> dict[str, object]:
        s = self.session
        now = time.monotonic()
        packets = dict(s.loop.packets)
        images = s.loop.messages.get("ImageBuffer", 0) + s.loop.messages.get("AideckImage", 0)
        rates: dict[str, float] = {}
        img_rate = 0.0
        with self._lock:
            base = None
            for snap in self._history:  # oldest first: the newest one a window ago
                if now - snap[0] >= self.RATE_WINDOW_S * 0.9:
                    base = snap
            if base is None and self._history:
                base = self._history[0]
            if base is not None:
                t0, p0, i0 = base
                dt = max(now - t0, 1e-6)
                rates = {k: (v - p0.get(k, 0)) / dt for k, v in packets.items()}
                img_rate = (images - i0) / dt
            self._history.append((now, packets, images))
            while len(self._history) > 1 and now - self._history[1][0] >= self.RATE_WINDOW_S:
                self._history.popleft()
        status: dict[str, object] = {
            "uptime_s": (time.monotonic_ns() - s.started_ns) / 1e9,
            "rates": rates,
            "images_per_s": img_rate,
            "links": {k: v.snapshot() for k, v in self.link_stats().items()},
            "core": s.loop.status(),
        }
        if s.recorder is not None:
            status["file_bytes"] = s.recorder.bytes_written
        if s.model is not None:
            status["model"] = s.model.summary()
        summary = s.detector.summary() if s.detector is not None else None
        if summary:
            status["detector"] = summary
        return status

    @staticmethod
    def line(status: dict) -> str:
        """One human line: what a user watches while recording."""
        parts = []
        rates = status.get("rates", {})
        for key in ("crtp/rx", "crtp/tx", "cpx/rx", "serial/rx"):
            if key in rates:
                parts.append(f"{key} {rates[key]:6.0f}/s")
        parts.append(f"img {status.get('images_per_s', 0.0):4.1f}/s")
        radio = status.get("links", {}).get("crtp")
        if radio:
            q = radio.get("link_quality")
            parts.append(
                "radio "
                + ("up" if radio.get("connected") else "DOWN")
                + (f" q{q:.0f}" if q is not None else "")
            )
        core = status.get("core", {})
        drops = sum(core.get("queue_drops", {}).values())
        errors = sum(core.get("decode_errors", {}).values())
        parts.append(f"drops {drops} errors {errors}")
        if "file_bytes" in status:
            parts.append(f"{status['file_bytes'] / 1e6:7.2f} MB")
        model = status.get("model")
        if model:
            parts.append(f"model {model['model_updates']} upd")
        return "  ".join(parts)
