"""The in-memory take: labelled marker trajectories with a validity mask.

Conventions: metres and seconds, the pipeline frame (Y-up, +Z forward, right-handed). A sample
that the recording does not have (occlusion, gap, residual < 0) is `valid == False`; its position
is 0 in memory and must not be used. Gaps are never filled here.

Frame numbers are the recording's own (a C3D whose first frame is 306 starts at 306); the time of
frame `n` is `n / fps` seconds, and the USD layers use the frame number as the time code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["MarkerData", "longest_runs"]


def longest_runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longest run of True and number of runs, per column.

    Args:
        mask: bool, shape (frame_count, column_count).

    Returns:
        (longest, count): int arrays of shape (column_count,), in frames.
    """
    mask = np.asarray(mask, dtype=bool)
    frame_count, column_count = mask.shape
    padded = np.zeros((frame_count + 2, column_count), dtype=np.int8)
    padded[1:-1] = mask
    edges = np.diff(padded, axis=0)  # +1 where a run starts, -1 one past its end
    longest = np.zeros(column_count, dtype=np.int64)
    count = np.zeros(column_count, dtype=np.int64)
    starts_f, starts_c = np.nonzero(edges == 1)
    ends_f, ends_c = np.nonzero(edges == -1)
    if starts_f.size:
        # nonzero() walks row-major; order the runs by column, then by frame, to pair them up.
        order_s = np.lexsort((starts_f, starts_c))
        order_e = np.lexsort((ends_f, ends_c))
        lengths = ends_f[order_e] - starts_f[order_s]
        columns = starts_c[order_s]
        np.maximum.at(longest, columns, lengths)
        np.add.at(count, columns, 1)
    return longest, count


@dataclass(frozen=True, eq=False)
class MarkerData:
    """One take's markers after ingest.

    Attributes:
        labels: labels of the marker set (`"LFHD"`, ...), shape (marker_count,).
        raw_labels: the labels as the file wrote them (`"Male:LFHD"`), shape (marker_count,).
        positions: marker positions [m], Y-up, float32, shape (frame_count, marker_count, 3);
            0 where `valid` is False.
        valid: whether the recording has the sample, bool, shape (frame_count, marker_count).
        frame_numbers: the recording's frame numbers at `fps`, int64, shape (frame_count,).
        fps: frame rate [Hz].
        marker_set: the marker set the labels belong to (cmu41, pig39, mosh, superset).
        source: the recording this came from.
        subject: the subject's name (the label prefix), "" when the file has none.
    """

    labels: tuple[str, ...]
    raw_labels: tuple[str, ...]
    positions: np.ndarray
    valid: np.ndarray
    frame_numbers: np.ndarray
    fps: float
    marker_set: str
    source: Path | None = None
    subject: str = ""
    _stats: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        positions = np.ascontiguousarray(self.positions, dtype=np.float32)
        valid = np.ascontiguousarray(self.valid, dtype=bool)
        frame_numbers = np.ascontiguousarray(self.frame_numbers, dtype=np.int64)
        frame_count, marker_count = valid.shape if valid.ndim == 2 else (-1, -1)
        if positions.shape != (frame_count, marker_count, 3):
            raise ValueError(f"positions {positions.shape} and valid {valid.shape} disagree")
        if frame_numbers.shape != (frame_count,):
            raise ValueError(f"frame_numbers {frame_numbers.shape}, expected ({frame_count},)")
        if len(self.labels) != marker_count or len(self.raw_labels) != marker_count:
            raise ValueError(f"{len(self.labels)} labels / {len(self.raw_labels)} raw labels for {marker_count} markers")
        if not valid.all():
            positions = positions.copy() if positions is self.positions else positions
            positions[~valid] = 0.0
        for name, value in (("positions", positions), ("valid", valid), ("frame_numbers", frame_numbers)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "labels", tuple(self.labels))
        object.__setattr__(self, "raw_labels", tuple(self.raw_labels))
        object.__setattr__(self, "fps", float(self.fps))
        if self.source is not None:
            object.__setattr__(self, "source", Path(self.source))

    @property
    def frame_count(self) -> int:
        return int(self.valid.shape[0])

    @property
    def marker_count(self) -> int:
        return int(self.valid.shape[1])

    @property
    def times(self) -> np.ndarray:
        """Time of each frame [s] (`frame_numbers / fps`), shape (frame_count,)."""
        return self.frame_numbers / self.fps

    @property
    def duration(self) -> float:
        """Time from the first to one frame past the last [s]."""
        return self.frame_count / self.fps

    def index(self, label: str) -> int:
        """Column of a set label; KeyError when the take does not have it."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise KeyError(label) from None

    # Derived statistics (computed once; the arrays are read-only).

    def _runs(self) -> tuple[np.ndarray, np.ndarray]:
        if "runs" not in self._stats:
            self._stats["runs"] = longest_runs(~self.valid)
        return self._stats["runs"]

    @property
    def missing_share(self) -> np.ndarray:
        """Share of frames without a sample, per marker, float64, shape (marker_count,)."""
        if self.frame_count == 0:
            return np.ones(self.marker_count)
        return 1.0 - self.valid.mean(axis=0)

    @property
    def missing_share_total(self) -> float:
        """Share of all (frame, marker) samples that are missing."""
        return float(1.0 - self.valid.mean()) if self.valid.size else 1.0

    @property
    def longest_gap_frames(self) -> np.ndarray:
        """Longest run of missing frames, per marker, shape (marker_count,)."""
        return self._runs()[0]

    @property
    def longest_gap_seconds(self) -> np.ndarray:
        """Longest run of missing frames [s], per marker, shape (marker_count,)."""
        return self._runs()[0] / self.fps

    @property
    def gap_count(self) -> np.ndarray:
        """Number of separate gaps, per marker, shape (marker_count,)."""
        return self._runs()[1]

    def gap_stats(self) -> dict[str, dict[str, float | int]]:
        """Per-marker gap statistics keyed by set label (JSON-ready)."""
        share, longest, count = self.missing_share, self.longest_gap_frames, self.gap_count
        return {
            label: {
                "missing_share": round(float(share[i]), 6),
                "longest_gap_frames": int(longest[i]),
                "longest_gap_s": round(float(longest[i]) / self.fps, 6),
                "gap_count": int(count[i]),
            }
            for i, label in enumerate(self.labels)
        }
