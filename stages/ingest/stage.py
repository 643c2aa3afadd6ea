"""The ingest stage: a recording (C3D or TRC) -> `markers.usdc` + the `ingest` metrics.

`run(take, config)` is the stage entry the runner calls; `ingest_file` does the reading and
normalising without writing (the CLI uses it to print its summary, tests to check values).
All user-input problems are `InputError`s naming the file, raised before anything is written.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.markers.data import MarkerData
from pipeline.core.take import Take

from .c3d_reader import is_c3d, read_c3d
from .normalise import IngestReport, normalise
from .recording import Recording
from .trc_reader import is_trc, read_trc

__all__ = ["STAGE_NAME", "IngestResult", "read_recording", "ingest_file", "write_result", "run", "provenance_for"]

STAGE_NAME = "ingest"


@dataclass(frozen=True)
class IngestResult:
    """The normalised take and the report of how it was made."""

    markers: MarkerData
    report: IngestReport

    def to_dict(self) -> dict[str, Any]:
        return self.report.to_dict(self.markers)


def read_recording(path: str | os.PathLike) -> Recording:
    """Read a C3D or TRC file (told apart by content, then by suffix) into a `Recording`."""
    source = Path(path)
    try:
        with open(source, "rb") as handle:
            head = handle.read(512)
    except IsADirectoryError:
        raise InputError(f"{source}: is a folder, not a C3D or TRC file") from None
    except OSError as err:
        raise InputError(f"{source}: cannot read ({err.strerror or err})") from None
    if not head:
        raise InputError(f"{source}: empty file, not a C3D or TRC file")
    if is_trc(head) or (source.suffix.lower() == ".trc" and not is_c3d(head)):
        return read_trc(source)
    if is_c3d(head) or source.suffix.lower() == ".c3d":
        return read_c3d(source)
    raise InputError(f"{source}: not a C3D or TRC file")


def ingest_file(path: str | os.PathLike, config: Config) -> IngestResult:
    """Read and normalise one recording with the `[ingest]` and `[markers]` settings.

    Floating-point warnings are silenced: corrupt samples overflow or turn NaN on the way and are
    masked as missing; a warning on stderr would only break the one-line error promise.
    """
    with np.errstate(all="ignore"):
        recording = read_recording(path)
        markers, report = normalise(recording, config.ingest, config.markers)
    return IngestResult(markers, report)


def provenance_for(source: Path, config: Config):
    """The provenance the markers layer records: version, config sections, the file's hash."""
    from usd_out.stage import Provenance, file_hash

    return Provenance.for_config(
        STAGE_NAME, {"ingest": config.ingest, "markers": config.markers}, file_hash(source)
    )


def _check_layer(stage) -> None:
    from usd_out.validate import validate_stage

    problems = validate_stage(stage)
    if problems:
        raise RuntimeError(f"markers layer fails USD validation: {problems[0]}")


def write_result(take: Take, result: IngestResult, config: Config) -> Path:
    """Write the markers layer (validated, atomically) and the metrics section; return the layer."""
    from usd_out.markers import write_markers_layer

    report = result.report
    notes = {
        "reader": report.reader,
        "units": report.units,
        "sourceRate": report.source_rate,
        "sourceFrames": list(report.source_frames),
        "upAxis": report.up.axis,
        "upAxisHow": report.up.how,
        "markerSetDetected": report.set_detected,
        "unknownLabels": list(report.unknown),
        "ignoredLabels": {reason: list(labels) for reason, labels in report.ignored.items()},
    }
    path = write_markers_layer(
        take.layer("markers"),
        result.markers,
        provenance_for(report.source, config),
        custom_data={"ingest": notes},
        check=_check_layer,
    )
    take.write_metrics(STAGE_NAME, result.to_dict())
    return path


def run(take: Take, config: Config) -> Path:
    """Stage entry: ingest `take.source` into `take.layer("markers")`; return the layer's path."""
    if take.source is None:
        raise InputError(f"{take.directory}: the ingest stage needs a recording (.c3d or .trc)")
    return write_result(take, ingest_file(take.source, config), config)
