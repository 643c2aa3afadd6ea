"""Unposing (DeepMurf Eq. 8-14): posed joints and landmarks back to the rest pose.

- Joints (Eq. 8-10): walk the tree root first; a child's rest position is its parent's rest
  position plus the posed bone vector rotated back by the parent's global rotation,
  J_t[i] = J_t[p] + Rg[p]^T (J_in[i] - J_in[p]), J_t[root] = J_in[root] - trans. This inverts
  `fk.forward_kinematics` exactly.
- Per-joint inverse transforms (Eq. 11-12): G'_j = [Rg_j^T | J_t[j] - Rg_j^T J_in[j]] maps a posed
  point rigidly attached to joint j back to the rest pose (the inverse of the skinning transform).
- Landmarks (Eq. 13) with per-landmark sparse weights (those of its patch's median vertex), two
  modes:
  * ``"blend"``: the paper's Eq. 13, L_t = sum_k w_k G'_k L (blend of the inverse transforms). It
    is not the inverse of LBS where weights mix joints that rotate differently, hence
  * the Eq. 14 correction (`unpose_correction`): T*(rho) - unpose(pose(T*(rho))) on a reference
    body, added to the blended result;
  * ``"exact"``: L_t = (sum_k w_k A_k)^-1 L, the inverse of the blended forward transform: exactly
    undoes `lbs.skin_points` with the same weights (its Eq. 14 correction is zero up to rounding).

Rotations are the same local rotations as the forward pass: (N, J, 4) unit quaternions xyzw or
(N, J, 3, 3) rotation matrices.
"""

from functools import lru_cache
from types import SimpleNamespace
from typing import Sequence

import torch
import warp as wp

from . import _common
from ._common import scalar_types
from .fk import _default_trans, _is_rotmat, _parents_tensor, forward_kinematics, forward_kinematics_reference, posed_joints
from .lbs import skin_points, skin_points_reference
from .rotations import unitquat_to_rotmat, wp_rigid_transform, wp_rotation_of, wp_translation_of, wp_unitquat_to_rotmat

__all__ = [
    "UNPOSE_MODES",
    "inverse_skin_points",
    "inverse_skin_points_reference",
    "launch_inverse_skin_points",
    "launch_unpose_joints",
    "unpose_correction",
    "unpose_correction_reference",
    "unpose_joints",
    "unpose_joints_reference",
    "unpose_landmarks",
]

UNPOSE_MODES = ("exact", "blend")
"""Landmark unposing modes: inverse of the blended transform, or the paper's blend of inverses."""


# ----------------------------------------------------------------------------------------------
# kernels


