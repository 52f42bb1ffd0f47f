"""``make demo``: the main job end to end, on the embedded defaults, without hardware.

1. starts the mock drone touring the lab map (real CRTP on UDP, real CPX on TCP, loopback);
2. runs ``groundstation run`` against it in a subprocess (real cflib, the WiFi link, MCAP
   recording to ``recordings/demo.mcap``, the bit-exact model, Zenoh on a free loopback port);
3. subscribes to the bridge's Zenoh keys meanwhile, and every few seconds prints the model
   pose that arrived over Zenoh next to the mock's true pose;
4. then evaluates the recording against the truth (convergence time, success, ATE, error over
   time), prints the link statistics and writes a plot of truth, odometry and model over the
   floor plan (``recordings/demo.png``).

``python -m groundstation.demo --help`` lists the options (duration, seed, output paths).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

DEFAULT_DURATION_S = 60.0
DEFAULT_SEED = 0
NAME = "demo"


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PoseWatcher:
    """Counts what the bridge publishes on Zenoh and keeps the latest model pose."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from groundstation.zenoh_bridge.config import loopback_config

        self.session = zenoh.open(loopback_config(listen=(), connect=(endpoint,)))
        self.lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.first_pose_t: float | None = None
        self.last_pose: dict | None = None
        self.last_onboard: dict | None = None
        self._sub = self.session.declare_subscriber(f"cf/{NAME}/**", self._on_sample)

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr).removeprefix(f"cf/{NAME}/")
        with self.lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            if key in ("pose", "onboard/pose"):
                try:
                    body = json.loads(sample.payload.to_bytes())
                except ValueError:
                    return
                if key == "pose":
                    self.last_pose = body
                    if self.first_pose_t is None:
                        self.first_pose_t = time.monotonic()
                else:
                    self.last_onboard = body

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def _progress_line(t: float, drone, watcher: PoseWatcher) -> str:
    truth = drone.true_state()
    with watcher.lock:
        pose = watcher.last_pose
        n = watcher.counts.get("pose", 0)
    head = f"t={t:5.1f} s  truth ({truth.x:+.2f}, {truth.y:+.2f})"
    if pose is None or pose.get("x") is None:
        return head + "  model: no pose on Zenoh yet"
    err = math.hypot(pose["x"] - truth.x, pose["y"] - truth.y)
    return head + (
        f"  model ({pose['x']:+.2f}, {pose['y']:+.2f})  error {err:4.2f} m  "
        f"[{n} poses received on cf/{NAME}/pose]"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m groundstation.demo", description=__doc__.split("\n")[0]
    )
    ap.add_argument(
        "--duration", type=float, default=DEFAULT_DURATION_S, help="seconds of flight (default 60)"
    )
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="the mock's simulation seed")
    ap.add_argument("--particles", type=int, default=4096, help="model particles (default 4096)")
    ap.add_argument(
        "--detector",
        choices=("onboard", "ground", "off"),
        default="onboard",
        help="what feeds the model's camera fuse: the mock GAP9's RESULTS (default), "
        "PicoYOLO on the streamed images (ground; the mock then draws its objects with "
        "textures the network detects), or nothing",
    )
    ap.add_argument("-o", "--output", type=Path, default=Path("recordings/demo.mcap"))
    ap.add_argument("--plot", type=Path, help="default: the output with .png")
    ap.add_argument("--truth", type=Path, help="default: the output with -truth.csv")
    ap.add_argument("--every", type=float, default=5.0, help="seconds between progress lines")
    args = ap.parse_args(argv)
    if args.duration <= 0:
        ap.error("--duration must be positive")
    plot_path = args.plot or args.output.with_suffix(".png")
    truth_path = args.truth or args.output.with_name(args.output.stem + "-truth.csv")
    args.output.parent.mkdir(parents=True, exist_ok=True)

    from groundstation.evaluate import (
        evaluate,
        model_trajectory,
        plot,
        recorded_trajectory,
        write_truth,
    )
    from groundstation.mock.drone import MockDrone
    from groundstation.model_stage import ModelConfig
    from onboard_model.map import SemanticMap

    print(f"demo: mock drone touring the lab map for {args.duration:.0f} s, "
          "ground station `groundstation run` against it", flush=True)  # fmt: skip
    # the deck boots with the ground link, as a drone switched on for the flight would: the
    # bridge's model then sees every frame the mock's GAP9 fused, and HIL must be exact
    sim_options: dict[str, object] = {}
    if args.detector == "ground":
        from groundstation.mock.sim.camera import CameraConfig

        sim_options["camera"] = CameraConfig(object_style="patches")
    drone = MockDrone(
        udp_port=0,
        cpx_port=0,
        pattern="tour",
        seed=args.seed,
        gap9_boot="link",
        sim_options=sim_options,
    )
    drone.start()
    host, cpx_port = drone.cpx_address
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [
        sys.executable, "-m", "groundstation", "run",
        "--uri", drone.crtp_uri, "--wifi", f"{host}:{cpx_port}",
        "-o", str(args.output), "--duration", str(args.duration),
        "--particles", str(args.particles),
        "--zenoh-listen", endpoint, "--name", NAME, "--detector", args.detector,
    ]  # fmt: skip
    print("  mock:   " + f"{drone.crtp_uri} (CRTP/UDP), tcp {host}:{cpx_port} (CPX)")
    print("  bridge: " + " ".join(cmd[2:]), flush=True)
    truth: dict[int, tuple[float, float, float, float]] = {}
    log_file = tempfile.NamedTemporaryFile("w+", prefix="demo-run-", suffix=".log", delete=False)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log_file, text=True, env=env)
    watcher: PoseWatcher | None = None
    run_out: list[str] = []
    reader = threading.Thread(target=lambda: run_out.extend(proc.stdout), daemon=True)
    reader.start()
    t0 = time.monotonic()
    next_line = args.every
    try:
        while proc.poll() is None:
            time.sleep(0.25)
            for tick, pose in list(drone.tof_truth):
                truth[tick] = pose
            if watcher is None and time.monotonic() - t0 > 1.0:
                try:
                    watcher = PoseWatcher(endpoint)
                except Exception as exc:  # noqa: BLE001 - the bridge may not listen yet
                    print(f"  (zenoh not reachable yet: {exc})")
            t = time.monotonic() - t0
            if watcher is not None and t >= next_line:
                next_line += args.every
                print("  " + _progress_line(t, drone, watcher), flush=True)
    except KeyboardInterrupt:
        proc.terminate()  # run lands and finishes its file on SIGTERM
        proc.wait(30)
    finally:
        reader.join(5)
        for tick, pose in list(drone.tof_truth):
            truth[tick] = pose
        counts = {}
        if watcher is not None:
            counts = dict(watcher.counts)
            first_pose = watcher.first_pose_t
            watcher.close()
        else:
            first_pose = None
        drone_status = drone.status()
        drone.stop()
    if proc.returncode != 0:
        log_file.seek(0)
        sys.stderr.write(log_file.read()[-4000:])
        print(f"demo: groundstation run failed (exit {proc.returncode}); log {log_file.name}")
        return 1
    print("".join("  run| " + line for line in run_out), end="")

    write_truth(truth_path, sorted(truth.items()))
    print(f"\nevaluating {args.output} against the mock's truth ({len(truth)} poses, {truth_path})")
    from groundstation.evaluate import read_truth

    # the re-run is the model alone: its HIL comparison with the recorded RESULTS was the
    # bridge's job (printed above), so its warnings would only repeat it
    logging.getLogger("groundstation.model_stage").setLevel(logging.ERROR)
    logging.getLogger("groundstation.core").setLevel(logging.ERROR)  # its decode errors, too
    smap = SemanticMap.lab()
    if args.detector == "ground":
        traj = recorded_trajectory(args.output)
        print("  (the poses the bridge computed live: a re-run cannot repeat when the ground "
              "detector's results arrived)")  # fmt: skip
    else:  # the model re-run from the raw packets: bit-exact with what the bridge did live
        traj = model_trajectory(args.output, ModelConfig(particle_num=args.particles), smap)
    result = evaluate(traj, read_truth(truth_path))
    plot(plot_path, smap, traj, read_truth(truth_path), result, title="make demo: mock lab tour")
    _print_evaluation(result)
    span = args.duration
    pose_rate = counts.get("pose", 0) / span if span else 0.0
    _print_hil(run_out)
    print("zenoh: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    print(f"  model poses at the subscriber: {pose_rate:.1f}/s"
          + ("" if first_pose is None else f", the first {first_pose - t0:.1f} s after start"))  # fmt: skip
    print(f"mock: {drone_status['tof_frames']} ToF frames, {drone_status['images']} images sent; "
          f"CRTP {json.dumps(drone_status['crtp'])}")  # fmt: skip
    print(f"wrote {args.output}, {plot_path}, {truth_path}")
    return 0


