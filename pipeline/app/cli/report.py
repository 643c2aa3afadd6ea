"""`pipeline report PATH`: write a take's report.html, or a batch folder's batch.html."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.core.config import Config
from pipeline.core.errors import InputError


def _is_batch(path: Path) -> bool:
    """A batch folder: has batch.json, or holds take folders rather than layers of its own."""
    if (path / "batch.json").is_file():
        return True
    own = (path / "metrics.json").is_file() or any(path.glob("*.usdc"))
    return not own and any(
        child.is_dir() and ((child / "metrics.json").is_file() or any(child.glob("*.usdc"))) for child in path.iterdir()
    )


def handle(args, config: Config) -> int:
    from pipeline.app.report import ReportOptions, write_batch_report, write_report

    path = Path(args.path)
    if not path.is_dir():
        raise InputError(f"{path}: no such folder (give a take folder DIR/<take>/ or a batch folder DIR/)")
    if args.frames < 1 or args.gif_frames < 0:
        raise InputError(f"--frames {args.frames} / --gif-frames {args.gif_frames}: expected >= 1 and >= 0")
    options = ReportOptions(sheet_frames=args.frames, gif_frames=args.gif_frames)
    batch = args.batch or _is_batch(path)
    written = write_batch_report(path, options=options) if batch else write_report(path, options)
    if args.json:
        print(json.dumps({"report": str(written), "kind": "batch" if batch else "take"}))
    elif not args.quiet:
        print(f"{'batch' if batch else 'take'} report: {written}")
    return 0


def register(subparsers, add_common_options) -> None:
    parser = subparsers.add_parser(
        "report", help="write report.html for a take folder (or batch.html for a batch folder)",
        description="Write a self-contained HTML report (plots, preview renders) for a take folder "
                    "written by `pipeline run`, or a batch.html linking every take of a batch folder.",
    )
    parser.add_argument("path", metavar="TAKE_DIR", help="a take folder DIR/<take>/, or a batch folder DIR/")
    parser.add_argument("--batch", action="store_true", help="treat PATH as a batch folder (detected otherwise)")
    parser.add_argument("--frames", type=int, default=6, metavar="N", help="frames on the contact sheet (default 6)")
    parser.add_argument("--gif-frames", type=int, default=30, metavar="N",
                        help="frames of the animated preview, 0 for none (default 30)")
    add_common_options(parser)
    parser.set_defaults(handler=handle)