@lru_cache(maxsize=None)
def _kernels(scalar, skin_count: int) -> SimpleNamespace:
    """Unposing kernels of one scalar type; the landmark kernels unroll K influences (see lbs)."""
    t = scalar_types(scalar)
    vec3, quat, mat33, mat44 = t.vec3, t.quat, t.mat33, t.mat44
    name = _common.module_name("unpose", scalar, f"k{skin_count}")
    K = skin_count

    @wp.kernel(module=name)
    def unpose_joints_unitquat(
        parents: wp.array(dtype=wp.int32),
        quats_in: wp.array2d(dtype=quat),
        joints_in: wp.array2d(dtype=vec3),
        trans_in: wp.array(dtype=vec3),
        rest_joints_out: wp.array2d(dtype=vec3),
        inverse_out: wp.array2d(dtype=mat44),
    ):
        n = wp.tid()
        back = wp.transpose(wp_unitquat_to_rotmat(quats_in[n, 0]))  # Rg_0^T
        rest = joints_in[n, 0] - trans_in[n]
        rest_joints_out[n, 0] = rest
        inverse_out[n, 0] = wp_rigid_transform(back, rest - back @ joints_in[n, 0])
        for j in range(1, parents.shape[0]):
            p = parents[j]
            parent_back = wp_rotation_of(inverse_out[n, p])  # Rg_p^T
            rest_j = rest_joints_out[n, p] + parent_back @ (joints_in[n, j] - joints_in[n, p])
            rest_joints_out[n, j] = rest_j
            back_j = wp.transpose(wp_unitquat_to_rotmat(quats_in[n, j])) @ parent_back  # Rg_j^T
            inverse_out[n, j] = wp_rigid_transform(back_j, rest_j - back_j @ joints_in[n, j])

    @wp.kernel(module=name)
    def unpose_joints_rotmat(
        parents: wp.array(dtype=wp.int32),
        rotmats_in: wp.array2d(dtype=mat33),
        joints_in: wp.array2d(dtype=vec3),
        trans_in: wp.array(dtype=vec3),
        rest_joints_out: wp.array2d(dtype=vec3),
        inverse_out: wp.array2d(dtype=mat44),
    ):
        n = wp.tid()
        back = wp.transpose(rotmats_in[n, 0])
        rest = joints_in[n, 0] - trans_in[n]
        rest_joints_out[n, 0] = rest
        inverse_out[n, 0] = wp_rigid_transform(back, rest - back @ joints_in[n, 0])
        for j in range(1, parents.shape[0]):
            p = parents[j]
            parent_back = wp_rotation_of(inverse_out[n, p])
            rest_j = rest_joints_out[n, p] + parent_back @ (joints_in[n, j] - joints_in[n, p])
            rest_joints_out[n, j] = rest_j
            back_j = wp.transpose(rotmats_in[n, j]) @ parent_back
            inverse_out[n, j] = wp_rigid_transform(back_j, rest_j - back_j @ joints_in[n, j])

    @wp.kernel(module=name)
    def inverse_skin_blend(
        indices: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=scalar),
        inverse_in: wp.array2d(dtype=mat44),
        points_in: wp.array2d(dtype=vec3),
        points_out: wp.array2d(dtype=vec3),
    ):
        n, i = wp.tid()
        p = points_in[n, i]
        acc = vec3()
        for k in range(wp.static(K)):
            acc = acc + weights[i, k] * wp.transform_point(inverse_in[n, indices[i, k]], p)
        points_out[n, i] = acc

    @wp.kernel(module=name)
    def inverse_skin_exact(
        indices: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=scalar),
        inverse_in: wp.array2d(dtype=mat44),
        points_in: wp.array2d(dtype=vec3),
        points_out: wp.array2d(dtype=vec3),
    ):
        n, i = wp.tid()
        # blended forward transform x -> M x + b, from the inverses [Q | o]: forward is [Q^T | -Q^T o]
        M = mat33()
        b = vec3()
        for k in range(wp.static(K)):
            inv = inverse_in[n, indices[i, k]]
            forward = wp.transpose(wp_rotation_of(inv))
            M = M + weights[i, k] * forward
            b = b - weights[i, k] * (forward @ wp_translation_of(inv))
        points_out[n, i] = wp.inverse(M) @ (points_in[n, i] - b)

    return SimpleNamespace(
        name=name,
        unitquat=unpose_joints_unitquat,
        rotmat=unpose_joints_rotmat,
        blend=inverse_skin_blend,
        exact=inverse_skin_exact,
    )


# ----------------------------------------------------------------------------------------------
# launchers


def _joint_kernel(rotations: torch.Tensor, skin_count: int = 4):
    t = _common.types_for(rotations.dtype)
    k = _kernels(t.scalar, skin_count)
    kernel, rot_type = (k.rotmat, t.mat33) if _is_rotmat(rotations) else (k.unitquat, t.quat)
    return t, k, kernel, rot_type


def launch_unpose_joints(parents, rotations, joints, trans, rest_joints_out, inverse_out) -> None:
    """Unpose joints down the tree (Eq. 8-10) and write the per-joint inverse transforms (Eq. 11-12).

    Args:
        parents: (J,) int32 parent ids, root first, parents before children.
        rotations: (N, J, 4) local unit quaternions xyzw or (N, J, 3, 3) rotation matrices.
        joints: (N, J, 3) posed joint positions [m].
        trans: (N, 3) root translation [m] (the posed root minus the rest root).
        rest_joints_out: (N, J, 3) rest joints [m] (written).
        inverse_out: (N, J, 4, 4) inverse transforms posed -> rest [m] (written).
    """
    N = joints.shape[0]
    if N == 0:
        return
    t, k, kernel, rot_type = _joint_kernel(rotations)
    _common.load(k.name)
    v = _common.view
    _common.launch(
        kernel,
        N,
        inputs=[v(parents), v(rotations, rot_type), v(joints, t.vec3), v(trans, t.vec3)],
        outputs=[v(rest_joints_out, t.vec3), v(inverse_out, t.mat44)],
    )


