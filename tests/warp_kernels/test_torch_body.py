"""TorchBody: the whole forward against an independent numpy SMPL, subsets, shapes, gradients."""

import numpy as np
import pytest
import torch

from warp_kernels import TorchBody, unitquat_to_rotmat
from wk_testing import DTYPES, assert_close, make_synthetic_model, random_pose


def _numpy_forward(model, betas, quats, trans, skin_count=4):
    """SMPL forward in numpy from the BodyModel arrays (V, 3, B) / (V, 3, P) layouts."""
    rotmats = unitquat_to_rotmat(torch.as_tensor(quats, dtype=torch.float64)).numpy()
    shaped = model.shaped_vertices(betas)  # (N, V, 3)
    rest_joints = model.rest_joints(betas)  # (N, J, 3)
    if model.has_posedirs:
        feature = (rotmats[:, 1:] - np.eye(3)).reshape(len(betas), -1)
        shaped = shaped + np.einsum("vcp,np->nvc", model.posedirs, feature)
    N, J = rest_joints.shape[:2]
    G = np.zeros((N, J, 4, 4))
    for j in range(J):
        local = np.zeros((N, 4, 4))
        local[:, :3, :3], local[:, 3, 3] = rotmats[:, j], 1
        p = model.parents[j]
        local[:, :3, 3] = rest_joints[:, j] - (rest_joints[:, p] if p >= 0 else -trans)
        G[:, j] = local if p < 0 else G[:, p] @ local
    indices, weights = model.skin_top_k(skin_count)
    weights = weights.astype(np.float64) / weights.astype(np.float64).sum(1, keepdims=True)
    vertices = np.zeros_like(shaped)
    for k in range(skin_count):
        Gk = G[:, indices[:, k]]  # (N, V, 4, 4)
        moved = np.einsum("nvij,nvj->nvi", Gk[..., :3, :3], shaped - rest_joints[:, indices[:, k]]) + Gk[..., :3, 3]
        vertices += weights[None, :, k, None] * moved
    return G[:, :, :3, 3], vertices


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("posedirs", [False, True])
def test_forward_matches_numpy_smpl(dtype, posedirs):
    """Equal an independent numpy SMPL forward (joints and vertices), with and without pose correctives."""
    model = make_synthetic_model(pose_correctives=posedirs, seed=5)
    g = torch.Generator().manual_seed(0)
    betas = torch.randn(6, 10, generator=g, dtype=torch.float64)
    quats = random_pose(6, kind="limits", generator=g)
    trans = torch.randn(6, 3, generator=g, dtype=torch.float64)
    joints, vertices = _numpy_forward(model, betas.numpy(), quats.numpy(), trans.numpy())
    out = TorchBody(model, dtype=dtype).forward(betas.to(dtype), quats.to(dtype), trans.to(dtype))
    assert_close(out.joints, torch.as_tensor(joints), dtype, "joints")
    assert_close(out.vertices, torch.as_tensor(vertices), dtype, "vertices")


def test_subset_and_rest_pose(synthetic_model_with_posedirs):
    """Skin a vertex subset like the full body; give the shaped rest body for the identity pose."""
    body = TorchBody(synthetic_model_with_posedirs, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    betas = torch.randn(3, 10, generator=g, dtype=torch.float64)
    quats = random_pose(3, generator=g)
    ids = torch.tensor([9, 2, 250, 2], dtype=torch.int32)
    full = body.forward(betas, quats).vertices
    assert_close(body.forward(betas, quats, vertex_ids=ids).vertices, full[:, ids.long()])
    rest_joints, rest_vertices = body.shape(betas)
    assert_close(rest_vertices, torch.as_tensor(synthetic_model_with_posedirs.shaped_vertices(betas.numpy())))
    assert_close(rest_joints, torch.as_tensor(synthetic_model_with_posedirs.rest_joints(betas.numpy())))
    identity = body.forward(betas, random_pose(3, kind="identity"))
    assert_close(identity.vertices, rest_vertices)
    assert_close(identity.joints, rest_joints)


def test_forward_gradcheck():
    """Pass gradcheck through the whole forward for betas, quaternions and translation (float64)."""
    model = make_synthetic_model(10, pose_correctives=True, seed=6)
    body = TorchBody(model, dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    args = (
        torch.randn(2, 10, generator=g, dtype=torch.float64).requires_grad_(),
        random_pose(2, kind="limits", generator=g).requires_grad_(),
        torch.randn(2, 3, generator=g, dtype=torch.float64).requires_grad_(),
    )

    def fn(b, q, t):
        out = body.forward(b, q, t)
        return out.joints, out.vertices

    assert torch.autograd.gradcheck(fn, args, fast_mode=True)


def test_unpose_round_trip(synthetic_model):
    """Unpose posed joints and landmarks (exact mode) back to the shaped rest body."""
    body = TorchBody(synthetic_model, dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    betas = torch.randn(5, 10, generator=g, dtype=torch.float64)
    quats = random_pose(5, kind="limits", generator=g)
    trans = torch.randn(5, 3, generator=g, dtype=torch.float64)
    ids = torch.tensor([1, 40, 41, 299], dtype=torch.int32)
    posed = body.forward(betas, quats, trans, vertex_ids=ids)
    rest_joints, rest_landmarks = body.unpose(quats, posed.joints, posed.vertices, ids, trans=trans)
    expected_joints, expected_vertices = body.shape(betas, ids)
    assert_close(rest_joints, expected_joints)
    assert_close(rest_landmarks, expected_vertices)


def test_default_body_float32_matches_float64(default_model):
    """Pose the default body alike in float32 and float64, and keep its scale (metres)."""
    g = torch.Generator().manual_seed(4)
    betas = torch.randn(4, 10, generator=g, dtype=torch.float64)
    quats = random_pose(4, kind="limits", generator=g)
    out64 = TorchBody(default_model, dtype=torch.float64).forward(betas, quats)
    out32 = TorchBody(default_model, dtype=torch.float32).forward(betas.float(), quats.float())
    assert_close(out32.vertices, out64.vertices, torch.float32)
    assert out64.vertices.shape == (4, 13718, 3)
    height = TorchBody(default_model, dtype=torch.float64).shape(torch.zeros(1, 10, dtype=torch.float64))[1][0, :, 1]
    assert 1.4 < float(height.max() - height.min()) < 2.1
