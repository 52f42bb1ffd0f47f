"""``groundstation mock``: run the mock drone (CRTP over UDP, CPX over TCP) until Ctrl-C."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Any

from groundstation.mock.faults import FaultPlan, FaultSpecError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "mock",
        help="run a simulated Crazyflie + GAP9 deck that cflib and CPX clients can talk to",
        description=(
            "Run the mock drone: a CRTP server on UDP (cflib URI udp://HOST:PORT) and a "
            "NINA-like CPX server on TCP, flying a simulated Crazyflie in a semantic map. "
            "Prints where it listens and a status line every second; Ctrl-C stops it."
        ),
    )
    parser.add_argument("--map", metavar="FILE", help="semantic map .npz (default: the lab map)")
    flight = parser.add_mutually_exclusive_group()
    flight.add_argument("--pattern", metavar="NAME", help="fly by itself: hover, square or tour")
    flight.add_argument(
        "--trajectory", metavar="FILE", help="fly by itself along a trajectory file"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument(
        "--udp-port", type=int, default=19850, help="CRTP/UDP port (0 = any free port)"
    )
    parser.add_argument("--cpx-port", type=int, default=5000, help="CPX/TCP port (0 = any free)")
    parser.add_argument("--no-cpx", action="store_true", help="do not run the CPX server")
    parser.add_argument(
        "--stream",
        choices=("streamer", "aideck"),
        default="streamer",
        help="CPX image stream: our timestamped streamer (default) or the stock AI-deck 0xBC",
    )
    parser.add_argument(
        "--faults",
        metavar="SPEC",
        default=None,
        help="faults, e.g. 'crtp.loss=0.05,cpx.stall=3@10' (see docs/mock.md)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed of the simulation")
    parser.add_argument(
        "--firmware",
        choices=("bridge", "nano-smcl"),
        default="bridge",
        help="what the drone runs: our bridge app (default: GAP9 frames on the app channel, "
        "HIL) or the published Nano-SMCL firmware (ToF arrays in the log TOC, the GAP9's "
        "answers as console text, no app channel)",
    )
    image = parser.add_argument_group("camera images (CPX stream)")
    image.add_argument(
        "--image-format",
        choices=("bayer", "jpeg"),
        default="bayer",
        help="raw Bayer BGGR 10-bit in 16 (default) or JPEG",
    )
    image.add_argument(
        "--image-size",
        metavar="WxH",
        type=_image_size,
        default=(640, 480),
        help="image size in pixels (default 640x480)",
    )
    image.add_argument(
        "--image-rate",
        metavar="HZ",
        type=_non_negative,
        default=5.0,
        help="exposures per second of GAP9 time (default 5; 0: no images and no RESULTS)",
    )
    image.add_argument(
        "--jpeg-quality", type=int, default=80, metavar="Q", help="JPEG quality 1..95 (default 80)"
    )
    image.add_argument(
        "--object-style",
        choices=("patches", "boxes"),
        default="patches",
        help="how objects are drawn: textures the ground detector (PicoYOLO) recognises "
        "(default, for run --detector ground) or flat class-coloured boxes",
    )
    image.add_argument(
        "--no-render",
        action="store_true",
        help="detections and RESULTS only, no pixels (saves CPU; no IMAGE buffers)",
    )
    gap9 = parser.add_argument_group("the GAP9's onboard model")
    gap9.add_argument(
        "--gap9-particles", type=_positive_int, default=4096, metavar="N",
        help="MCL particle count (default 4096)",
    )  # fmt: skip
    gap9.add_argument(
        "--gap9-seed", type=int, default=13, metavar="N", help="MCL seed (default 13)"
    )
    gap9.add_argument(
        "--gap9-profile",
        choices=("intended", "deployed"),
        default=None,
        help="live-path profile of the MCL (default intended; deployed with --firmware nano-smcl)",
    )
    mode = gap9.add_mutually_exclusive_group()
    mode.add_argument(
        "--gap9-perturb",
        action="store_true",
        help="run the MCL with another seed (--gap9-perturb-seed, default seed + 1): HIL diverges",
    )
    mode.add_argument(
        "--gap9-no-mcl", action="store_true", help="no MCL: RESULTS carry boxes and a zero pose"
    )
    gap9.add_argument(
        "--gap9-perturb-seed", type=int, default=None, metavar="N",
        help="the seed --gap9-perturb uses",
    )  # fmt: skip
    gap9.add_argument(
        "--gap9-perturb-odometry", type=float, default=0.0, metavar="M",
        help="add M metres to x and y of the odometry the MCL sees (HIL divergence test)",
    )  # fmt: skip
    gap9.add_argument(
        "--gap9-float-boxes",
        action="store_true",
        help="fuse the float detections (up to 10) instead of what the int8 RESULTS boxes "
        "decode to (the ground cannot reproduce that: HIL diverges)",
    )
    gap9.add_argument(
        "--gap9-boot",
        choices=("power", "link", "hil"),
        default="power",
        help="the deck runs from the start (power, default), boots when a ground link "
        "connects (link: exact HIL on the live frames), or with the first frame of each "
        "HIL injection run, answering no RESULTS before the first (hil: groundstation hil)",
    )
    parser.add_argument(
        "--truth-out",
        metavar="FILE.csv",
        default=None,
        help="write the true pose at every TOF frame as CSV tick_ms,x,y,z,yaw (flushed per row)",
    )
    parser.add_argument(
        "--duration", type=_non_negative, default=None, metavar="S",
        help="stop after this many seconds",
    )  # fmt: skip
    parser.add_argument(
        "--status-interval", type=_positive, default=1.0, help="seconds between status lines"
    )
    parser.set_defaults(func=run)


def _image_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 320x240, got {text!r}") from None
    if not (8 <= w <= 4096 and 8 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"image size {w}x{h} out of range (8..4096)")
    return w, h


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:  # also refuses nan
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def config_from_args(args: argparse.Namespace, plan: FaultPlan | None = None):
    """The :class:`~groundstation.mock.drone.MockDroneConfig` the options describe."""
    from groundstation.mock.drone import MockDroneConfig
    from groundstation.mock.sim.camera import CameraConfig
    from groundstation.mock.sim.gap9 import Gap9Config

    if not 1 <= args.jpeg_quality <= 95:
        raise ValueError(f"--jpeg-quality must be 1..95, got {args.jpeg_quality}")
    from groundstation.mock.drone import nano_smcl_sim_defaults

    width, height = args.image_size
    nano_smcl = args.firmware == "nano-smcl"
    profile = args.gap9_profile or ("deployed" if nano_smcl else "intended")
    camera = CameraConfig(
        rate_hz=args.image_rate,
        width=width,
        height=height,
        image_format=args.image_format,
        jpeg_quality=args.jpeg_quality,
        render=not args.no_render,
        object_style=args.object_style,
    )
    gap9 = Gap9Config(
        mcl=not args.gap9_no_mcl,
        particle_num=args.gap9_particles,
        seed=args.gap9_seed,
        profile=profile,
        perturbed=args.gap9_perturb,
        perturb_seed=args.gap9_perturb_seed,
        perturb_odometry_m=args.gap9_perturb_odometry,
        quantize_detections=not args.gap9_float_boxes,
    )
    sim_options: dict[str, object] = {"camera": camera, "gap9": gap9}
    if nano_smcl:  # the app's cycle and degrees in the frame
        sim_options.update(nano_smcl_sim_defaults(sim_options))
    return MockDroneConfig(
        host=args.host,
        udp_port=args.udp_port,
        cpx_port=None if args.no_cpx else args.cpx_port,
        map_path=args.map,
        pattern=args.pattern,
        trajectory=args.trajectory,
        faults=plan if plan is not None else FaultPlan.parse(args.faults),
        seed=args.seed,
        stream=args.stream,
        sim_options=sim_options,
        gap9_boot=args.gap9_boot,
        truth_out=args.truth_out,
        firmware=args.firmware,
    )


def _gap9_text(drone) -> str:
    gap9 = drone.sim.config.gap9
    if not drone.sim.gap9.mcl_running:
        return "GAP9 without MCL"
    text = f"GAP9 MCL {gap9.particle_num} particles seed {gap9.effective_seed} {gap9.profile}"
    if gap9.perturbed or gap9.perturb_odometry_m or not gap9.quantize_detections:
        text += " (perturbed)"
    return text + f", deck boots at {drone.config.gap9_boot}"


def _out(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    try:
        plan = FaultPlan.parse(args.faults)
    except FaultSpecError as exc:
        sys.stderr.write(f"groundstation mock: --faults: {exc}\n")
        return 2
    # Imported here so `groundstation --help` stays fast.
    from groundstation.mock.drone import MockDrone

    try:
        config = config_from_args(args, plan)
        drone = MockDrone(config)
    except (OSError, ValueError) as exc:
        sys.stderr.write(f"groundstation mock: {exc}\n")
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    previous = signal.signal(signal.SIGINT, on_signal)
    previous_term = signal.signal(signal.SIGTERM, on_signal)
    try:
        try:
            drone.start()
        except OSError as exc:
            sys.stderr.write(f"groundstation mock: cannot start: {exc}\n")
            return 2
        _out(f"mock drone: CRTP {drone.crtp_uri}  (cflib URI)")
        if drone.cpx_address is not None:
            host, port = drone.cpx_address
            _out(f"mock drone: CPX  tcp://{host}:{port}  ({args.stream} stream)")
        _out(f"mock drone: map {drone.map_name}  seed {args.seed}  mode {drone.mode}")
        if drone.firmware == "nano-smcl":
            _out(
                "mock drone: firmware nano-smcl (published, unmodified): ToF arrays in the log, "
                "console text, no app channel"
            )
        camera = config.sim_options["camera"]
        images = "no pixels" if not camera.render else (
            f"{camera.width}x{camera.height} {camera.image_format}")  # fmt: skip
        _out(f"mock drone: camera {camera.rate_hz:g} Hz {images}; {_gap9_text(drone)}")
        if args.truth_out:
            _out(f"mock drone: truth -> {args.truth_out}")
        if plan.rules:
            _out(f"mock drone: faults {plan}")
        t_start = time.monotonic()
        next_status = t_start + args.status_interval
        end = None if args.duration is None else t_start + args.duration
        while not stop.is_set():
            now = time.monotonic()
            wake = next_status if end is None else min(next_status, end)
            if stop.wait(max(0.0, wake - now)):
                break
            now = time.monotonic()
            if now >= next_status:
                _out(drone.status_line())
                next_status += args.status_interval
            if end is not None and now >= end:
                break
    finally:
        drone.stop()
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, previous_term)
    _out("mock drone: stopped")
    return 0
