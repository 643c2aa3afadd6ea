"""Bad markers: found from their distance to their spot, left out, reported; swapped pairs undone."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline.core.config import load_config
from pipeline.core.markers.data import MarkerData
from stages.solve.outliers import find_bad_markers, marker_medians
from stages.solve.inference import solve_markers


def test_marker_medians_ignore_unseen_columns():
    """Give NaN for a never-observed column and the median and count of the others, without warnings."""
    res = np.array([[0.01, np.nan, 0.5], [0.03, np.nan, np.nan], [0.02, np.nan, 0.7]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        medians, counts = marker_medians(res)
    np.testing.assert_allclose(medians[[0, 2]], [0.02, 0.6])
    assert np.isnan(medians[1]) and counts.tolist() == [3, 0, 2]


def test_find_bad_markers_worst_first_and_far_ones_at_once():
    """Name the worst marker and those beyond twice the threshold; skip rarely seen and non-candidates."""
    rng = np.random.default_rng(0)
    res = rng.uniform(0.002, 0.02, (50, 6))
    res[:, 1] = 0.045  # bad, but below twice the threshold: waits for the fit without the worst
    res[:, 2] = 0.4  # worst
    res[:, 3] = 0.09  # beyond twice: goes with the worst
    res[:45, 4] = np.nan
    res[45:, 4] = 0.5  # seen in 5 frames only
    res[:, 5] = 0.3  # not a candidate
    found = find_bad_markers(res, np.arange(5), 0.03)
    assert [e.column for e in found] == [2, 3]
    assert found[0].median_distance == pytest.approx(0.4) and found[0].frames == 50
    assert find_bad_markers(res[:, [0]], np.array([0]), 0.03) == []


def test_a_marker_dragged_by_a_far_worse_neighbour_waits():
    """Keep a far marker for the next round when a marker on its own or an adjacent bone is 4x
    farther (it was dragged); neighbours about as far as each other go together."""
    from stages.solve.outliers import marker_neighbours

    parents = np.array([-1, 0, 1, 0])  # a chain 0 - 1 - 2 and a second child 3 of the root
    neighbours = marker_neighbours(np.array([2, 1, 3, 2]), parents)  # markers on joints 2, 1, 3, 2
    assert neighbours[0, 1] and neighbours[0, 3] and not neighbours[0, 2] and not neighbours[1, 2]  # siblings are not
    res = np.zeros((50, 4))
    res[:, 0] = 0.9  # worst
    res[:, 1] = 0.07  # dragged: on the parent bone, 13x nearer than the worst
    res[:, 2] = 0.08  # another limb: goes at once
    res[:, 3] = 0.5  # on the worst one's own bone, about as far: goes with it
    found = find_bad_markers(res, np.arange(4), 0.03, neighbours=neighbours)
    assert [e.column for e in found] == [0, 3, 2]
    assert [e.column for e in find_bad_markers(res, np.arange(4), 0.03)] == [0, 3, 2, 1]


def _relabelled(take: MarkerData, *pairs: tuple[str, str]) -> MarkerData:
    """The take with the observations of each label pair exchanged (a labelling error)."""
    positions = take.positions.copy()
    for a, b in pairs:
        ia, ib = take.labels.index(a), take.labels.index(b)
        positions[:, [ia, ib]] = positions[:, [ib, ia]]
    return MarkerData(labels=take.labels, raw_labels=take.labels, positions=positions, valid=take.valid,
                      frame_numbers=take.frame_numbers, fps=take.fps, marker_set=take.marker_set)  # fmt: skip


def test_clean_take_keeps_every_marker(demo_take):
    """Exclude nothing from a correctly labelled take."""
    result = solve_markers(demo_take, load_config())
    assert result.info["excluded_markers"] == [] and result.info["swapped_markers"] == []
    assert np.isfinite(result.residuals).all()


def test_marker_on_another_limb_is_left_out_and_reported(demo_take):
    """Leave out a toe and a forearm marker whose labels were exchanged; fit the rest as if they were absent."""
    config = load_config()
    clean = solve_markers(demo_take, config)
    result = solve_markers(_relabelled(demo_take, ("RTOE", "RFRM")), config)
    excluded = {e["label"]: e for e in result.info["excluded_markers"]}
    assert set(excluded) == {"RTOE", "RFRM"}
    assert all(e["median_distance_mm"] > 200 and e["frames"] == demo_take.frame_count for e in excluded.values())
    cols = [result.marker_labels.index(l) for l in ("RTOE", "RFRM")]
    assert np.isnan(result.residuals[:, cols]).all()
    others = np.delete(result.residuals, cols, axis=1)
    # the others fit about as well as on the clean take (the two bad markers drag nothing)
    assert np.nanmedian(others) < np.nanmedian(clean.residuals) + 0.003
    metrics = result.metrics(per_frame=False)
    assert {e["label"] for e in metrics["excluded_markers"]} == {"RTOE", "RFRM"}
    # off: the bad markers are fitted like the others and drag the fit
    off = solve_markers(_relabelled(demo_take, ("RTOE", "RFRM")), config.replace("solve", bad_marker_mm=0.0))
    assert off.info["excluded_markers"] == [] and np.nanmedian(np.delete(off.residuals, cols, axis=1)) > np.nanmedian(others)


def test_bad_markers_are_left_out_before_the_refinement(demo_take):
    """Find the exchanged markers with refinement on too (its judging rounds after the first keep
    the first round's shape); the refined fit of the others is as good as the clean take's, and so
    is the body: its rest shape within 10 mm of the clean take's at every vertex (5.4 mm; with the
    two markers fitted, not judged, 14.5 mm)."""
    from pipeline.core.body import load_body_model

    config = load_config()
    clean = solve_markers(demo_take, config, refine_steps=40)
    result = solve_markers(_relabelled(demo_take, ("RTOE", "RFRM")), config, refine_steps=40)
    assert {e["label"] for e in result.info["excluded_markers"]} == {"RTOE", "RFRM"}
    cols = [result.marker_labels.index(l) for l in ("RTOE", "RFRM")]
    assert np.nanmedian(np.delete(result.residuals, cols, axis=1)) < np.nanmedian(clean.residuals) + 0.002
    shapedirs = load_body_model(config.body.model).shapedirs[..., : clean.betas.size]  # (V, 3, B)
    moved = np.linalg.norm(shapedirs @ (result.betas - clean.betas), axis=1)  # (V,) [m]
    assert moved.max() < 0.010


def test_left_right_swap_is_undone(demo_take):
    """Find the wrist markers' left/right swap, undo it and fit as well as the correctly labelled take."""
    config = load_config()
    clean = solve_markers(demo_take, config)
    result = solve_markers(_relabelled(demo_take, ("LWRA", "RWRA"), ("LWRB", "RWRB")), config)
    assert sorted(map(sorted, result.info["swapped_markers"])) == [["LWRA", "RWRA"], ["LWRB", "RWRB"]]
    assert result.info["excluded_markers"] == []
    assert np.nanmedian(result.residuals) < np.nanmedian(clean.residuals) + 0.001


def test_run_summary_and_report_name_the_bad_markers(demo_take, tmp_path):
    """Name the excluded markers in the run summary, its text and report.html of a relabelled take."""
    from pipeline.app.demo import write_c3d
    from pipeline.app.runner import format_summary, run_take

    bad = _relabelled(demo_take, ("RTOE", "RFRM"))
    source = write_c3d(tmp_path / "relabelled.c3d", bad.positions, bad.labels, bad.fps)
    summary = run_take(source, tmp_path / "out", load_config(), garment="none")
    assert {"RTOE", "RFRM"} <= set(summary["excluded_markers"])
    assert all(summary["excluded_markers"][l] > 200 for l in ("RTOE", "RFRM"))
    assert "bad markers left out of the fit" in format_summary(summary)
    report = (tmp_path / "out" / "relabelled" / "report.html").read_text()
    assert "Bad markers, left out of the fit" in report and "RFRM" in report
