"""``groundstation hil``: a recording's ToF frames into the drone's GAP9, its RESULTS against
the ground model, bit for bit (docs/hil.md).

``--check HIL.mcap`` compares again, offline, what a ``hil -o HIL.mcap`` session recorded.

Exit status: 0 every compared RESULTS equals the model (and at least one was compared),
1 the drone diverged from the model, 2 an error (unreadable recording, no ToF frames, no
connection, link lost while injecting, no RESULTS to compare).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

from groundstation.commands._common import StatusPrinter, StopSignal
from groundstation.hil import (
    Comparison,
    HilComparator,
    HilConfig,
    HilError,
    HilSummary,
    load_frames,
    model_config_from_metadata,
    recheck,
    run_hil,
)
from groundstation.model_stage import ModelConfig
from onboard_model.map import SemanticMap

EXIT_EQUAL, EXIT_DIVERGED, EXIT_ERROR = 0, 1, 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "hil",
        help="inject a recording's ToF frames into the drone and compare its poses",
        description="Inject a recording's TOF_MEASUREMENT (and TIMESTAMP) frames into the "
        "drone's GAP9 through the app channel and compare every RESULTS pose it answers with "
        "the ground model's, bit for bit (docs/hil.md). The model options must be the GAP9's.",
        epilog="exit status: 0 no divergence, 1 diverged, 2 error",
    )
    p.add_argument("--uri", help="cflib URI of the drone (udp:// for the mock); required")
    p.add_argument(
        "--recording", type=Path, help="a .mcap made by `groundstation record`; required"
    )
    p.add_argument(
        "--check",
        type=Path,
        metavar="HIL.mcap",
        help="instead of a run: compare again, offline, what a `hil -o HIL.mcap` session "
        "recorded (model options default to the recorded ones)",
    )
    p.add_argument(
        "--rate", type=float, default=1.0, help="multiple of the recorded pace (default 1.0)"
    )
    p.add_argument("-o", "--output", type=Path, help="record the HIL session to this .mcap")
    p.add_argument(
        "--no-timestamps",
        dest="timestamps",
        action="store_false",
        help="send only the TOF_MEASUREMENT frames (default: the TIMESTAMP frames too)",
    )
    p.add_argument(
        "--connect-timeout", type=float, default=15.0, help="seconds to wait for the link"
    )
    p.add_argument(
        "--settle",
        type=float,
        default=0.0,
        metavar="S",
        help="RESULTS that match nothing within S seconds of the first frame are taken as "
        "fused before the run (for a deck that ran before it; default 0: compare all)",
    )
    p.add_argument(
        "--window",
        type=float,
        default=0.5,
        metavar="S",
        help="a RESULTS was fused after every frame sent more than S seconds before it "
        "arrived (default 0.5; raise it for a slow link)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON as well")
    # the model's configuration: it must be the GAP9's (no --model/--no-model: hil is the model)
    p.add_argument("--map", type=Path, help="semantic map .npz (default: the lab map)")
    p.add_argument("--particles", type=int, help="particle count (default 4096)")
    p.add_argument("--seed", type=int, help="the MCL's RNG seed (default 13)")
    p.add_argument(
        "--profile",
        choices=("intended", "deployed"),
        help="live driver profile (docs/onboard-model.md; default intended)",
    )
    p.add_argument(
        "--no-profile-check",
        dest="profile_check",
        action="store_false",
        help="do not also compare with the other live-driver profile afterwards (default: "
        "the report names the profile whose predictions match the drone's)",
    )
    p.set_defaults(func=run)


def check_args(args: argparse.Namespace) -> None:
    """Refusals that need no drone; raises SystemExit(2) with the reason."""
    if args.check is not None:
        if args.uri or args.recording:
            _refuse("--check compares a recorded HIL session: no --uri or --recording")
        if not args.check.is_file():
            _refuse(f"{args.check}: no such recording")
    else:
        if not args.uri:
            _refuse("--uri is required")
        if args.recording is None:
            _refuse("--recording is required")
        if not args.recording.is_file():
            _refuse(f"{args.recording}: no such recording")
    if args.rate <= 0:
        _refuse("--rate must be positive")
    if args.particles is not None and args.particles < 1:
        _refuse("--particles must be at least 1")
    if args.window <= 0:
        _refuse("--window must be positive")
    if args.settle < 0:
        _refuse("--settle must not be negative")
    if args.connect_timeout <= 0:
        _refuse("--connect-timeout must be positive")
    if args.map is not None and not args.map.is_file():
        _refuse(f"{args.map}: no such map")


def _refuse(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_ERROR)


def status_line(c: HilComparator) -> str:
    s = c.summary
    first = s.first_divergence
    div = "none" if first is None else f"at RESULTS {first.index} (ToF frame {first.frame_index})"
    return (
        f"sent {s.frames_sent} ({s.tof_sent} ToF)  results {s.results_received}  "
        f"compared {s.compared}  equal {s.equal}  max {s.max_divergence_m:.4f} m  "
        f"first divergence {div}"
    )


def _pose(p: tuple[float, float, float]) -> str:
    return f"({p[0]:+.6f} m, {p[1]:+.6f} m, {p[2]:+.6f} rad)"


def print_summary(s: HilSummary, out=None) -> None:
    out = out or sys.stdout  # looked up now: a captured or redirected stdout counts
    print(f"profile {s.profile}, {s.particles} particles, seed {s.seed}", file=out)
    print(
        f"frames sent {s.frames_sent} ({s.tof_sent} TOF_MEASUREMENT), "
        f"send failures {s.send_failures}",
        file=out,
    )
    print(
        f"RESULTS received {s.results_received}, compared {s.compared}, equal {s.equal} "
        f"(not compared: {s.pre_hil} before HIL, {s.late} after it)",
        file=out,
    )
    if s.resolved:
        print(
            "fuse points: "
            + ", ".join(f"{k} {v}" for k, v in sorted(s.resolved.items()))
            + f" (at most {s.most_hypotheses} histories at once)",
            file=out,
        )
    first: Comparison | None = s.first_divergence
    if first is None:
        print("first diverging frame: none", file=out)
    else:
        ob, mb = first.pose_bits()
        print(
            f"first diverging frame: RESULTS {first.index}, fused after ToF frame "
            f"{first.frame_index} (tick {first.tick_ms} ms)",
            file=out,
        )
        print(f"  onboard {_pose(first.onboard)} bits {' '.join(f'{b:08x}' for b in ob)}", file=out)
        print(f"  model   {_pose(first.model)} bits {' '.join(f'{b:08x}' for b in mb)}", file=out)
    print(f"max divergence {s.max_divergence_m:.6f} m, {s.max_divergence_rad:.6f} rad", file=out)


def print_profile_check(summary: HilSummary, config: HilConfig, args: argparse.Namespace) -> None:
    """DESIGN 6: the report names the live-driver profile whose predictions match the
    drone's. The session just recorded is compared again with the other profile."""
    other = "deployed" if config.model.profile == "intended" else "intended"
    semantic_map = None if args.map is None else SemanticMap.from_npz(args.map)
    try:
        alt, _ = recheck(
            config.output,
            dataclasses.replace(config.model, profile=other),
            semantic_map,
            window_s=config.window_s,
            settle_s=config.settle_s,
            drain_s=config.drain_s,
        )
    except HilError as exc:
        print(f"profile check: {exc}", file=sys.stderr)
        return
    counts = {
        config.model.profile: (summary.equal, summary.compared),
        other: (alt.equal, alt.compared),
    }
    print("profiles: " + ", ".join(f"{k} {e}/{n} equal" for k, (e, n) in counts.items()))
    matching = [k for k, (e, n) in counts.items() if n and e == n]
    if matching == [config.model.profile]:
        print(f"the drone's predictions match the {config.model.profile} profile")
    elif matching == [other]:
        print(f"the drone's predictions match the {other} profile: run with --profile {other}")
    elif not matching:
        print("the drone's predictions match neither profile (other seed, particle count, "
              "map or firmware?)")  # fmt: skip
    else:
        print("both profiles give the drone's predictions on these frames")


