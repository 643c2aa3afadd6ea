"""The `pipeline` command line.

Each command lives in its own module exposing `register(subparsers)`; the module's handler gets the
parsed arguments and the loaded `Config` and returns an exit status. Errors: `InputError` -> one
line on stderr, exit 2; an OS error about a path (a folder that is a file, a read-only folder)
is bad input too; anything else -> one line, exit 1 (`--debug` shows the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from typing import Sequence

from pipeline import __version__
from pipeline.core.errors import EXIT_INPUT, EXIT_INTERNAL, InputError

__all__ = ["main", "build_parser", "COMMANDS"]

from . import batch, body, demo, eval, garment, info, ingest, markers, report, retarget, run, simulate, train

# Only commands that really work are listed here (and so in `pipeline --help`), in help order.
COMMANDS = (info, body, markers, ingest, run, demo, batch, simulate, garment, retarget, report, train, eval)


def add_common_options(parser: argparse.ArgumentParser) -> None:
    """Options every command takes: config file, overrides, output style."""
    parser.add_argument("--config", metavar="FILE", help="pipeline.toml with keys to change")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
        help="override one config key (repeatable)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars or summaries")
    parser.add_argument("--json", action="store_true", help="print a JSON result on stdout")
    parser.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pipeline",
        description="Open mocap-to-body pipeline: C3D markers in, a solved body, garment and rigs out as USD.",
    )
    parser.add_argument("--version", action="version", version=f"pipeline (mocap-pipeline) {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        command.register(subparsers, add_common_options)
    return parser




def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse itself exits 2 on bad flags
    debug = getattr(args, "debug", False) or bool(os.environ.get("PIPELINE_DEBUG"))
    try:
        from pipeline.core.config import load_config

        config = load_config(getattr(args, "config", None), getattr(args, "overrides", []))
        status = args.handler(args, config)
        return int(status or 0)
    except InputError as err:
        print(f"pipeline {args.command}: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:
        # Output piped into `head` and closed: not an error of ours.
        sys.stderr.close()
        return 0
    except OSError as err:
        # The user's paths (an --out that is a file, a read-only folder, a full disk): bad input.
        where = err.filename if err.filename is not None else ""
        print(f"pipeline {args.command}: error: {where}{': ' if where else ''}{err.strerror or err}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"pipeline {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the one place that turns crashes into exit 1
        if debug:
            traceback.print_exc()
        message = " ".join(f"{type(err).__name__}: {err}".split())
        print(f"pipeline {args.command}: internal error: {message} (PIPELINE_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
