"""Solving a take: result shapes, one shape per take, flags for bad frames, clear errors, no NaN."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pipeline.core.errors import InputError
from pipeline.core.markers.data import MarkerData
from pipeline.core.markers.vocabulary import SET_LABELS
from stages.solve.data import map_take
from stages.solve.alignment import smooth_poses
from stages.solve.inference import SolveOptions, remove_jitter, smoothing_frames, solve_take
from stages.solve.result import FLAG_FEW_MARKERS, FLAG_INTERPOLATED


def _take_from_synthetic(generator, frames=12, set_name="cmu41", seed=0) -> MarkerData:
    """A CMU-labelled MarkerData of a slowly turning synthetic body."""
    from pipeline.core.markers.layout import set_labels_to_superset

    batch = generator.sample(1, np.random.default_rng(seed), set_name=set_name)
    labels = SET_LABELS[set_name]
    to_super = set_labels_to_superset(set_name)
    cols = [generator.body.layout.labels.index(to_super[l]) for l in labels]
    base = batch.markers[0, cols].numpy()
    shift = np.linspace(0, 0.3, frames)[:, None, None] * np.array([1.0, 0.0, 0.0])
    positions = (base[None] + shift).astype(np.float32)
    valid = np.ones(positions.shape[:2], dtype=bool)
    return MarkerData(labels=labels, raw_labels=labels, positions=positions, valid=valid,
                      frame_numbers=np.arange(frames) + 100, fps=60.0, marker_set=set_name)  # fmt: skip


def test_solve_shapes_and_flags(solve_body, generator, small_model):
    """Return per-frame pose, one shape, residuals; flag and interpolate frames with few markers."""
    model = small_model(cascade_count=1)
    model.eval()
    take = _take_from_synthetic(generator)
    valid = take.valid.copy()
    valid[5, 3:] = False  # frame 5 keeps 3 markers
    take = dataclasses.replace(take, valid=valid)
    mapped = map_take(take, solve_body.layout.labels)
    # an untrained network: every marker is far from its spot, none is judged bad
    result = solve_take(model, take, mapped, SolveOptions(min_valid_markers=6, bad_marker_distance=0.0))
    F, M = take.frame_count, take.marker_count
    assert result.local_rotations.shape == (F, 24, 4) and result.translation.shape == (F, 3)
    assert result.betas.shape == (10,)
    assert result.residuals.shape == (F, M) and result.fitted_markers.shape == (F, M, 3)
    assert result.marker_labels == take.labels
    assert np.array_equal(result.frame_numbers, take.frame_numbers)
    np.testing.assert_allclose(np.linalg.norm(result.local_rotations, axis=-1), 1.0, atol=1e-5)
    assert result.flags[5] & FLAG_FEW_MARKERS and result.flags[5] & FLAG_INTERPOLATED
    assert (result.flags[[0, 1, 2, 8]] & FLAG_FEW_MARKERS == 0).all()
    assert np.isnan(result.residuals[5, 3:]).all() and np.isfinite(result.residuals[5, :3]).all()
    for array in (result.local_rotations, result.translation, result.betas, result.fitted_markers):
        assert np.isfinite(array).all()
    metrics = result.metrics()
    assert len(metrics["residual_per_frame"]) == F and metrics["flags"]["few_markers"] == 1
    body_result = result.to_body_result()
    assert body_result.frame_count == F


def solve_synthetic(solve_body, generator, small_model, *options: SolveOptions, frames: int = 6):
    """Solve one small synthetic take with a fresh small network, once per options."""
    model = small_model(cascade_count=1)
    model.eval()
    take = _take_from_synthetic(generator, frames=frames)
    mapped = map_take(take, solve_body.layout.labels)
    return [solve_take(model, take, mapped, o) for o in options]


def test_refinement_lowers_residuals(solve_body, generator, small_model):
    """Fit the markers better after a few refinement steps than the network alone."""
    ff, refined = solve_synthetic(solve_body, generator, small_model, SolveOptions(align_passes=0),
                                  SolveOptions(align_passes=0, refine_steps=20))  # fmt: skip
    assert np.nanmedian(refined.residuals) < np.nanmedian(ff.residuals)


def test_refinement_low_pass_keeps_the_fit_from_shaking_with_the_noise(solve_body, generator, small_model):
    """Per-frame refinement fits every frame's marker noise; the low-pass after each round makes
    the fitted markers shake less than the noisy observed ones, and less than without it."""
    from stages.solve.quality import _shake

    model = small_model(cascade_count=1)
    model.eval()
    take = _take_from_synthetic(generator, frames=24)
    noisy = take.positions + np.random.default_rng(4).normal(0.0, 0.002, take.positions.shape).astype(np.float32)
    take = dataclasses.replace(take, positions=noisy, fps=100.0)
    mapped = map_take(take, solve_body.layout.labels)
    shakes = []
    for smoothing in (0.0, 0.02):
        options = SolveOptions(align_passes=0, refine_steps=60, refine_round_steps=30, refine_smoothing=smoothing,
                               bad_marker_distance=0.0)
        result = solve_take(model, take, mapped, options)
        shakes.append(_shake(take.positions, take.valid, result.fitted_markers)["shake_median"])
    assert shakes[1] < 1.0 and shakes[1] < 0.5 * shakes[0]


def test_bad_inputs_give_clear_errors(solve_body, generator, small_model):
    """Refuse unknown marker sets, weights for other markers and takes without usable frames."""
    model = small_model(cascade_count=1)
    take = _take_from_synthetic(generator, frames=4)
    with pytest.raises(InputError, match="unknown marker set"):
        map_take(dataclasses.replace(take, marker_set="optitrack"), solve_body.layout.labels)
    with pytest.raises(InputError, match="trained for other markers"):
        map_take(take, ("ARIEL", "LCHEECK", "RCHEECK"))
    empty = dataclasses.replace(take, valid=np.zeros_like(take.valid))
    with pytest.raises(InputError, match="no frame has"):
        solve_take(model, empty, map_take(empty, solve_body.layout.labels), SolveOptions())


def test_nan_positions_never_reach_the_output(solve_body, generator, small_model):
    """Treat non-finite samples as missing; keep the output finite."""
    model = small_model(cascade_count=1)
    take = _take_from_synthetic(generator, frames=5)
    positions = take.positions.copy()
    positions[2, :10] = np.nan
    take = MarkerData(labels=take.labels, raw_labels=take.raw_labels, positions=positions, valid=take.valid,
                      frame_numbers=take.frame_numbers, fps=take.fps, marker_set=take.marker_set)  # fmt: skip
    mapped = map_take(take, solve_body.layout.labels)
    result = solve_take(model, take, mapped, SolveOptions())
    assert np.isfinite(result.local_rotations).all() and np.isfinite(result.translation).all()
    assert np.isnan(result.residuals[2, :10]).all()


def test_refine_low_pass_filters_at_low_frame_rates():
    """0.01 s of smoothing at 50 Hz (half a frame) still halves a per-frame noise's shake (the
    second difference the body checks measure); at 120 Hz it is the configured 1.2 frames."""
    assert smoothing_frames(0.01, 120.0) == pytest.approx(1.2) and smoothing_frames(0.0, 50.0) == 0.0
    gen = torch.Generator().manual_seed(0)
    trans = 0.002 * torch.randn(500, 3, generator=gen)
    quats = torch.zeros(500, 24, 4)
    quats[..., 3] = 1
    _, smoothed = smooth_poses(quats, trans, smoothing_frames(0.01, 50.0))
    shake = lambda x: (x[2:] - 2 * x[1:-1] + x[:-2]).norm(dim=-1).median()
    assert shake(smoothed) < 0.5 * shake(trans)


def test_jitter_removal_replaces_a_spike():
    """Replace a one-frame spike of a joint rotation by its neighbours' mean; keep smooth motion."""
    F = 7
    angle = torch.linspace(0, 0.12, F)  # 0.02 rad per frame: smooth
    q = torch.zeros(F, 24, 4)
    q[..., 3] = 1
    q[:, 5, 0], q[:, 5, 3] = torch.sin(angle / 2), torch.cos(angle / 2)
    spiky = q.clone()
    spiky[3, 7] = torch.tensor([0.0, torch.sin(torch.tensor(0.2)), 0.0, torch.cos(torch.tensor(0.2))])  # 0.4 rad jump
    out, changed = remove_jitter(spiky, 0.1)
    assert changed.tolist() == [False, False, False, True, False, False, False]
    torch.testing.assert_close(out[3, 7], q[3, 7], atol=1e-6, rtol=0)
    torch.testing.assert_close(out[:, 5], q[:, 5])
    smooth, changed = remove_jitter(q, 0.1)
    assert not changed.any() and torch.equal(smooth, q)