def _model(args: argparse.Namespace, base: ModelConfig) -> ModelConfig:
    return ModelConfig(
        particle_num=base.particle_num if args.particles is None else args.particles,
        seed=base.seed if args.seed is None else args.seed,
        profile=base.profile if args.profile is None else args.profile,
    )


def _verdict(summary: HilSummary) -> int:
    if summary.diverged:
        return EXIT_DIVERGED
    if summary.compared == 0:
        print(
            "error: no RESULTS to compare (is the drone's GAP9 running its MCL?)", file=sys.stderr
        )
        return EXIT_ERROR
    return EXIT_EQUAL


def run_check(args: argparse.Namespace) -> int:
    try:
        model = _model(args, model_config_from_metadata(args.check))
        semantic_map = None if args.map is None else SemanticMap.from_npz(args.map)
        summary, _ = recheck(
            args.check, model, semantic_map, window_s=args.window, settle_s=args.settle
        )
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(f"{args.check}: compared again from the recorded frames")
    print_summary(summary)
    if args.json:
        print(json.dumps(summary.as_dict()))
    return _verdict(summary)


def run(args: argparse.Namespace) -> int:
    check_args(args)
    if args.check is not None:
        return run_check(args)
    try:
        frames = load_frames(args.recording)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    model = _model(args, ModelConfig())
    config = HilConfig(
        uri=args.uri,
        recording=args.recording,
        rate=args.rate,
        model=model,
        map_path=args.map,
        output=args.output,
        connect_timeout_s=args.connect_timeout,
        send_timestamps=args.timestamps,
        settle_s=args.settle,
        window_s=args.window,
    )
    print(
        f"{args.recording}: {frames.tof_frames} TOF_MEASUREMENT and {frames.timestamp_frames} "
        f"TIMESTAMP frames over {frames.duration_s:.1f} s; injecting at {args.rate:g}x into "
        f"{args.uri}",
        flush=True,
    )
    printer = StatusPrinter(lambda: status_line(holder[0]) if holder else "connecting")
    holder: list[HilComparator] = []

    def progress(c: HilComparator) -> None:
        if not holder:
            holder.append(c)
        printer.update()

    scratch: tempfile.TemporaryDirectory | None = None
    if args.profile_check and config.output is None:  # the other profile is checked from it
        scratch = tempfile.TemporaryDirectory(prefix="hil-")
        config = dataclasses.replace(config, output=Path(scratch.name) / "hil.mcap")
    try:
        with StopSignal() as stop:
            try:
                summary, _ = run_hil(config, frames, stop=stop.event, progress=progress)
            except HilError as exc:
                printer.done()
                print(f"error: {exc}", file=sys.stderr)
                return EXIT_ERROR
        printer.done()
        print_summary(summary)
        if args.profile_check and summary.compared and not stop.event.is_set():
            print_profile_check(summary, config, args)
    finally:
        if scratch is not None:
            scratch.cleanup()
    if args.json:
        print(json.dumps(summary.as_dict()))
    if args.output is not None:
        print(f"wrote {args.output}")
    if summary.diverged:
        return EXIT_DIVERGED
    if stop.event.is_set():
        print(f"error: stopped ({stop.reason}) before the end", file=sys.stderr)
        return EXIT_ERROR
    if summary.send_failures:
        print("error: the link was lost while injecting", file=sys.stderr)
        return EXIT_ERROR
    if summary.compared == 0:
        print(
            "error: no RESULTS to compare (is the drone's GAP9 running its MCL?)", file=sys.stderr
        )
        return EXIT_ERROR
    return EXIT_EQUAL
