"""Unposing (DeepMurf Eq. 8-14): kernels vs references, inverse of posing, gradients, default body."""

import pytest
import torch

from pipeline.core.body import SMPL_PARENTS
from warp_kernels import (
    TorchBody,
    forward_kinematics,
    inverse_skin_points,
    inverse_skin_points_reference,
    posed_joints,
    skin_points,
    skinning_transforms,
    unitquat_to_rotmat,
    unpose_correction,
    unpose_correction_reference,
    unpose_joints,
    unpose_joints_reference,
)
from wk_testing import BATCH_SIZES, DTYPES, assert_close, random_pose

MODES = ("exact", "blend")


def _posed(N, dtype, kind="random", seed=0):
    """Rest joints, rotations, translation and the posed joints / transforms of a random skeleton."""
    g = torch.Generator().manual_seed(seed)
    rest = (torch.randn(N, 24, 3, generator=g, dtype=torch.float64) * 0.3).to(dtype)
    quats = random_pose(N, kind=kind, dtype=dtype, generator=g)
    trans = torch.randn(N, 3, generator=g, dtype=torch.float64).to(dtype)
    transforms = forward_kinematics(SMPL_PARENTS, rest, quats, trans)
    return rest, quats, trans, transforms


def _landmark_weights(L, K=4, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    indices = torch.stack([torch.randperm(24, generator=g)[:K] for _ in range(L)]).to(torch.int32)
    weights = torch.rand(L, K, generator=g, dtype=torch.float64) + 0.05
    return indices, (weights / weights.sum(1, keepdim=True)).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("N", BATCH_SIZES)
@pytest.mark.parametrize("kind", ["random", "identity", "extreme"])
@pytest.mark.parametrize("rotation", ["unitquat", "rotmat"])
def test_unpose_joints_matches_reference_and_inverts_fk(dtype, N, kind, rotation):
    """Equal the reference and give back the rest joints that FK posed (to rounding)."""
    rest, quats, trans, transforms = _posed(N, dtype, kind)
    rotations = quats if rotation == "unitquat" else unitquat_to_rotmat(quats)
    joints = posed_joints(transforms)
    got_rest, got_inverse = unpose_joints(SMPL_PARENTS, rotations, joints, trans)
    ref_rest, ref_inverse = unpose_joints_reference(SMPL_PARENTS, rotations.double(), joints.double(), trans.double())
    assert_close(got_rest, ref_rest, dtype, "rest joints")
    assert_close(got_inverse, ref_inverse, dtype, "inverse transforms")
    assert_close(got_rest, rest.double(), dtype, "inverts FK")


def test_inverse_transforms_invert_skinning_transforms():
    """Make G'_j the inverse of the skinning transform A_j = G_j [I | -J_j]."""
    rest, quats, trans, transforms = _posed(6, torch.float64)
    _, inverse = unpose_joints(SMPL_PARENTS, quats, posed_joints(transforms), trans)
    eye = torch.eye(4, dtype=torch.float64).expand(6, 24, 4, 4)
    assert_close(inverse @ skinning_transforms(transforms, rest), eye)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("N", BATCH_SIZES)
@pytest.mark.parametrize("mode", MODES)
def test_inverse_skin_points_matches_reference(dtype, N, mode):
    """Equal the reference in both modes."""
    rest, quats, trans, transforms = _posed(N, dtype, "limits")
    _, inverse = unpose_joints(SMPL_PARENTS, quats, posed_joints(transforms), trans)
    indices, weights = _landmark_weights(30, dtype=dtype)
    points = torch.randn(N, 30, 3, dtype=torch.float64).to(dtype)
    expected = inverse_skin_points_reference(indices, weights.double(), inverse.double(), points.double(), mode)
    assert_close(inverse_skin_points(indices, weights, inverse, points, mode), expected, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_exact_inverse_skinning_undoes_skinning(dtype):
    """Give back the rest points that `skin_points` posed with the same weights ("exact" mode)."""
    rest, quats, trans, transforms = _posed(50, dtype, "limits")
    _, inverse = unpose_joints(SMPL_PARENTS, quats, posed_joints(transforms), trans)
    indices, weights = _landmark_weights(40, dtype=dtype)
    points = (torch.randn(50, 40, 3, dtype=torch.float64) * 0.5).to(dtype)
    posed = skin_points(indices, weights, points, transforms, rest)
    assert_close(inverse_skin_points(indices, weights, inverse, posed, "exact"), points.double(), dtype)


@pytest.mark.parametrize("mode", MODES)
def test_unpose_correction_matches_reference(mode):
    """Equal the reference; vanish in "exact" mode, not in "blend" mode."""
    rest, quats, _, _ = _posed(7, torch.float64, "limits")
    indices, weights = _landmark_weights(20)
    points = torch.randn(20, 3, dtype=torch.float64) * 0.5
    got = unpose_correction(SMPL_PARENTS, quats, rest[0], points, indices, weights, mode)
    expected = unpose_correction_reference(SMPL_PARENTS, quats, rest[0], points, indices, weights, mode)
    if mode == "exact":  # both are rounding noise: compare absolutely
        assert float(got.abs().max()) < 1e-10 and float(expected.abs().max()) < 1e-10
    else:
        assert float(got.abs().max()) > 1e-4
        assert_close(got, expected)


@pytest.mark.parametrize("rotation", ["unitquat", "rotmat"])
def test_unpose_joints_gradcheck(rotation):
    """Pass gradcheck for rotations, posed joints and translation (float64)."""
    _, quats, trans, transforms = _posed(2, torch.float64, seed=3)
    rotations = quats if rotation == "unitquat" else unitquat_to_rotmat(quats)
    args = tuple(x.detach().clone().requires_grad_() for x in (rotations, posed_joints(transforms), trans))
    assert torch.autograd.gradcheck(lambda r, j, t: unpose_joints(SMPL_PARENTS, r, j, t), args)


@pytest.mark.parametrize("mode", MODES)
def test_inverse_skin_points_gradcheck(mode):
    """Pass gradcheck for inverse transforms and points (float64)."""
    _, quats, trans, transforms = _posed(2, torch.float64, "limits", seed=4)
    _, inverse = unpose_joints(SMPL_PARENTS, quats, posed_joints(transforms), trans)
    indices, weights = _landmark_weights(4, seed=4)
    points = torch.randn(2, 4, 3, dtype=torch.float64)
    args = (inverse.detach().requires_grad_(), points.requires_grad_())
    assert torch.autograd.gradcheck(lambda i, p: inverse_skin_points(indices, weights, i, p, mode), args)


def test_unpose_correction_gradcheck():
    """Pass gradcheck through the nested pose / unpose of the Eq. 14 correction (float64)."""
    rest, quats, _, _ = _posed(2, torch.float64, "limits", seed=5)
    indices, weights = _landmark_weights(3, seed=5)
    args = (quats.requires_grad_(), rest[0].clone().requires_grad_(), torch.randn(3, 3, dtype=torch.float64, requires_grad=True))
    assert torch.autograd.gradcheck(lambda q, j, p: unpose_correction(SMPL_PARENTS, q, j, p, indices, weights), args)


def _default_body_unposing(model, dtype=torch.float64, frames=100, landmarks=67):
    """Pose landmarks 9.5 mm off the skin with their vertex's weights, unpose them; errors [m]."""
    g = torch.Generator().manual_seed(2021)
    body = TorchBody(model, dtype=dtype)
    quats = random_pose(frames, kind="limits", dtype=dtype, generator=g)
    betas = (torch.randn(frames, 10, generator=g, dtype=torch.float64)).to(dtype)
    trans = torch.randn(frames, 3, generator=g, dtype=torch.float64).to(dtype)
    ids = torch.randperm(model.vertex_count, generator=g)[:landmarks].to(torch.int32)
    posed = body.forward(betas, quats, trans)
    rest_joints, rest_vertices = body.shape(betas, ids)
    normals = torch.as_tensor(model.rest_normals, dtype=dtype)[ids.long()]
    rest_landmarks = rest_vertices + 0.0095 * normals
    posed_landmarks = body.pose_points(rest_landmarks, ids, posed)
    joints_back, _ = body.unpose(quats, posed.joints, trans=trans)
    errors = {"joints": (joints_back - rest_joints).norm(dim=-1)}
    for mode, correct in (("exact", False), ("blend", False), ("blend", True)):
        _, back = body.unpose(quats, posed.joints, posed_landmarks, ids, trans=trans, mode=mode, correct=correct)
        errors[f"{mode}{'+eq14' if correct else ''}"] = (back - rest_landmarks).norm(dim=-1)
    return errors


def test_unposing_inverts_posing_on_the_default_body(default_model, record_property):
    """Unpose joints exactly and landmarks within 1 mm over 100 random poses within joint limits."""
    errors = _default_body_unposing(default_model)
    for name, e in errors.items():
        record_property(f"{name}_mean_mm", float(e.mean()) * 1e3)
        record_property(f"{name}_max_mm", float(e.max()) * 1e3)
        print(f"unposing {name}: mean {float(e.mean()) * 1e3:.3g} mm, max {float(e.max()) * 1e3:.3g} mm")
    assert float(errors["joints"].max()) < 1e-9
    assert float(errors["exact"].max()) < 1e-3
    # the paper's blend of inverse transforms is an approximation; Eq. 14 brings its mean under 1 mm
    assert float(errors["blend+eq14"].mean()) < 1e-3
    assert float(errors["blend+eq14"].mean()) < 0.5 * float(errors["blend"].mean())


def test_unposing_default_body_float32(default_model):
    """Keep float32 unposing of the default body within 1 mm too."""
    errors = _default_body_unposing(default_model, torch.float32, frames=20)
    assert float(errors["joints"].max()) < 1e-4
    assert float(errors["exact"].max()) < 1e-3
