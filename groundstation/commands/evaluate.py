"""``groundstation evaluate``: convergence time, success and ATE of a recording."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from groundstation.evaluate import (
    evaluate,
    model_trajectory,
    plot,
    read_truth,
    recorded_trajectory,
)
from groundstation.model_stage import ModelConfig
from groundstation.recording.reader import RecordingError, read_metadata
from onboard_model.map import SemanticMap


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="localisation quality of a recording against truth",
        description="Re-runs the bit-exact model on a recording and reports what "
        "the paper reports: convergence time (error < 0.5 m for 2 s), success "
        "(converged and stays so), ATE after convergence.",
    )
    p.add_argument("file", type=Path, help="the .mcap recording")
    p.add_argument(
        "--truth",
        type=Path,
        required=True,
        help="CSV tick_ms,x,y,z,yaw (written by make demo / the mock)",
    )
    p.add_argument("--plot", type=Path, help="write the trajectory plot (PNG) here")
    p.add_argument("--map", type=Path, help="semantic map .npz (default: the lab map)")
    p.add_argument("--particles", type=int, help="default: the recording's model config or 4096")
    p.add_argument("--seed", type=int, help="default: the recording's model config or 13")
    p.add_argument("--profile", choices=("intended", "deployed"))
    p.add_argument("--threshold", type=float, default=0.5, help="metres (default 0.5)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument(
        "--detector",
        choices=("onboard", "ground", "off"),
        help="what feeds the camera fuse in the re-run (default: as the recording's run did, "
        "else onboard)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="evaluate the poses the bridge recorded live (/model/pose) instead of re-running "
        "the model (the default for recordings made with --detector ground)",
    )
    p.set_defaults(func=run)


def config_from(args: argparse.Namespace, recorded: dict[str, str]) -> ModelConfig:
    def pick(name: str, key: str, default, cast):
        value = getattr(args, name)
        if value is not None:
            return value
        return cast(recorded[key]) if key in recorded else default

    return ModelConfig(
        particle_num=pick("particles", "particle_num", 4096, int),
        seed=pick("seed", "seed", 13, int),
        profile=pick("profile", "profile", "intended", str),
    )


def run(args: argparse.Namespace) -> int:
    try:
        meta = read_metadata(args.file)
        truth = read_truth(args.truth)
    except (RecordingError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    cfg = config_from(args, meta.get("model", {}))
    smap = SemanticMap.from_npz(args.map) if args.map else SemanticMap.lab()
    detector = args.detector or str(meta.get("run", {}).get("detector", "onboard"))
    traj = None
    if args.live or (detector == "ground" and args.detector is None):
        traj = recorded_trajectory(args.file)
        if traj is None:
            print("error: the recording has no /model/pose channel to evaluate", file=sys.stderr)
            return 1
        print("evaluating the poses the bridge recorded live", file=sys.stderr)
    if traj is None:
        traj = model_trajectory(args.file, cfg, smap, detector=detector)
    result = evaluate(traj, truth, threshold=args.threshold)
    if args.plot:
        plot(args.plot, smap, traj, truth, result, title=args.file.name)
    if args.json:
        print(json.dumps(result.as_dict()))
    else:
        print(format_result(result, cfg))
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


def format_result(r, cfg: ModelConfig) -> str:
    lines = [
        f"model: {cfg.particle_num} particles, seed {cfg.seed}, profile {cfg.profile}",
        f"frames: {r.frames} over {r.duration_s:.1f} s",
    ]
    if r.converged:
        lines.append(
            f"converged after {r.convergence_time_s:.1f} s; ATE after convergence {r.ate_m:.3f} m"
        )
    else:
        lines.append("did not converge (error never below the threshold for 2 s)")
    lines.append(f"success: {'yes' if r.success else 'no'}")
    if r.median_error_m is not None:
        lines.append(
            f"median error {r.median_error_m:.3f} m, final error {r.final_error_m:.3f} m, "
            f"{100 * r.share_below_threshold:.1f} % of frames below the threshold"
        )
    return "\n".join(lines)
