"""Closed-form alignment of the solved skeleton to the observed markers (after the network).

The network's pose is good to a few centimetres (the arm chain's twist about the bones is what
it regresses worst); the markers, once attached to the body (`attachments`), pin each bone down
much better. A sweep goes down the kinematic tree, parents first:
- the root takes the rigid motion (rotation + translation) that best fits every attached marker;
- every other joint takes the rotation about its own (current) position that best fits the
  markers of its subtree, its descendants following (Kabsch about a fixed centre), each marker
  weighed less the further down the tree it sits (`DESCENDANT_WEIGHT`).
A marker belongs to the joint that moves it most (the largest summed skin weight of its
attachment triangle). A joint keeps its rotation in frames where its subtree has fewer than two
observed markers or where they lie in line with it (the twist about that line is unknown).
Every fit is exact (an SVD, no step size, no learning rate); a pass is a sweep followed by a
re-calibration of the attachments on the new poses, so the markers' spots follow the better
pose. This is not `--refine`: no optimiser, no priors, no joint limits (projecting onto the limit
table's quaternion box after each pass put cmu_85_02 back at 12.2 mm: the table is tighter than
real motion, the network's own poses leave it in 8 % of the joint rotations, the aligned ones in
15 %), each frame fitted on its own; on the shared real takes three passes of three sweeps bring
the median residual from 12-17 mm (the network alone) to 7-10 mm at 2-4 ms per frame.
"""

from __future__ import annotations

import numpy as np
import torch

from warp_kernels.rotations import rotmat_to_unitquat, unitquat_to_rotmat

from .attachments import Attachments, _attachment_weights, fitted_markers
from .body import SolveBody
from .procrustes import best_rotation, kabsch

__all__ = ["align_to_markers", "cauchy_weights", "gaussian_filter", "marker_joints", "robust_weights", "smooth_poses"]

IN_LINE_RATIO = 0.02
"""A subtree's markers are in line with its joint (rotation about that line unknown) when the
second singular value of their cross-covariance is below this share of the first."""


DESCENDANT_WEIGHT = 0.5
"""A joint's fit weighs the markers of its subtree by this power of how many bones further down
they sit (its own markers 1, its children's 0.5, ...): with all alike the many arm markers turned
the spine to help the arms and left the sternum 18 mm off (feed-forward cmu_85_02 7.96 / 29.8 mm
median / p95 -> 6.95 / 27.5, pig_tennis_serve 7.17 / 29.8 -> 6.27 / 27.1; 0.3 and 0.7 in between);
the deeper joints are fitted after, on their own markers."""


def marker_joints(body: SolveBody, attachments: Attachments) -> torch.Tensor:
    """(M,) int64: per marker the joint whose rotation moves it most."""
    idx, w = _attachment_weights(body, attachments.triangles.numpy(), attachments.barycentric.numpy())
    per_joint = torch.zeros(idx.shape[0], len(body.model.parents), dtype=w.dtype).scatter_add_(1, idx, w)
    return per_joint.argmax(1)


def cauchy_weights(distance: torch.Tensor, scale: float | torch.Tensor) -> torch.Tensor:
    """Cauchy (Lorentzian) IRLS weights 1 / (1 + (d / scale)^2) of distances (...) [m]; `scale`
    a number or a tensor that broadcasts against them."""
    return 1.0 / (1.0 + (distance / scale).square())


TRANSIENT_SCALE = 0.05
"""`robust_weights`: the Cauchy scale [m] of how much further than usual a marker is in a frame."""


