"""Joint-limit table, anatomical frames and quaternion bounds."""

from __future__ import annotations

import numpy as np

from pipeline.core.body.model import SMPL_JOINT_NAMES
from pipeline.core.rig.quat import rotmat_to_unitquat
from stages.solve.limits import (
    _MAIN_CHILD,
    JOINT_LIMITS_DEG,
    _box_rotmats,
    sample_limited_rotmats,
)


def _child_motion(body_model, limits, joint: str, axis: int, degrees: float) -> np.ndarray:
    idx = SMPL_JOINT_NAMES.index(joint)
    child = SMPL_JOINT_NAMES.index(_MAIN_CHILD[joint])
    rest = body_model.rest_joints()
    bone = rest[child] - rest[idx]
    angles = np.zeros(3)
    angles[axis] = np.radians(degrees)
    return _box_rotmats(limits.frames[idx], angles) @ bone - bone


def test_table_covers_every_joint(limits):
    """Give every SMPL joint a range, lower below upper, left joints mirrored on the right."""
    assert limits.ranges.shape == (24, 3, 2)
    assert np.all(limits.ranges[..., 0] < limits.ranges[..., 1])
    for name in JOINT_LIMITS_DEG:
        if name.startswith("left_"):
            l, r = SMPL_JOINT_NAMES.index(name), SMPL_JOINT_NAMES.index("right_" + name[5:])
            np.testing.assert_allclose(limits.ranges[l], limits.ranges[r])


def test_anatomical_signs(body_model, limits):
    """Move the child joints the way the table's comments say."""
    assert _child_motion(body_model, limits, "left_hip", 0, -30)[2] > 0.05  # hip flexion: knee forward
    assert _child_motion(body_model, limits, "right_hip", 0, -30)[2] > 0.05
    assert _child_motion(body_model, limits, "left_knee", 0, 60)[2] < -0.1  # knee flexion: ankle back
    assert _child_motion(body_model, limits, "spine1", 0, 30)[2] > 0.01  # spine flexion: forward
    assert _child_motion(body_model, limits, "left_hip", 2, -30)[0] > 0.05  # left abduction: knee to +X
    assert _child_motion(body_model, limits, "right_hip", 2, -30)[0] < -0.05  # right abduction: knee to -X
    assert _child_motion(body_model, limits, "left_shoulder", 0, 60)[1] > 0.1  # abduction raises the elbow
    assert _child_motion(body_model, limits, "right_shoulder", 0, 60)[1] > 0.1
    assert _child_motion(body_model, limits, "left_elbow", 0, 60)[1] > 0.05  # elbow flexion raises the wrist


def test_bounds_contain_identity_and_samples(limits):
    """Bound the identity and every limit-sampled rotation (unit quaternions, w >= 0)."""
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    assert np.all(limits.lower <= identity + 1e-9) and np.all(identity <= limits.upper + 1e-9)
    R = sample_limited_rotmats(limits, 200, np.random.default_rng(0))
    q = rotmat_to_unitquat(R)
    assert np.all(q >= limits.lower - 0.02) and np.all(q <= limits.upper + 0.02)
    assert np.allclose(R[:, 0], np.eye(3))
    # the knee cannot bend forwards: its bounds exclude a 90 degree hyperextension
    knee = SMPL_JOINT_NAMES.index("left_knee")
    hyper = rotmat_to_unitquat(_box_rotmats(limits.frames[knee], np.radians([-90.0, 0.0, 0.0])))
    assert np.any(hyper < limits.lower[knee] - 1e-3) or np.any(hyper > limits.upper[knee] + 1e-3)
