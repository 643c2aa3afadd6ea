"""`pipeline simulate TAKE_DIR [--garment NAME|PATH]`: body.usdc -> garment.usdc + metrics.

Runs the simulate stage alone on a take folder that already holds the solve stage's body layer.
`--garment` overrides `[simulate] garment`: a built-in name (tshirt, longsleeve, tanktop) or a
.obj / .usd / .usda / .usdc file. Exit 0 on success, 2 with one line on stderr for bad input
(missing body layer, unknown garment, a garment file that cannot be read or placed).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from pipeline.core.config import Config
from pipeline.core.errors import EXIT_OK, InputError
from pipeline.core.take import Take

__all__ = ["register"]


def register(subparsers: Any, add_common_options) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="simulate a garment on a take's solved body (garment.usdc)",
        description="Drape a garment on the solved body of TAKE_DIR (its body.usdc), animate it with the "
        "body's motion in Warp cloth (CPU), and write TAKE_DIR/garment.usdc with per-frame penetration, "
        "strain and speed in metrics.json.",
    )
    parser.add_argument("take_dir", metavar="TAKE_DIR", help="a take folder written by `pipeline run` (holds body.usdc)")
    parser.add_argument("--garment", metavar="NAME|PATH", help="built-in garment (tshirt, longsleeve, tanktop) or a .obj/.usd file")
    parser.add_argument("--garment-units", metavar="UNIT", choices=("auto", "m", "cm", "mm", "in"),
                        help="unit of a garment file: auto | m | cm | mm | in")
    parser.add_argument("--output-fps", metavar="HZ", type=float, help="time samples per second of garment.usdc")
    parser.add_argument("--force", action="store_true", help="re-run even when the garment layer is up to date")
    add_common_options(parser)
    parser.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace, config: Config) -> int:
    """`pipeline run TAKE_DIR --only simulate`: the same checks, lock, up-to-date skip and root layer."""
    from pathlib import Path

    from .run import run_one_stage

    take_dir = Path(args.take_dir)
    if not take_dir.is_dir():
        raise InputError(f"{take_dir}: no such take folder")
    updates: dict[str, Any] = {}
    if args.garment is not None:
        updates["garment"] = args.garment.strip()
    if args.output_fps is not None:
        updates["output_fps"] = args.output_fps
    if args.garment_units is not None:
        updates["garment_units"] = args.garment_units
    if updates:
        config = config.replace("simulate", **updates)
    if str(config.simulate.garment).strip() in ("", "none"):
        raise InputError("simulate.garment is 'none': name a garment with --garment")
    run = run_one_stage(args, take_dir, config, "simulate")
    take = Take.from_directory(take_dir)
    metrics = take.read_metrics().get("simulate", {})
    path = take.layer("garment")
    summary = {
        "layer": str(path),
        "status": run["stages"]["simulate"]["status"],
        "garment": metrics.get("garment"),
        "frames": metrics.get("frame_count"),
        "vertices": metrics.get("vertex_count"),
        "penetration_share_peak": metrics.get("penetration_share_peak"),
        "strain_mean": metrics.get("strain_mean_overall"),
        "ms_per_frame": metrics.get("ms_per_frame"),
    }
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(
            f"{path}: {summary['garment']}, {summary['frames']} frames, {summary['vertices']} vertices; "
            f"penetration peak {100 * (summary['penetration_share_peak'] or 0):.2f} %, "
            f"mean strain {100 * (summary['strain_mean'] or 0):.2f} %, {summary['ms_per_frame'] or 0:.0f} ms/frame"
        )
    return EXIT_OK
