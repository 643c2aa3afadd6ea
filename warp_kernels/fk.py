"""Forward kinematics: local joint rotations + rest joints -> global joint transforms.

SMPL conventions: the local rotation R_j of joint j is relative to its parent, expressed in the
rest (world-aligned) frame; G_j = G_parent(j) @ [R_j | J_j - J_parent(j)], the root
G_0 = [R_0 | J_0 + trans]. So G_j's translation is joint j's posed position in the world and
G_j @ [I | -J_j] is the skinning transform of joint j. `parents` must list the root first and
every parent before its children (SMPL's order does).
"""


from functools import lru_cache
from types import SimpleNamespace
from typing import Sequence

import torch
import warp as wp

from . import _common
from ._common import scalar_types
from .rotations import unitquat_to_rotmat, wp_rigid_transform, wp_unitquat_to_rotmat

__all__ = [
    "forward_kinematics",
    "forward_kinematics_reference",
    "launch_forward_kinematics",
    "posed_joints",
]


# ----------------------------------------------------------------------------------------------
# kernels


@lru_cache(maxsize=None)
def _kernels(scalar) -> SimpleNamespace:
    t = scalar_types(scalar)
    vec3, quat, mat33, mat44 = t.vec3, t.quat, t.mat33, t.mat44
    name = _common.module_name("fk", scalar)

    @wp.kernel(module=name)
    def fk_unitquat(
        parents: wp.array(dtype=wp.int32),
        rest_joints_in: wp.array2d(dtype=vec3),
        quats_in: wp.array2d(dtype=quat),
        trans_in: wp.array(dtype=vec3),
        transforms_out: wp.array2d(dtype=mat44),
    ):
        n = wp.tid()
        root = wp_unitquat_to_rotmat(quats_in[n, 0])
        transforms_out[n, 0] = wp_rigid_transform(root, rest_joints_in[n, 0] + trans_in[n])
        # one thread per frame walks the tree in order; parents are written before children
        for j in range(1, parents.shape[0]):
            p = parents[j]
            rot = wp_unitquat_to_rotmat(quats_in[n, j])
            local = wp_rigid_transform(rot, rest_joints_in[n, j] - rest_joints_in[n, p])
            transforms_out[n, j] = transforms_out[n, p] @ local

    @wp.kernel(module=name)
    def fk_rotmat(
        parents: wp.array(dtype=wp.int32),
        rest_joints_in: wp.array2d(dtype=vec3),
        rotmats_in: wp.array2d(dtype=mat33),
        trans_in: wp.array(dtype=vec3),
        transforms_out: wp.array2d(dtype=mat44),
    ):
        n = wp.tid()
        transforms_out[n, 0] = wp_rigid_transform(rotmats_in[n, 0], rest_joints_in[n, 0] + trans_in[n])
        for j in range(1, parents.shape[0]):
            p = parents[j]
            local = wp_rigid_transform(rotmats_in[n, j], rest_joints_in[n, j] - rest_joints_in[n, p])
            transforms_out[n, j] = transforms_out[n, p] @ local

    return SimpleNamespace(name=name, unitquat=fk_unitquat, rotmat=fk_rotmat)


# ----------------------------------------------------------------------------------------------
# launchers


def _is_rotmat(rotations: torch.Tensor) -> bool:
    return rotations.dim() == 4


def launch_forward_kinematics(
    parents: torch.Tensor,
    rest_joints: torch.Tensor,
    rotations: torch.Tensor,
    trans: torch.Tensor,
    transforms_out: torch.Tensor,
) -> None:
    """Write global joint transforms into `transforms_out`.

    Args:
        parents: (J,) int32 parent ids, -1 for the root, parents before children.
        rest_joints: (N, J, 3) rest joint positions [m], float32 or float64.
        rotations: (N, J, 4) unit quaternions xyzw or (N, J, 3, 3) rotation matrices, local.
        trans: (N, 3) root translation [m].
        transforms_out: (N, J, 4, 4) global transforms [m] (written).
    """
    frame_count = rest_joints.shape[0]
    if frame_count == 0:
        return
    t = _common.types_for(rest_joints.dtype)
    k = _kernels(t.scalar)
    _common.load(k.name)
    kernel, rot_type = (k.rotmat, t.mat33) if _is_rotmat(rotations) else (k.unitquat, t.quat)
    _common.launch(
        kernel,
        frame_count,
        inputs=[_common.view(parents), _common.view(rest_joints, t.vec3), _common.view(rotations, rot_type), _common.view(trans, t.vec3)],
        outputs=[_common.view(transforms_out, t.mat44)],
    )


# ----------------------------------------------------------------------------------------------
# torch bridge


