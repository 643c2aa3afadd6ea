"""Forward kinematics: Warp kernel vs the torch reference, gradients, conventions."""

import pytest
import torch

from pipeline.core.body import SMPL_PARENTS
from warp_kernels import forward_kinematics, forward_kinematics_reference, posed_joints, unitquat_to_rotmat
from warp_kernels.fk import launch_forward_kinematics
from wk_testing import BATCH_SIZES, DTYPES, assert_close, random_pose

POSE_KINDS = ("random", "identity", "extreme")


def _inputs(N: int, dtype, kind: str = "random", seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    rest_joints = torch.randn(N, 24, 3, generator=g, dtype=torch.float64).to(dtype)
    trans = torch.randn(N, 3, generator=g, dtype=torch.float64).to(dtype)
    return rest_joints, random_pose(N, kind=kind, dtype=dtype, generator=g), trans


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("N", BATCH_SIZES)
@pytest.mark.parametrize("kind", POSE_KINDS)
@pytest.mark.parametrize("rotation", ["unitquat", "rotmat"])
def test_fk_matches_reference(dtype, N, kind, rotation):
    """Equal the torch reference for quaternion and matrix rotations."""
    rest_joints, quats, trans = _inputs(N, dtype, kind)
    rotations = quats if rotation == "unitquat" else unitquat_to_rotmat(quats)
    expected = forward_kinematics_reference(SMPL_PARENTS, rest_joints.double(), rotations.double(), trans.double())
    assert_close(forward_kinematics(SMPL_PARENTS, rest_joints, rotations, trans), expected, dtype)


def test_fk_conventions():
    """Put the root at J_0 + trans, keep the rest skeleton for the identity pose, rotate children about their parent."""
    rest_joints, _, trans = _inputs(2, torch.float64)
    identity = random_pose(2, kind="identity")
    joints = posed_joints(forward_kinematics(SMPL_PARENTS, rest_joints, identity, trans))
    assert_close(joints, rest_joints + trans[:, None])
    # turning only the left hip moves the left leg rigidly about the hip joint
    quats = identity.clone()
    quats[:, 1] = torch.tensor([0.0, 0.0, 1.0, 0.0], dtype=torch.float64)  # half turn about z
    joints = posed_joints(forward_kinematics(SMPL_PARENTS, rest_joints, quats))
    for j in (4, 7, 10):  # left knee, ankle, foot
        offset = rest_joints[:, j] - rest_joints[:, 1]
        turned = offset * torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64)
        assert_close(joints[:, j], rest_joints[:, 1] + turned)
    assert_close(joints[:, 2], rest_joints[:, 2])


def test_fk_launcher_writes_every_entry():
    """Overwrite every entry of an inf-filled output."""
    rest_joints, quats, trans = _inputs(5, torch.float32)
    out = torch.full((5, 24, 4, 4), float("inf"))
    launch_forward_kinematics(torch.tensor(SMPL_PARENTS, dtype=torch.int32), rest_joints, quats, trans, out)
    assert torch.isfinite(out).all()


def test_fk_empty_batch():
    """Return an empty batch for N = 0."""
    rest_joints, quats, trans = _inputs(0, torch.float32)
    assert forward_kinematics(SMPL_PARENTS, rest_joints, quats, trans).shape == (0, 24, 4, 4)


@pytest.mark.parametrize("rotation", ["unitquat", "rotmat"])
def test_fk_gradcheck(rotation):
    """Pass gradcheck for rest joints, rotations and translation (float64)."""
    rest_joints, quats, trans = _inputs(2, torch.float64, seed=1)
    rotations = quats if rotation == "unitquat" else unitquat_to_rotmat(quats)
    args = tuple(x.clone().requires_grad_() for x in (rest_joints, rotations, trans))
    assert torch.autograd.gradcheck(lambda j, r, t: forward_kinematics(SMPL_PARENTS, j, r, t), args)


def test_fk_gradient_matches_reference_float32():
    """Give the reference's gradients in float32 too."""
    rest_joints, quats, trans = _inputs(4, torch.float32, seed=2)
    upstream = torch.randn(4, 24, 4, 4)
    grads = []
    for fn, dtype in ((forward_kinematics, torch.float32), (forward_kinematics_reference, torch.float64)):
        args = [x.detach().to(dtype).requires_grad_() for x in (rest_joints, quats, trans)]
        (fn(SMPL_PARENTS, *args) * upstream.to(dtype)).sum().backward()
        grads.append([a.grad for a in args])
    for ours, ref in zip(*grads):
        assert_close(ours, ref, torch.float32)
