"""Markers sliding over the skin: the per-take slide model, and the refinement that follows it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from testdata import shared_file

from pipeline.core.body.forward import global_transforms, rotvec_to_rotmat
from pipeline.core.config import load_config
from stages.solve import skin_sliding
from stages.solve.skin_sliding import MAX_SLIDE, MarkerSlides, dominant_joints, feature_joints, fit_marker_slides, slide_depths, sliding_markers


def _random_poses(parents: np.ndarray, frames: int, seed: int = 0):
    """(F, J, 3, 3) local rotations of random bends (0.5 rad std) and their global rotations."""
    rng = np.random.default_rng(seed)
    J = len(parents)
    local = rotvec_to_rotmat(rng.normal(0.0, 0.5, (frames * J, 3))).reshape(frames, J, 3, 3)
    G = global_transforms(parents, local, np.zeros((J, 3)))
    return local, G[..., :3, :3]


@pytest.mark.parametrize("max_frames", [2000, 600])
def test_slides_of_known_weights_are_recovered(body_model, max_frames):
    """Residuals made by slides that are linear in the child joints' bends (plus 0.5 mm noise)
    are explained by the fitted slides within a millimetre, and they average to zero; fitted on
    every other frame only (`max_frames`), within three millimetres on all of them."""
    parents = np.asarray(body_model.parents)
    names = list(body_model.joint_names)
    dominant = np.array([names.index(n) for n in ("left_shoulder", "spine3", "left_elbow", "spine2")])
    local, global_rot = _random_poses(parents, 1200)
    joints = feature_joints(parents, dominant)
    rng = np.random.default_rng(1)
    features = skin_sliding._features(local, joints)
    truth = MarkerSlides(dominant=dominant, joints=joints, mean=features.mean(0), weights=rng.normal(0.0, 0.0012, (4, features.shape[-1], 3)))
    slides = truth.offsets(local, global_rot)
    assert np.linalg.norm(slides, axis=-1).max() < MAX_SLIDE  # none clamped: the test sees the linear model
    observed = slides + rng.normal(0.0, 0.0005, slides.shape)
    valid = np.ones(slides.shape[:2], dtype=bool)
    valid[::7, 1] = False  # missing samples are not fitted
    fitted = fit_marker_slides(parents, dominant, local, global_rot, observed, valid, ridge=1e-4, max_frames=max_frames)
    error = np.linalg.norm(fitted.offsets(local, global_rot) - slides, axis=-1)
    # fitted on half the frames, the noise weighs twice as much, most where the random bends are
    # largest (each of the 4 x 3 x 18 K weights is fitted on 600 frames)
    worst, typical = (0.001, 0.0003) if max_frames >= 1200 else (0.003, 0.0005)
    assert error.max() < worst and np.median(error) < typical, (error.max(), np.median(error))
    assert np.abs(fitted.offsets(local, global_rot).mean(0)).max() < 0.0005


def test_a_thigh_marker_follows_the_knee_alone(body_model):
    """Residuals of a thigh marker made by the ankle's bends are explained when its slide follows
    two generations, and left alone with the thigh's depth of one (its slides a fifth of their
    size or less, root mean square)."""
    parents = np.asarray(body_model.parents)
    names = list(body_model.joint_names)
    dominant = np.array([names.index("left_hip")])
    local, global_rot = _random_poses(parents, 600, seed=3)
    ankle = names.index("left_ankle")
    # 1 cm per radian-ish of the ankle's bend, in the thigh's frame
    local_slide = 0.01 * (local[:, ankle] - np.eye(3))[:, :, 0]  # (F, 3)
    residual = np.einsum("fab,fb->fa", global_rot[:, dominant[0]], local_slide)[:, None]
    valid = np.ones((600, 1), dtype=bool)
    both = fit_marker_slides(parents, dominant, local, global_rot, residual, valid, ridge=1e-4).offsets(local, global_rot)
    depths = slide_depths(names, dominant)
    assert depths.tolist() == [1]
    knee = fit_marker_slides(parents, dominant, local, global_rot, residual, valid, ridge=1e-4, depths=depths).offsets(local, global_rot)
    # the slides average to zero in the thigh's frame
    centred = np.einsum("fab,fb->fa", global_rot[:, dominant[0]], local_slide - local_slide.mean(0))[:, None]
    assert np.linalg.norm(both - centred, axis=-1).max() < 0.001
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))
    assert rms(knee) < 0.2 * rms(centred), (rms(knee), rms(centred))


def test_slides_are_clamped_and_unseen_markers_do_not_slide(body_model):
    """No slide exceeds MAX_SLIDE however large the residuals; a marker seen in too few frames
    and one whose dominant joint has no children (the head) get none."""
    parents = np.asarray(body_model.parents)
    names = list(body_model.joint_names)
    dominant = np.array([names.index(n) for n in ("left_elbow", "left_shoulder", "head")])
    local, global_rot = _random_poses(parents, 200, seed=2)
    residual = np.random.default_rng(3).normal(0.0, 0.2, (200, 3, 3))
    valid = np.ones((200, 3), dtype=bool)
    valid[10:, 1] = False
    offsets = fit_marker_slides(parents, dominant, local, global_rot, residual, valid).offsets(local, global_rot)
    assert np.linalg.norm(offsets, axis=-1).max() <= MAX_SLIDE + 1e-9
    assert np.abs(offsets[:, 1:]).max() == 0.0


def test_trunk_arm_and_thigh_markers_slide_with_the_bends_at_their_bones_end(solve_body):
    """A shoulder marker slides with the bends below its bone (elbow, wrist), a back marker of the
    upper spine with the neck's, the collars', the head's and the shoulders', a pelvis marker with
    the hips' and the lower spine's alone, a thigh or knee marker with the knee's alone (not the
    ankle's); the shank and foot markers hold the shank's frame and do not slide."""
    names = list(solve_body.model.joint_names)
    labels = list(solve_body.layout.labels)
    dominant = dominant_joints(solve_body.marker_skin_indices.numpy(), solve_body.marker_skin_weights.numpy())
    sliding = dict(zip(labels, sliding_markers(names, dominant)))
    assert all(sliding[l] for l in ("LSHO", "RUPA", "STRN", "C7", "LELB", "LTHI", "RKNE", "LASI", "RPSI"))
    assert not any(sliding[l] for l in ("LSHIN", "RTIB", "LANK", "RHEE"))
    joints = feature_joints(np.asarray(solve_body.parents), dominant, slide_depths(names, dominant))
    features = lambda label: {names[j] for j in joints[labels.index(label)] if j >= 0}
    assert features("LSHO") == {"left_elbow", "left_wrist"}
    assert features("C7") == {"neck", "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder"}
    assert features("LTHI") == features("LKNE") == {"left_knee"}
    assert features("RKNE") == {"right_knee"}
    assert features("LASI") == features("RPSI") == {"left_hip", "right_hip", "spine1"}
    # without depths every marker follows two generations
    assert {names[j] for j in feature_joints(np.asarray(solve_body.parents), dominant)[labels.index("LTHI")] if j >= 0} == {"left_knee", "left_ankle"}


@pytest.mark.shared
@pytest.mark.parametrize("refine_steps", [0, 200])
def test_solve_following_the_slides_fits_a_tennis_serve_closer(shipped_weights, refine_steps):
    """On the first two serves of pig_tennis_serve (real markers, not trained on) the solve that
    follows the markers' slides, feed-forward and refined, leaves a smaller p95 residual than the
    one that does not (whole take, refine 400: 17.8 -> 12.7 mm), the knees staying where the shank
    markers turn about."""
    from stages.ingest import ingest_file
    from stages.solve.inference import solve_markers
    from stages.solve.quality import body_checks

    from pipeline.core.body import load_body_model

    markers = ingest_file(shared_file("c3d/pig_tennis_serve.c3d"), load_config()).markers
    sl = slice(120, 420)
    markers = dataclasses.replace(markers, positions=markers.positions[sl], valid=markers.valid[sl], frame_numbers=markers.frame_numbers[sl])
    p95, knee = {}, {}
    for sliding in (False, True):
        config = load_config(None, [f"solve.skin_sliding={str(sliding).lower()}"])
        result = solve_markers(markers, config, refine_steps=refine_steps)
        p95[sliding] = float(np.nanpercentile(result.residuals, 95))
        model = load_body_model(config.body.model, shape_count=int(result.betas.shape[0]))
        knee[sliding] = body_checks(model, markers, result)["knee_centre_mm"]
    assert p95[True] < 0.9 * p95[False], p95
    assert knee[True] < knee[False] + 3.0, knee
