"""MockDrone: the simulator, its two servers and the real-time thread that steps them.

:class:`MockDrone` owns one :class:`~groundstation.mock.sim.simulation.Simulation`, a
:class:`~groundstation.mock.crtp_server.CrtpServer` (UDP, what cflib talks to) and,
optionally, a :class:`~groundstation.mock.cpx_server.CpxServer` (TCP, the NINA stream).
A stepping thread maps host time onto simulation time (``t_sim = monotonic() - t_start``),
advances the simulation every ``step_s`` on an absolute schedule (no accumulated drift),
and routes what it emits:

* TIMESTAMP frames -> the app channel (at most once a second) and TIME_SYNC on CPX
  (``time_sync_period_s``);
* TOF_MEASUREMENT frames (15 Hz) and the RESULTS frame the GAP9 answered inside that
  exchange -> the app channel, fragmented, the RESULTS first: the GAP9 fused it before it
  received that TOF frame, and the ground's model (``groundstation/model_stage.py``) applies
  the fuse where the RESULTS frame appears in the stream;
* camera images -> CPX IMAGE buffers (streamer) or the stock AI-deck 0xBC stream;
* RESULTS with their GAP9 time -> CPX RESULTS buffers.

Every call into the simulation holds one lock, so the CRTP receive thread (commands) and
the stepping thread never interleave inside it. Tests read the truth through
:meth:`MockDrone.true_state` and friends, and inject faults through :attr:`MockDrone.faults`.
"""

from __future__ import annotations

import dataclasses
import logging
import resource
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.mock.cpx_server import CpxServer
from groundstation.mock.crtp_server import (
    LOG_VARIABLES,
    PORT_CONSOLE,
    CrtpServer,
    LogVariable,
)
from groundstation.mock.faults import ClockStep, FaultPlan, Faults
from groundstation.mock.sim import commands as cmd
from groundstation.mock.sim import events as ev
from protocol import aideck, streamer
from protocol.cpx import CpxFunction, CpxPacket, CpxTarget
from protocol.spi import Box, Odometry, Pose, ResultsFrame, TimestampFrame, TofMeasurementFrame

log = logging.getLogger(__name__)

# wire values that are not part of the simulation's state
RADIO_RSSI_DBM = 40  # radio.rssi is the RSSI as a positive number (-40 dBm: a close link)

FIRMWARES = ("bridge", "nano-smcl")
GAP9_BOOTS = ("power", "link", "hil")
# the published Nano-SMCL app's cycle (test_tof.c): vTaskDelay(70 ms), then four sensor reads
NANO_SMCL_APP_DELAY_MS = 70


@dataclass
class MockDroneConfig:
    """Everything :class:`MockDrone` needs; the CLI maps its options onto this."""

    host: str = "127.0.0.1"
    udp_port: int = 19850  # 0: any free port
    cpx_port: int | None = 5000  # None: no CPX server; 0: any free port
    map_path: str | Path | None = None  # None: the lab map
    pattern: str | None = None  # scripted flight: hover, square, tour
    trajectory: str | Path | None = None  # scripted flight from a file
    faults: str | FaultPlan | None = None
    seed: int = 0
    stream: str = "streamer"  # or "aideck" (stock 0xBC stream, no timestamps)
    step_s: float = 0.002
    time_sync_period_s: float = 0.1
    sim_options: dict[str, object] = field(default_factory=dict)  # passed to SimConfig
    # "power": the GAP9 deck runs from the mock's start; "link": it boots (MCL initialised
    # from its seed) when a ground link first connects, and until then no exchange with it
    # reaches the ground, so a model started with the ground session sees every frame the
    # GAP9 fused (exact HIL against a live mock); "hil": it boots with the first frame of
    # each HIL injection run (atomically with applying it) and answers no RESULTS before
    # the first run, so `groundstation hil` compares from a fresh deck
    gap9_boot: str = "power"
    # CSV ``tick_ms,x,y,z,yaw`` of the true pose at every TOF frame (what
    # ``groundstation.evaluate.read_truth`` reads), flushed row by row
    truth_out: str | Path | None = None
    # what the drone runs: "bridge" (our app: every GAP9 frame on the app channel, HIL
    # injection) or "nano-smcl" (the published firmware, unmodified: the ToF arrays in the
    # log TOC, the GAP9's answers as console text, nothing on the app channel)
    firmware: str = "bridge"
    nano_smcl_read_ms: int = 3  # one sensor read of the app's cycle (nano-smcl only)


