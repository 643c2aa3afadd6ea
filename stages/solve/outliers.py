"""Bad markers: labels whose observations fit no spot near their layout patch.

A marker on another limb than its label says, a left/right swap or a vendor label with another
meaning cannot be followed by the marker's attachment (it may only move over its patch region),
so after the fit its distance to its attached point stays large in most frames, while a marker
on its segment ends within a couple of centimetres (the alignment leaves the real takes' markers
at 7-10 mm median, their worst labels below 25 mm). `find_bad_markers` names the labels whose
median distance over the frames they are seen in is above `threshold`; the solve leaves them out
of the network's input and of every fit, and reports them with that distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ExcludedMarker", "find_bad_markers", "marker_medians", "marker_neighbours"]


@dataclass(frozen=True)
class ExcludedMarker:
    """A marker left out of the fit: its network column, its label and why.

    Attributes:
        column: the network column of the marker.
        median_distance: median over its observed frames of its distance to its attached spot
            on the solved body when it was found [m].
        frames: frames it was observed in.
    """

    column: int
    median_distance: float
    frames: int

    def to_json(self, label: str) -> dict:
        return {"label": label, "median_distance_mm": round(self.median_distance * 1000, 1), "frames": self.frames}


def marker_medians(residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per column the median residual (M,) [m] (NaN where never observed) and the frame count (M,)
    of residuals (N, M) with NaN where not observed."""
    seen = np.isfinite(residuals)
    counts = seen.sum(0)
    medians = np.full(residuals.shape[1], np.nan)
    if (counts > 0).any():  # never-observed columns stay NaN (nanmedian would warn on them)
        medians[counts > 0] = np.nanmedian(np.where(seen, residuals, np.nan)[:, counts > 0], axis=0)
    return medians, counts


def marker_neighbours(dominant: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(M, M) bool: markers whose dominant joints (M,) are the same joint or parent and child in
    the tree `parents` (J,) (-1 for the root)."""
    a, b = dominant[:, None], dominant[None, :]
    parents = np.asarray(parents)
    return (a == b) | (parents[a] == b) | (parents[b] == a)


def find_bad_markers(
    residuals: np.ndarray,
    candidates: np.ndarray,
    threshold: float,
    *,
    min_frames: int = 10,
    ratio: float = 2.0,
    neighbours: np.ndarray | None = None,
    drag_ratio: float = 4.0,
) -> list[ExcludedMarker]:
    """The markers to leave out now (see the module docstring).

    Args:
        residuals: (N, M) distance of each observed marker to its fitted position [m], NaN where
            not observed (or not fitted).
        candidates: (K,) the columns that may be excluded (the take's, not yet excluded).
        threshold: median distance above which a marker is bad [m].
        min_frames: markers seen in fewer frames are never judged (too little evidence).
        ratio: besides the worst bad marker, every one above `ratio` x `threshold` goes at once;
            the others wait for the fit without the worst (a bad marker drags its neighbours).
        neighbours: (M, M) bool, markers on the same or adjacent bones (`marker_neighbours`): a far
            marker beside one picked now that is `drag_ratio` x farther waits too (on the demo take
            with RTOE and RFRM exchanged, RMT5 was dragged 60+ mm by RTOE at ~1 m; excluded with
            it, the foot kept only its heel and ankle and RMT5 never fitted again). Neighbours
            about as far as each other (a swapped pair of wrist markers) go together. None: no
            such rule.
    Returns:
        the markers to exclude, worst first ([] when none is bad).
    """
    medians, counts = marker_medians(residuals)
    judged = [int(c) for c in candidates if counts[c] >= min_frames and medians[c] > threshold]
    if not judged:
        return []
    judged.sort(key=lambda c: -medians[c])
    picked = [judged[0]]
    for c in judged[1:]:
        dragged = neighbours is not None and any(neighbours[c, p] and medians[p] > drag_ratio * medians[c] for p in picked)
        if medians[c] > ratio * threshold and not dragged:
            picked.append(c)
    return [ExcludedMarker(column=c, median_distance=float(medians[c]), frames=int(counts[c])) for c in picked]
