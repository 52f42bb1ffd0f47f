# ruff: noqa: T201 - a command-line script: it prints its progress and result
"""Regenerate ``recordings/lab-tour.mcap``: the mock drone touring the lab map, recorded live.

The mock drone (``groundstation.mock.MockDrone``, pattern ``tour``) runs in this process behind
real sockets: a CRTP server on UDP that real cflib connects to and a CPX server on TCP that
streams small JPEG camera frames (160x120). A :class:`~groundstation.session.Session` with
``output=`` -- exactly what ``groundstation record --uri udp://... --wifi ...`` builds -- then
records it through the real ``RadioLink`` (cflib) and ``WifiLink``. ``groundstation mock`` has
no camera options (its camera streams 640x480 Bayer frames, far too big for a shipped
sample), hence this script instead of the two CLI commands.

Beside the recording it writes the true pose at every ToF frame (``--truth``, a CSV
``tick_ms,x,y,z,yaw``) so that ``groundstation evaluate`` can score the model on it.

    .venv/bin/python recordings/make_lab_tour.py -o recordings/lab-tour.mcap \
        --truth recordings/lab-tour.truth.csv --duration 60
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# Run as a script from the repository root: make the project importable.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.evaluate import write_truth  # noqa: E402
from groundstation.mock.drone import MockDrone  # noqa: E402
from groundstation.mock.sim.camera import CameraConfig  # noqa: E402
from groundstation.mock.sim.gap9 import Gap9Config  # noqa: E402
from groundstation.session import Session, SessionConfig, StatusTracker  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", type=Path, default=Path("recordings/lab-tour.mcap"))
    p.add_argument("--truth", type=Path, help="also write the true poses here (CSV)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--jpeg-quality", type=int, default=70)
    p.add_argument("--particles", type=int, default=1024, help="the mock GAP9's MCL particles")
    p.add_argument("--seed", type=int, default=0, help="the simulation's seed")
    args = p.parse_args(argv)

    options = {
        "gap9": Gap9Config(mcl=True, particle_num=args.particles),
        "camera": CameraConfig(
            image_format="jpeg",
            width=args.width,
            height=args.height,
            jpeg_quality=args.jpeg_quality,
        ),
    }
    truth: dict[int, tuple[float, float, float, float]] = {}
    with MockDrone(
        udp_port=0, cpx_port=0, pattern="tour", seed=args.seed, sim_options=options
    ) as drone:
        host, port = drone.cpx_address
        cfg = SessionConfig(
            uri=drone.crtp_uri,
            wifi=f"{host}:{port}",
            output=args.output,
            metadata={
                "mock": {
                    "pattern": "tour",
                    "seed": args.seed,
                    "camera": f"jpeg {args.width}x{args.height} q{args.jpeg_quality}",
                    "gap9_particles": args.particles,
                    "made_by": "recordings/make_lab_tour.py",
                }
            },
        )
        session = Session(cfg)
        session.start()
        if not session.radio.wait_connected(15):
            session.stop()
            print("error: the radio link did not connect to the mock", file=sys.stderr)
            return 1
        # our own tracker: rates are per sampler (the session's status thread has its own)
        tracker = StatusTracker(session)
        t_end = time.monotonic() + args.duration
        while (now := time.monotonic()) < t_end:
            time.sleep(min(1.0, t_end - now))
            # The drone keeps only the last 512 true poses: collect them as we go.
            truth.update(drone.tof_truth)
            print("\r" + StatusTracker.line(tracker.sample()), end="", file=sys.stderr)
        final = session.stop()
        truth.update(drone.tof_truth)
    print(file=sys.stderr)
    core = final["core"]
    print(f"wrote {args.output} ({args.output.stat().st_size / 1e6:.2f} MB)")
    print("messages: " + ", ".join(f"{k} {v}" for k, v in sorted(core["messages"].items())))
    print(f"queue drops {core['queue_drops']}  decode errors {core['decode_errors']}")
    if args.truth is not None:
        write_truth(args.truth, sorted(truth.items()))
        print(f"wrote {args.truth} ({len(truth)} poses)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