def launch_inverse_skin_points(indices, weights, inverse_transforms, points, points_out, mode: str = "exact") -> None:
    """Inverse LBS of posed points with their own sparse weights (Eq. 13).

    Args:
        indices: (L, K) int32 joint ids per point.
        weights: (L, K) skin weights per point.
        inverse_transforms: (N, J, 4, 4) per-joint inverse transforms from `unpose_joints` [m].
        points: (N, L, 3) posed points [m].
        points_out: (N, L, 3) rest points [m] (written).
        mode: "exact" (inverse of the blended transform) or "blend" (the paper's Eq. 13).
    """
    N, L = points_out.shape[:2]
    if N == 0 or L == 0:
        return
    t = _common.types_for(points.dtype)
    k = _kernels(t.scalar, indices.shape[1])
    _common.load(k.name)
    v = _common.view
    _common.launch(
        getattr(k, mode),
        (N, L),
        inputs=[v(indices), v(weights), v(inverse_transforms, t.mat44), v(points, t.vec3)],
        outputs=[v(points_out, t.vec3)],
    )


# ----------------------------------------------------------------------------------------------
# torch bridges


class UnposeJointsFunction(torch.autograd.Function):
    """Differentiable joint unposing (gradients to rotations, posed joints, translation)."""

    @staticmethod
    def forward(ctx, parents, rotations, joints, trans):
        rest_joints = _common.empty(joints.shape, joints)
        inverse = _common.empty(joints.shape[:2] + (4, 4), joints)
        launch_unpose_joints(parents, rotations, joints, trans, rest_joints, inverse)
        ctx.save_for_backward(parents, rotations, joints, trans, rest_joints, inverse)
        return rest_joints, inverse

    @staticmethod
    def backward(ctx, grad_rest_joints, grad_inverse):
        parents, rotations, joints, trans, rest_joints, inverse = ctx.saved_tensors
        need = ctx.needs_input_grad
        adj_rotations = _common.zeros_or_none(need[1], rotations)
        adj_joints = _common.zeros_or_none(need[2], joints)
        adj_trans = _common.zeros_or_none(need[3], trans)
        if joints.shape[0] and any(need[1:]):
            t, _, kernel, rot_type = _joint_kernel(rotations)
            # the kernel reads its own outputs (parents' values): their adjoints accumulate into
            # the output gradients, so pass fresh copies
            adj_rest = torch.zeros_like(rest_joints) if grad_rest_joints is None else grad_rest_joints.contiguous().clone()
            adj_inverse = torch.zeros_like(inverse) if grad_inverse is None else grad_inverse.contiguous().clone()
            v = _common.view
            _common.launch_adjoint(
                kernel,
                joints.shape[0],
                inputs=[v(parents), v(rotations, rot_type), v(joints, t.vec3), v(trans, t.vec3)],
                outputs=[v(rest_joints, t.vec3), v(inverse, t.mat44)],
                adj_inputs=[None, v(adj_rotations, rot_type), v(adj_joints, t.vec3), v(adj_trans, t.vec3)],
                adj_outputs=[v(adj_rest, t.vec3), v(adj_inverse, t.mat44)],
            )
        return None, adj_rotations, adj_joints, adj_trans


