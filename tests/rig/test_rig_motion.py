"""SkeletalMotion: forward kinematics, local/world conversion, slicing and resampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.rig.motion import Skeleton, SkeletalMotion, forward_kinematics, world_to_local_rotations
from pipeline.core.rig.quat import euler_to_unitquat, unitquat_angle


def _chain() -> Skeleton:
    return Skeleton(
        joint_names=("root", "a", "b", "c"),
        parents=np.array([-1, 0, 1, 0]),
        rest_positions=np.array([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0], [0.2, 1.0, 0.0]]),
    )


def test_forward_kinematics_of_a_bent_chain():
    """Rotate the first joint of a chain by 90 degrees about Z and check the child positions."""
    skeleton = _chain()
    local = np.tile([0.0, 0.0, 0.0, 1.0], (1, 4, 1))
    local[0, 1] = euler_to_unitquat(np.array([np.pi / 2]), "Z")
    motion = SkeletalMotion.from_skeleton(skeleton, local, np.array([[1.0, 1.0, 0.0]]), 30.0)
    rot, pos = motion.world()
    assert np.allclose(pos[0, 0], [1.0, 1.0, 0.0])
    assert np.allclose(pos[0, 1], [1.0, 0.5, 0.0])
    assert np.allclose(pos[0, 2], [1.5, 0.5, 0.0])  # (0, -0.5, 0) turned by 90 deg about Z
    assert np.allclose(pos[0, 3], [1.2, 1.0, 0.0])
    assert unitquat_angle(rot[0, 2], local[0, 1]) < 1e-12


def test_world_to_local_inverts_forward_kinematics():
    """Recover random local rotations from the world rotations FK gives."""
    skeleton = _chain()
    local = Rotation.random(20 * 4, random_state=0).as_quat().reshape(20, 4, 4)
    world, _ = forward_kinematics(skeleton.parents, local, skeleton.rest_offsets, np.zeros((20, 3)))
    back = world_to_local_rotations(skeleton.parents, world)
    assert np.max(unitquat_angle(back, local)) < 1e-12


def test_rest_pose_reproduces_rest_positions_and_resampling_keeps_the_ends():
    """Hold the rest pose, then slice and resample a random motion."""
    skeleton = _chain()
    rest = SkeletalMotion.rest(skeleton, 3)
    assert np.allclose(rest.world_positions(), skeleton.rest_positions[None])
    local = Rotation.random(11 * 4, random_state=1).as_quat().reshape(11, 4, 4) * 0.2
    local[..., 3] = 1.0
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    motion = SkeletalMotion.from_skeleton(skeleton, local, np.linspace(0, 1, 11)[:, None] * [1.0, 0.0, 0.0], 100.0)
    half = motion.resampled(50.0)
    assert half.frame_count == 6 and half.fps == 50.0
    assert np.max(unitquat_angle(half.local_rotations[[0, -1]], motion.local_rotations[[0, -1]])) < 1e-9
    assert np.allclose(half.root_translation[-1], [1.0, 0.0, 0.0])
    assert motion.frames(0, None, 2).frame_count == 6


def test_inconsistent_skeletons_are_rejected():
    """Refuse parents after children and mismatched array shapes."""
    with pytest.raises(ValueError, match="parents must come before"):
        Skeleton(("a", "b"), np.array([-1, 2]), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        SkeletalMotion(("a", "b"), np.array([-1, 0]), np.zeros((2, 3)), np.zeros((5, 3, 4)), np.zeros((5, 3)), 30.0)
