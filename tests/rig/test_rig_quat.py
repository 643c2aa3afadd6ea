"""Quaternion and Euler conversions of pipeline.core.rig.quat against scipy's independent implementation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.body.forward import rotvec_to_rotmat
from pipeline.core.rig.quat import (
    euler_to_unitquat,
    rotmat_to_unitquat,
    rotvec_to_unitquat,
    unitquat_angle,
    unitquat_from_two_vectors,
    unitquat_multiply,
    unitquat_nlerp,
    unitquat_rotate,
    unitquat_slerp,
    unitquat_to_euler,
    unitquat_to_rotmat,
    unitquat_to_rotvec,
    unitquat_twist_angle,
)

ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


@pytest.mark.parametrize("axes", ORDERS)
def test_euler_matches_scipy_intrinsic(axes):
    """Compose Euler angles as BVH does (intrinsic, listed order) like scipy's uppercase orders."""
    angles = np.random.default_rng(0).uniform(-np.pi, np.pi, (200, 3))
    ours = euler_to_unitquat(angles, axes)
    ref = Rotation.from_euler(axes, angles).as_quat()
    assert np.max(unitquat_angle(ours, ref)) < 1e-12


@pytest.mark.parametrize("axes", ORDERS)
def test_euler_decomposition_round_trips_also_at_gimbal_lock(axes):
    """Decompose back to the principal angles, and to an equivalent rotation at the lock."""
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, (200, 3))
    angles[:, 1] *= 0.49
    back = unitquat_to_euler(euler_to_unitquat(angles, axes), axes)
    assert np.max(np.abs(back - angles)) < 1e-10
    for middle in (np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-9):
        locked = angles.copy()
        locked[:, 1] = middle
        q = euler_to_unitquat(locked, axes)
        assert np.max(unitquat_angle(euler_to_unitquat(unitquat_to_euler(q, axes), axes), q)) < 1e-9


def test_continuous_euler_unwraps_without_jumps():
    """Pick, frame after frame, the equivalent angles nearest the previous ones."""
    t = np.linspace(0.0, 6.0 * np.pi, 500)
    angles = np.stack((t, 0.3 * np.sin(t) + 1.2, -0.7 * t), axis=-1)
    back = unitquat_to_euler(euler_to_unitquat(angles, "ZXY"), "ZXY", continuous=True)
    assert np.max(np.abs(back - angles)) < 1e-9
    principal = unitquat_to_euler(euler_to_unitquat(angles, "ZXY"), "ZXY")
    assert np.max(np.abs(np.diff(principal[:, 0]))) > np.pi  # the principal branch does jump


def test_fewer_axes_decompose_exactly():
    """One- and two-axis channel sets read back their own angles."""
    rng = np.random.default_rng(2)
    one = rng.uniform(-3.0, 3.0, (20, 1))
    two = rng.uniform(-1.4, 1.4, (20, 2))
    assert np.max(np.abs(unitquat_to_euler(euler_to_unitquat(one, "Y"), "Y") - one)) < 1e-12
    assert np.max(np.abs(unitquat_to_euler(euler_to_unitquat(two, "ZX"), "ZX") - two)) < 1e-12


def test_matrix_rotvec_product_and_rotation_agree_with_scipy():
    """Match scipy for matrices, rotation vectors, products and rotating vectors."""
    R = Rotation.random(100, random_state=3)
    q = R.as_quat()
    v = np.random.default_rng(4).normal(size=(100, 3))
    assert np.max(np.abs(unitquat_to_rotmat(q) - R.as_matrix())) < 1e-12
    assert np.max(unitquat_angle(rotmat_to_unitquat(R.as_matrix()), q)) < 1e-12
    assert np.max(unitquat_angle(rotvec_to_unitquat(R.as_rotvec()), q)) < 1e-12
    assert np.max(np.abs(unitquat_to_rotvec(q) - R.as_rotvec())) < 1e-10
    assert np.max(np.abs(unitquat_rotate(q, v) - R.apply(v))) < 1e-12
    assert np.max(unitquat_angle(unitquat_multiply(q[:50], q[50:]), (R[:50] * R[50:]).as_quat())) < 1e-12
    assert np.max(np.abs(rotvec_to_rotmat(R.as_rotvec()) - R.as_matrix())) < 1e-12


def test_leading_axes_keep_their_shape():
    """(F, J, 4) in, (F, J, ...) out, also for the helpers that call scipy on a flat array; (4,) too."""
    q = Rotation.random(12, random_state=7).as_quat().reshape(3, 4, 4)
    assert unitquat_to_rotmat(q).shape == (3, 4, 3, 3) and unitquat_to_rotmat(q[0, 0]).shape == (3, 3)
    assert rotvec_to_unitquat(unitquat_to_rotvec(q)).shape == (3, 4, 4)
    assert rotvec_to_rotmat(np.zeros((3, 4, 3))).shape == (3, 4, 3, 3)
    assert np.allclose(unitquat_to_rotmat(q)[1, 2], Rotation.from_quat(q[1, 2]).as_matrix(), atol=1e-12)


def test_two_vector_rotation_and_slerp():
    """Turn a onto b (also when opposite or degenerate); slerp ends at both inputs."""
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    r = unitquat_rotate(unitquat_from_two_vectors(a, b), a)
    assert np.allclose(r / np.linalg.norm(r, axis=1, keepdims=True), b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-12)
    flip = unitquat_from_two_vectors([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    assert np.allclose(unitquat_rotate(flip, [1.0, 0.0, 0.0]), [-1.0, 0.0, 0.0], atol=1e-12)
    assert np.allclose(unitquat_from_two_vectors([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]), [0, 0, 0, 1])
    qa, qb = Rotation.random(2, random_state=6).as_quat()
    assert unitquat_angle(unitquat_slerp(qa, qb, 0.0), qa) < 1e-9
    assert unitquat_angle(unitquat_slerp(qa, qb, 1.0), qb) < 1e-9
    half = unitquat_slerp(qa, qb, 0.5)
    assert abs(unitquat_angle(qa, half) - unitquat_angle(half, qb)) < 1e-9


def test_nlerp_ends_at_both_inputs_along_the_shorter_arc():
    """nlerp from a to b (or to -b, the same rotation) stays near slerp for a small step."""
    qa, qb = Rotation.random(2, random_state=8).as_quat()
    step = unitquat_multiply(qa, rotvec_to_unitquat(np.array([0.05, -0.03, 0.02])))
    assert unitquat_angle(unitquat_nlerp(qa, qb, 0.0), qa) < 1e-9
    assert unitquat_angle(unitquat_nlerp(qa, -qb, 1.0), qb) < 1e-9
    t = np.linspace(0.0, 1.0, 11)
    assert np.max(unitquat_angle(unitquat_nlerp(qa, -step, t), unitquat_slerp(qa, step, t))) < 1e-5


def test_twist_angle_is_signed_and_ignores_swing():
    """Return the signed angle about the axis for pure twists, unchanged by q -> -q."""
    angles = np.array([-2.5, -0.4, 0.0, 0.7, 3.0])
    q = rotvec_to_unitquat(angles[:, None] * np.array([1.0, 0.0, 0.0]))
    assert np.allclose(unitquat_twist_angle(q, np.array([1.0, 0.0, 0.0])), angles)
    assert np.allclose(unitquat_twist_angle(-q, np.array([1.0, 0.0, 0.0])), angles)
    assert np.allclose(unitquat_twist_angle(q, np.array([0.0, 1.0, 0.0])), 0.0)