def robust_weights(distance: torch.Tensor, valid: torch.Tensor, scale: float) -> torch.Tensor:
    """(N, K) Cauchy weights of one joint's markers from their distances (N, K) [m] to their spots
    (valid (N, K)), split into where the marker sits and what the pose does: its median distance
    over the take's valid frames D weighed at `scale` [m], its distance beyond D in a frame
    weighed at the wider `TRANSIENT_SCALE`: 1 / (1 + (D / scale)^2) / (1 + ((d - D)+ / 0.05)^2).

    Why: a marker off its spot in every frame is off the body's reach (on another limb, swapped,
    a placement its spot cannot follow) and must not drag the bone. One off in a few frames is
    mostly the pose there: pig_tennis_serve's heel marker at heel strikes, 24-34 mm off while the
    toe marker fit, counted as an outlier by a per-frame weight at 20 mm, and the foot stayed
    rolled and in the floor. A bone whose markers are all far in a frame keeps their weights alike.
    Against a per-frame weight at 20 mm (3x the frame's median where 4 or more markers were far),
    feed-forward on the shared takes: p95 lower on 7 of 8 (vicon_zerowire 10.0 -> 9.4, cmu_85_12
    17.7 -> 16.9, pig_tennis_serve 12.7 -> 12.3 mm; qualisys 14.2 -> 14.3), medians 0.0-0.13 mm
    higher, the floor p05 up on four (cmu_85_12 -37.9 -> -35.2 mm); refine 400 medians within
    -0.03 / +0.02 mm, p95 lower on five (basketball 9.2 -> 8.4), higher on cmu_85_02 (11.7 ->
    11.9) and pig_tennis_serve (9.6 -> 9.9)."""
    masked = torch.where(valid, distance, torch.full_like(distance, float("nan")))
    usual = torch.nan_to_num(torch.nanmedian(masked, dim=0).values, nan=0.0)  # (K,)
    return cauchy_weights(usual, scale)[None] * cauchy_weights((distance - usual).clamp_min(0.0), TRANSIENT_SCALE)


_OUTSIDE = 1 << 30
"""`_depths` where joint b is not in joint a's subtree."""


def _depths(parents: np.ndarray) -> np.ndarray:
    """(J, J) tree edges from joint a down to joint b where b is in a's subtree (a itself: 0),
    `_OUTSIDE` elsewhere."""
    J = len(parents)
    depth = np.full((J, J), _OUTSIDE, dtype=np.int64)
    for b in range(J):
        a, d = b, 0
        while a >= 0:
            depth[a, b] = d
            a, d = parents[a], d + 1
    return depth