class InverseSkinPointsFunction(torch.autograd.Function):
    """Differentiable inverse LBS of points (gradients to inverse transforms and points)."""

    @staticmethod
    def forward(ctx, indices, weights, inverse_transforms, points, mode):
        out = _common.empty(points.shape, points)
        launch_inverse_skin_points(indices, weights, inverse_transforms, points, out, mode)
        ctx.mode = mode
        ctx.save_for_backward(indices, weights, inverse_transforms, points, out)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        indices, weights, inverse_transforms, points, out = ctx.saved_tensors
        need = ctx.needs_input_grad
        adj_inverse = _common.zeros_or_none(need[2], inverse_transforms)
        adj_points = _common.zeros_or_none(need[3], points)
        if (need[2] or need[3]) and out.numel():
            t = _common.types_for(points.dtype)
            k = _kernels(t.scalar, indices.shape[1])
            v = _common.view
            _common.launch_adjoint(
                getattr(k, ctx.mode),
                out.shape[:2],
                inputs=[v(indices), v(weights), v(inverse_transforms, t.mat44), v(points, t.vec3)],
                outputs=[v(out, t.vec3)],
                adj_inputs=[None, None, v(adj_inverse, t.mat44), v(adj_points, t.vec3)],
                adj_outputs=[v(grad_out.contiguous(), t.vec3)],
            )
        return None, None, adj_inverse, adj_points, None


# ----------------------------------------------------------------------------------------------
# public torch functions


def _check_mode(mode: str) -> None:
    if mode not in UNPOSE_MODES:
        raise ValueError(f"unknown unposing mode {mode!r}; expected one of {UNPOSE_MODES}")


