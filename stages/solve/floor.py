"""Toes on the floor: the toe joints no marker shows bend up where they would go through it.

No shipped layout has two markers on the toes (the SMPL layout's "foot" joints), so their rotation
stays at rest: flat with the sole. That is right while the foot is flat on the ground, but when
the heel lifts (push-off, a tennis serve's toes) rest toes point down into the floor: the body's
lowest point was 20-60 mm below the floor on the shared takes, always a toe. `lift_toes` turns
each such toe joint about its lateral axis (dorsiflexion, what real toes do there) by the least
angle that brings its lowest sole point up to the floor, up to `max_lift` radians. Toes are not
lifted above the rest of their foot: where the heel itself is below the floor (the whole body sits
low), they come up to the heel's height only. Before, they took the largest lift there: on
cmu_135_02, whose soles are 50 mm in the floor in 5 % of the frames, the right toes of 1,600 of
5,202 frames were bent up 57 degrees, and the foot still went through the floor.

The floor is the lab's y = 0 (C3D takes are recorded with the origin on the floor); `floor_height`
checks that the take agrees: its foot markers' low heights must sit within a few centimetres
above it, else the take is not on that floor and the toes are left alone.
"""

from __future__ import annotations

import numpy as np
import torch

from .body import SolveBody

__all__ = ["TOE_JOINTS", "floor_height", "lift_toes"]

TOE_JOINTS = ("left_foot", "right_foot")
"""SMPL's names of the toe joints (the ball of the foot)."""

FOOT_MARKER_SUFFIXES = ("HEE", "TOE", "MT5", "MT1", "RSTBEEF")

_ANGLE_BLOCK = 4
"""`lift_toes` tries this many lift angles at a time (most frames clear the floor within a few)."""


def floor_height(labels, positions: np.ndarray, valid: np.ndarray, *, most_above: float = 0.08, most_below: float = 0.03) -> float | None:
    """The floor's height [m] (0) when the take's foot markers stand on it, else None.

    Args:
        labels: (M,) superset labels of the columns; positions (N, M, 3) [m]; valid (N, M).
        most_above / most_below: the 2nd percentile of the lowest foot marker per frame must lie
            at most this far above / below y = 0 (a marker on the foot is 1-5 cm up).
    """
    cols = [i for i, l in enumerate(labels) if l[:1] in "LR" and l[1:] in FOOT_MARKER_SUFFIXES]
    if not cols:
        return None
    heights = np.where(valid[:, cols], positions[:, cols, 1], np.inf).min(1)
    heights = heights[np.isfinite(heights)]
    if heights.size < 10:
        return None
    low = float(np.percentile(heights, 2))
    return 0.0 if -most_below <= low <= most_above else None


def _sole_points(body: SolveBody, joint: int, min_weight: float = 0.1) -> torch.Tensor:
    """Rest vertices (K,) that `joint` moves by at least `min_weight` and that lie below it (the
    sole under the toes and the ball of the foot)."""
    weights = body.model.weights[:, joint]
    below = body.model.v_template[:, 1] <= body.model.rest_joints()[joint, 1]
    return torch.as_tensor(np.flatnonzero((weights >= min_weight) & below))


