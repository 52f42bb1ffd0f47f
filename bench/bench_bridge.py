"""The live bridge (issue 6, "Performance"): ToF-to-pose latency over Zenoh, and idle CPU.

1. **Latency** from a TOF_MEASUREMENT frame's arrival on the radio link to its model pose
   arriving at a Zenoh subscriber, at 4096 particles. A mock drone flies the lab tour over
   real cflib (UDP) and the CPX stream (TCP); the bench process runs what ``groundstation
   run`` runs: :class:`~groundstation.session.Session` (radio + WiFi links, core loop, model)
   and :class:`~groundstation.zenoh_bridge.ZenohBridge` (publisher, steering, commands) on
   a zenoh session listening on a free loopback port; a second zenoh session (connect only,
   scouting off) subscribes to ``cf/bench/pose``.

   - arrival = the decoded frame's ``t_host_ns``: the host stamp of the app-channel
     fragment that completed it (the radio link stamps every packet as cflib hands it over);
   - the pose payload carries the frame's ``tick_ms``: frame and pose are matched by it
     (repeats, ``"repeat": true``, and the poses of RESULTS fuses, ``tick_ms: null``, are
     left out). The model emits a pose only for frames that move it (predict: the odometry
     moved past the trigger distance or angle; correct + resample), so not every frame
     has one: the count is printed;
   - a probe sink, first in the core loop, splits the latency into queue + decode (arrival
     to the decoded frame reaching the sinks), model (to its pose reaching the sinks) and
     Zenoh (put to the subscriber's callback).

   The mock runs in this process (``MockDrone``, sharing the interpreter lock with the
   bridge: its own GAP9 runs a 4096-particle MCL too) and/or in a subprocess
   (``groundstation mock``, closer to a real drone, which is other hardware).

2. **Idle overhead** of the bridge: CPU % (process user + system time over wall time,
   ``resource.getrusage``, every thread including zenoh's) of a fresh child process running
   Session + ZenohBridge connected to a mock in another process (its CPU not counted),
   with nobody subscribed: model off, then model on (4096 particles).

Environment: ``BENCH_BRIDGE_SECONDS`` (latency window per mock mode, default 60),
``BENCH_BRIDGE_IDLE_SECONDS`` (default 30), ``BENCH_BRIDGE_MOCK`` (``inprocess``,
``subprocess`` or ``both``, default both). Command line: ``python -m bench.bench_bridge
--help``. Measures only; never asserts.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import resource
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import zenoh

from groundstation.messages import Decoded, ModelPose
from groundstation.model_stage import ModelConfig
from groundstation.packets import RawPacket
from groundstation.session import Session, SessionConfig
from groundstation.zenoh_bridge import ZenohBridge, loopback_config
from onboard_model.map import SemanticMap
from protocol.spi import TofMeasurementFrame

NAME = "bench"
PARTICLES = 4096
TARGET_MS = 66.0  # issue 6: p99 below one ToF period (15 Hz)
WARMUP_S = 3.0  # after the radio connects: log blocks set up, the model's first updates


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# the mock ------------------------------------------------------------------------------------
@dataclass
class MockEndpoints:
    uri: str  # cflib URI of its CRTP server
    wifi: str  # HOST:PORT of its CPX server
    pid: int | None = None  # the subprocess, if it runs in one


_URI = re.compile(r"CRTP (udp://\S+)")
_CPX = re.compile(r"CPX\s+tcp://(\S+)")


@contextmanager
def mock_subprocess(pattern: str = "tour") -> Iterator[MockEndpoints]:
    """``groundstation mock`` in a child process on free ports; yields where it listens."""
    cmd = [sys.executable, "-m", "groundstation", "mock", "--udp-port", "0", "--cpx-port",
           "0", "--pattern", pattern, "--status-interval", "3600"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        uri = wifi = None
        deadline = time.monotonic() + 30.0
        assert proc.stdout is not None
        while (uri is None or wifi is None) and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"the mock exited early (status {proc.poll()})")
            if m := _URI.search(line):
                uri = m.group(1)
            if m := _CPX.search(line):
                wifi = m.group(1)
        if uri is None or wifi is None:
            raise RuntimeError("the mock did not say where it listens within 30 s")
        # Keep reading its output, so that a full pipe can never block it.
        threading.Thread(target=proc.stdout.read, name="mock-stdout", daemon=True).start()
        yield MockEndpoints(uri, wifi, proc.pid)
    finally:
        proc.terminate()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def mock_in_process(pattern: str = "tour") -> Iterator[MockEndpoints]:
    from groundstation.mock.drone import MockDrone

    drone = MockDrone(udp_port=0, cpx_port=0, pattern=pattern)
    drone.start()
    try:
        assert drone.cpx_address is not None
        host, port = drone.cpx_address
        yield MockEndpoints(drone.crtp_uri, f"{host}:{port}")
    finally:
        drone.stop()


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of another process so far (Linux /proc), None elsewhere."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


# the bridge ----------------------------------------------------------------------------------
@contextmanager
def live_bridge(
    mock: MockEndpoints, endpoint: str, model: ModelConfig | None, probe: object | None = None
) -> Iterator[tuple[Session, ZenohBridge]]:
    """Session + ZenohBridge wired as ``groundstation run`` wires them (commands/run.py)."""
    holder: dict[str, Session] = {}

    def send(raw: bytes) -> bool:
        s = holder.get("session")
        return bool(s is not None and s.radio is not None and s.radio.send(raw))

    def connected() -> bool:
        s = holder.get("session")
        return bool(s is not None and s.radio is not None and s.radio.stats.connected)

    bridge = ZenohBridge(loopback_config(listen=[endpoint]), send, name=NAME,
                         semantic_map=SemanticMap.lab(), connected=connected)  # fmt: skip
    session: Session | None = None
    try:
        sinks = ([probe] if probe is not None else []) + bridge.sinks
        session = Session(SessionConfig(uri=mock.uri, wifi=mock.wifi, model=model), sinks=sinks)
        holder["session"] = session
        session.start()
        bridge.start()
        radio = session.radio
        if radio is None or not radio.wait_connected(20.0):
            raise RuntimeError(f"the radio link to {mock.uri} did not connect")
        yield session, bridge
    finally:
        # The mock flies its script by itself and nobody commanded it: no landing to wait for.
        bridge.close(land=False)
        if session is not None:
            session.stop()


# 1. latency ----------------------------------------------------------------------------------
@dataclass
class FrameProbe:
    """Core-loop sink (first in line): when each ToF frame and its model pose got there."""

    frames: dict[int, tuple[int, int]] = field(default_factory=dict)  # tick -> arrival, decoded
    poses: dict[int, int] = field(default_factory=dict)  # tick -> pose at the sinks
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_raw(self, pkt: RawPacket) -> None:
        pass

    def on_message(self, msg: Decoded) -> None:
        p = msg.payload
        if isinstance(p, TofMeasurementFrame):
            with self.lock:
                self.frames[p.tick_ms] = (msg.t_host_ns, time.monotonic_ns())
        elif isinstance(p, ModelPose) and p.tick_ms is not None:
            with self.lock:
                self.poses.setdefault(p.tick_ms, time.monotonic_ns())

    def close(self) -> None:
        pass


def _stats(values_ms: list[float]) -> str:
    if not values_ms:
        return "no samples"
    a = np.asarray(values_ms)
    p50, p90, p99, mx = np.percentile(a, [50, 90, 99, 100])
    return f"p50 {p50:6.2f}  p90 {p90:6.2f}  p99 {p99:6.2f}  max {mx:6.2f} ms"


def bench_latency(label: str, mock_cm, seconds: float) -> dict[str, object]:
    """Prints the latency figures; returns the counts and the samples (ms) behind them."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    probe = FrameProbe()
    received: dict[int, int] = {}  # tick -> subscriber callback time
    counts = {"poses": 0, "repeats": 0, "fuse": 0}

    def on_pose(sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        body = json.loads(sample.payload.to_bytes())
        counts["poses"] += 1
        if body.get("repeat"):
            counts["repeats"] += 1
        elif body.get("tick_ms") is None:
            counts["fuse"] += 1
        else:
            received.setdefault(int(body["tick_ms"]), t)

    with mock_cm() as mock:
        cpu_mock0 = process_cpu_s(mock.pid) if mock.pid else None
        with live_bridge(mock, endpoint, ModelConfig(particle_num=PARTICLES), probe) as (
            session,
            _bridge,
        ):
            client = zenoh.open(loopback_config(listen=[], connect=[endpoint]))
            try:
                sub = client.declare_subscriber(f"cf/{NAME}/pose", on_pose)
                time.sleep(WARMUP_S)
                t_from = time.monotonic_ns()
                ru0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
                time.sleep(seconds)
                t_to = time.monotonic_ns()
                ru1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
                cpu_mock1 = process_cpu_s(mock.pid) if mock.pid else None
                time.sleep(1.0)  # the last frames' poses are still on their way
                sub.undeclare()
            finally:
                client.close()
            loop = session.loop
            errors = sum(loop.decode_errors.values()) + sum(loop.sink_errors.values())
            drops = sum(loop.queue_drops.values())
            model_updates = session.model.updates if session.model is not None else 0
    with probe.lock:
        frames = {k: v for k, v in probe.frames.items() if t_from <= v[0] < t_to}
        at_sinks = dict(probe.poses)
    total, queue_decode, model, zen = [], [], [], []
    for tick, (arrival, decoded) in frames.items():
        got = received.get(tick)
        if got is None:
            continue
        total.append((got - arrival) / 1e6)
        queue_decode.append((decoded - arrival) / 1e6)
        if tick in at_sinks:
            model.append((at_sinks[tick] - decoded) / 1e6)
            zen.append((got - at_sinks[tick]) / 1e6)
    with_pose = sum(1 for tick in frames if tick in at_sinks)
    late = sum(1 for v in total if v >= TARGET_MS)
    cpu = (ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime) / (w1 - w0)
    mock_cpu = ""
    if cpu_mock0 is not None and cpu_mock1 is not None:
        mock_cpu = f", the mock process {100 * (cpu_mock1 - cpu_mock0) / (w1 - w0):.0f}%"
    print(
        f"ToF frame -> model pose at a Zenoh subscriber, {PARTICLES} particles, mock {label}, "
        f"{seconds:.0f} s: {len(frames)} frames ({len(frames) / seconds:.1f}/s), "
        f"{with_pose} with a model pose, {len(total)} matched at the subscriber"
    )
    print(f"  total          {_stats(total)}  [target p99 < {TARGET_MS:.0f} ms; "
          f"{late} at or over it]")  # fmt: skip
    print(f"  queue + decode {_stats(queue_decode)}")
    print(f"  model          {_stats(model)}")
    print(f"  zenoh put->sub {_stats(zen)}")
    print(
        f"  ({model_updates} model updates, {errors} decode/sink errors, {drops} queue drops; "
        f"poses received {counts['poses']}: {counts['repeats']} repeats, {counts['fuse']} "
        f"from RESULTS fuses; CPU: this process {100 * cpu:.0f}%{mock_cpu})"
    )
    return {"frames": len(frames), "with_pose": with_pose, "matched": len(total),
            "errors": errors, "drops": drops, "total_ms": total}  # fmt: skip


# 2. idle overhead ----------------------------------------------------------------------------
def idle_child(uri: str, wifi: str, seconds: float, particles: int) -> None:
    """Runs in a fresh process: Session + ZenohBridge, connected, nobody subscribed."""
    model = ModelConfig(particle_num=particles) if particles > 0 else None
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with live_bridge(MockEndpoints(uri, wifi), endpoint, model) as (session, bridge):
        time.sleep(WARMUP_S)
        p0 = sum(session.loop.packets.values())
        ru0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        time.sleep(seconds)
        ru1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        packets = sum(session.loop.packets.values()) - p0
        published = sum(bridge.publisher.published.values())
        updates = session.model.updates if session.model is not None else 0
        threads = threading.active_count()
    wall = w1 - w0
    result = {
        "wall_s": wall,
        "user_s": ru1.ru_utime - ru0.ru_utime,
        "system_s": ru1.ru_stime - ru0.ru_stime,
        "packets_per_s": packets / wall,
        "published": published,
        "model_updates": updates,
        "max_rss_mb": ru1.ru_maxrss / 1024,
        "threads": threads,
    }
    print(json.dumps(result))


def bench_idle(seconds: float) -> None:
    with mock_subprocess() as mock:
        for particles in (0, PARTICLES):
            cmd = [sys.executable, "-m", "bench.bench_bridge", "--idle-child", mock.uri,
                   mock.wifi, "--idle-seconds", str(seconds), "--particles", str(particles)]  # fmt: skip
            c0, w0 = process_cpu_s(mock.pid) if mock.pid else None, time.monotonic()
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120)
            c1, w1 = process_cpu_s(mock.pid) if mock.pid else None, time.monotonic()
            label = "model off" if particles == 0 else f"model on ({particles} particles)"
            try:
                r = json.loads(proc.stdout.strip().splitlines()[-1])
            except (IndexError, json.JSONDecodeError):
                print(f"bridge idle, {label}: child failed ({proc.returncode}): "
                      f"{proc.stderr.strip()[-400:]}")  # fmt: skip
                continue
            cpu = (r["user_s"] + r["system_s"]) / r["wall_s"]
            mock_cpu = "" if c0 is None or c1 is None else (
                f"; the mock meanwhile {100 * (c1 - c0) / (w1 - w0):.0f}%")  # fmt: skip
            print(
                f"bridge idle, {label}, {r['wall_s']:.0f} s connected to a touring mock, "
                f"nobody subscribed: CPU {100 * cpu:.1f}% of one core (user "
                f"{100 * r['user_s'] / r['wall_s']:.1f}%, system "
                f"{100 * r['system_s'] / r['wall_s']:.1f}%); {r['packets_per_s']:.0f} packets/s "
                f"in, {r['published']} Zenoh puts, {r['model_updates']} model updates, "
                f"max RSS {r['max_rss_mb']:.0f} MB, {r['threads']} Python threads{mock_cpu}"
            )


