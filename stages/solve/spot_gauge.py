"""The head's turn that the calibrated spots took over: handed back to the pose.

A marker's spot is calibrated per take (`attachments.calibrate_attachments`: where the take's
observations, unposed with the solved pose, fall on the rest body). That leaves a gauge freedom:
turn an end segment (the head, a hand, a foot: no child joint's position fixes its turn) by some
rotation and turn its markers' spots back by it, and every fitted marker stays where it was. The
calibration keeps whatever turn the network gave: on synthetic takes of held-out subjects (fixed
random spots), the refined heads were 4-9 degrees off in every frame alike, with residuals of
2 mm; the head is a third of the default body's vertices.

Where a subject wears its markers differs from the layout spot by a few cm, one way or another
for each marker; turned all together about the joint they are not (a layout puts its markers on
the segment's landmarks). So the rotation about the joint that best carries the layout's spots of
a segment's markers onto their calibrated spots (rest pose, Kabsch about the joint,
`spot_rotation`) is the pose's error, not the subject's: `hand_back` turns the segment by it (its
local rotation times it, its children turned along), after which the spots are calibrated again
(`inference._calibrate`, `[solve] spot_gauge`: in the refinement, and only where the segment's
markers still fit). For segments of `GAUGE_JOINTS` with `MIN_MARKERS` seen markers or more, at
most `MAX_ANGLE`.

Only the head: spots drawn at random over their patches (as the synthetic takes place them) turn
the head's five markers 5.0 degrees about the head joint (median; p90 7.7), less than the
network's error; the two hand markers of a 67-marker layout 12 (p90 31), and with the feet
turned too, the synthetic feet's vertex error went from 11.5 to 17.0 mm.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from warp_kernels.rotations import rotmat_to_rotvec, rotmat_to_unitquat, rotvec_to_rotmat, unitquat_multiply

from .attachments import Attachments
from .body import SolveBody
from .procrustes import best_rotation

__all__ = ["GAUGE_JOINTS", "MAX_ANGLE", "MIN_MARKERS", "hand_back", "spot_rotation", "spot_rotations"]

GAUGE_JOINTS: tuple[str, ...] = ("head",)
"""The segments whose turn the spots give back (see the module docstring for why only the head)."""
MIN_MARKERS = 3
"""Seen markers a segment needs (fewer leave the rotation about their line free)."""
MAX_ANGLE = math.radians(30.0)
"""[rad] a larger turn is clamped to this (a marker far off its patch is `outliers`' case)."""


def spot_rotation(pivot: np.ndarray, layout: np.ndarray, calibrated: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation R about `pivot` (3,) that best carries `layout` points (K, 3) onto
    `calibrated` points (K, 3): argmin sum |R (l - p) - (c - p)|^2 (Kabsch, no translation)."""
    a = np.asarray(layout, np.float64) - pivot
    b = np.asarray(calibrated, np.float64) - pivot
    R, _ = best_rotation(torch.as_tensor(a.T @ b)[None])  # H = sum a b^T
    return R[0].numpy()


def _clamped(R: np.ndarray, max_angle: float) -> np.ndarray:
    """R with its angle clamped to `max_angle` [rad] (same axis)."""
    rotvec = rotmat_to_rotvec(torch.as_tensor(R, dtype=torch.float64))
    angle = float(rotvec.norm())
    if angle <= max_angle:
        return R
    return rotvec_to_rotmat(rotvec * (max_angle / angle)).numpy()


def spot_rotations(body: SolveBody, betas: torch.Tensor, attachments: Attachments, seen: np.ndarray, dominant: np.ndarray,
                   *, joints=GAUGE_JOINTS, min_markers: int = MIN_MARKERS, max_angle: float = MAX_ANGLE) -> dict[int, np.ndarray]:
    """Per gauge joint (index) with enough seen markers: the turn (3, 3) of its markers' calibrated
    spots from their layout spots about the joint, on the shaped rest body.

    Args:
        betas: (B,); attachments: the calibrated spots (M markers); seen: (M,) bool, markers with
            observations; dominant: (M,) each marker's dominant skinning joint.
    """
    names = list(body.model.joint_names)
    # the shaped rest body at the spots' vertices only (the triangles' corners, the layout spots)
    ids = torch.cat([attachments.triangles.reshape(-1).long(), body.median_vertex])
    with torch.no_grad():
        rest = (body.v_template[ids] + torch.einsum("b,vbc->vc", betas, body.shapedirs[ids])).numpy().astype(np.float64)
        rest_joints = body.rest_joints(betas[None])[0].numpy().astype(np.float64)
    M = attachments.triangles.shape[0]
    bary = attachments.barycentric.numpy().astype(np.float64)
    calibrated = (bary[..., None] * rest[: 3 * M].reshape(M, 3, 3)).sum(1)  # (M, 3)
    layout = rest[3 * M :]  # (M, 3)
    out = {}
    for name in joints:
        if name not in names:
            continue
        j = names.index(name)
        cols = np.flatnonzero(seen & (dominant == j))
        if cols.size < min_markers:
            continue
        R = spot_rotation(rest_joints[j], layout[cols], calibrated[cols])
        out[j] = _clamped(R, max_angle)
    return out


def hand_back(quats: torch.Tensor, rotations: dict[int, np.ndarray]) -> torch.Tensor:
    """Local rotations (N, J, 4) xyzw with each joint j of `rotations` turned by its R (3, 3) in
    its own frame (L_j R: the segment and its children turn, its parent does not)."""
    out = quats.clone()
    for j, R in rotations.items():
        q = rotmat_to_unitquat(torch.as_tensor(R, dtype=quats.dtype)[None])[0]
        out[:, j] = unitquat_multiply(out[:, j], q.expand_as(out[:, j]))
    return out