def unpose_joints(
    parents: torch.Tensor | Sequence[int],
    rotations: torch.Tensor,
    joints: torch.Tensor,
    trans: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rest joints (N, J, 3) [m] and inverse transforms (N, J, 4, 4) of posed joints (Eq. 8-12).

    Args:
        parents: (J,) parent ids, root first, parents before children.
        rotations: (N, J, 4) local unit quaternions xyzw or (N, J, 3, 3) local rotation matrices.
        joints: (N, J, 3) posed joints [m] (e.g. the ATN's J_in).
        trans: (N, 3) root translation [m]; None: zeros (the rest root is the posed root).
    """
    return UnposeJointsFunction.apply(_parents_tensor(parents), rotations.contiguous(), joints.contiguous(), _default_trans(trans, joints))


def inverse_skin_points(
    indices: torch.Tensor,
    weights: torch.Tensor,
    inverse_transforms: torch.Tensor,
    points: torch.Tensor,
    mode: str = "exact",
) -> torch.Tensor:
    """Rest points (N, L, 3) [m] of posed points (N, L, 3) with weights (L, K) (Eq. 13, see module doc).

    Args:
        indices: (L, K) int32 joint ids; weights: (L, K) skin weights (e.g. of median patch vertices).
        inverse_transforms: (N, J, 4, 4) from `unpose_joints`.
        points: (N, L, 3) posed points [m] (e.g. markers L').
        mode: "exact" or "blend".
    """
    _check_mode(mode)
    return InverseSkinPointsFunction.apply(
        indices.to(torch.int32).contiguous(), weights.contiguous(), inverse_transforms.contiguous(), points.contiguous(), mode
    )


def unpose_correction(
    parents: torch.Tensor | Sequence[int],
    rotations: torch.Tensor,
    reference_joints: torch.Tensor,
    reference_points: torch.Tensor,
    indices: torch.Tensor,
    weights: torch.Tensor,
    mode: str = "blend",
) -> torch.Tensor:
    """Eq. 14 correction offsets (N, L, 3) [m]: T*(rho) - unpose(pose(T*(rho))) on a reference body.

    Args:
        parents: (J,) parent ids.
        rotations: (N, J, 4) or (N, J, 3, 3) local rotations (the predicted pose).
        reference_joints: (J, 3) or (N, J, 3) rest joints of the reference body [m].
        reference_points: (L, 3) reference rest points [m] (the median patch vertices T*(rho)).
        indices: (L, K) int32 joint ids and weights: (L, K) skin weights of those points.
        mode: the unposing mode the correction is for ("blend": the paper's; "exact": ~0).
    """
    _check_mode(mode)
    N = rotations.shape[0]
    joints = reference_joints.expand(N, -1, -1) if reference_joints.dim() == 2 else reference_joints
    transforms = forward_kinematics(parents, joints, rotations)
    posed = skin_points(indices, weights, reference_points, transforms, joints)
    _, inverse = unpose_joints(parents, rotations, posed_joints(transforms))
    return reference_points - inverse_skin_points(indices, weights, inverse, posed, mode)


def unpose_landmarks(
    indices: torch.Tensor,
    weights: torch.Tensor,
    inverse_transforms: torch.Tensor,
    landmarks: torch.Tensor,
    mode: str = "exact",
    correction: torch.Tensor | None = None,
) -> torch.Tensor:
    """Unposed landmarks (N, L, 3) [m] (Eq. 13, plus the Eq. 14 `correction` (N, L, 3) if given)."""
    rest = inverse_skin_points(indices, weights, inverse_transforms, landmarks, mode)
    return rest if correction is None else rest + correction


# ----------------------------------------------------------------------------------------------
# pure-torch references


def unpose_joints_reference(
    parents: torch.Tensor | Sequence[int],
    rotations: torch.Tensor,
    joints: torch.Tensor,
    trans: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pure-torch twin of `unpose_joints`."""
    parent_list = [int(p) for p in torch.as_tensor(parents).tolist()]
    rotmats = rotations if _is_rotmat(rotations) else unitquat_to_rotmat(rotations)
    trans = _default_trans(trans, joints)
    N, J = joints.shape[:2]
    backs = [rotmats[:, 0].transpose(-1, -2)]
    rests = [joints[:, 0] - trans]
    for j in range(1, J):
        p = parent_list[j]
        rests.append(rests[p] + (backs[p] @ (joints[:, j] - joints[:, p]).unsqueeze(-1)).squeeze(-1))
        backs.append(rotmats[:, j].transpose(-1, -2) @ backs[p])
    back = torch.stack(backs, dim=1)
    rest = torch.stack(rests, dim=1)
    inverse = torch.zeros(N, J, 4, 4, dtype=joints.dtype, device=joints.device)
    inverse[..., :3, :3] = back
    inverse[..., :3, 3] = rest - (back @ joints.unsqueeze(-1)).squeeze(-1)
    inverse[..., 3, 3] = 1
    return rest, inverse


def inverse_skin_points_reference(
    indices: torch.Tensor,
    weights: torch.Tensor,
    inverse_transforms: torch.Tensor,
    points: torch.Tensor,
    mode: str = "exact",
) -> torch.Tensor:
    """Pure-torch twin of `inverse_skin_points`."""
    _check_mode(mode)
    inv = inverse_transforms[:, indices.long()]  # (N, L, K, 4, 4)
    w = weights.unsqueeze(-1).unsqueeze(-1)
    if mode == "blend":
        blended = (w * inv).sum(dim=2)
        return (blended[..., :3, :3] @ points.unsqueeze(-1)).squeeze(-1) + blended[..., :3, 3]
    forward = inv[..., :3, :3].transpose(-1, -2)
    M = (w * forward).sum(dim=2)
    b = -(weights.unsqueeze(-1) * (forward @ inv[..., :3, 3:]).squeeze(-1)).sum(dim=2)
    return torch.linalg.solve(M, (points - b).unsqueeze(-1)).squeeze(-1)


def unpose_correction_reference(
    parents: torch.Tensor | Sequence[int],
    rotations: torch.Tensor,
    reference_joints: torch.Tensor,
    reference_points: torch.Tensor,
    indices: torch.Tensor,
    weights: torch.Tensor,
    mode: str = "blend",
) -> torch.Tensor:
    """Pure-torch twin of `unpose_correction`."""
    N = rotations.shape[0]
    joints = reference_joints.expand(N, -1, -1) if reference_joints.dim() == 2 else reference_joints
    transforms = forward_kinematics_reference(parents, joints, rotations)
    posed = skin_points_reference(indices, weights, reference_points, transforms, joints)
    _, inverse = unpose_joints_reference(parents, rotations, posed_joints(transforms))
    return reference_points - inverse_skin_points_reference(indices, weights, inverse, posed, mode)
