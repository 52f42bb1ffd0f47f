"""Long-run health of the mock drone: 15 Hz schedule drift and memory.

Runs a MockDrone in real time with the clients a bridge would have (cflib logging
stateEstimate at 100 Hz and reading the app channel, a TCP client reading the CPX stream),
then prints:

* the TOF_MEASUREMENT schedule: frames sent vs the count the STM32 clock calls for, and
  the lateness (host send time minus the frame's true time): per-minute medians at the
  start and the end of the run and their linear trend in ms per minute (a drifting
  schedule shows a trend; a sound one only jitter of about one stepping period);
* the stepping thread's worst lateness;
* RSS (VmRSS) sampled every few seconds after a warm-up, at quarters of the run, and its
  linear trend over the second half in KiB per minute (a leak keeps a steady slope; heap
  growth that settles does not).

``MOCK_BENCH_SECONDS`` (default 60) sets the run length; ``python -m bench.bench_mock
--seconds 600`` runs the 10-minute check.

``--hil N`` replaces the plain cflib client by a ground :class:`~groundstation.session.Session`
running the model with N particles (the mock's GAP9 the same, booting with the link), and
also prints how many RESULTS the ground reproduced bit for bit over the run.
"""

from __future__ import annotations

import argparse
import os
import socket
import threading
import time

import numpy as np


def _rss_kib() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def _cpx_reader(address: tuple[str, int], stop: threading.Event, counter: list[int]) -> None:
    sock = socket.create_connection(address, timeout=2.0)
    sock.settimeout(0.2)
    try:
        while not stop.is_set():
            try:
                data = sock.recv(1 << 16)
            except TimeoutError:
                continue
            if not data:
                break
            counter[0] += len(data)
    finally:
        sock.close()


class _HilCount:
    """Sink: HIL divergence messages of the ground session."""

    def __init__(self) -> None:
        self.results = 0
        self.exact = 0
        self.first_divergent: int | None = None
        self.max_m = 0.0

    def on_raw(self, pkt) -> None:
        pass

    def on_message(self, msg) -> None:
        from groundstation.messages import HilDivergence

        d = msg.payload
        if isinstance(d, HilDivergence):
            self.results += 1
            self.exact += bool(d.bit_exact)
            self.max_m = max(self.max_m, float(np.hypot(d.dx, d.dy)))
            if not d.bit_exact and self.first_divergent is None:
                self.first_divergent = d.frame_index

    def close(self) -> None:
        pass


