"""The shipped full Anny rig: 104 bones, a skinned mesh in our frame, small on disk."""

from __future__ import annotations

import numpy as np

from pipeline.core.rig.anny_rig import ANNY_RIG_PATH, load_anny_rig
from pipeline.core.rig.mapping import map_joints
from pipeline.core.rig.quat import unitquat_to_rotmat
from pipeline.core.rig.rig import load_rig


def test_anny_rig_has_104_bones_and_a_skinned_mesh():
    """Load the asset: 104 bones in a valid tree, weights summing to 1, faces inside the mesh."""
    rig = load_rig("anny")
    skeleton, mesh = rig.skeleton, rig.mesh
    assert rig.name == "anny" and skeleton.joint_count == 104
    assert skeleton.parents[0] == -1 and np.all(skeleton.parents[1:] < np.arange(1, 104))
    assert mesh.vertex_count > 10_000 and mesh.influence_count == 4
    assert np.allclose(mesh.joint_weights.sum(axis=1), 1.0, atol=1e-5)
    assert mesh.joint_weights.min() >= 0.0
    assert mesh.joint_indices.min() >= 0 and mesh.joint_indices.max() < 104
    assert np.all(mesh.face_vertex_counts == 3) and mesh.face_vertex_indices.max() < mesh.vertex_count
    assert ANNY_RIG_PATH.stat().st_size < 5_000_000


def test_anny_rig_is_in_our_frame():
    """Stand Y-up on the floor, facing +Z with its left side at +X, bone frames proper rotations."""
    rig = load_anny_rig()
    names, rest = rig.skeleton.joint_names, rig.skeleton.rest_positions
    points = rig.mesh.points
    assert abs(points[:, 1].min()) < 1e-6 and 1.4 < np.ptp(points[:, 1]) < 2.0
    assert rest[names.index("head"), 1] > rest[names.index("root"), 1] > rest[names.index("foot.L"), 1]
    assert rest[names.index("upperleg01.L"), 0] > 0 > rest[names.index("upperleg01.R"), 0]
    toe, heel = rest[names.index("toe3-1.L")], rest[names.index("foot.L")]
    assert toe[2] > heel[2]
    R = unitquat_to_rotmat(rig.skeleton.rest_orientations)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-5)
    # Each vertex is weighted mostly to bones near it.
    j = rig.mesh.joint_indices[:, 0]
    assert np.median(np.linalg.norm(points - rest[j], axis=1)) < 0.15


def test_anny_rig_maps_onto_the_smpl_joints():
    """Find all 24 SMPL joints and SMPL-H's 30 finger joints among Anny's bones."""
    rig = load_anny_rig()
    mapping = map_joints(rig.skeleton.joint_names, rig.skeleton.parents)
    assert len(mapping.joints) == 54 and mapping.finger_count == 30 and mapping.convention == "anny"
