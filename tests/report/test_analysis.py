"""Report numbers: signed joint angles, residual statistics, heading."""

from __future__ import annotations

import numpy as np

from pipeline.core.body import SMPL_JOINT_NAMES
from pipeline.core.rig.quat import rotvec_to_unitquat
from pipeline.app.report.analysis import heading, joint_angle_curves, summarise_residuals


def test_joint_angles_have_anatomical_signs():
    """Report knee flexion positive for a knee bent backwards and hips out of phase left/right."""
    frames = 40
    phase = np.linspace(0, 2 * np.pi, frames)
    rotvec = np.zeros((frames, 24, 3))
    rotvec[:, SMPL_JOINT_NAMES.index("left_knee"), 0] = 0.8  # +X: the shin swings back
    rotvec[:, SMPL_JOINT_NAMES.index("left_hip"), 0] = -0.5 * np.sin(phase)  # -X: the thigh swings forward
    rotvec[:, SMPL_JOINT_NAMES.index("right_hip"), 0] = 0.5 * np.sin(phase)
    charts = dict(joint_angle_curves(rotvec_to_unitquat(rotvec), SMPL_JOINT_NAMES))
    knees = {line.label: v for line, v in charts["Knee flexion"]}
    hips = {line.label: v for line, v in charts["Hip flexion"]}
    assert np.allclose(knees["left"], np.degrees(0.8)) and np.allclose(knees["right"], 0.0)
    assert np.allclose(hips["left"], -hips["right"]) and hips["left"].max() > 25
    assert set(charts) >= {"Hip flexion", "Knee flexion", "Ankle dorsiflexion", "Shoulder flexion and abduction",
                           "Elbow flexion", "Spine and neck"}


def test_joint_angles_skip_missing_joints():
    """Leave out lines (and charts) of joints the skeleton lacks."""
    names = ("pelvis", "left_knee", "right_knee")
    charts = joint_angle_curves(rotvec_to_unitquat(np.zeros((3, 3, 3))), names)
    assert [title for title, _ in charts] == ["Knee flexion"]


def test_residual_summary_ignores_unobserved_samples():
    """Take statistics over finite samples only; NaN for markers / frames never observed."""
    values = np.array([[0.01, np.nan, 0.03], [0.02, np.nan, np.nan]])
    s = summarise_residuals(values)
    assert np.isnan(s.per_marker_median[1]) and np.isclose(s.per_marker_median[0], 0.015)
    assert np.isclose(s.per_frame_median[1], 0.02)
    assert s.observed == 3 and np.isclose(s.median, 0.02) and np.isclose(s.max, 0.03)


def test_heading_follows_the_root_rotation():
    """Face +Z without a rotation and -X after turning -90 degrees about Y."""
    assert np.allclose(heading(None), [0, 0, 1])
    turned = rotvec_to_unitquat(np.tile([0.0, -np.pi / 2, 0.0], (4, 1)))
    assert np.allclose(heading(turned), [-1, 0, 0], atol=1e-9)


def test_heading_from_pelvis_markers_without_a_body():
    """Face from the back pelvis markers towards the front ones when there is no body."""
    labels = ("LFWT", "RFWT", "LBWT", "RBWT")
    frame = np.array([[0.1, 1.0, 0.1], [-0.1, 1.0, 0.1], [0.1, 1.0, -0.1], [-0.1, 1.0, -0.1]])
    turned = frame @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=float).T  # +Z -> +X
    positions = np.stack([turned, turned])
    positions[0, 2] = np.nan  # a missing sample is ignored
    assert np.allclose(heading(None, labels, positions), [1, 0, 0], atol=1e-9)
