"""The recording's vertical axis and the rotation into the pipeline frame (Y-up, right-handed).

`--up auto` looks at where the head markers are relative to the feet: the axis along which the
head sits highest above the feet (median over frames where both are seen) is up, with its sign.
Without head and foot markers seen together it assumes +Z, the C3D convention, and says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["UP_CHOICES", "UpAxis", "rotation_to_y_up", "rotate_to_y_up", "detect_up_axis", "choose_up_axis"]

UP_CHOICES = ("auto", "z", "y")

# Rotations (proper, det = +1) taking each signed file axis onto +Y; applied as p' = R @ p.
_ROTATIONS = {
    "+y": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-y": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "+z": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),   # (x, y, z) -> (x, z, -y)
    "-z": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),   # (x, y, z) -> (x, -z, y)
    "+x": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),   # (x, y, z) -> (-y, x, z)
    "-x": ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),   # (x, y, z) -> (y, -x, z)
}

HEAD_LABELS = ("LFHD", "RFHD", "LBHD", "RBHD", "ARIEL")
FOOT_LABELS = ("LHEE", "RHEE", "LTOE", "RTOE", "LANK", "RANK", "LMT1", "RMT1", "LMT5", "RMT5")
_MIN_HEIGHT = 0.5  # [m] head above feet for a confident detection


@dataclass(frozen=True)
class UpAxis:
    """The file's up axis and how it was chosen.

    Attributes:
        axis: signed file axis that points up ("+z", "-y", ...).
        how: "given" (flag or config), "detected" (head above feet) or "assumed" (auto, no evidence).
        detail: one short phrase for the summary.
        head_height: median height of the head above the feet [m] along `axis`, NaN when unknown.
    """

    axis: str
    how: str
    detail: str
    head_height: float = float("nan")

    @property
    def rotation(self) -> np.ndarray:
        return rotation_to_y_up(self.axis)


def rotation_to_y_up(axis: str) -> np.ndarray:
    """3x3 rotation taking the signed file axis `axis` ("+z", ...) onto +Y."""
    return np.asarray(_ROTATIONS[axis], dtype=np.float64)


def rotate_to_y_up(positions: np.ndarray, axis: str, dtype=np.float32) -> np.ndarray:
    """Apply `rotation_to_y_up(axis)` to (..., 3) positions (a signed axis permutation: no matmul)."""
    rotation = rotation_to_y_up(axis)
    out = np.empty(positions.shape, dtype=dtype)
    for row in range(3):
        col = int(np.flatnonzero(rotation[row])[0])
        np.multiply(positions[..., col], rotation[row, col], out=out[..., row], casting="unsafe")
    return out


def _mean_of(positions: np.ndarray, valid: np.ndarray, columns: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame mean of the valid samples of `columns`: (F, 3) and whether any was valid (F,)."""
    pts = positions[:, columns]
    ok = valid[:, columns]
    count = ok.sum(axis=1)
    total = np.where(ok[..., None], pts, 0.0).sum(axis=1)
    return total / np.maximum(count, 1)[:, None], count > 0


def detect_up_axis(positions: np.ndarray, valid: np.ndarray, superset_labels: Sequence[str | None]) -> UpAxis:
    """Detect the up axis from head and foot markers.

    Args:
        positions: marker positions [m] in the file's axes, shape (F, M, 3).
        valid: shape (F, M).
        superset_labels: each marker's canonical superset label (None when it has none), (M,).
    """
    head = [i for i, label in enumerate(superset_labels) if label in HEAD_LABELS]
    feet = [i for i, label in enumerate(superset_labels) if label in FOOT_LABELS]
    if not head or not feet:
        return UpAxis("+z", "assumed", "no head and foot markers: assumed +z, the C3D convention")
    head_mean, head_ok = _mean_of(positions, valid, head)
    feet_mean, feet_ok = _mean_of(positions, valid, feet)
    both = head_ok & feet_ok
    if not both.any():
        return UpAxis("+z", "assumed", "head and feet never seen together: assumed +z, the C3D convention")
    offset = np.median(head_mean[both] - feet_mean[both], axis=0)
    order = np.argsort(-np.abs(offset))
    main, second = offset[order[0]], offset[order[1]]
    if abs(main) < _MIN_HEIGHT or abs(main) < 2.0 * abs(second):
        return UpAxis(
            "+z", "assumed",
            f"head-feet offset {np.round(offset, 2).tolist()} m has no clear vertical: assumed +z",
        )
    axis = ("+" if main > 0 else "-") + "xyz"[order[0]]
    return UpAxis(axis, "detected", f"head {abs(main):.2f} m above the feet along {axis}", float(abs(main)))


def choose_up_axis(
    up: str, positions: np.ndarray, valid: np.ndarray, superset_labels: Sequence[str | None]
) -> UpAxis:
    """The up axis for `--up auto|z|y` (a value outside those is an InputError)."""
    choice = up.strip().lower()
    if choice not in UP_CHOICES:
        raise InputError(f"--up {up!r}: expected one of {', '.join(UP_CHOICES)}")
    if choice == "auto":
        return detect_up_axis(positions, valid, superset_labels)
    return UpAxis(f"+{choice}", "given", f"+{choice} as given")