def _print_hil(run_out: list[str]) -> None:
    """The bridge's live HIL comparison, from the model summary ``run`` printed."""
    for line in run_out:
        if line.startswith("model: "):
            m = json.loads(line[len("model: ") :])
            n, exact = m.get("results_frames", 0), m.get("bit_exact_results", 0)
            first = m.get("first_divergent_frame")
            verdict = "bit-exact on every one" if n and exact == n else (
                f"first divergence at RESULTS {first}, max {m.get('max_divergence_m', 0):.3f} m")  # fmt: skip
            print(
                f"HIL: {n} onboard RESULTS compared with the ground model: {exact} bit-exact, {verdict}"
            )
            return
    print("HIL: no model summary from the bridge")


def _print_evaluation(result) -> None:
    if result.frames == 0:
        print("no model poses in the recording")
        return
    conv = (
        f"converged after {result.convergence_time_s:.1f} s"
        if result.converged
        else "did not converge (error never stayed below 0.5 m for 2 s)"
    )
    print(f"model vs truth over {result.duration_s:.1f} s ({result.frames} frames): {conv}; "
          f"success {'yes' if result.success else 'no'}")  # fmt: skip
    if result.ate_m is not None:
        print(
            f"  ATE after convergence {result.ate_m:.3f} m, final error {result.final_error_m:.3f} m"
        )
    print(f"  median error {result.median_error_m:.3f} m; {100 * result.share_below_threshold:.0f} % "
          "of frames under 0.5 m")  # fmt: skip
    print("  error over time:")
    times, errors = result.times_s, result.errors_m
    for start in range(0, int(times[-1]) + 1, 5):
        sel = (times >= start) & (times < start + 5)
        if sel.any():
            e = errors[sel]
            bar = "#" * min(40, int(round(float(e.mean()) * 10)))
            print(
                f"    {start:3d}-{start + 5:<3d} s  mean {e.mean():5.2f} m  max {e.max():5.2f} m  {bar}"
            )


if __name__ == "__main__":
    sys.exit(main())
