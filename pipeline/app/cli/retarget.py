"""`pipeline retarget TAKE_DIR|MOTION --rig RIG...`: a solved take (or a motion file) onto rigs.

    pipeline retarget out/cmu_85_02 --rig anny --rig my_character.usd --export bvh
    pipeline retarget walk.bvh --rig anny --out out/walk          # a BVH / UsdSkel motion directly

A take folder is retargeted from its body layer (`body.usdc`, written by the solve stage) into
`retarget_<rig>.usdc` layers beside it, through the runner (`pipeline run TAKE_DIR --only
retarget`: up-to-date check, lock, the root layer recomposed with the rigs; the flags are
`[retarget]` overrides); a motion file writes them into `--out` (default: the
`[output] dir`/<file stem>). Exit 0, or 2 with one line naming what is wrong (e.g. a rig whose
joints cannot be mapped, with the missing core joints listed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from pipeline.core.config import Config
from pipeline.core.errors import EXIT_OK, InputError

__all__ = ["register", "format_table"]


def register(subparsers: Any, add_common_options) -> None:
    parser = subparsers.add_parser(
        "retarget",
        help="retarget a take's solved body (or a BVH / UsdSkel motion) onto other rigs",
        description="Transfer the solved motion onto target rigs (built-in: anny, body; or .bvh / UsdSkel "
        "files) and write retarget_<rig>.usdc per rig, with the mapping, world-direction error and "
        "foot-skating metrics.",
    )
    parser.add_argument("source", metavar="TAKE_DIR|MOTION", help="a take folder with body.usdc, or a .bvh / .usd motion")
    parser.add_argument("--rig", dest="rigs", action="append", metavar="NAME|PATH",
                        help="target rig (repeatable; default: [retarget] rigs)")
    parser.add_argument("--out", metavar="DIR", help="output folder for a motion file (default: [output] dir/<stem>)")
    parser.add_argument("--mapping", metavar="FILE", help="TOML joint-mapping override for the target rig(s)")
    parser.add_argument("--source-mapping", metavar="FILE", help="TOML joint-mapping override for a motion file's skeleton")
    parser.add_argument("--no-clean-feet", action="store_true", help="skip the foot-contact clean-up")
    parser.add_argument("--export", dest="exports", action="append", metavar="FORMAT", help="also write bvh per rig")
    parser.add_argument("--force", action="store_true", help="re-run even when the rig layers are up to date")
    add_common_options(parser)
    parser.set_defaults(handler=handle)


def _config_for(args: argparse.Namespace, config: Config) -> Config:
    """The config with the flags applied: each is a `[retarget]` key."""
    updates: dict[str, Any] = {}
    if args.rigs:
        updates["rigs"] = [r for group in args.rigs for r in group.split(",") if r.strip()]
    if args.mapping:
        updates["mapping_file"] = args.mapping
    if args.no_clean_feet:
        updates["clean_feet"] = False
    if args.exports:
        updates["export"] = list(args.exports)
    return config.replace("retarget", **updates) if updates else config


def handle(args: argparse.Namespace, config: Config) -> int:
    from pipeline.core.take import Take
    from stages.retarget.core import RetargetOptions
    from stages.retarget.stage import check, retarget_file

    from .run import run_one_stage

    config = _config_for(args, config)
    if not config.retarget.rigs:
        raise InputError("no rig given: use --rig NAME|PATH (built-in: anny, body) or set [retarget] rigs")
    source = Path(args.source).expanduser()
    if source.is_dir():
        if args.source_mapping:
            raise InputError("--source-mapping applies to motion files; a take's body needs none")
        run_one_stage(args, source, config, "retarget")
        results = Take.from_directory(source).read_metrics().get("retarget", {})
    elif source.is_file():
        check(config)
        options = RetargetOptions.from_config(config.retarget)
        if args.source_mapping:
            options = dataclasses.replace(options, source_mapping_file=args.source_mapping)
        out_dir = Path(args.out) if args.out else Path(config.output.dir) / source.stem
        results = retarget_file(source, [str(r) for r in config.retarget.rigs], out_dir, options,
                                exports=list(config.retarget.export))
    else:
        raise InputError(f"{source}: no such take folder or motion file")
    if args.json:
        print(json.dumps(results, indent=1, default=str))
    elif not args.quiet:
        print(format_table(results))
    return EXIT_OK


def _num(value: Any, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def format_table(results: dict[str, Any]) -> str:
    """One line per rig: mapped joints, direction error, skating before/after, speed."""
    lines = [f"{'rig':<16} {'mapped':>6} {'dir err deg':>11} {'skate mm/f':>10} {'-> after':>8} {'frames/s':>9}"]
    for name, m in results.items():
        skate = m.get("foot_skating_mm_per_frame", {})
        lines.append(
            f"{name:<16} {m.get('mapped_joints', 0):>6} {_num(m.get('direction_error_deg'), 3):>11} "
            f"{_num(skate.get('before')):>10} {_num(skate.get('after')):>8} {_num(m.get('frames_per_second'), 0):>9}"
        )
    return "\n".join(lines)
