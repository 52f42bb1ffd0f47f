"""Hardware-in-the-loop comparison: a recording's measurement frames into the drone's GAP9,
its RESULTS against the ground model (issue "bridge", item 2; DESIGN 2.2 and 6).

The pieces, from the recording to the verdict:

* :func:`load_frames` reads the TIMESTAMP and TOF_MEASUREMENT frames a recording carries on
  its raw CRTP app-channel downlink (``/raw/crtp/rx``, port 13 channel 2), reassembled and
  validated with :mod:`protocol.appchannel` and :mod:`protocol.spi`, byte for byte as the
  GAP9 received them then.
* :func:`run_hil` connects a :class:`~groundstation.session.Session` (real cflib through
  :class:`~groundstation.links.radio.RadioLink`), sends those frames up the app channel
  (fragmented as DESIGN 2.2) at the recorded pace or a multiple of it, and feeds every raw
  packet of the link, both directions, to a :class:`HilComparator`.
* :class:`HilComparator` runs :class:`~groundstation.model_stage.ModelStage` (the bit-exact
  live driver, same particle count, seed, profile and map as the GAP9) on exactly the frames
  that went up, and fuses each RESULTS frame's boxes at the point of the sequence where the
  GAP9 fused them, then compares the onboard pose with the model's, bit for bit.

Where the GAP9 fused a RESULTS (the ordering for injected frames)
------------------------------------------------------------------
The GAP9 applies each frame when it receives it and fuses a camera result when its
detections are ready, between two frames (``groundstation/mock/sim/gap9.py``). Its RESULTS
then travel back inside a later SPI exchange. Two cases:

1. **Echoing drone** (DESIGN 2.2 taken literally: the app forwards every frame it exchanges
   with the GAP9, injected ones included, and a RESULTS before the TOF frame of the exchange
   that carried it). The downlink then shows ``..., RESULTS, TOF_k (echo), ...``: the fuse
   came after injected frames ``0..k-1``. The comparator recognises an echo as a downlink
   TOF frame byte-identical to one it sent, and once it has seen one it uses exactly this
   rule: the fuse point is the number of injected frames echoed so far.
2. **Non-echoing drone** (the mock today: the RESULTS go down with the STM32's *own* next
   TOF frame, up to one ToF period after the fuse; injected frames are not echoed). The
   fuse point is then known to lie in a window: after every injected TOF frame sent more
   than ``window_s`` before the RESULTS arrived, and not after a frame sent later than its
   arrival. The comparator tries each point of that window on a copy of the model; a point
   whose fuse gives the RESULTS pose bit for bit is a match. Several points can match
   (frames that changed nothing the fuse reads) and still lead to different futures (a ToF
   correction that only runs once a fuse has happened): every match is kept as a history
   until later RESULTS decide, and a history that an earlier-point one turns into by
   applying the frames in between is dropped (the earlier one has the same futures and
   more). If nothing matches, that RESULTS diverged, and the latest point is taken as
   nominal (the model goes on from there). Two different histories giving the very same
   96 pose bits by chance is not a practical concern; the report says which rule resolved
   each comparison (``echo`` / ``matched`` / ``nominal``).

Start and end of a run: the GAP9 must start the run from its seeded initial state, with
the first injected frame (a deck that boots into HIL with it; see docs/hil.md for the mock
and a real drone), so the fuse of a compared RESULTS follows at least one injected frame
(if that was a TIMESTAMP, possibly no TOF frame yet).
RESULTS that arrive before the first frame went up are counted as ``pre_hil`` and not
compared; so are, with ``settle_s`` > 0 (for a deck that ran before the run and may still
have a RESULTS in flight), RESULTS that match no point and arrive within ``settle_s`` of
the first frame before any RESULTS matched. RESULTS arriving more than ``drain_s`` after
the last frame went up are counted as ``late`` and not compared (the mock's GAP9 returns to
its own frames ``hil_timeout_s`` = 0.5 s after the last injection).
"""

from __future__ import annotations

