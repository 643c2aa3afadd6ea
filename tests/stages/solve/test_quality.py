"""The body checks: skin distance, feet against the floor, spots, shake; and what a wrong body shows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.core.config import load_config
from stages.solve.inference import solve_markers
from stages.solve.quality import body_checks, skin_distances


def test_skin_distances_of_points_off_a_cube():
    """Measure points off the faces, edges and corners of a cube exactly."""
    corners = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))])
    points = np.array([[0.5, 0.5, 1.03], [1.02, 0.5, 0.5], [1.03, 1.04, 0.5], [1.01, 1.02, 1.02]])
    expected = [0.03, 0.02, 0.05, np.sqrt(0.01**2 + 0.02**2 + 0.02**2)]
    assert np.allclose(skin_distances(corners, faces, points, candidates=4), expected)


@pytest.fixture(scope="module")
def solved_demo(demo_take):
    """The demo take (the built-in body walking, markers on their layout patches) and its solve."""
    take = demo_take
    from stages.solve.weights import load_weights_cached, weights_for

    config = load_config()
    model, _ = load_weights_cached(weights_for(config.solve.weights, take.marker_set, take.labels), config.body.model)
    return model.body.model, take, solve_markers(take, config)


def test_a_right_body_passes_its_checks(solved_demo):
    """Put the demo's markers ~9.5 mm off the solved skin, its feet on the floor, its fitted
    markers near their layout spots, and name the farthest marker."""
    model, take, result = solved_demo
    checks = body_checks(model, take, result)
    assert 8.0 < checks["skin_median_mm"] < 12.0 and checks["skin_p95_mm"] < 20.0
    assert -20.0 < checks["floor_p05_mm"] < 20.0
    assert checks["spot_max_mm"] < 40.0 and checks["spot_worst"] in take.labels
    assert 0.5 < checks["shake_median"] < 1.5
    # the knees turn near where the body's do: the check reads the solved thigh's error (its frame
    # seen from the hip; 65 mm feed-forward, the thighs 6-7 degrees off the truth, ~0.4 m x angle;
    # 12 mm refined)
    assert checks["knee_centre_mm"] is not None and checks["knee_centre_mm"] < 75.0


def test_a_body_too_small_shows_in_the_skin_distance(solved_demo):
    """A body 2 sd shorter than the solve's, in the same poses, leaves the markers farther off the skin."""
    model, take, result = solved_demo
    betas = result.betas.copy()
    betas[0] -= 2.0
    small = body_checks(model, take, dataclasses.replace(result, betas=betas))
    right = body_checks(model, take, result)
    assert small["skin_median_mm"] > right["skin_median_mm"] + 5.0


def test_a_take_off_the_floor_has_no_floor_check(solved_demo):
    """Leave the floor unchecked for a take whose feet do not stand on y = 0 (the lab's floor is
    elsewhere); the other checks do not move with the take."""
    model, take, result = solved_demo
    up = np.array([0.0, 0.5, 0.0])
    lifted_take = dataclasses.replace(take, positions=(take.positions + up).astype(np.float32))
    lifted = dataclasses.replace(result, translation=result.translation + up, fitted_markers=result.fitted_markers + up)
    checks, right = body_checks(model, lifted_take, lifted), body_checks(model, take, result)
    assert checks["floor_p05_mm"] is None and right["floor_p05_mm"] is not None
    assert checks["skin_median_mm"] == pytest.approx(right["skin_median_mm"], abs=0.05)


def test_markers_the_solve_left_out_do_not_count_in_the_checks(solved_demo):
    """Leave the markers the solve excluded as bad out of the skin and spot checks (they sit where
    no spot of their patch is: they measure where they were put, not the body), naming them by the
    take's labels where the superset's differ (cmu41's LFWT is the superset's LASI)."""
    model, take, result = solved_demo
    moved = ("LFWT", "RFWT", "LBWT", "RBWT", "RBAC")  # superset LASI, RASI, LPSI, RPSI, RSCAP
    cols = [take.labels.index(l) for l in moved]
    positions = take.positions.copy()
    positions[:, cols, 2] += 0.10  # 10 cm off the body, in every frame
    off = dataclasses.replace(take, positions=positions)
    excluded = [{"label": l, "median_distance_mm": 100.0, "frames": take.frame_count} for l in ("LASI", "RASI", "LPSI", "RPSI", "RSCAP")]
    left_out = dataclasses.replace(result, info={**result.info, "excluded_markers": excluded})
    right, counted, uncounted = body_checks(model, take, result), body_checks(model, off, result), body_checks(model, off, left_out)
    assert counted["skin_p95_mm"] > right["skin_p95_mm"] + 30.0
    assert uncounted["skin_p95_mm"] == pytest.approx(right["skin_p95_mm"], abs=3.0)
    assert uncounted["spot_worst"] not in moved
