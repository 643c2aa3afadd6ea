"""The solve stage's result: one body shape and per-frame pose for a take, plus how well it fits.

Plain numpy data (no torch, no pxr), handed to `usd_out.body.write_body_layer` through
`to_body_result()` and summarised into metrics.json by `metrics()`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FLAG_FEW_MARKERS", "FLAG_INTERPOLATED", "FLAG_JITTER", "FLAG_NAMES", "SolvedTake"]

FLAG_FEW_MARKERS = 1
"""The frame had fewer valid markers than `[solve] min_valid_markers`."""
FLAG_INTERPOLATED = 2
"""The frame's pose was interpolated from its neighbours (it had too few markers)."""
FLAG_JITTER = 4
"""At least one joint rotation of the frame was a spike and was replaced by its neighbours' mean."""
FLAG_NAMES = {FLAG_FEW_MARKERS: "few_markers", FLAG_INTERPOLATED: "interpolated", FLAG_JITTER: "jitter_removed"}


@dataclass(frozen=True, eq=False)
class SolvedTake:
    """A solved take.

    Attributes:
        betas: shape coefficients of the take, (shape_count,).
        local_rotations: xyzw unit quaternions of each joint relative to its parent in the
            world-aligned rest frame (SMPL's convention), (frame_count, joint_count, 4).
        translation: SMPL's `trans` [m], (frame_count, 3): the root joint sits at
            `rest_joints(betas)[0] + translation`.
        fps: frame rate [Hz].
        frame_numbers: the recording's frame numbers, int64, (frame_count,).
        marker_labels: the take's labels that the solver used, (marker_count,).
        fitted_markers: the markers on the solved body (surface point + distance from the skin)
            [m], (frame_count, marker_count, 3).
        residuals: distance from each observed marker to its fitted position [m], NaN where not
            observed, (frame_count, marker_count).
        flags: per-frame bit flags (`FLAG_*`), int32, (frame_count,).
        info: how the take was solved (weights, refinement steps, timings), JSON-ready.
    """

    betas: np.ndarray
    local_rotations: np.ndarray
    translation: np.ndarray
    fps: float
    frame_numbers: np.ndarray
    marker_labels: tuple[str, ...]
    fitted_markers: np.ndarray
    residuals: np.ndarray
    flags: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        F = np.shape(self.local_rotations)[0]
        M = len(self.marker_labels)
        checks = {
            "local_rotations": len(np.shape(self.local_rotations)) == 3 and np.shape(self.local_rotations)[2] == 4,
            "translation": np.shape(self.translation) == (F, 3),
            "frame_numbers": np.shape(self.frame_numbers) == (F,),
            "fitted_markers": np.shape(self.fitted_markers) == (F, M, 3),
            "residuals": np.shape(self.residuals) == (F, M),
            "flags": np.shape(self.flags) == (F,),
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"SolvedTake: {bad[0]} has shape {np.shape(getattr(self, bad[0]))} for {F} frames, {M} markers")

    @property
    def frame_count(self) -> int:
        return int(np.shape(self.local_rotations)[0])

    def to_body_result(self):
        """The `usd_out.body.SolvedBody` the body layer writer takes (this take less flags and info)."""
        from usd_out.body import SolvedBody

        return SolvedBody(
            betas=self.betas,
            local_rotations=self.local_rotations,
            translation=self.translation,
            fps=self.fps,
            frame_numbers=self.frame_numbers,
            marker_labels=self.marker_labels,
            fitted_markers=self.fitted_markers,
            residuals=self.residuals,
        )

    def residual_stats(self) -> dict[str, float]:
        """Median / p95 / mean / max residual [m] over every observed marker sample."""
        from usd_out.body import residual_stats

        return residual_stats(self.residuals)

    def metrics(self, *, per_frame: bool = True) -> dict[str, Any]:
        """The `solve` section of metrics.json (metres; per-frame arrays rounded to 0.1 mm)."""
        from .outliers import marker_medians

        r = self.residuals
        marker_median, _ = marker_medians(r)
        frame_median, _ = marker_medians(r.T)
        out: dict[str, Any] = {
            "frames": self.frame_count,
            "markers": list(self.marker_labels),
            "betas": [round(float(b), 6) for b in self.betas],
            "residual": self.residual_stats(),
            "residual_per_marker_median": {l: _num(v) for l, v in zip(self.marker_labels, marker_median)},
            "flags": {name: int(((self.flags & bit) != 0).sum()) for bit, name in FLAG_NAMES.items()},
            **self.info,
        }
        if per_frame:
            out["frame_numbers"] = [int(f) for f in self.frame_numbers]
            out["residual_per_frame_median"] = [_num(v) for v in frame_median]
            out["residual_per_frame"] = [[_num(v) for v in row] for row in r]
            out["frame_flags"] = [int(f) for f in self.flags]
        return out
def _num(value: float) -> float | None:
    return None if not np.isfinite(value) else round(float(value), 4)
