"""Rotation conversions (torch) and the Warp quaternion helper."""

import math

import pytest
import torch

from warp_kernels import (
    forward_kinematics,
    random_unitquat,
    rotmat_to_rotvec,
    rotmat_to_unitquat,
    rotvec_to_rotmat,
    rotvec_to_unitquat,
    unitquat_to_rotmat,
    unitquat_to_rotvec,
)
from wk_testing import DTYPES, assert_close


def _special_quats() -> torch.Tensor:
    """Identity, half turns (w = 0), tiny rotations and random ones, (M, 4) float64."""
    g = torch.Generator().manual_seed(3)
    half_turns = torch.cat([torch.nn.functional.normalize(torch.randn(8, 3, generator=g, dtype=torch.float64), dim=-1), torch.zeros(8, 1, dtype=torch.float64)], dim=-1)
    tiny = rotvec_to_unitquat(torch.randn(8, 3, generator=g, dtype=torch.float64) * 1e-7)
    identity = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)
    return torch.cat([identity, half_turns, tiny, random_unitquat((200,), dtype=torch.float64, generator=g)])


def _canonical(q: torch.Tensor) -> torch.Tensor:
    return torch.where(q[..., 3:] < 0, -q, q)


def test_unitquat_to_rotmat_is_a_rotation():
    """Produce orthonormal matrices with determinant 1."""
    R = unitquat_to_rotmat(_special_quats())
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert_close(R @ R.transpose(-1, -2), eye)
    assert_close(torch.linalg.det(R), torch.ones(R.shape[0], dtype=torch.float64))


def test_rotmat_unitquat_round_trip():
    """Recover the quaternion (up to sign, w >= 0) from its matrix, half turns included."""
    q = _special_quats()
    back = rotmat_to_unitquat(unitquat_to_rotmat(q))
    assert (back[..., 3] >= 0).all()
    same = torch.minimum((back - q).abs().amax(-1), (back + q).abs().amax(-1))
    assert float(same.max()) < 1e-9


def test_rotvec_round_trip():
    """Recover rotation vectors of angles in [0, pi), tiny ones included."""
    g = torch.Generator().manual_seed(4)
    axis = torch.nn.functional.normalize(torch.randn(300, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = torch.cat([torch.rand(290, 1, generator=g, dtype=torch.float64) * (math.pi - 1e-3), torch.full((10, 1), 1e-8, dtype=torch.float64)])
    rotvec = axis * angle
    assert_close(unitquat_to_rotvec(rotvec_to_unitquat(rotvec)), rotvec)
    assert_close(rotmat_to_rotvec(rotvec_to_rotmat(rotvec)), rotvec)


def test_rotvec_to_rotmat_is_rodrigues():
    """Match Rodrigues' formula R = I + sin(a) K + (1 - cos(a)) K^2."""
    g = torch.Generator().manual_seed(5)
    rotvec = torch.randn(50, 3, generator=g, dtype=torch.float64)
    angle = rotvec.norm(dim=-1, keepdim=True).unsqueeze(-1)
    k = rotvec / rotvec.norm(dim=-1, keepdim=True)
    K = torch.zeros(50, 3, 3, dtype=torch.float64)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(-1, -2)
    expected = torch.eye(3, dtype=torch.float64) + torch.sin(angle) * K + (1 - torch.cos(angle)) * (K @ K)
    assert_close(rotvec_to_rotmat(rotvec), expected)


def test_rotvec_to_unitquat_gradient_is_finite_at_zero():
    """Keep gradients finite for the zero rotation (the network's initial output)."""
    rotvec = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    rotvec_to_unitquat(rotvec).sum().backward()
    assert torch.isfinite(rotvec.grad).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_warp_unitquat_to_rotmat_matches_torch(dtype):
    """Build the same matrix in the Warp helper as in torch (via the root of FK with J_0 = 0)."""
    q = _special_quats().to(dtype)
    N = q.shape[0]
    quats = torch.zeros(N, 24, 4, dtype=dtype)
    quats[..., 3] = 1
    quats[:, 0] = q
    transforms = forward_kinematics(list(range(-1, 23)), torch.zeros(N, 24, 3, dtype=dtype), quats)
    assert_close(transforms[:, 0, :3, :3], unitquat_to_rotmat(q.double()), dtype)