import copy
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.links.radio import RadioLink
from groundstation.messages import Decoded, OnboardPose
from groundstation.model_stage import ModelConfig, ModelStage, occupied_boxes
from groundstation.packets import Direction, Link, RawPacket
from groundstation.recording.reader import RecordingError, iter_raw_packets, read_metadata
from groundstation.recording.recorder import McapRecorder
from onboard_model.map import SemanticMap
from onboard_model.mcl import OnboardMcl, detection_rows_from_results
from protocol import appchannel, spi
from protocol.crtp import PlatformChannel, Port, header_byte
from protocol.errors import DecodeError

log = logging.getLogger(__name__)

SUMMARY_TOPIC = "/hil/summary"  # the run's HilSummary, written once at the end
HIL_METADATA = "hil"  # metadata record of a HIL session: recording, rate, model config
APP_HEADER = header_byte(Port.PLATFORM, PlatformChannel.APPCHANNEL)
_APP_MASK = 0xF3  # port and channel bits of a CRTP header (the link bits vary)


class HilError(Exception):
    """The HIL run cannot be done (unreadable recording, no ToF frames, no connection...)."""


# --- the recording -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    """One frame of the recording's downlink, exactly as the GAP9 received it then."""

    index: int  # position among the frames :func:`load_frames` returned
    t_ns: int  # host receive time in the recording (monotonic ns)
    command: spi.SpiCommand
    tick_ms: int
    data: bytes  # the 210 bytes


@dataclass(frozen=True, slots=True)
class RecordingFrames:
    frames: tuple[RecordedFrame, ...]
    tof_frames: int
    timestamp_frames: int
    results_frames: int  # in the recording (not sent: the drone makes its own)
    decode_errors: int

    @property
    def duration_s(self) -> float:
        if not self.frames:
            return 0.0
        return (self.frames[-1].t_ns - self.frames[0].t_ns) / 1e9


def is_app_packet(data: bytes) -> bool:
    """True for a CRTP packet (header byte + payload) on the app channel."""
    return len(data) >= 1 and data[0] & _APP_MASK == APP_HEADER


def load_frames(path: str | os.PathLike) -> RecordingFrames:
    """The TIMESTAMP and TOF_MEASUREMENT frames of a recording's app-channel downlink, in
    receive order. Raises :class:`HilError` if the file is unreadable or has no ToF frame."""
    if not Path(path).exists():
        raise HilError(f"{path}: no such recording")
    reassembler = appchannel.Reassembler()
    frames: list[RecordedFrame] = []
    counts = {spi.SpiCommand.TIMESTAMP: 0, spi.SpiCommand.TOF_MEASUREMENT: 0}
    results = errors = 0
    try:
        # Write order is the live loop's order, the one the frames were reassembled in.
        for pkt in iter_raw_packets(path, links=[Link.CRTP], log_time_order=False):
            if pkt.direction != Direction.RX or not is_app_packet(pkt.data):
                continue
            now = pkt.t_host_ns / 1e9
            reassembler.expire(now)
            try:
                messages = reassembler.push(pkt.data[1:], now)
            except DecodeError:
                errors += 1
                continue
            for message in messages:
                try:
                    frame = spi.decode_frame(message)
                except DecodeError:
                    errors += 1
                    continue
                if isinstance(frame, spi.ResultsFrame):
                    results += 1
                    continue
                counts[frame.COMMAND] += 1
                frames.append(
                    RecordedFrame(len(frames), pkt.t_host_ns, frame.COMMAND, frame.tick_ms, message)
                )
    except RecordingError as exc:
        raise HilError(str(exc)) from exc
    n_tof = counts[spi.SpiCommand.TOF_MEASUREMENT]
    if n_tof == 0:
        raise HilError(
            f"{path}: no TOF_MEASUREMENT frames on the app channel (/raw/crtp/rx); "
            "record one with `groundstation record --uri ...` from a drone running the bridge app"
        )
    return RecordingFrames(tuple(frames), n_tof, counts[spi.SpiCommand.TIMESTAMP], results, errors)


