"""Pose corpora of BVH motions: which files, which motion and subject each is, which frames to keep.

    paths = expand_motion_paths(["../shared/data/bvh/cmu", "more/*.bvh.gz", "one.bvh"])
    subject = motion_subject(paths[0])          # "1" for CMU's 01_01.bvh.gz

A corpus argument may name files (`.bvh` or gzip `.bvh.gz`), folders (every BVH in them, sorted) or
glob patterns. A motion's name is its file name without `.bvh` / `.bvh.gz`; its subject comes from a
`SOURCES.tsv` beside the file (a `file` and a `subject` column, as the shared CMU corpus has) or else
from CMU's `SS_TT` naming (`cmu_131_03`, `02_05`). Evaluation holds out whole subjects: a network
never sees another trial of the person it is measured on.
"""

from __future__ import annotations

import csv
import functools
import glob
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["BVH_SUFFIXES", "expand_motion_paths", "leading_rest_frames", "motion_name", "motion_subject"]

BVH_SUFFIXES = (".bvh", ".bvh.gz")

# CMU trial names: subject then trial number, optionally prefixed ("cmu_131_03", "02_05")
_CMU_NAME = re.compile(r"^(?:cmu_)?0*(\d+)_\d+$")


def _is_bvh(path: Path) -> bool:
    return path.name.lower().endswith(BVH_SUFFIXES)


def expand_motion_paths(items: Iterable[str | Path]) -> list[Path]:
    """BVH files named by `items` (files, folders, glob patterns), in order, each once.

    Raises InputError naming an item that matches no BVH file.
    """
    out: list[Path] = []
    for item in items:
        text = str(item)
        path = Path(text)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and _is_bvh(p))
        elif any(ch in text for ch in "*?["):
            found = sorted(Path(p) for p in glob.glob(text) if _is_bvh(Path(p)) and Path(p).is_file())
        else:
            if not path.is_file():
                raise InputError(f"{text}: BVH file not found")
            if not _is_bvh(path):
                raise InputError(f"{text}: not a BVH motion (expected {' or '.join(BVH_SUFFIXES)})")
            found = [path]
        if not found:
            raise InputError(f"{text}: no BVH motions ({' or '.join(BVH_SUFFIXES)}) there")
        out.extend(found)
    return list(dict.fromkeys(out))


def motion_name(path: str | Path) -> str:
    """The motion's name: its file name without `.bvh` / `.bvh.gz` (any case)."""
    name = Path(path).name
    for suffix in sorted(BVH_SUFFIXES, key=len, reverse=True):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return Path(path).stem


@functools.lru_cache(maxsize=64)
def _sources_subjects(folder: Path) -> dict[str, str]:
    """{motion name: subject} from `folder/SOURCES.tsv` ({} when absent or without the columns)."""
    table = folder / "SOURCES.tsv"
    if not table.is_file():
        return {}
    with table.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    out = {}
    for row in rows:
        if row.get("file") and row.get("subject"):
            out[motion_name(row["file"])] = _subject_key(row["subject"])
    return out


def _subject_key(text: str) -> str:
    """A subject column's value as a key: "94 (inferred)" -> "94", "60|61 (salsa partner A; ..)" ->
    "60|61 A" (two dancers of one recording are two subjects)."""
    key = text.split("(")[0].strip()
    partner = re.search(r"partner ([A-Z])\b", text)
    return f"{key} {partner.group(1)}" if partner else key


def motion_subject(path: str | Path) -> str | None:
    """The subject of a motion file (see the module docstring), or None when it cannot be told."""
    path = Path(path)
    name = motion_name(path)
    subject = _sources_subjects(path.resolve().parent).get(name)
    if subject is not None:
        return subject
    match = _CMU_NAME.match(name)
    return match.group(1) if match else None


def leading_rest_frames(local_rotations: np.ndarray, *, jump_ratio: float = 10.0, min_jump: float = 0.3, window: int = 10) -> int:
    """How many first frames are synthetic padding rather than captured motion.

    The cgspeed conversions of the CMU database start with a T-pose frame that no subject
    performed (whole-degree channels, the root unturned), some followed by all-zero frames; the
    Daz-friendly ones with a rest frame. Training on them teaches the network poses that real
    takes never show. The capture starts after the last jump within the first `window` frames:
    a step whose largest joint rotation change is above `min_jump` [rad] and `jump_ratio` times
    the median of the same measure over the motion.

    Args:
        local_rotations: (F, J, 4) xyzw local rotations of the file's own skeleton.
    Returns:
        the number of frames to drop (0 when the motion starts with captured frames).
    """
    if local_rotations.shape[0] < 2 * window:
        return 0
    dots = np.abs(np.sum(local_rotations[1:] * local_rotations[:-1], axis=-1)).clip(max=1.0)
    steps = (2.0 * np.arccos(dots)).max(axis=1)  # (F-1,) largest joint change per frame step
    threshold = max(min_jump, jump_ratio * float(np.median(steps)))
    jumps = np.flatnonzero(steps[:window] > threshold)
    return int(jumps[-1]) + 1 if jumps.size else 0
