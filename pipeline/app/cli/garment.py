"""`pipeline garment fit TAKE_DIR --target PATH --params a,b [--frames A:B] [--iterations N]`.

Fits the take's garment material and size to a target drape with gradients through the Warp cloth
simulation, writes TAKE_DIR/garment_fit.json and re-simulates the take with the fitted values
(garment.usdc, the root layer, the report's "Garment fit" section). Exit 0 on success, 2 with one
line on stderr for bad input (no body layer, unknown parameter, a target that is missing, empty,
NaN, of another topology without --target-frame, or not in metres).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from pipeline.core.config import Config
from pipeline.core.errors import EXIT_OK, InputError

__all__ = ["register"]

DEFAULT_PARAMS = "bend_compliance,areal_density"


def register(subparsers: Any, add_common_options) -> None:
    parser = subparsers.add_parser(
        "garment",
        help="garment tools: fit a garment's material and size to a target drape",
        description="Garment tools on a take folder written by `pipeline run`.",
    )
    commands = parser.add_subparsers(dest="garment_command", metavar="COMMAND", required=True)
    fit = commands.add_parser(
        "fit",
        help="fit material and size to a target drape (gradients through the cloth), then re-simulate",
        description="Fit the take's garment material (compliances, areal density, damping, air drag, friction) "
        "and size (garment_ease) to a target: a time-sampled garment mesh in USD of the same topology, a folder "
        "of per-frame .obj/.ply meshes (the number in each name is the output frame), or one mesh or point cloud "
        "at one output frame (--target-frame; another topology: chamfer loss). Writes TAKE_DIR/garment_fit.json "
        "and re-simulates the take with the fitted values.",
    )
    fit.add_argument("take_dir", metavar="TAKE_DIR", help="a take folder written by `pipeline run` (holds body.usdc)")
    fit.add_argument("--target", required=True, metavar="PATH", help="target drape: .usd*, a folder of .obj/.ply, or one mesh")
    fit.add_argument("--params", default=DEFAULT_PARAMS, metavar="A,B",
                     help=f"parameters to fit (default {DEFAULT_PARAMS}); any of stretch_compliance, shear_compliance, "
                     "bend_compliance, areal_density, damping, friction, air_drag, garment_ease")
    fit.add_argument("--frames", metavar="A:B", help="output frames of the target to fit (B inclusive; default: all)")
    fit.add_argument("--target-frame", type=int, metavar="F", help="the output frame of a single target mesh or point cloud")
    fit.add_argument("--iterations", type=int, default=30, metavar="N", help="gradient steps (default 30)")
    fit.add_argument("--step", type=float, default=0.3, metavar="SIZE",
                     help="first trust radius of the optimiser, in decades (log parameters) / cm (ease) (default 0.3)")
    fit.add_argument("--garment", metavar="NAME|PATH", help="the take's garment, if not [simulate] garment")
    fit.add_argument("--no-resimulate", action="store_true", help="only fit: leave garment.usdc as it is")
    add_common_options(fit)
    fit.set_defaults(handler=_handle, force=True)


def _handle(args: argparse.Namespace, config: Config) -> int:
    from pathlib import Path

    from pipeline.app.garment_fit import fit_take_garment, parse_frames
    from stages.simulate.fit import parse_params

    from .run import run_one_stage

    take_dir = Path(args.take_dir)
    if not take_dir.is_dir():
        raise InputError(f"{take_dir}: no such take folder")
    params = parse_params(args.params)
    frames = parse_frames(args.frames)
    if args.garment is not None:
        config = config.replace("simulate", garment=args.garment.strip())
    show = not (args.quiet or args.json)
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=args.iterations, desc="garment fit", unit="step", file=sys.stderr, disable=None,
                   dynamic_ncols=True)

    def progress(step: int, total: int, loss: float) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3g} mm^2")
            bar.write(f"step {step}/{total}: loss {loss:.4g} mm^2 (rms {loss ** 0.5:.2f} mm)", file=sys.stdout)

    def resimulate(fitted: Config) -> None:
        run_one_stage(args, take_dir, fitted, "simulate")

    try:
        summary = fit_take_garment(take_dir, config, args.target, params, frames=frames, iterations=args.iterations,
                                   target_frame=args.target_frame, step=args.step, progress=progress,
                                   resimulate=None if args.no_resimulate else resimulate)
    finally:
        if bar is not None:
            bar.close()
    if config.output.report:  # the report's "Garment fit" section and the re-simulated garment
        from pipeline.app.report import write_report

        summary["report"] = str(write_report(take_dir))
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        values = ", ".join(f"{k} = {v:.4g}" for k, v in summary["params"].items())
        distance = summary["distance_rms_mm"]
        print(f"{summary['fit_file']}: {values}; distance to the target {distance['before']:.2f} -> "
              f"{distance['after']:.2f} mm rms ({summary['loss_kind']}), {summary['seconds']:.0f} s")
        sets = " ".join(f"--set simulate.{k}={v:.6g}" for k, v in summary["settings"]["simulate"].items())
        print(f"reuse: {sets}")
    return EXIT_OK