def run(
    seconds: float, warmup_s: float = 10.0, sample_s: float = 2.0, hil: int | None = None
) -> dict[str, float]:
    import cflib.crtp
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from groundstation.mock.drone import MockDrone

    cflib.crtp.init_drivers()
    stop = threading.Event()
    cpx_bytes = [0]
    log_packets = [0]
    app_packets = [0]
    rss: list[tuple[float, int]] = []
    options: dict[str, object] = {}
    hil_sink = _HilCount()
    session = scf = conf = None
    if hil is not None:
        from groundstation.mock.sim.gap9 import Gap9Config

        options["gap9"] = Gap9Config(particle_num=hil)
    with MockDrone(
        udp_port=0,
        cpx_port=0,
        pattern="tour",
        sim_options=options,
        gap9_boot="power" if hil is None else "link",
    ) as drone:
        if hil is None:
            scf = SyncCrazyflie(drone.crtp_uri, cf=Crazyflie(rw_cache=None))
            scf.open_link()
            conf = LogConfig("state", period_in_ms=10)
            for name in ("x", "y", "z", "roll", "pitch", "yaw"):
                conf.add_variable(f"stateEstimate.{name}", "float")
            conf.data_received_cb.add_callback(
                lambda *_: log_packets.__setitem__(0, log_packets[0] + 1)
            )
            scf.cf.log.add_config(conf)
            conf.start()
            scf.cf.appchannel.packet_received.add_callback(
                lambda _d: app_packets.__setitem__(0, app_packets[0] + 1)
            )
        else:
            from groundstation.links.radio import DEFAULT_LOG_BLOCKS, LogBlockSpec
            from groundstation.model_stage import ModelConfig
            from groundstation.session import Session, SessionConfig

            state = LogBlockSpec("state", 10, DEFAULT_LOG_BLOCKS[0].variables)
            config = SessionConfig(
                uri=drone.crtp_uri,
                model=ModelConfig(particle_num=hil),
                log_blocks=(state, *DEFAULT_LOG_BLOCKS[1:]),
            )
            session = Session(config, sinks=[hil_sink])
            session.start()
            if session.radio is None or not session.radio.wait_connected(15.0):
                raise RuntimeError("the ground session did not connect to the mock")
        reader = threading.Thread(
            target=_cpx_reader, args=(drone.cpx_address, stop, cpx_bytes), daemon=True
        )
        reader.start()
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < seconds:
            time.sleep(min(sample_s, max(0.0, seconds - elapsed)))
            rss.append((time.monotonic() - t0, _rss_kib()))
        sched = drone.schedule
        lateness = np.array(sched.tof_lateness_s)
        history = np.array(sched.lateness_history)
        tof_frames = sched.tof_frames
        sim_t = drone.sim_time()
        stm32_rate = drone.sim.clocks.stm32.rate
        tof_rate = drone.sim.config.tof_rate_hz
        max_step_late = sched.max_step_lateness_s
        images = sched.images
        if session is not None:  # the server's counts: the session's link has no hooks here
            log_packets[0] = drone.crtp.stats.log_packets
            app_packets[0] = 8 * drone.crtp.stats.app_frames_tx
        stop.set()
        if session is not None:
            session.stop()
        else:
            conf.stop()
            scf.close_link()
        reader.join(timeout=2)
    expected = sim_t * stm32_rate * tof_rate
    # lateness of one frame a second over the whole run; medians per minute (or per tenth
    # of a short run) are robust to the odd slow step, their slope is the drift
    t_hist, late_hist = history[:, 0], history[:, 1] * 1e3
    bucket_s = 60.0 if seconds >= 300 else max(seconds / 10.0, 1.0)
    buckets = np.floor(t_hist / bucket_s)
    centres = np.array([t_hist[buckets == b].mean() for b in np.unique(buckets)])
    medians = np.array([np.median(late_hist[buckets == b]) for b in np.unique(buckets)])
    trend = float(np.polyfit(centres, medians, 1)[0] * 60.0) if len(medians) > 2 else 0.0
    rss_arr = np.array([(t, kib) for t, kib in rss if t >= warmup_s], dtype=float)
    half = rss_arr[rss_arr[:, 0] >= rss_arr[-1, 0] / 2] if len(rss_arr) else rss_arr
    rss_slope = float(np.polyfit(half[:, 0], half[:, 1], 1)[0] * 60.0) if len(half) > 2 else 0.0

    def rss_at(fraction: float) -> float:
        target = fraction * seconds
        return float(min(rss, key=lambda s: abs(s[0] - target))[1]) if rss else 0.0

    return {
        "seconds": sim_t,
        "tof_frames": tof_frames,
        "tof_expected": expected,
        "tof_late_ms_median_first_bucket": float(medians[0]),
        "tof_late_ms_median_last_bucket": float(medians[-1]),
        "tof_late_trend_ms_per_min": trend,
        "tof_late_ms_p99_last_4096": float(np.percentile(lateness, 99) * 1e3),
        "tof_late_ms_max_last_4096": float(lateness.max() * 1e3),
        "step_late_ms_max": max_step_late * 1e3,
        "rss_kib_after_warmup": float(rss_arr[0, 1]) if len(rss_arr) else 0.0,
        "rss_kib_at_25pct": rss_at(0.25),
        "rss_kib_at_50pct": rss_at(0.50),
        "rss_kib_at_75pct": rss_at(0.75),
        "rss_kib_end": float(rss[-1][1]) if rss else 0.0,
        "rss_trend_second_half_kib_per_min": rss_slope,
        "cflib_log_packets_per_s": log_packets[0] / sim_t,
        "cflib_app_packets_per_s": app_packets[0] / sim_t,
        "cpx_mib": cpx_bytes[0] / 2**20,
        "images": images,
        **(
            {}
            if hil is None
            else {
                "hil_particles": hil,
                "hil_results": hil_sink.results,
                "hil_bit_exact": hil_sink.exact,
                "hil_first_divergent": -1
                if hil_sink.first_divergent is None
                else hil_sink.first_divergent,
                "hil_max_divergence_m": hil_sink.max_m,
            }
        ),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = float(os.environ.get("MOCK_BENCH_SECONDS", "60"))
    parser.add_argument("--seconds", type=float, default=default)
    parser.add_argument(
        "--hil", type=int, default=None, metavar="N",
        help="run a ground session with the model (N particles) and count bit-exact RESULTS",
    )  # fmt: skip
    args = parser.parse_args(argv if argv is not None else [])
    result = run(args.seconds, hil=args.hil)
    for key, value in result.items():
        print(f"mock.{key}: {value:.3f}" if isinstance(value, float) else f"mock.{key}: {value}")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
