"""``groundstation import-firmware DIR -o inputs.npz``: Nano-SMCL offline headers -> inputs.

Reads the ``odom.h``, ``scan.h`` and ``sem_q.h`` that the firmware's ``RUN_FROM_FILE`` build
compiles in (arrays ``input_odom[][7]``, ``input_scan[][89]``, ``detection_input[][62]``)
and writes the inputs layout that ``onboard_model.verify``-style offline runs take. With
``--map-out`` it also reads ``map.h``/``edt.h`` from the same folder (or ``--map-dir``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from onboard_model.cheaders import (
    FIRMWARE_PARTICLE_NUM,
    FIRMWARE_SEED,
    CHeaderError,
    import_inputs_headers,
    import_map_headers,
    save_inputs_npz,
)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "import-firmware",
        help="read the Nano-SMCL RUN_FROM_FILE headers (odom.h, scan.h, sem_q.h) into an .npz",
        description=(
            "Convert the firmware's offline input headers into the inputs .npz layout "
            "(odom, scan, detections, meta). Floats are converted as a C compiler converts "
            "them, so the arrays hold exactly what the firmware build would see."
        ),
    )
    parser.add_argument("directory", metavar="DIR", help="folder with odom.h, scan.h, sem_q.h")
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="inputs .npz")
    parser.add_argument(
        "--seed",
        type=int,
        default=FIRMWARE_SEED,
        help=f"initial random_int to record in meta (firmware default {FIRMWARE_SEED})",
    )
    parser.add_argument(
        "--particle-num",
        type=int,
        default=FIRMWARE_PARTICLE_NUM,
        help=f"PARTICLE_NUM to record in meta (firmware default {FIRMWARE_PARTICLE_NUM})",
    )
    parser.add_argument(
        "--map-out", metavar="FILE", help="also convert map.h/edt.h into this map .npz"
    )
    parser.add_argument("--map-dir", metavar="DIR", help="folder with map.h/edt.h (default: DIR)")
    parser.add_argument(
        "--mcl-config",
        metavar="FILE",
        help="the firmware's inc/MCL_config.h: map geometry for --map-out (default: the lab's)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    src = Path(args.directory)
    if not src.is_dir():
        sys.stderr.write(f"error: {src} is not a directory\n")
        return 2
    try:
        inputs = import_inputs_headers(src, seed=args.seed, particle_num=args.particle_num)
        out = save_inputs_npz(inputs, args.output)
        sys.stdout.write(
            f"{out}: {inputs['odom'].shape[0]} odometry/scan rows, "
            f"{inputs['detections'].shape[0]} detection rows "
            f"(seed {args.seed}, particle_num {args.particle_num})\n"
        )
        if args.map_out:
            map_dir = Path(args.map_dir) if args.map_dir else src
            smap = import_map_headers(
                map_dir / "map.h", map_dir / "edt.h", mcl_config=args.mcl_config
            )
            smap.to_npz(args.map_out)
            sys.stdout.write(
                f"{args.map_out}: map {smap.max_x} x {smap.max_y} cells, sha256 {smap.sha256}\n"
            )
    except (CHeaderError, FileNotFoundError, OSError) as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 1
    return 0