# --- the comparator ----------------------------------------------------------------------


def _bits(v: float) -> int:
    return spi.f32_to_bits(v)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def clone_mcl(mcl: OnboardMcl) -> OnboardMcl:
    """An independent copy of a live MCL's state (:meth:`OnboardMcl.clone`)."""
    return mcl.clone()


def mcl_fingerprint(mcl: OnboardMcl) -> bytes:
    """A digest of a live MCL's state: equal digests, equal futures for equal inputs."""
    return mcl.state_digest()


Pose3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Comparison:
    """One onboard RESULTS against the model, fused at the same point of the sequence."""

    index: int  # among the compared RESULTS, from 0
    t_host_ns: int  # when the RESULTS arrived
    fused_after: int  # injected TOF frames the GAP9 had applied before the fuse
    frame_index: int  # ordinal of the last of them among the injected TOF frames (-1: none)
    tick_ms: int | None  # its STM32 tick
    onboard: Pose3
    model: Pose3
    bit_exact: bool
    dx: float
    dy: float
    dyaw: float
    resolved: str  # "echo", "matched" or "nominal" (see the module docstring)

    @property
    def distance_m(self) -> float:
        return math.hypot(self.dx, self.dy)

    def pose_bits(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        return tuple(map(_bits, self.onboard)), tuple(map(_bits, self.model))


@dataclass(frozen=True, slots=True)
class _Sent:
    t_ns: int
    frame: spi.TofMeasurementFrame
    data: bytes
    ordinal: int  # among the injected TOF frames


@dataclass
class HilSummary:
    frames_sent: int = 0  # TIMESTAMP + TOF frames that went up
    tof_sent: int = 0
    send_failures: int = 0  # frames that could not be sent (link down)
    results_received: int = 0
    compared: int = 0
    equal: int = 0
    pre_hil: int = 0
    late: int = 0
    echoes: int = 0
    first_divergence: Comparison | None = None
    max_divergence_m: float = 0.0
    max_divergence_rad: float = 0.0
    resolved: dict[str, int] = field(default_factory=dict)
    most_hypotheses: int = 1  # fuse histories kept at once (ties resolved later)
    profile: str = "intended"
    particles: int = 0
    seed: int = 0

    @property
    def diverged(self) -> bool:
        return self.compared > self.equal

    def as_dict(self) -> dict[str, object]:
        first = self.first_divergence
        return {
            "frames_sent": self.frames_sent,
            "tof_sent": self.tof_sent,
            "send_failures": self.send_failures,
            "results_received": self.results_received,
            "compared": self.compared,
            "equal": self.equal,
            "pre_hil": self.pre_hil,
            "late": self.late,
            "echoes": self.echoes,
            "first_divergence": None if first is None else _comparison_dict(first),
            "max_divergence_m": self.max_divergence_m,
            "max_divergence_rad": self.max_divergence_rad,
            "resolved": dict(self.resolved),
            "most_hypotheses": self.most_hypotheses,
            "profile": self.profile,
            "particles": self.particles,
            "seed": self.seed,
        }


def _comparison_dict(c: Comparison) -> dict[str, object]:
    onboard_bits, model_bits = c.pose_bits()
    return {
        "index": c.index,
        "fused_after": c.fused_after,
        "frame_index": c.frame_index,
        "tick_ms": c.tick_ms,
        "onboard": list(c.onboard),
        "model": list(c.model),
        "onboard_bits": [f"{b:08x}" for b in onboard_bits],
        "model_bits": [f"{b:08x}" for b in model_bits],
        "bit_exact": c.bit_exact,
        "dx": c.dx,
        "dy": c.dy,
        "dyaw": c.dyaw,
        "resolved": c.resolved,
    }


class _Hypothesis:
    """One history of fuse points consistent with every RESULTS so far: a model stage, how
    many injected TOF frames it has applied, and what it derived that is not out yet."""

    def __init__(self, stage: ModelStage, committed: int = 0) -> None:
        self.stage = stage
        self.committed = committed
        self.out: list[Decoded] = []
        self.comparisons: list[Comparison] = []

    def clone(self) -> _Hypothesis:
        stage = copy.copy(self.stage)
        stage.mcl = clone_mcl(self.stage.mcl)
        twin = _Hypothesis(stage, self.committed)
        twin.out = list(self.out)
        twin.comparisons = list(self.comparisons)
        return twin


class HilComparator:
    """Feeds a :class:`ModelStage` with the frames sent up and the RESULTS that came down,
    in the GAP9's fusion order, and compares (see the module docstring for the rules).

    Feed it every raw CRTP packet in link order (:meth:`feed_raw`), or the frames directly
    (:meth:`on_sent`, :meth:`on_downlink`). ``emit`` receives what the model stage derives
    (model poses, particles, :class:`~groundstation.messages.HilDivergence`), e.g. to record
    it. Not thread-safe: one thread feeds it (the core loop's).

    Without echoes, several fuse points can match one RESULTS (module docstring): each is
    kept as a history, comparisons and derived messages come out once one history is left
    (or at :meth:`finish`, the earliest-point one), at most ``max_hypotheses`` at a time.
    """

    def __init__(
        self,
        semantic_map: SemanticMap,
        config: ModelConfig,
        *,
        window_s: float = 0.5,
        settle_s: float = 0.0,
        drain_s: float = 0.4,
        max_hypotheses: int = 8,
        emit: Callable[[Decoded], None] | None = None,
        on_comparison: Callable[[Comparison], None] | None = None,
    ) -> None:
        self.config = config
        stage = ModelStage.create(semantic_map, config)
        stage.mcl.snapshots = False  # a long run never hashes its events
        self._hyps = [_Hypothesis(stage)]
        self.window_ns = round(window_s * 1e9)
        self.settle_ns = round(settle_s * 1e9)
        self.drain_ns = round(drain_s * 1e9)
        self.max_hypotheses = max(1, max_hypotheses)
        self.emit = emit
        self.on_comparison = on_comparison
        self.summary = HilSummary(
            profile=config.profile, particles=config.particle_num, seed=config.seed
        )
        self.comparisons: list[Comparison] = []
        self._sent: list[_Sent] = []
        self._echoed = 0
        self._echo_mode = False
        self._first_sent_ns: int | None = None
        self._last_sent_ns: int | None = None
        self._matched_any = False
        self._tx = appchannel.Reassembler()
        self._rx = appchannel.Reassembler()
        self.decode_errors = 0
        self.sending_done = False  # set once the last frame went up (drain_s then applies)

    @property
    def stage(self) -> ModelStage:
        """The model stage of the preferred history."""
        return self._hyps[0].stage

    # feeding --------------------------------------------------------------------------
    def feed_raw(self, pkt: RawPacket) -> None:
        if pkt.link != Link.CRTP or not is_app_packet(pkt.data):
            return
        reassembler = self._tx if pkt.direction == Direction.TX else self._rx
        now = pkt.t_host_ns / 1e9
        reassembler.expire(now)
        try:
            messages = reassembler.push(pkt.data[1:], now)
        except DecodeError:
            self.decode_errors += 1
            return
        for message in messages:
            if pkt.direction == Direction.TX:
                self.on_sent(pkt.t_host_ns, message)
            else:
                self.on_downlink(pkt.t_host_ns, message)

    def on_sent(self, t_ns: int, data: bytes) -> None:
        """A frame went up to the GAP9 at ``t_ns``."""
        try:
            frame = spi.decode_frame(data)
        except DecodeError:
            self.decode_errors += 1
            return
        if self._first_sent_ns is None:
            self._first_sent_ns = t_ns
        self._last_sent_ns = t_ns
        self.summary.frames_sent += 1
        if isinstance(frame, spi.TofMeasurementFrame):
            self.summary.tof_sent += 1
            self._sent.append(_Sent(t_ns, frame, bytes(data), len(self._sent)))

    def on_downlink(self, t_ns: int, data: bytes) -> None:
        """A frame came down the app channel at ``t_ns``."""
        try:
            frame = spi.decode_frame(data)
        except DecodeError:
            self.decode_errors += 1
            return
        if isinstance(frame, spi.TofMeasurementFrame):
            self._maybe_echo(bytes(data))
        elif isinstance(frame, spi.ResultsFrame):
            self._on_results(t_ns, frame)

    def finish(self) -> HilSummary:
        """End of the run: the preferred history is taken, and the frames no RESULTS
        followed are applied too."""
        h = self._hyps[0]
        self._hyps = [h]
        self._commit(h, len(self._sent))
        self._flush(h)
        return self.summary

    # internals ------------------------------------------------------------------------
    def _maybe_echo(self, data: bytes) -> None:
        # An echo is a downlink TOF frame byte-identical to one we sent and not yet echoed.
        for k in range(self._echoed, len(self._sent)):
            if self._sent[k].data == data:
                self._echoed = k + 1
                self._echo_mode = True
                self.summary.echoes += 1
                return

    def _commit(self, h: _Hypothesis, upto: int) -> None:
        while h.committed < upto:
            sent = self._sent[h.committed]
            f = sent.frame
            d = Decoded(sent.t_ns, Link.CRTP, f, tick_ms=f.tick_ms, via="hil")
            h.out += [x for x in h.stage.on_message(d) if not isinstance(x.payload, OnboardPose)]
            h.committed += 1

    def _flush(self, h: _Hypothesis) -> None:
        s = self.summary
        for c in h.comparisons:
            self.comparisons.append(c)
            s.compared += 1
            s.resolved[c.resolved] = s.resolved.get(c.resolved, 0) + 1
            if c.bit_exact:
                s.equal += 1
            elif s.first_divergence is None:
                s.first_divergence = c
            s.max_divergence_m = max(s.max_divergence_m, c.distance_m)
            s.max_divergence_rad = max(s.max_divergence_rad, abs(c.dyaw))
            if self.on_comparison is not None:
                self.on_comparison(c)
        h.comparisons.clear()
        if self.emit is not None:
            for d in h.out:
                self.emit(d)
        h.out.clear()

    def _on_results(self, t_ns: int, frame: spi.ResultsFrame) -> None:
        s = self.summary
        s.results_received += 1
        if self._first_sent_ns is None or t_ns < self._first_sent_ns:
            s.pre_hil += 1
            return
        if (
            self.sending_done
            and self._last_sent_ns is not None
            and t_ns > self._last_sent_ns + self.drain_ns
        ):
            s.late += 1
            return
        target = tuple(map(_bits, (frame.pose.x, frame.pose.y, frame.pose.yaw)))
        n = len(self._sent)
        sure = sum(1 for x in self._sent if x.t_ns < t_ns - self.window_ns)
        matches: list[tuple[_Hypothesis, int]] = []
        for h in self._hyps:
            if self._echo_mode:
                points = [max(self._echoed, h.committed)]
            else:
                lo = max(sure, h.committed)
                points = list(range(n, lo - 1, -1))
            if not points or points[0] > n:
                continue
            rule = "echo" if self._echo_mode else "matched"
            matches += [(h, p) for p in self._search(h, points, frame, target)]
        if matches:
            self._matched_any = True
            new = self._distinct([self._accept(h, p, t_ns, frame, rule) for h, p in matches])
            if len(new) > self.max_hypotheses:
                log.warning(
                    "HIL: %d fuse histories fit RESULTS %d; keeping the %d earliest",
                    len(new),
                    self.summary.results_received - 1,
                    self.max_hypotheses,
                )
        else:
            if not self._matched_any and t_ns - self._first_sent_ns < self.settle_ns:
                s.pre_hil += 1
                return
            h = self._hyps[0]
            p = max(self._echoed, h.committed) if self._echo_mode else n
            rule = "echo" if self._echo_mode else "nominal"
            new = [self._accept(h, p, t_ns, frame, rule)]
        self._hyps = new[: self.max_hypotheses]
        s.most_hypotheses = max(s.most_hypotheses, len(self._hyps))
        if len(self._hyps) == 1:
            self._flush(self._hyps[0])

    def _distinct(self, hyps: list[_Hypothesis]) -> list[_Hypothesis]:
        """Drops a history that another one, fused at an earlier point, turns into once it
        has applied the frames in between: the earlier one has the same futures and more
        (its next fuse may also come before the later point). Earliest points first."""
        hyps = sorted(hyps, key=lambda h: h.committed)
        top = hyps[-1].committed if hyps else 0
        kept: list[_Hypothesis] = []
        reach: list[dict[int, bytes]] = []  # per kept history: point -> state digest
        for h in hyps:
            digest = mcl_fingerprint(h.stage.mcl)
            if any(r.get(h.committed) == digest for r in reach):
                continue
            kept.append(h)
            run = clone_mcl(h.stage.mcl)
            states = {h.committed: digest}
            for q in range(h.committed + 1, top + 1):
                f = self._sent[q - 1].frame
                run.on_tof(f.tick_ms, f.odometry.as_tuple(), f.ranges_mm)
                states[q] = mcl_fingerprint(run)
            reach.append(states)
        return kept

    def _accept(
        self, parent: _Hypothesis, p: int, t_ns: int, frame: spi.ResultsFrame, rule: str
    ) -> _Hypothesis:
        """The history ``parent`` continued: frames up to ``p``, then the RESULTS fused."""
        h = parent.clone()
        self._commit(h, p)
        index = h.stage.results_seen
        h.out += [
            x
            for x in h.stage.on_message(Decoded(t_ns, Link.CRTP, frame, via="hil"))
            if not isinstance(x.payload, OnboardPose)
        ]
        onboard = (frame.pose.x, frame.pose.y, frame.pose.yaw)
        model = tuple(float(v) for v in h.stage.mcl.prediction)
        last = self._sent[p - 1] if p > 0 else None
        h.comparisons.append(
            Comparison(
                index=index,
                t_host_ns=t_ns,
                fused_after=p,
                frame_index=last.ordinal if last else -1,
                tick_ms=last.frame.tick_ms if last else None,
                onboard=onboard,  # type: ignore[arg-type]
                model=model,  # type: ignore[arg-type]
                bit_exact=tuple(map(_bits, model)) == tuple(map(_bits, onboard)),
                dx=onboard[0] - model[0],
                dy=onboard[1] - model[1],
                dyaw=_wrap(onboard[2] - model[2]),
                resolved=rule,
            )
        )
        return h

    def _search(
        self, h: _Hypothesis, points: list[int], frame: spi.ResultsFrame, target: tuple[int, ...]
    ) -> list[int]:
        """The fuse points among ``points`` (descending) that reproduce ``target``."""
        lo, hi = points[-1], points[0]
        self._commit(h, lo)  # frames sent long enough ago were certainly applied first
        rows = detection_rows_from_results(occupied_boxes(frame.boxes), self.config.profile)
        states: dict[int, OnboardMcl] = {}
        run = clone_mcl(h.stage.mcl)
        states[lo] = clone_mcl(run)
        for p in range(lo + 1, hi + 1):
            f = self._sent[p - 1].frame
            run.on_tof(f.tick_ms, f.odometry.as_tuple(), f.ranges_mm)
            states[p] = clone_mcl(run)
        found = []
        for p in points:
            test = states[p]
            test.on_detections(0.0, rows)
            if tuple(map(_bits, test.prediction)) == target:
                found.append(p)
        return found


# --- the live run ------------------------------------------------------------------------


@dataclass
class HilConfig:
    uri: str
    recording: Path
    rate: float = 1.0  # multiple of the recorded pace
    model: ModelConfig = field(default_factory=ModelConfig)
    map_path: Path | None = None
    output: Path | None = None
    connect_timeout_s: float = 15.0
    window_s: float = 0.5
    settle_s: float = 0.0  # > 0 for a deck that ran before the first injected frame
    drain_s: float = 0.4  # below the mock's hil_timeout_s (0.5 s)
    send_timestamps: bool = True


@dataclass(frozen=True)
class _Finish:
    """Posted into the core loop: the comparator finishes there, before the recording closes."""

    done: threading.Event


class _ComparatorSink:
    """Core-loop sink: raw CRTP packets -> the comparator; its output back into the loop."""

    def __init__(self, comparator: HilComparator, recorder: McapRecorder | None = None) -> None:
        self.comparator = comparator
        self.recorder = recorder
        self.lock = threading.Lock()
        self.finished = False

    def on_raw(self, pkt: RawPacket) -> None:
        with self.lock:
            if not self.finished:
                self.comparator.feed_raw(pkt)

    def on_message(self, msg: Decoded) -> None:
        if isinstance(msg.payload, _Finish):
            self.finish()
            msg.payload.done.set()

    def finish(self) -> None:
        with self.lock:
            if not self.finished:
                self.finished = True
                summary = self.comparator.finish()
                if self.recorder is not None and not self.recorder.closed:
                    self.recorder.write_json(SUMMARY_TOPIC, time.monotonic_ns(), summary.as_dict())

    def close(self) -> None:
        pass


def run_hil(
    config: HilConfig,
    frames: RecordingFrames | None = None,
    *,
    stop: threading.Event | None = None,
    on_comparison: Callable[[Comparison], None] | None = None,
    progress: Callable[[HilComparator], None] | None = None,
) -> tuple[HilSummary, HilComparator]:
    """Inject the recording's frames into the drone at ``config.uri`` and compare.

    Raises :class:`HilError` when the recording has no ToF frames or the drone does not
    connect. ``progress`` is called about every 0.5 s with the comparator (read-only use).
    """
    from groundstation.session import Session, SessionConfig

    if config.rate <= 0:
        raise HilError("--rate must be positive")
    frames = frames if frames is not None else load_frames(config.recording)
    stop = stop or threading.Event()
    meta = {
        HIL_METADATA: {
            "recording": str(config.recording),
            "rate": config.rate,
            "frames": len(frames.frames),
            **config.model.as_metadata(),
        }
    }
    session = Session(
        SessionConfig(uri=config.uri, output=config.output, map_path=config.map_path, metadata=meta)
    )
    comparator = HilComparator(
        session.map,
        config.model,
        window_s=config.window_s,
        settle_s=config.settle_s,
        drain_s=config.drain_s,
        on_comparison=on_comparison,
    )
    # Derived messages go straight to the sinks from the loop thread (a post would queue
    # them behind the stop sentinel while the loop drains).
    comparator.emit = session.loop.deliver
    sink = _ComparatorSink(comparator, session.recorder)
    session.loop.add_sink(sink)
    session.start()
    try:
        radio = session.radio
        assert radio is not None
        if not radio.wait_connected(config.connect_timeout_s):
            err = radio.stats.last_error or "no connection"
            raise HilError(f"{config.uri}: {err}")
        _inject(radio, frames, config, comparator, stop, progress)
        # RESULTS of the last frames are still on their way; after drain_s they no longer
        # count (the mock's GAP9 goes back to its own frames).
        t_end = time.monotonic() + config.drain_s + 0.1
        while not stop.is_set() and time.monotonic() < t_end:
            stop.wait(0.05)
        # Finish in the loop, so that what the last histories derived is still recorded.
        done = threading.Event()
        session.loop.post(Decoded(time.monotonic_ns(), Link.CRTP, _Finish(done)))
        done.wait(10.0)
    finally:
        session.stop()
    sink.finish()  # no-op unless the loop did not get to it
    return comparator.summary, comparator


def _inject(
    radio: RadioLink,
    frames: RecordingFrames,
    config: HilConfig,
    comparator: HilComparator,
    stop: threading.Event,
    progress: Callable[[HilComparator], None] | None,
) -> None:
    fragmenter = appchannel.Fragmenter()
    header = bytes([APP_HEADER])
    todo = [
        f
        for f in frames.frames
        if config.send_timestamps or f.command == spi.SpiCommand.TOF_MEASUREMENT
    ]
    if not todo:
        return
    t_rec0 = todo[0].t_ns
    wall0 = time.monotonic()
    next_progress = wall0
    for f in todo:
        due = wall0 + (f.t_ns - t_rec0) / 1e9 / config.rate
        while True:
            now = time.monotonic()
            if progress is not None and now >= next_progress:
                next_progress = now + 0.5
                progress(comparator)
            if now >= due or stop.is_set():
                break
            stop.wait(min(due - now, 0.05))
        if stop.is_set():
            break
        ok = True
        for fragment in fragmenter.fragment(f.data):
            # RadioLink.send goes through cflib's send_packet; its packet_sent hook puts
            # each fragment on /raw/crtp/tx, where the comparator reassembles what went up.
            ok = radio.send(header + fragment) and ok
        if not ok:
            comparator.summary.send_failures += 1
    comparator.sending_done = True


# --- offline ------------------------------------------------------------------------------


def model_config_from_metadata(path: str | os.PathLike) -> ModelConfig:
    """The model configuration a HIL session recording (``hil -o``) was compared with."""
    try:
        meta = read_metadata(path).get(HIL_METADATA)
    except RecordingError as exc:
        raise HilError(str(exc)) from exc
    if not meta:
        raise HilError(f"{path}: not a HIL session recording (no {HIL_METADATA!r} metadata)")
    try:
        return ModelConfig(
            particle_num=int(meta["particle_num"]),
            seed=int(meta["seed"]),
            profile=meta["profile"],
            particles_every=int(meta.get("particles_every", 15)),
            fuse_results=meta.get("fuse_results", "True") == "True",
        )
    except (KeyError, ValueError) as exc:
        raise HilError(f"{path}: bad {HIL_METADATA!r} metadata ({exc})") from exc


def recheck(
    path: str | os.PathLike,
    config: ModelConfig | None = None,
    semantic_map: SemanticMap | None = None,
    *,
    window_s: float = 0.5,
    settle_s: float = 0.0,
    drain_s: float = 0.4,
) -> tuple[HilSummary, HilComparator]:
    """The comparison of a HIL session recording (``hil -o``) done again from its raw
    channels alone: the frames that went up (``/raw/crtp/tx``) and what came down, in the
    order the live comparator saw them (write order), so the verdict is the live one.
    ``config`` defaults to the recording's own metadata; ``semantic_map`` to the lab map."""
    config = config or model_config_from_metadata(path)
    semantic_map = semantic_map or SemanticMap.lab()
    try:
        recorded = read_metadata(path).get("map", {}).get("sha256")
    except RecordingError as exc:
        raise HilError(str(exc)) from exc
    if recorded and recorded != semantic_map.sha256:
        raise HilError(
            f"{path}: compared on map sha256 {recorded[:12]}, not {semantic_map.sha256[:12]} "
            f"({semantic_map.name}); pass that map"
        )
    comparator = HilComparator(
        semantic_map, config, window_s=window_s, settle_s=settle_s, drain_s=drain_s
    )
    try:
        last_tx = None
        for pkt in iter_raw_packets(path, links=[Link.CRTP], log_time_order=False):
            if pkt.direction == Direction.TX and is_app_packet(pkt.data):
                last_tx = pkt.t_host_ns
        if last_tx is None:
            raise HilError(f"{path}: no app-channel frames went up in this recording")
        for pkt in iter_raw_packets(path, links=[Link.CRTP], log_time_order=False):
            if pkt.t_host_ns > last_tx:
                comparator.sending_done = True
            comparator.feed_raw(pkt)
    except RecordingError as exc:
        raise HilError(str(exc)) from exc
    comparator.finish()
    return comparator.summary, comparator