@torch.no_grad()
def lift_toes(
    body: SolveBody,
    quats: torch.Tensor,
    trans: torch.Tensor,
    betas: torch.Tensor,
    floor: float,
    *,
    max_lift: float = 1.0,
    steps: int = 41,
    closest_slack: float = 0.002,
    joints: tuple[str, ...] = TOE_JOINTS,
) -> torch.Tensor:
    """Local rotations (N, J, 4) with each toe that goes through the floor bent up onto it (or up to
    the rest of its foot's sole where that is lower than the floor).

    Args:
        quats: (N, J, 4) xyzw local rotations; trans (N, 3) [m]; betas (B,).
        floor: the floor's height [m].
        max_lift: the largest dorsiflexion tried [rad]; `steps` angles from 0 to it are tried.
        closest_slack: where no angle clears, the least one whose lowest point is within this of
            the highest reached [m].
        joints: the toe joints to treat (leaves of the tree that no marker shows).
    The sole points are skinned exactly (linear blend): a point keeps the other joints' share of
    its position and takes the toe's share from the turned toe.
    """
    from warp_kernels.rotations import rotmat_to_unitquat, rotvec_to_rotmat, unitquat_to_rotmat

    names = list(body.model.joint_names)
    N = quats.shape[0]
    posed = body.pose(quats, betas.expand(N, -1), trans)
    rest = (body.v_template + torch.einsum("b,vbc->vc", betas, body.shapedirs)).to(quats.dtype)
    angles = torch.linspace(0.0, -max_lift, steps, dtype=quats.dtype)  # about +x: negative lifts the tips
    Rx = rotvec_to_rotmat(torch.stack([angles, torch.zeros_like(angles), torch.zeros_like(angles)], -1))  # (A, 3, 3)
    out = quats.clone()
    local = unitquat_to_rotmat(quats)
    for name in joints:
        j = names.index(name)
        parent = int(body.model.parents[j])
        ids = _sole_points(body, j)
        if ids.numel() == 0:
            continue
        share = torch.as_tensor(body.model.weights[ids.numpy(), j], dtype=quats.dtype)  # (K,)
        # the rest of the foot's sole (heel, midfoot): the toes need not come up higher than it
        foot = _sole_points(body, parent)
        foot = foot[~torch.isin(foot, ids)]
        heights = body.vertices(betas.expand(N, -1), posed, torch.cat([ids, foot]))[..., 1]  # (N, K + H) as posed
        now, foot_heights = heights[:, : ids.numel()], heights[:, ids.numel() :]
        target = torch.full((N,), floor, dtype=quats.dtype)
        if foot.numel():
            target = torch.clamp(foot_heights.amin(-1), max=floor)
        need = torch.nonzero(now.amin(-1) < target).flatten()  # frames whose toes go through
        if need.numel() == 0:
            continue
        offsets = rest[ids] - posed.rest_joints[0, j]  # (K, 3) from the toe joint, rest frame
        offset_now = torch.einsum("njk,pk->npj", local[need, j], offsets)  # (n, K, 3)
        parent_y = posed.transforms[need, parent, 1, :3]  # (n, 3)
        base = now[need] - share * torch.einsum("nc,npc->np", parent_y, offset_now)  # (n, K): the toe's share taken out
        # the least lift that clears the floor; where none does, the least that comes within
        # `closest_slack` of the closest (past the ball of the foot a larger lift gains nothing
        # but curled toes). The angles are tried in blocks, each only for the frames that no
        # smaller angle cleared (the same answer as trying all at once, without (n, A, K) heights)
        first = torch.zeros(need.numel(), dtype=torch.int64)
        lows = torch.full((need.numel(), steps), -torch.inf, dtype=quats.dtype)
        open_ = torch.arange(need.numel())
        for a0 in range(0, steps, _ANGLE_BLOCK):
            if open_.numel() == 0:
                break
            a1 = min(steps, a0 + _ANGLE_BLOCK)
            # a sole point's height under the turn Rx[a]: y-row of the parent's rotation . Rx[a] .
            # the toe's local rotation . its offset (only the height is needed)
            turned = torch.einsum("nc,acd->nad", parent_y[open_], Rx[a0:a1])  # (o, a, 3)
            lowest = (base[open_, None] + share * torch.einsum("nad,npd->nap", turned, offset_now[open_])).amin(-1)  # (o, a)
            lows[open_, a0:a1] = lowest
            above = lowest >= target[need[open_], None]
            cleared = above.any(1)
            first[open_[cleared]] = a0 + above[cleared].to(torch.int64).argmax(1)
            open_ = open_[~cleared]
        if open_.numel():
            near = lows[open_] >= lows[open_].amax(1, keepdim=True) - closest_slack
            first[open_] = near.to(torch.int64).argmax(1)
        out[need, j] = rotmat_to_unitquat(Rx[first] @ local[need, j])
    return out