class ForwardKinematicsFunction(torch.autograd.Function):
    """Differentiable FK (gradients to rest joints, rotations and translation)."""

    @staticmethod
    def forward(ctx, parents, rest_joints, rotations, trans):
        transforms = _common.empty(rest_joints.shape[:2] + (4, 4), rest_joints)
        launch_forward_kinematics(parents, rest_joints, rotations, trans, transforms)
        ctx.save_for_backward(parents, rest_joints, rotations, trans, transforms)
        return transforms

    @staticmethod
    def backward(ctx, grad_transforms):
        parents, rest_joints, rotations, trans, transforms = ctx.saved_tensors
        need = ctx.needs_input_grad
        adj_joints = _common.zeros_or_none(need[1], rest_joints)
        adj_rotations = _common.zeros_or_none(need[2], rotations)
        adj_trans = _common.zeros_or_none(need[3], trans)
        if rest_joints.shape[0] and any(need[1:]):
            t = _common.types_for(rest_joints.dtype)
            k = _kernels(t.scalar)
            kernel, rot_type = (k.rotmat, t.mat33) if _is_rotmat(rotations) else (k.unitquat, t.quat)
            # the kernel reads its own output (parent transforms), so its adjoint accumulates
            # into the output gradient: work on a copy
            adj_transforms = grad_transforms.contiguous().clone()
            v = _common.view
            _common.launch_adjoint(
                kernel,
                rest_joints.shape[0],
                inputs=[v(parents), v(rest_joints, t.vec3), v(rotations, rot_type), v(trans, t.vec3)],
                outputs=[v(transforms, t.mat44)],
                adj_inputs=[None, v(adj_joints, t.vec3), v(adj_rotations, rot_type), v(adj_trans, t.vec3)],
                adj_outputs=[v(adj_transforms, t.mat44)],
            )
        return None, adj_joints, adj_rotations, adj_trans


def _parents_tensor(parents: torch.Tensor | Sequence[int]) -> torch.Tensor:
    return torch.as_tensor(parents, dtype=torch.int32).contiguous()


def _default_trans(trans: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    if trans is None:
        return torch.zeros(like.shape[0], 3, dtype=like.dtype, device=like.device)
    return trans.contiguous()


def forward_kinematics(
    parents: torch.Tensor | Sequence[int],
    rest_joints: torch.Tensor,
    rotations: torch.Tensor,
    trans: torch.Tensor | None = None,
) -> torch.Tensor:
    """Global joint transforms (N, J, 4, 4) [m] (Warp kernel, differentiable).

    Args:
        parents: (J,) parent ids, -1 for the root, parents listed before children.
        rest_joints: (N, J, 3) rest joint positions [m].
        rotations: (N, J, 4) local unit quaternions xyzw, or (N, J, 3, 3) local rotation matrices.
        trans: (N, 3) root translation [m]; zeros if None.
    """
    return ForwardKinematicsFunction.apply(
        _parents_tensor(parents), rest_joints.contiguous(), rotations.contiguous(), _default_trans(trans, rest_joints)
    )


def posed_joints(transforms: torch.Tensor) -> torch.Tensor:
    """Posed joint positions (N, J, 3) [m]: the translations of global transforms (N, J, 4, 4)."""
    return transforms[..., :3, 3]


# ----------------------------------------------------------------------------------------------
# pure-torch reference


def forward_kinematics_reference(
    parents: torch.Tensor | Sequence[int],
    rest_joints: torch.Tensor,
    rotations: torch.Tensor,
    trans: torch.Tensor | None = None,
) -> torch.Tensor:
    """Pure-torch twin of `forward_kinematics`: same arguments, (N, J, 4, 4) [m]."""
    parent_list = [int(p) for p in torch.as_tensor(parents).tolist()]
    rotmats = rotations if _is_rotmat(rotations) else unitquat_to_rotmat(rotations)
    N, J = rest_joints.shape[:2]
    trans = _default_trans(trans, rest_joints)
    offsets = torch.stack(
        [rest_joints[:, 0] + trans] + [rest_joints[:, j] - rest_joints[:, parent_list[j]] for j in range(1, J)], dim=1
    )
    bottom = torch.zeros(N, J, 1, 4, dtype=rest_joints.dtype, device=rest_joints.device)
    bottom[..., 3] = 1
    local = torch.cat([torch.cat([rotmats, offsets.unsqueeze(-1)], dim=-1), bottom], dim=-2)
    chain = [local[:, 0]]
    for j in range(1, J):
        chain.append(chain[parent_list[j]] @ local[:, j])
    return torch.stack(chain, dim=1)