# entry points ---------------------------------------------------------------------------------
def run(seconds: float, idle_seconds: float, mock: str) -> None:
    logging.basicConfig(level=logging.ERROR)
    # The mock GAP9's MCL and the ground model agree bit for bit when they see the same
    # frames; a lost frame on the way would log a HIL warning once: not what this measures.
    logging.getLogger("groundstation.model_stage").setLevel(logging.ERROR)
    modes = {"inprocess": ("in this process", mock_in_process),
             "subprocess": ("in a subprocess", mock_subprocess)}  # fmt: skip
    chosen = list(modes) if mock == "both" else [mock]
    if seconds > 0:
        for key in chosen:
            bench_latency(modes[key][0], modes[key][1], seconds)
    if idle_seconds > 0:
        bench_idle(idle_seconds)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float,
                   default=float(os.environ.get("BENCH_BRIDGE_SECONDS", "60")),
                   help="latency window per mock mode (0: skip; default 60)")  # fmt: skip
    p.add_argument("--idle-seconds", type=float,
                   default=float(os.environ.get("BENCH_BRIDGE_IDLE_SECONDS", "30")),
                   help="idle CPU window per case (0: skip; default 30)")  # fmt: skip
    p.add_argument("--mock", choices=("inprocess", "subprocess", "both"),
                   default=os.environ.get("BENCH_BRIDGE_MOCK", "both"))  # fmt: skip
    p.add_argument("--idle-child", nargs=2, metavar=("URI", "WIFI"), help=argparse.SUPPRESS)
    p.add_argument("--particles", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args([] if argv is None and __name__ != "__main__" else argv)
    if args.idle_child:
        logging.basicConfig(level=logging.ERROR)
        idle_child(*args.idle_child, args.idle_seconds, args.particles)
        return
    run(args.seconds, args.idle_seconds, args.mock)


if __name__ == "__main__":
    main()
