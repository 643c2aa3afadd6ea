"""Numpy forward kinematics and skinning of a BodyModel (for export, asset building, checks).

The differentiable Warp/torch versions used by the solver live in `warp_kernels`; this module is
the plain reference used where no gradient is needed.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .model import BodyModel

__all__ = ["global_transforms", "pose_body", "rotvec_to_rotmat"]


def rotvec_to_rotmat(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (..., 3) [rad] -> rotation matrices (..., 3, 3).

    scipy on the flattened array: 7x faster than a numpy Rodrigues on (600, 24) vectors (0.42 ms
    vs 2.9 ms). The quaternion helpers are `pipeline.core.rig.quat`; this one lives here because
    `pipeline.core.rig` imports the body package.
    """
    rotvec = np.asarray(rotvec, dtype=np.float64)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(*rotvec.shape[:-1], 3, 3)


def global_transforms(parents: np.ndarray, rotmats: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """SMPL forward kinematics.

    Args:
        parents: (J,) parent ids, -1 for the root; parents precede children.
        rotmats: (N, J, 3, 3) local rotations relative to the parent, in the rest frame.
        rest_joints: (N, J, 3) or (J, 3) rest joint positions [m].
    Returns:
        (N, J, 4, 4) world transforms G_j of each joint frame.
    """
    N, J = rotmats.shape[:2]
    rest_joints = np.broadcast_to(rest_joints, (N, J, 3))
    G = np.zeros((N, J, 4, 4))
    for j in range(J):
        p = parents[j]
        local = np.zeros((N, 4, 4))
        local[:, :3, :3] = rotmats[:, j]
        local[:, :3, 3] = rest_joints[:, j] - (rest_joints[:, p] if p >= 0 else 0.0)
        local[:, 3, 3] = 1.0
        G[:, j] = local if p < 0 else G[:, p] @ local
    return G


def pose_body(
    model: BodyModel,
    betas: np.ndarray,
    rotmats: np.ndarray,
    trans: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Shaped, posed, skinned body.

    Args:
        betas: (N, B') or (B',) shape coefficients.
        rotmats: (N, J, 3, 3) local joint rotations.
        trans: (N, 3) root translation [m] (None = 0).
    Returns:
        vertices (N, V, 3) and joints (N, J, 3) [m].
    """
    N = rotmats.shape[0]
    betas = np.broadcast_to(np.asarray(betas, dtype=np.float64), (N, np.shape(betas)[-1]))
    shaped = model.shaped_vertices(betas)  # (N, V, 3)
    rest_joints = np.einsum("jv,nvc->njc", model.J_regressor, shaped)
    if model.has_posedirs:
        pose_feature = (rotmats[:, 1:] - np.eye(3)).reshape(N, -1)
        shaped = shaped + np.einsum("vcp,np->nvc", model.posedirs, pose_feature)
    G = global_transforms(model.parents, rotmats, rest_joints)
    # Skinning transforms map rest positions: A_j = G_j [I | -J_j].
    A = G.copy()
    A[:, :, :3, 3] -= np.einsum("njab,njb->nja", G[:, :, :3, :3], rest_joints)
    T = np.einsum("vj,njab->nvab", model.weights, A)
    vertices = np.einsum("nvab,nvb->nva", T[:, :, :3, :3], shaped) + T[:, :, :3, 3]
    joints = G[:, :, :3, 3]
    if trans is not None:
        vertices = vertices + np.asarray(trans)[:, None]
        joints = joints + np.asarray(trans)[:, None]
    return vertices, joints
