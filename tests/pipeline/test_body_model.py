"""Invariants of the shipped default body model."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.core.body import DEFAULT_MODEL_PATH, SMPL_JOINT_NAMES, SMPL_PARENTS, load_body_model
from pipeline.core.body.forward import pose_body, rotvec_to_rotmat


@pytest.fixture(scope="module")
def model():
    return load_body_model("default")


def _mirror_joint(name: str) -> str:
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


def test_layout_is_smpl(model):
    """Have SMPL's 24 joints, order and tree, and 10 shape components."""
    assert model.joint_names == SMPL_JOINT_NAMES
    assert tuple(model.parents) == SMPL_PARENTS
    assert model.shape_count == 10
    assert model.vertex_count == model.v_template.shape[0] > 5000


def test_weights_and_regressor_are_normalised(model):
    """Skin weights are non-negative and sum to 1; regressor rows sum to 1."""
    assert model.weights.min() >= 0
    np.testing.assert_allclose(model.weights.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(model.J_regressor.sum(axis=1), 1.0, atol=1e-5)


def test_no_nan(model):
    """Hold no NaN or infinite values in any array."""
    for array in (model.v_template, model.shapedirs, model.J_regressor, model.weights):
        assert np.isfinite(array).all()


def test_left_right_symmetry(model):
    """Mirror mesh, joints and weights left/right within 5 mm / 1e-3."""
    mirror_pos = model.v_template * np.array([-1.0, 1.0, 1.0])
    dist, mirror_vid = cKDTree(model.v_template).query(mirror_pos)
    assert dist.max() < 0.005
    joints = model.rest_joints()
    mirror_j = [SMPL_JOINT_NAMES.index(_mirror_joint(n)) for n in SMPL_JOINT_NAMES]
    assert np.abs(joints[mirror_j] * [-1, 1, 1] - joints).max() < 0.005
    assert np.abs(model.weights[mirror_vid][:, mirror_j] - model.weights).max() < 1e-3


def test_stature_range(model):
    """Stay between 1.45 and 1.95 m tall for betas in [-2, 2]."""
    rng = np.random.default_rng(0)
    betas = np.concatenate([rng.uniform(-2, 2, (200, 10)), 2 * np.eye(10), -2 * np.eye(10)])
    statures = np.array([model.stature(b) for b in betas])
    assert statures.min() >= 1.45 and statures.max() <= 1.95
    # The first component is stature-like (sign fixed by the build): +2 is taller.
    assert model.stature(2 * np.eye(10)[0]) > model.stature() + 0.1


def test_mean_shape_reproduces_template(model):
    """Zero betas give exactly the shipped template mesh and joints regress inside the body."""
    with np.load(DEFAULT_MODEL_PATH) as raw:
        template = raw["v_template"]
    np.testing.assert_allclose(model.shaped_vertices(np.zeros(10)), template, atol=1e-7)
    joints = model.rest_joints()
    lo, hi = template.min(axis=0), template.max(axis=0)
    assert ((joints > lo) & (joints < hi)).all()


def test_identity_pose_is_rest(model):
    """Skinning with identity rotations returns the rest mesh."""
    vertices, joints = pose_body(model, np.zeros((1, 10)), np.broadcast_to(np.eye(3), (1, 24, 3, 3)))
    np.testing.assert_allclose(vertices[0], model.v_template, atol=1e-9)
    np.testing.assert_allclose(joints[0], model.rest_joints(), atol=1e-9)


def test_rotation_moves_only_its_chain(model):
    """Bending the left elbow 90 degrees moves the left hand but not the right one."""
    rotvecs = np.zeros((1, 24, 3))
    rotvecs[0, SMPL_JOINT_NAMES.index("left_elbow")] = [0, 0, np.pi / 2]
    vertices, joints = pose_body(model, np.zeros((1, 10)), rotvec_to_rotmat(rotvecs))
    rest = model.rest_joints()
    assert np.linalg.norm(joints[0, 22] - rest[22]) > 0.1
    assert np.linalg.norm(joints[0, 23] - rest[23]) < 1e-9
    # Bone lengths are kept by the rigid joint chain.
    assert np.isclose(np.linalg.norm(joints[0, 20] - joints[0, 18]), np.linalg.norm(rest[20] - rest[18]))


def _knee_ankle(model, side):
    names = list(model.joint_names)
    return names.index(f"{side}_knee"), names.index(f"{side}_ankle")


def test_knee_joints_sit_on_their_skin_weight_axis(model):
    """Put each knee joint where the knee's skin weights cross one half along the shank (within
    5 mm): a joint bends the mesh about itself, and Anny's knee bone head sits 36 mm higher, at
    the top of the knee's blend."""
    from pipeline.core.body.build_default import knee_axis_fraction

    joints = model.rest_joints()
    for side in ("left", "right"):
        knee, ankle = _knee_ankle(model, side)
        shank = float(np.linalg.norm(joints[ankle] - joints[knee]))
        assert abs(knee_axis_fraction(model.v_template, model.weights, joints, knee, ankle)) * shank < 0.005


def test_site_joints_keep_the_knee_bone_heads(model):
    """Ship the joints the marker sites are placed from: the rest joints but for the knees, which
    stay at Anny's knee bone heads, 25-45 mm up the thigh from the knee joints."""
    with np.load(DEFAULT_MODEL_PATH) as data:
        sites = data["site_joints"].astype(np.float64)
    joints = model.rest_joints()
    moved = np.flatnonzero(np.linalg.norm(sites - joints, axis=1) > 1e-4)
    assert sorted(model.joint_names[j] for j in moved) == ["left_knee", "right_knee"]
    for side in ("left", "right"):
        knee, ankle = _knee_ankle(model, side)
        up = joints[knee] - joints[ankle]
        rise = (sites[knee] - joints[knee]) @ up / np.linalg.norm(up)
        assert 0.025 < rise < 0.045
