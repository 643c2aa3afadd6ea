"""TRC (Motion Analysis / OpenSim marker text format) reading.

    PathFileType  4  (X/Y/Z)  take.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    120  120  810  41  mm  120  1  810
    Frame#  Time  LFHD        RFHD  ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    <blank>
    1  0.000  ...

Fields are tab-separated (whitespace accepted in the header); a missing sample is an empty field,
NaN, or a short row. Frame numbers come from the Frame# column, as the file writes them.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from pipeline.core.errors import InputError

from .recording import Recording, unit_to_metres

__all__ = ["read_trc", "is_trc"]


def is_trc(head: bytes) -> bool:
    """Whether a file's first bytes look like a TRC header."""
    return head.lstrip(b"\xef\xbb\xbf \t").startswith(b"PathFileType")


def _fields(line: str) -> list[str]:
    parts = line.rstrip("\r\n").split("\t")
    return parts if len(parts) > 1 else line.split()


def _number(text: str) -> float:
    text = text.strip()
    return float(text) if text else math.nan


def read_trc(path: str | os.PathLike) -> Recording:
    """Read a TRC file into a `Recording` (positions in the file's units and axes).

    Raises InputError naming the file for a malformed header, zero frames, too few data rows
    (truncated) or a field that is not a number.
    """
    source = Path(path)
    try:
        text = source.read_bytes().decode("utf-8-sig", errors="replace")
    except IsADirectoryError:
        raise InputError(f"{source}: is a folder, not a TRC file") from None
    except OSError as err:
        raise InputError(f"{source}: cannot read ({err.strerror or err})") from None
    lines = text.split("\n")
    if len(lines) < 5 or not lines[0].lstrip().startswith("PathFileType"):
        raise InputError(f"{source}: not a TRC file (no PathFileType header)")
    keys = [k.strip() for k in _fields(lines[1])]
    values = [v.strip() for v in _fields(lines[2])]
    header = dict(zip(keys, values, strict=False))  # trailing header fields may be blank
    try:
        rate = float(header.get("DataRate") or header.get("CameraRate") or "nan")
        frame_count = int(float(header["NumFrames"]))
        marker_count = int(float(header["NumMarkers"]))
    except (KeyError, ValueError):
        raise InputError(f"{source}: malformed TRC header (needs DataRate, NumFrames, NumMarkers)") from None
    if not (math.isfinite(rate) and 0.01 <= rate <= 1e5):
        raise InputError(f"{source}: implausible frame rate {rate!r} Hz in the TRC header")
    if frame_count <= 0:
        raise InputError(f"{source}: the TRC file has zero frames")
    if marker_count <= 0:
        raise InputError(f"{source}: the TRC file has no markers")
    units, metres = unit_to_metres(header.get("Units", ""), source, "the TRC header's Units")

    names = [n.strip() for n in lines[3].rstrip("\r\n").split("\t")[2:]]
    labels = [n for n in names if n]
    if len(labels) < marker_count:
        labels = [n for n in lines[3].split()[2:]]
    if len(labels) < marker_count:
        raise InputError(f"{source}: TRC header names {len(labels)} markers, NumMarkers says {marker_count}")
    labels = labels[:marker_count]

    rows = [line for line in lines[5:] if line.strip()]
    if len(rows) < frame_count:
        raise InputError(f"{source}: truncated TRC file ({len(rows)} of {frame_count} frames present)")
    rows = rows[:frame_count]
    width = 2 + 3 * marker_count
    table = np.full((frame_count, width), np.nan)
    try:
        for r, line in enumerate(rows):
            parts = _fields(line)[:width]
            table[r, : len(parts)] = [_number(p) for p in parts]
    except ValueError as err:
        raise InputError(f"{source}: TRC data row {r + 1} has a field that is not a number ({err})") from None
    frame_column = table[:, 0]
    if not np.isfinite(frame_column).all():
        raise InputError(f"{source}: TRC data has rows without a frame number")
    frame_numbers = frame_column.astype(np.int64)
    if frame_numbers.size > 1 and not np.all(np.diff(frame_numbers) > 0):
        raise InputError(f"{source}: TRC frame numbers do not increase")
    positions = table[:, 2:].reshape(frame_count, marker_count, 3)
    missing = ~np.isfinite(positions).all(axis=2)
    return Recording(
        path=source,
        labels=tuple(labels),
        positions=positions,
        missing=missing,
        frame_numbers=frame_numbers,
        rate=rate,
        units=units,
        metres_per_unit=metres,
        reader="trc",
    )
