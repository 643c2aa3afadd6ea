"""The head's turn that the calibrated spots take over, handed back to the pose (`spot_gauge`)."""

from __future__ import annotations

import math

import numpy as np
import torch

from stages.solve.attachments import Attachments, calibrate_attachments, fitted_markers, patch_regions, residuals
from stages.solve.skin_sliding import dominant_joints
from stages.solve.spot_gauge import MAX_ANGLE, _clamped, hand_back, spot_rotation, spot_rotations
from warp_kernels.rotations import rotvec_to_rotmat, rotvec_to_unitquat, unitquat_multiply


def _angle(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


def test_the_rotation_about_a_pivot_is_recovered_and_clamped():
    """Points turned about a pivot (not their centroid) give back that turn; a larger turn than
    `MAX_ANGLE` keeps its axis and is clamped to it."""
    rng = np.random.default_rng(0)
    pivot = np.array([0.1, 1.5, -0.2])
    points = pivot + rng.normal(0.0, 0.08, (5, 3))
    R = rotvec_to_rotmat(torch.tensor([[0.1, -0.2, 0.15]], dtype=torch.float64))[0].numpy()
    found = spot_rotation(pivot, points, pivot + (points - pivot) @ R.T)
    assert np.allclose(found, R, atol=1e-9)
    assert np.allclose(spot_rotation(pivot, points, points), np.eye(3), atol=1e-9)
    big = rotvec_to_rotmat(torch.tensor([[0.0, 1.2, 0.0]], dtype=torch.float64))[0].numpy()
    clamped = _clamped(big, MAX_ANGLE)
    assert math.isclose(_angle(clamped), MAX_ANGLE, rel_tol=1e-6)
    assert np.allclose(clamped @ np.array([0.0, 1.0, 0.0]), [0.0, 1.0, 0.0])  # same axis


def test_a_head_turn_the_spots_absorbed_goes_back_to_the_pose(solve_body, demo_walk):
    """Markers at their layout spots on the demo walk; the solved head turned 12 degrees off. The
    calibration moves the head markers' spots with the turn (their residual stays under a few
    mm: the markers cannot tell); handing the spots' turn back to the pose puts the head within
    1.5 degrees of the truth (1.1 measured with the back head markers over the occiput, under 1
    with them level), and the spots back on the layout's."""
    body = solve_body
    names = list(body.model.joint_names)
    head = names.index("head")
    quats = torch.as_tensor(demo_walk.local_rotations[::6], dtype=torch.float32)
    N = quats.shape[0]
    trans = torch.as_tensor(demo_walk.translation[::6], dtype=torch.float32)
    betas = torch.zeros(body.shape_count)
    faces = body.model.faces
    spot = body.median_vertex.numpy()
    tri = np.array([faces[np.flatnonzero((faces == v).any(1))[0]] for v in spot])
    bary = (tri == spot[:, None]).astype(np.float32)
    layout = Attachments(torch.as_tensor(tri), torch.as_tensor(bary), body.distance_from_skin.clone())
    with torch.no_grad():
        observed = fitted_markers(body, betas, body.pose(quats, betas.expand(N, -1), trans), layout)
    valid = torch.ones(observed.shape[:2], dtype=torch.bool)

    turn = rotvec_to_unitquat(torch.tensor([0.0, math.radians(12.0), 0.0]))
    off = quats.clone()
    off[:, head] = unitquat_multiply(off[:, head], turn.expand(N, 4))
    regions = patch_regions(body.model, body.layout)
    absorbed = calibrate_attachments(body, betas, body.pose(off, betas.expand(N, -1), trans), observed, valid, regions)
    dominant = dominant_joints(body.marker_skin_indices.numpy(), body.marker_skin_weights.numpy())
    head_markers = np.flatnonzero(dominant == head)
    assert head_markers.size >= 3
    with torch.no_grad():
        res = residuals(observed, valid, fitted_markers(body, betas, body.pose(off, betas.expand(N, -1), trans), absorbed))
    assert float(res[:, head_markers].median()) < 0.004

    turns = spot_rotations(body, betas, absorbed, np.ones(body.marker_count, bool), dominant)
    assert set(turns) == {head}
    assert math.isclose(_angle(turns[head]), math.radians(12.0), abs_tol=math.radians(1.5))
    back = hand_back(off, turns)
    with torch.no_grad():
        truth_rot = body.pose(quats, betas.expand(N, -1), trans).transforms[:, head, :3, :3]
        back_rot = body.pose(back, betas.expand(N, -1), trans).transforms[:, head, :3, :3]
    errors = [_angle(m) for m in (truth_rot.transpose(-1, -2) @ back_rot).double().numpy()]
    assert max(errors) < math.radians(1.5), np.degrees(errors)
    again = calibrate_attachments(body, betas, body.pose(back, betas.expand(N, -1), trans), observed, valid, regions)
    assert _angle(spot_rotations(body, betas, again, np.ones(body.marker_count, bool), dominant)[head]) < math.radians(1.0)