@dataclass
class ScheduleStats:
    """How well the stepping thread keeps the simulation's schedule in host time."""

    steps: int = 0
    max_step_lateness_s: float = 0.0
    tof_frames: int = 0
    # host time minus the frame's scheduled (true) time, the last 4096 TOF frames
    tof_lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    tof_true_times: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    # (true time, lateness) of every 15th TOF frame: about one a second, 24 h at most
    lateness_history: deque[tuple[float, float]] = field(
        default_factory=lambda: deque(maxlen=86400)
    )
    images: int = 0
    results: int = 0
    time_syncs: int = 0
    injected_frames: int = 0
    rejected_frames: int = 0
    console_results: int = 0  # RESULTS printed on the console (nano-smcl)


class _SimVehicle:
    """The :class:`~groundstation.mock.crtp_server.CrtpVehicle` face of the simulation."""

    def __init__(self, drone: MockDrone) -> None:
        self._drone = drone

    def stm32_tick_ms(self) -> int:
        with self._drone.lock:
            return self._drone.sim.stm32_tick_ms()

    def log_values(self) -> Mapping[str, float]:
        drone = self._drone
        with drone.lock:
            tick = drone.sim.stm32_tick_ms()
            est = drone.sim.state_estimate()
            info = drone.sim.supervisor_info
            vbat = drone.sim.vbat
            z_true = drone.sim.true_state().z
        connected = 1.0 if drone.crtp.link_connected() else 0.0
        values = {f"stateEstimate.{n}": float(getattr(est, n)) for n in
                  ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz")}  # fmt: skip
        values.update(
            {
                "pm.vbat": float(vbat),
                "pm.batteryLevel": max(0.0, min(100.0, (vbat - 3.0) / 1.2 * 100.0)),
                "pm.state": 0.0,
                "radio.rssi": float(RADIO_RSSI_DBM),
                "radio.isConnected": connected,
                "supervisor.info": float(info),
                "sys.canfly": float(bool(info & 1 << 3)),
                "sys.isFlying": float(bool(info & 1 << 4)),
                "sys.isTumbled": float(bool(info & 1 << 5)),
                "stabilizer.thrust": 36000.0 if info & 1 << 4 else 0.0,
                "range.zrange": max(0.0, z_true * 1000.0),
            }
        )
        persona = drone.persona
        if persona is not None:
            with drone.lock:
                values.update(persona.log_values(tick))
        return values

    def apply(self, command: cmd.Command) -> int:
        drone = self._drone
        with drone.lock:
            result = drone.sim.apply(command)
        drone.commands_applied += 1
        return int(result or 0)

    def supervisor_bitfield(self) -> int:
        with self._drone.lock:
            return int(self._drone.sim.supervisor_info)

    def arm_state(self) -> tuple[bool, bool]:
        with self._drone.lock:
            return self._drone.sim.last_arm_result

    def recover_state(self) -> tuple[bool, bool]:
        with self._drone.lock:
            return self._drone.sim.last_recover_result

    def param_written(self, name: str, value: float) -> None:
        if name == "stabilizer.stop" and value:
            self.apply(cmd.EmergencyStop())

    def inject_frame(self, frame: bytes) -> None:
        """HIL: a frame from the ground goes to the GAP9 in place of the STM32's own."""
        drone = self._drone
        if not drone.deck_on or drone.persona is not None:  # no deck, or no bridge app
            drone.schedule.rejected_frames += 1
            return
        with drone.lock:
            drone.boot_for_injection(frame)
            accepted = drone.sim.inject_frame(frame)
        if accepted:
            drone.schedule.injected_frames += 1
        else:
            drone.schedule.rejected_frames += 1


def _crtp_server(vehicle: _SimVehicle, toc: tuple[LogVariable, ...], **kw: object) -> CrtpServer:
    """A CRTP server with the given log TOC (a persona's variables after the stock ones)."""
    return CrtpServer(vehicle, log_variables=toc, **kw)  # type: ignore[arg-type]


class TruthWriter:
    """The true pose at every TOF frame as CSV ``tick_ms,x,y,z,yaw`` (m, rad), one flushed
    row per frame, so a mock that is killed leaves a file ``evaluate`` can read."""

    HEADER = "tick_ms,x,y,z,yaw\n"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = open(self.path, "w", newline="")  # noqa: SIM115 - closed by close()
        self._file.write(self.HEADER)
        self._file.flush()
        self.rows = 0

    def write(self, tick_ms: int, pose: tuple[float, float, float, float]) -> None:
        x, y, z, yaw = pose
        self._file.write(f"{int(tick_ms)},{x:.6f},{y:.6f},{z:.6f},{yaw:.6f}\n")
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def _load_map(path: str | Path | None):
    from onboard_model.map import SemanticMap

    return SemanticMap.lab() if path is None else SemanticMap.from_npz(path)


class MockDrone:
    """A simulated Crazyflie 2.1 + GAP9 deck behind real sockets. Use as a context manager
    or call :meth:`start` / :meth:`stop`."""

    def __init__(self, config: MockDroneConfig | None = None, **overrides: object) -> None:
        from groundstation.mock.sim.simulation import SimConfig, Simulation

        config = config or MockDroneConfig()
        for key, value in overrides.items():
            if not hasattr(config, key):
                raise TypeError(f"unknown MockDrone option {key!r}")
            setattr(config, key, value)
        if config.stream not in ("streamer", "aideck"):
            raise ValueError(f"stream must be 'streamer' or 'aideck', got {config.stream!r}")
        if config.pattern is not None and config.trajectory is not None:
            raise ValueError("give a pattern or a trajectory, not both")
        if config.gap9_boot not in GAP9_BOOTS:
            raise ValueError(f"gap9_boot must be one of {GAP9_BOOTS}, got {config.gap9_boot!r}")
        if config.firmware not in FIRMWARES:
            raise ValueError(f"firmware must be one of {FIRMWARES}, got {config.firmware!r}")
        if config.firmware == "nano-smcl" and config.gap9_boot == "hil":
            raise ValueError("the nano-smcl firmware takes no HIL injection: gap9_boot 'hil'")
        self.config = config
        self.map = _load_map(config.map_path)
        self.faults = Faults.from_spec(config.faults, seed=config.seed)
        options = dict(config.sim_options)
        options.setdefault("seed", config.seed)
        self.persona = None
        toc = LOG_VARIABLES
        if config.firmware == "nano-smcl":
            from groundstation.nanosmcl.persona import NanoSmclPersona

            self.persona = NanoSmclPersona(read_ms=config.nano_smcl_read_ms)
            toc = LOG_VARIABLES + NanoSmclPersona.log_variables()
            options.update(nano_smcl_sim_defaults(options, config.nano_smcl_read_ms))
        self._persona_last_tick: int | None = None
        try:
            self.sim = Simulation(self.map, SimConfig(**options))  # type: ignore[arg-type]
        except Exception as exc:
            # The "GAP9" runs the onboard model; if that cannot start, fly without MCL
            # rather than not at all (the RESULTS then carry boxes and a zero pose).
            from groundstation.mock.sim.gap9 import Gap9Config

            gap9 = options.get("gap9", Gap9Config())
            if not isinstance(gap9, Gap9Config) or not gap9.mcl:
                raise
            log.warning("the GAP9's MCL failed to start (%s): running without MCL", exc)
            options["gap9"] = dataclasses.replace(gap9, mcl=False)
            self.sim = Simulation(self.map, SimConfig(**options))  # type: ignore[arg-type]
        if config.pattern is not None:
            self.sim.start_pattern(config.pattern)
        elif config.trajectory is not None:
            self.sim.start_trajectory(str(config.trajectory))
        self.lock = threading.RLock()
        self.schedule = ScheduleStats()
        # (STM32 tick, true pose x, y, z, yaw) of the last TOF frames, for tests
        self.tof_truth: deque[tuple[int, tuple[float, float, float, float]]] = deque(maxlen=512)
        # (STM32 tick, RESULTS event) of the last RESULTS an SPI exchange carried, for tests
        self.results_truth: deque[tuple[int, ev.ResultsEvent]] = deque(maxlen=512)
        self.commands_applied = 0
        self._clock_steps: list[ClockStep] = list(self.faults.clock_steps)
        self.crtp = _crtp_server(
            _SimVehicle(self),
            toc,
            host=config.host,
            port=config.udp_port,
            faults=self.faults.crtp,
        )
        self.cpx: CpxServer | None = None
        self._crtp_bridge_on = False
        self._cpx_reply = self._reply_over_cpx  # one object: the CRTP server compares identity
        if config.cpx_port is not None:
            self.cpx = CpxServer(
                host=config.host,
                port=config.cpx_port,
                faults=self.faults.cpx,
                on_packet=self._on_cpx_packet,
                on_connect=self._on_cpx_connect,
            )
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t_start = 0.0
        self._last_time_sync_t = -1e9
        self._started = False
        # the deck exchanges frames with the STM32 (off only before a "link" boot) / its
        # RESULTS reach the ground (off before a "link" or the first "hil" boot)
        self._deck_on = config.gap9_boot != "link"
        self._gap9_on = config.gap9_boot == "power"
        self._last_injection_t: float | None = None
        self.gap9_boots = 0  # restarts by gap9_boot "link" / "hil"
        # simulation time of the last boot: a RESULTS fused before it (by the previous GAP9)
        # and still on its way when the boot happened never reaches the ground
        self._boot_t = -1.0
        self.truth_writer: TruthWriter | None = None

    # lifecycle ----------------------------------------------------------------------
    def start(self) -> MockDrone:
        if self._started:
            raise RuntimeError("MockDrone already started")
        self.crtp.start()
        try:
            if self.cpx is not None:
                self.cpx.start()
        except OSError:
            self.crtp.stop()
            raise
        if self.config.truth_out is not None:
            try:
                self.truth_writer = TruthWriter(self.config.truth_out)
            except OSError:
                self.crtp.stop()
                if self.cpx is not None:
                    self.cpx.stop()
                raise
        self._t_start = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mock-drone-step", daemon=True)
        self._thread.start()
        self._started = True
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.crtp.stop()
        if self.cpx is not None:
            self.cpx.stop()
        if self.truth_writer is not None:
            self.truth_writer.close()
        self._started = False

    def __enter__(self) -> MockDrone:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # where it listens ---------------------------------------------------------------
    @property
    def crtp_uri(self) -> str:
        return self.crtp.uri

    @property
    def cpx_address(self) -> tuple[str, int] | None:
        return None if self.cpx is None else self.cpx.address

    @property
    def map_name(self) -> str:
        digest = self.map.sha256
        digest = digest() if callable(digest) else digest  # a method in older map versions
        return f"{self.map.name} (sha256 {digest[:12]})"

    @property
    def firmware(self) -> str:
        return self.config.firmware

    @property
    def mode(self) -> str:
        if self.config.pattern:
            return f"scripted ({self.config.pattern})"
        if self.config.trajectory:
            return f"scripted (trajectory {self.config.trajectory})"
        return "setpoint-driven"

    # truth for tests -----------------------------------------------------------------
    def sim_time(self) -> float:
        """Simulation (true) time now, in seconds since start."""
        return time.monotonic() - self._t_start

    def true_state(self) -> ev.TrueState:
        with self.lock:
            return self.sim.true_state()

    def state_estimate(self) -> ev.StateEstimate:
        with self.lock:
            return self.sim.state_estimate()

    def supervisor_info(self) -> int:
        with self.lock:
            return int(self.sim.supervisor_info)

    def true_pose_at_tick(self, tick_ms: int) -> tuple[float, float, float, float] | None:
        """The true (x, y, z, yaw) when the TOF frame stamped ``tick_ms`` was measured."""
        for tick, pose in reversed(self.tof_truth):
            if tick == tick_ms:
                return pose
        return None

    # the stepping thread --------------------------------------------------------------
    def _run(self) -> None:
        step = self.config.step_s
        k = 0
        while not self._stop.is_set():
            k += 1
            due = self._t_start + k * step
            delay = due - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
                if self._stop.is_set():
                    break
            now = time.monotonic()
            lateness = now - due
            if lateness > self.schedule.max_step_lateness_s:
                self.schedule.max_step_lateness_s = lateness
            if lateness > 10 * step:  # we were suspended: skip the missed grid points
                k = int((now - self._t_start) / step)
            try:
                self.step_once(now - self._t_start)
            except Exception:  # keep the drone alive; the log says what broke
                log.exception("mock drone step failed")
            self.schedule.steps += 1

    @property
    def gap9_on(self) -> bool:
        """Whether the GAP9's RESULTS reach the ground (always with ``gap9_boot="power"``;
        after its boot with ``"link"`` and ``"hil"``)."""
        return self._gap9_on

    @property
    def deck_on(self) -> bool:
        """Whether the deck exchanges frames with the STM32 (all but a ``"link"`` deck
        waiting for the link)."""
        return self._deck_on

    def boot_for_injection(self, frame: bytes) -> None:
        """``gap9_boot="hil"``: the first valid frame of an injection run (no injection for
        ``hil_timeout_s`` before it) restarts the GAP9, before it is applied. Call with
        :attr:`lock` held, right before ``sim.inject_frame(frame)``."""
        if self.config.gap9_boot != "hil" or not _injectable(frame):
            return
        sim = self.sim
        last = self._last_injection_t
        if last is None or sim.t - last > sim.config.hil_timeout_s:
            sim.restart_gap9()
            self._gap9_on = True
            self._boot_t = sim.t
            self.gap9_boots += 1
            log.info("GAP9 deck booted into a HIL run")
        self._last_injection_t = sim.t

    def step_once(self, t: float) -> None:
        """Advance the simulation to ``t`` and send what it produced (one tick)."""
        # Decided once per step, before the simulation moves, so that every frame the new
        # GAP9 receives is one this step or a later one forwards.
        boot = not self._deck_on and self.crtp.link_connected()
        with self.lock:
            if boot:
                self.sim.restart_gap9()
                self._deck_on = self._gap9_on = True
                self._boot_t = self.sim.t
                self.gap9_boots += 1
                log.info("GAP9 deck booted with the ground link")
            while self._clock_steps and self._clock_steps[0].t_s <= t:
                clock_step = self._clock_steps.pop(0)
                self.sim.step_clock(clock_step.clock, clock_step.delta_ms / 1000.0)
                log.info("clock fault: %s stepped by %+g ms", clock_step.clock, clock_step.delta_ms)
            events = self.sim.advance_to(t)
        for event in events:
            try:
                self._route(event)
            except Exception:  # one bad event must not cost the others or the log service
                log.exception("mock drone could not send %s", type(event).__name__)
        self.crtp.service()

    def _answers(self, results: ev.ResultsEvent | None) -> bool:
        """Whether a RESULTS goes to the ground: the deck answers, and this GAP9 fused it."""
        return results is not None and self._gap9_on and results.t_stamp > self._boot_t

    def _route(self, event: ev.SimEvent) -> None:
        if isinstance(event, ev.TofEvent):
            if self.persona is not None:
                self._persona_exchange(event)
            elif self._deck_on:
                # The RESULTS this exchange carried go down first: the GAP9 fused them after
                # the previous TOF frame and before this one (model_stage.py, the contract).
                if self._answers(event.results):
                    self.crtp.forward_gap9_frame(results_frame(event.results).encode())
                frame = TofMeasurementFrame(
                    event.tick_ms & 0xFFFFFFFF,
                    Odometry(*(float(v) for v in event.estimate)),
                    tuple(int(r) for r in event.ranges_mm),
                ).encode()
                self.crtp.forward_gap9_frame(frame)
            sched = self.schedule
            sched.tof_frames += 1
            lateness = self.sim_time() - event.t
            sched.tof_lateness_s.append(lateness)
            sched.tof_true_times.append(event.t)
            if sched.tof_frames % 15 == 0:
                sched.lateness_history.append((event.t, lateness))
            self.tof_truth.append((event.tick_ms, event.true_pose))
            if self._answers(event.results):
                self.results_truth.append((event.tick_ms, event.results))
            if self.truth_writer is not None:
                self.truth_writer.write(event.tick_ms, event.true_pose)
        elif not self._deck_on:
            return  # the deck is off: no SPI exchange, no images, no CPX buffers
        elif isinstance(event, ev.TimestampEvent):
            if self.persona is None:
                self.crtp.forward_gap9_frame(TimestampFrame(event.tick_ms & 0xFFFFFFFF).encode())
            if (
                self.cpx is not None
                and self.config.stream == "streamer"
                and event.t - self._last_time_sync_t >= self.config.time_sync_period_s
            ):
                self._last_time_sync_t = event.t
                sync = streamer.TimeSyncBuffer(event.tick_ms & 0xFFFFFFFF, event.t_gap9_us)
                if self.cpx.send_packets(streamer.encode_message(sync)):
                    self.schedule.time_syncs += 1
        elif isinstance(event, ev.CameraEvent):
            if not event.pixels:  # rendering is off: detections only, nothing to stream
                return
            if self.cpx is not None and self.cpx.send_packets(self._image_packets(event)):
                self.schedule.images += 1
        elif isinstance(event, ev.ResultsEvent):
            if self.cpx is not None and self.config.stream == "streamer" and self._answers(event):
                message = streamer.ResultsBuffer(results_frame(event), event.t_gap9_us)
                if self.cpx.send_packets(streamer.encode_message(message)):
                    self.schedule.results += 1

    def _persona_exchange(self, event: ev.TofEvent) -> None:
        """The published app's side of one exchange: the ToF arrays in the log, the GAP9's
        RESULTS printed on the console; nothing on the app channel."""
        persona = self.persona
        assert persona is not None
        with self.lock:
            if self._persona_last_tick is not None and event.tick_ms < self._persona_last_tick:
                # the STM32 rebooted: the app starts again with zeroed arrays
                from groundstation.nanosmcl.persona import NanoSmclPersona

                self.persona = persona = NanoSmclPersona(read_ms=persona.read_ms)
            self._persona_last_tick = event.tick_ms
            persona.on_tof_frame(event.tick_ms, event.ranges_mm)
        results = event.results
        if not self._answers(results) or not self.crtp.link_connected():
            return
        for payload in persona.console_payloads(results.boxes, results.pose):
            self.crtp.send(PORT_CONSOLE, 0, payload)
        self.schedule.console_results += 1

    def _image_packets(self, event: ev.CameraEvent) -> list[CpxPacket]:
        if self.config.stream == "aideck":
            header = aideck.AideckImageHeader(
                event.width, event.height, event.bpp, aideck.AideckFormat(event.image_format),
                len(event.pixels),
            )  # fmt: skip
            return aideck.encode_image(header, event.pixels)
        image = streamer.ImageBuffer(
            width=event.width,
            height=event.height,
            bpp=event.bpp,
            format=streamer.ImageFormat(event.image_format),
            frame_id=event.frame_id & 0xFFFFFFFF,
            t_gap9_us=event.t_gap9_us,
            sync_tick_ms=event.sync_tick_ms & 0xFFFFFFFF,
            sync_t_gap9_us=event.sync_t_gap9_us,
            pixels=event.pixels,
        )
        return streamer.encode_message(image)

    # CRTP over CPX (cflib tcp://) ----------------------------------------------------
    def _reply_over_cpx(self, crtp_packet: bytes) -> None:
        if self.cpx is not None:
            packet = CpxPacket(CpxTarget.HOST, CpxTarget.STM32, CpxFunction.CRTP, crtp_packet)
            self.cpx.send_packets([packet])

    def _on_cpx_packet(self, packet: CpxPacket) -> None:
        if packet.destination != CpxTarget.STM32:
            return  # the ESP32 and GAP9 control functions are not simulated
        if packet.function == CpxFunction.SYSTEM and packet.data[:1] == b"\x21":
            self._crtp_bridge_on = packet.data[1:2] == b"\x01"
        elif packet.function == CpxFunction.CRTP and self._crtp_bridge_on and packet.data:
            self.crtp.handle_bridged(packet.data, self._cpx_reply)

    def _on_cpx_connect(self, connected: bool) -> None:
        if not connected:
            self._crtp_bridge_on = False
            self.crtp.drop_bridged_client(self._cpx_reply)

    # status --------------------------------------------------------------------------
    def status(self) -> dict[str, object]:
        truth = self.true_state()
        est = self.state_estimate()
        info = self.supervisor_info()
        crtp, sched = self.crtp.stats, self.schedule
        return {
            "t": self.sim_time(),
            "true": (truth.x, truth.y, truth.z, truth.yaw),
            "estimate": (est.x, est.y, est.z, est.yaw),
            "flying": bool(info & 1 << 4),
            "locked": bool(info & 1 << 6),
            "crashed": bool(info & 1 << 7),
            "crtp_client": self.crtp.client if self.crtp.link_connected() else None,
            "crtp": crtp.as_dict(),
            "cpx_client": bool(self.cpx and self.cpx.client_connected),
            "cpx": self.cpx.stats.as_dict() if self.cpx else {},
            "tof_frames": sched.tof_frames,
            "images": sched.images,
            "faults": self.faults.crtp.counters.as_dict(),
            "rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        }

    def status_line(self) -> str:
        s = self.status()
        x, y, z, yaw = s["true"]  # type: ignore[misc]
        state = "locked" if s["locked"] else "crashed" if s["crashed"] else (
            "flying" if s["flying"] else "landed")  # fmt: skip
        client = s["crtp_client"]
        crtp = s["crtp"]
        cpx = s["cpx"]
        lost = self.faults.crtp.counters
        parts = [
            f"t={s['t']:7.1f}s",
            f"pos=({x:5.2f},{y:5.2f},{z:4.2f}) yaw={yaw:+5.2f}",
            state,
            f"crtp={_client_text(client)}",
            f"rx={crtp['rx_packets']} tx={crtp['tx_packets']} log={crtp['log_packets']}",
            f"tof={s['tof_frames']}",
            f"cpx={'client' if s['cpx_client'] else 'none'} img={s['images']}",
        ]
        if cpx:
            parts.append(f"dropped={cpx['messages_dropped']}")
        if self.persona is not None:
            parts.append(f"console={self.schedule.console_results}")
        elif not self._deck_on:
            parts.append("deck off (boots with the link)")
        elif not self._gap9_on:
            parts.append("deck waits for HIL")
        if self.faults.plan.rules:
            parts.append(
                f"faults lost={lost.lost} dup={lost.duplicated} down={lost.dropped_while_down}"
            )
        return "  ".join(parts)


def _injectable(frame: bytes) -> bool:
    """A frame ``Simulation.inject_frame`` applies: 210 bytes, markers, TIMESTAMP or TOF."""
    return len(frame) == 210 and frame[0] == 0x53 and frame[-1] == 0x45 and frame[1] in (0, 1)


def nano_smcl_sim_defaults(options: Mapping[str, object], read_ms: int = 3) -> dict[str, object]:
    """SimConfig options that make the simulation behave like the published firmware, for
    those ``options`` does not set: a TOF_MEASUREMENT per app cycle (70 ms + 4 reads), the
    frame's angles in degrees (the app copies ``stateEstimate``), and the GAP9's MCL with
    its published live path (profile ``deployed``) unless a Gap9Config chose otherwise."""
    from groundstation.mock.sim.gap9 import Gap9Config

    out: dict[str, object] = {}
    if "tof_rate_hz" not in options:
        out["tof_rate_hz"] = 1000.0 / (NANO_SMCL_APP_DELAY_MS + 4 * read_ms)
    if "frame_angle_unit" not in options:
        out["frame_angle_unit"] = "deg"
    if "gap9" not in options:
        out["gap9"] = Gap9Config(profile="deployed")
    return out


def _client_text(client: object) -> str:
    if not client:
        return "no client"
    if isinstance(client, tuple):
        return f"{client[0]}:{client[1]}"
    return str(client)


def results_frame(event: ev.ResultsEvent) -> ResultsFrame:
    """The 210-byte RESULTS frame of a simulator ResultsEvent."""
    boxes = tuple(Box(*(int(v) for v in row)) for row in event.boxes)
    pose = Pose(*(float(v) for v in event.pose))
    return ResultsFrame(boxes, pose)


__all__ = [
    "FIRMWARES",
    "GAP9_BOOTS",
    "LOG_VARIABLES",
    "MockDrone",
    "MockDroneConfig",
    "ScheduleStats",
    "TruthWriter",
    "nano_smcl_sim_defaults",
    "results_frame",
]
