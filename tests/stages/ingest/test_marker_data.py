"""pipeline.core.markers.data.MarkerData: invariants and gap statistics."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.markers.data import MarkerData, longest_runs


def _data(valid: np.ndarray, fps: float = 50.0) -> MarkerData:
    frame_count, marker_count = valid.shape
    return MarkerData(
        labels=tuple(f"M{i}" for i in range(marker_count)), raw_labels=tuple(f"S:M{i}" for i in range(marker_count)),
        positions=np.ones((frame_count, marker_count, 3)), valid=valid,
        frame_numbers=np.arange(frame_count) + 10, fps=fps, marker_set="cmu41",
    )


def test_longest_runs_per_column():
    """Count the longest run of True and the number of runs in each column."""
    mask = np.array([[1, 0, 1], [1, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 1], [1, 0, 0]], dtype=bool)
    longest, count = longest_runs(mask)
    assert longest.tolist() == [3, 0, 3] and count.tolist() == [2, 0, 2]


def test_gap_statistics():
    """Report missing share, longest gap in frames and seconds, and gap count per marker."""
    valid = np.ones((100, 3), dtype=bool)
    valid[10:30, 0] = False
    valid[50:55, 0] = False
    valid[:, 2] = False
    data = _data(valid)
    assert data.missing_share.tolist() == pytest.approx([0.25, 0.0, 1.0])
    assert data.longest_gap_frames.tolist() == [20, 0, 100]
    assert data.longest_gap_seconds.tolist() == pytest.approx([0.4, 0.0, 2.0])
    assert data.gap_count.tolist() == [2, 0, 1]
    assert data.missing_share_total == pytest.approx(1.25 / 3)
    stats = data.gap_stats()
    assert stats["M0"] == {"missing_share": 0.25, "longest_gap_frames": 20, "longest_gap_s": 0.4, "gap_count": 2}


def test_invariants():
    """Zero invalid positions, store float32 read-only arrays, reject inconsistent shapes."""
    valid = np.ones((4, 2), dtype=bool)
    valid[1, 0] = False
    source = np.ones((4, 2, 3), dtype=np.float32)
    data = _data(valid)
    assert data.positions.dtype == np.float32 and (data.positions[1, 0] == 0).all()
    assert not data.positions.flags.writeable and not data.valid.flags.writeable
    assert data.frame_numbers.tolist() == [10, 11, 12, 13] and data.times[0] == pytest.approx(0.2)
    take_length_s = data.duration  # of the recording, not wall time
    assert data.index("M1") == 1 and take_length_s == pytest.approx(0.08)
    kept = MarkerData(labels=("A", "B"), raw_labels=("A", "B"), positions=source, valid=valid,
                      frame_numbers=np.arange(4), fps=10, marker_set="cmu41")
    assert (source == 1).all() and (kept.positions[1, 0] == 0).all()  # the caller's array untouched
    with pytest.raises(KeyError):
        data.index("nope")
    with pytest.raises(ValueError):
        MarkerData(labels=("A",), raw_labels=("A",), positions=np.zeros((4, 2, 3)), valid=valid,
                   frame_numbers=np.arange(4), fps=10, marker_set="cmu41")
    with pytest.raises(ValueError):
        MarkerData(labels=("A", "B"), raw_labels=("A", "B"), positions=np.zeros((4, 2, 3)), valid=valid,
                   frame_numbers=np.arange(3), fps=10, marker_set="cmu41")