@torch.no_grad()
def align_to_markers(
    body: SolveBody,
    quats: torch.Tensor,
    trans: torch.Tensor,
    betas: torch.Tensor,
    markers: torch.Tensor,
    valid: torch.Tensor,
    attachments: Attachments,
    *,
    sweeps: int = 1,
    robust_scale: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Poses that fit the attached markers better, frame by frame (see the module docstring).

    Args:
        quats: (N, J, 4) local rotations; trans: (N, 3) translation [m]; betas: (B,) the shape.
        markers: (N, M, 3) observed markers [m]; valid: (N, M) bool.
        attachments: where each of the M markers sits on the body.
        sweeps: top-down sweeps over the tree (each starts from the last).
        robust_scale: > 0: every fit weighs each marker by Cauchy weights of its current distance
            to its fitted position (`robust_weights`: its take-wide median at c = `robust_scale`
            [m], its excess over that in the frame at a wider c), so that one marker far from its
            spot in every frame (on another limb, swapped) cannot drag the bone; 0: all alike.
    Returns:
        local rotations (N, J, 4) and translation (N, 3).
    """
    parents = body.model.parents
    owner = marker_joints(body, attachments)
    below = _depths(parents)[:, owner.numpy()]  # (J, M): bones from each joint down to each marker's owner
    subtree_markers = [torch.as_tensor(np.flatnonzero(row < _OUTSIDE)) for row in below]
    depth_weight = [torch.as_tensor(DESCENDANT_WEIGHT ** below[j, cols.numpy()], dtype=quats.dtype)
                    for j, cols in enumerate(subtree_markers)]  # fmt: skip
    rot = unitquat_to_rotmat(quats).clone()
    trans = trans.clone()
    N = rot.shape[0]
    eye = torch.eye(3, dtype=rot.dtype).expand(N, 3, 3)
    changed = torch.zeros(quats.shape[:2], dtype=torch.bool)  # (N, J): the others keep their exact input
    for _ in range(sweeps):
        for j, columns in enumerate(subtree_markers):
            if columns.numel() < 2:
                continue
            posed = body.pose(rot, betas.expand(N, -1), trans)
            fitted = fitted_markers(body, betas, posed, attachments.subset(columns))
            observed = markers[:, columns]
            weight = valid[:, columns].to(rot.dtype)
            enough = weight.sum(1) >= 2
            weight = weight * depth_weight[j]
            if robust_scale > 0:
                distance = (fitted - observed).norm(dim=-1)
                weight = weight * robust_weights(distance, valid[:, columns], robust_scale)
            if j == 0:
                R, c_fit, c_obs = kabsch(fitted, observed, weight, min_points=2)
                root = posed.joints[:, 0]
                moved = c_obs + torch.einsum("nij,nj->ni", R, root - c_fit)
                R = torch.where(enough[:, None, None], R, eye)
                trans = torch.where(enough[:, None], trans + moved - root, trans)
                rot[:, 0] = R @ rot[:, 0]
                changed[:, 0] |= enough
                continue
            centre = posed.joints[:, j : j + 1]
            R, spread = _rotation_about(fitted - centre, observed - centre, weight)
            R = torch.where((enough & spread)[:, None, None], R, eye)
            changed[:, j] |= enough & spread
            # world_j' = R world_j, with world_j = world_parent local_j
            parent = posed.transforms[:, parents[j], :3, :3]
            rot[:, j] = parent.transpose(1, 2) @ R @ parent @ rot[:, j]
    return torch.where(changed.unsqueeze(-1), rotmat_to_unitquat(rot), quats), trans


def _rotation_about(source: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation (N, 3, 3) about the origin taking weighted source (N, K, 3) onto target, and (N,)
    bool: the points are spread enough around the origin to fix it."""
    R, S = best_rotation(torch.einsum("nk,nki,nkj->nij", weight, source, target))
    return R, S[:, 1] > IN_LINE_RATIO * S[:, 0].clamp_min(1e-30)


def gaussian_filter(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian low-pass of x (N, C) along N with a standard deviation of `sigma` frames (> 0),
    the edges replicated."""
    radius = max(1, int(np.ceil(3 * sigma)))
    offsets = torch.arange(-radius, radius + 1, dtype=x.dtype)
    kernel = torch.exp(-0.5 * (offsets / sigma) ** 2)
    kernel = kernel / kernel.sum()
    padded = torch.cat([x[:1].expand(radius, -1), x, x[-1:].expand(radius, -1)])
    return torch.nn.functional.conv1d(padded.T.unsqueeze(1), kernel.view(1, 1, -1)).squeeze(1).T


def smooth_poses(quats: torch.Tensor, trans: torch.Tensor, sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian low-pass over frames of local rotations (N, J, 4) and translation (N, 3), with a
    standard deviation of `sigma` frames (<= 0: unchanged): the per-frame fits pass the markers'
    own noise on to the bones. Quaternions are made sign-continuous first and renormalised."""
    if sigma <= 0 or quats.shape[0] < 3:
        return quats, trans
    q = quats.clone()
    # q and -q are the same rotation: keep neighbours on the same side before averaging
    flip = torch.cumprod(torch.where((q[1:] * q[:-1]).sum(-1) < 0, -1.0, 1.0).to(q.dtype), 0)
    q[1:] = q[1:] * flip.unsqueeze(-1)
    shape = q.shape
    q = gaussian_filter(q.reshape(shape[0], -1), sigma).reshape(shape)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return q, gaussian_filter(trans, sigma)
