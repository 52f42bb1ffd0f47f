"""``groundstation run``: the main job.

Connects the links, records to MCAP (with ``-o``), runs the bit-exact onboard model on the
drone's frames, publishes over Zenoh, takes Zenoh commands (steering with its safety rules)
and shows a live status line. Ctrl-C (or SIGTERM/SIGHUP, or ``--duration``) stops it: if the
drone may be flying it is landed first, and only then is the radio closed (cflib's
``close_link`` cuts the motors).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from groundstation.commands._common import (
    StatusPrinter,
    StopSignal,
    add_firmware_option,
    add_link_options,
    add_model_options,
    model_config,
)
from groundstation.session import Session, StatusTracker

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    from groundstation.zenoh_bridge.config import add_zenoh_arguments

    p = sub.add_parser(
        "run",
        help="the main job: links, recording, model, Zenoh, steering",
        description="Connect to the drone, record (with -o), run the onboard model, publish "
        "pose, odometry, ToF, detections and status over Zenoh and take steering "
        "commands from it. Ctrl-C lands the drone if it is flying and stops cleanly.",
    )
    add_link_options(p)
    p.add_argument("-o", "--output", type=Path, help="record the session to this .mcap file")
    p.add_argument("--duration", type=float, help="stop (landing first) after this many seconds")
    add_firmware_option(p)
    add_model_options(p, default_on=True)
    add_zenoh_arguments(p)
    g = p.add_argument_group("steering")
    g.add_argument(
        "--start-pose",
        nargs=3,
        type=float,
        metavar=("X", "Y", "YAW"),
        help="map pose (m, m, rad) where the drone was switched on; aligns odometry to the "
        "map for the geofence (default: from the model once it has converged)",
    )
    g.add_argument(
        "--no-geofence", action="store_true", help="do not check goto targets against the map"
    )
    g.add_argument(
        "--geofence-margin",
        type=float,
        default=0.2,
        metavar="M",
        help="distance a target must keep from walls (default 0.2 m)",
    )
    g.add_argument(
        "--on-silence",
        choices=("land", "hold"),
        default="land",
        help="when every Zenoh commander has gone quiet while flying (default land)",
    )
    from groundstation.detector_stage import add_detector_arguments

    add_detector_arguments(p)
    p.set_defaults(func=run)


def build(args: argparse.Namespace):
    """The session and its Zenoh bridge, wired but not started (tests and the demo use this)."""
    from groundstation.commands.record import make_session
    from groundstation.detector_stage import detector_stages
    from groundstation.session import SessionConfig
    from groundstation.zenoh_bridge.commands import ZenohBridge
    from groundstation.zenoh_bridge.config import config_from_args

    if not args.uri:
        raise SystemExit("run needs the drone's radio: --uri URI (e.g. udp://127.0.0.1:19850)")
    if args.duration is not None and args.duration <= 0:
        raise SystemExit("--duration must be positive")
    if args.geofence_margin < 0:
        raise SystemExit("--geofence-margin must be >= 0")
    semantic_map = SessionConfig(map_path=args.map).load_map()
    holder: dict[str, Session] = {}

    def send(raw: bytes) -> bool:
        session = holder.get("session")
        radio = session.radio if session is not None else None
        return bool(radio is not None and radio.send(raw))

    def connected() -> bool:
        session = holder.get("session")
        radio = session.radio if session is not None else None
        return bool(radio is not None and radio.stats.connected)

    bridge = ZenohBridge(
        config_from_args(args, role="listen"),
        send,
        name=args.name,
        semantic_map=None if args.no_geofence else semantic_map,
        start_pose=tuple(args.start_pose) if args.start_pose else None,
        margin_m=args.geofence_margin,
        silence=args.on_silence,
        connected=connected,
        on_command=lambda cmd, outcome: log.info("command %s: %s", cmd, outcome),
    )
    try:
        det = detector_stages(args)
        session = make_session(
            args,
            sinks=[*bridge.sinks, *det.sinks],
            processors=det.processors,
            output=args.output,
            model=det.model_config(model_config(args)),
            map_path=args.map,
            metadata={"run": {"zenoh_name": args.name, "detector": det.mode}},
        )
    except BaseException:
        bridge.close(land=False)
        raise
    det.attach(session.loop, session.model)
    session.detector = det  # the status channel, the status line and the summary show it
    holder["session"] = session
    return session, bridge


def status_line(session: Session, bridge) -> str:
    line = StatusTracker.line(session.tracker.sample())
    line += f"  steer {bridge.steering.mode}"
    det = session.detector
    summary = det.summary() if det is not None else None
    if summary:
        line += f"  det {summary.get('inferred', 0)} inf/{summary.get('dropped', 0)} drop"
    pose = session.model.last_pose if session.model is not None else None
    if pose is not None:
        line += f"  pose ({pose.x:+.2f}, {pose.y:+.2f}, {pose.yaw:+.2f})"
    return line


def run(args: argparse.Namespace) -> int:
    session, bridge = build(args)
    printer = StatusPrinter(lambda: status_line(session, bridge))
    where = f", recording to {args.output}" if args.output else ""
    endpoints = args.zenoh_listen or args.zenoh_connect or ["tcp/127.0.0.1:7447"]
    print(
        f"running on {args.uri}{where}; zenoh keys cf/{args.name}/** on "
        f"{', '.join(endpoints)} (Ctrl-C to stop)",
        flush=True,
    )
    landed = None
    try:
        with StopSignal(args.duration) as stop:
            session.start()
            bridge.start()
            while not stop.wait(1.0):
                printer.update()
            printer.done()
            print(f"stopping ({stop.reason})", flush=True)
            landed = bridge.close()
    finally:
        bridge.close(land=False)  # a no-op after the landing above
        stage = session.detector.stage if session.detector is not None else None
        if stage is not None:
            stage.wait_idle(1.0)  # the frame in flight still reaches the model and the file
        final = session.stop()
    if landed is not None:
        print("landed before closing the link" if landed.accepted else f"land: {landed.reason}")
    print_summary(args, final)
    det = session.detector
    if det is not None and det.summary():
        print("ground detector: " + json.dumps(det.summary(), default=str))
    return 0


def print_summary(args: argparse.Namespace, final: dict) -> None:
    core = final.get("core", {})
    if args.output is not None and args.output.exists():
        print(f"wrote {args.output} ({args.output.stat().st_size / 1e6:.2f} MB)")
    print("packets: " + json.dumps(core.get("packets", {})))
    print("messages: " + json.dumps(core.get("messages", {})))
    drops = {**core.get("queue_drops", {}), **core.get("decode_errors", {})}
    print("drops and decode errors: " + (json.dumps(drops) if drops else "none"))
    model = final.get("model")
    if model:
        print("model: " + json.dumps(model))
