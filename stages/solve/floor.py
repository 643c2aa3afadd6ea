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
above it, else the take is not on that floor and the toes are left alone. Where foot markers go
lower than a marker's radius above y = 0, the floor is that much lower (a marker's centre cannot
be closer to the floor it touches).

The refinement can keep the soles under the ankles (heel, midfoot) out of the floor too
(`sole_points`, `sole_heights`, `floor_penetration`; `[solve] refine_floor_weight`): the markers
alone let the fitted spots slide up the foot while the body sinks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .alignment import gaussian_filter
from .body import PosedBody, SolveBody

__all__ = [
    "ANKLE_JOINTS",
    "FLOOR_TOLERANCE",
    "MARKER_RADIUS",
    "TOE_JOINTS",
    "Soles",
    "floor_height",
    "floor_penetration",
    "lift_toes",
    "sole_heights",
    "sole_points",
]

TOE_JOINTS = ("left_foot", "right_foot")
"""SMPL's names of the toe joints (the ball of the foot)."""

ANKLE_JOINTS = ("left_ankle", "right_ankle")
"""SMPL's names of the ankle joints (their sole: the heel and the midfoot)."""

FOOT_MARKER_SUFFIXES = ("HEE", "TOE", "MT5", "MT1", "RSTBEEF")

FLOOR_TOLERANCE = 0.010
"""[m] the refinement's floor term acts on sole points deeper than this below the floor: the
marker evidence that puts a sole a few millimetres in (a marker placed low on the heel, skin
compressed under the heel pad) is not fought (0 instead of 10 mm: qualisys refined p95 10.3 ->
14.2 mm against 11.7)."""

SOLE_THICKNESS = 0.02
"""[m] `sole_points` takes the foot's skin up to this far above its lowest rest point: the
plantar surface and the heel's rim, what touches the floor when the foot tilts."""

SOLE_POINTS = 64
"""`sole_points` samples about this many points of each sole (the refinement poses them every step)."""

MARKER_RADIUS = 0.007
"""[m] of a 14 mm marker: how far its centre stays above the floor it touches, at the least."""

_ANGLE_BLOCK = 4
"""`lift_toes` tries this many lift angles at a time (most frames clear the floor within a few)."""


def floor_height(labels, positions: np.ndarray, valid: np.ndarray, *, most_above: float = 0.08, most_below: float = 0.03) -> float | None:
    """The floor's height [m] when the take's foot markers stand on it (0, or lower where they go
    below `MARKER_RADIUS` above y = 0), else None.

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
    if not -most_below <= low <= most_above:
        return None
    # a marker's centre is at least its radius above the floor: markers lower than that show the
    # lab's floor lies below y = 0 (pig_tennis_serve's heel markers reach 21 mm below it)
    return min(0.0, low - MARKER_RADIUS)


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
    smoothing: float = 0.0,
) -> torch.Tensor:
    """Local rotations (N, J, 4) with each toe that goes through the floor bent up onto it (or up to
    the rest of its foot's sole where that is lower than the floor).

    Args:
        quats: (N, J, 4) xyzw local rotations; trans (N, 3) [m]; betas (B,).
        floor: the floor's height [m].
        max_lift: the largest dorsiflexion tried [rad]; `steps` angles from 0 to it are tried.
        closest_slack: where no angle clears, the least one whose lowest point is within this of
            the highest reached [m].
        smoothing: standard deviation [frames] of a Gaussian low-pass of each toe's lift over the
            frames (0: none). Frame by frame the lift switches on and grows as fast as the foot
            lands: cmu_85_02's refined markers shook more than the observed ones (p99 of the
            second difference 1.04x; 0.99x with 0.01 s, the poses' own smoothing).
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
        cleared = torch.ones(need.numel(), dtype=torch.bool)
        cleared[open_] = False
        if open_.numel():
            near = lows[open_] >= lows[open_].amax(1, keepdim=True) - closest_slack
            first[open_] = near.to(torch.int64).argmax(1)
        lift = angles[first]
        # between the last angle tried that did not clear and the first that did, the angle where
        # the lowest point meets the target (linear in between): the lift is then continuous in
        # the pose, not whole steps of `max_lift / (steps - 1)` (1.4 degrees)
        rows = torch.nonzero(cleared & (first > 0)).flatten()
        if rows.numel():
            a = first[rows]
            below, above = lows[rows, a - 1], lows[rows, a]
            share_of_step = ((target[need[rows]] - below) / (above - below).clamp_min(1e-12)).clamp(0.0, 1.0)
            lift[rows] = angles[a - 1] + share_of_step * (angles[a] - angles[a - 1])
        every = torch.zeros(N, dtype=quats.dtype)
        every[need] = lift
        if smoothing > 0:  # the lift follows the foot's landing smoothly, as the poses do
            every = gaussian_filter(every[:, None], smoothing)[:, 0]
        need = torch.nonzero(every < 0).flatten()
        lift = every[need]
        turn = rotvec_to_rotmat(torch.stack([lift, torch.zeros_like(lift), torch.zeros_like(lift)], -1))
        out[need, j] = rotmat_to_unitquat(turn @ local[need, j])
    return out


@dataclass(frozen=True)
class Soles:
    """Points of the soles under the ankles (heel, midfoot: the toes are `lift_toes`' part).

    Attributes:
        vertex_ids: (K,) int64 body vertices; joints: (K,) int64 the ankle joint each moves with.
    """

    vertex_ids: torch.Tensor
    joints: torch.Tensor


def sole_points(body: SolveBody) -> Soles:
    """The soles' skin up to `SOLE_THICKNESS` above each foot's lowest rest point, about
    `SOLE_POINTS` a foot."""
    names = list(body.model.joint_names)
    rest_y = body.model.v_template[:, 1]
    ids, joints = [], []
    for name in ANKLE_JOINTS:
        if name in names:
            j = names.index(name)
            foot = _sole_points(body, j).numpy()
            sole = foot[rest_y[foot] <= rest_y[foot].min() + SOLE_THICKNESS]
            sole = sole[:: max(1, len(sole) // SOLE_POINTS)]  # the sole's shape, not its every vertex
            ids.append(sole)
            joints.append(np.full(len(sole), j))
    return Soles(torch.as_tensor(np.concatenate(ids), dtype=torch.int64), torch.as_tensor(np.concatenate(joints), dtype=torch.int64))


def sole_heights(body: SolveBody, betas: torch.Tensor, posed: PosedBody, soles: Soles) -> torch.Tensor:
    """(N, K) heights [m] of the sole points, each moved rigidly with its ankle (differentiable in
    betas (B,), one shape for the N frames, and pose). The default body skins these points all
    to the ankle (the same heights as skinning them, to 1e-7 m); the rigid motion costs a few
    multiply-adds a point, where skinning them cost as much as the markers (cmu_85_02, refine 400:
    22 s against 10 s)."""
    rest = body.v_template[soles.vertex_ids] + torch.einsum("b,kbc->kc", betas, body.shapedirs[soles.vertex_ids])  # (K, 3)
    heights = []
    for j in torch.unique_consecutive(soles.joints).tolist():  # one ankle at a time: no (N, K, 4, 4) gather
        mine = soles.joints == j
        G = posed.transforms[:, j, 1]  # (N, 4): the height row of the ankle's transform
        heights.append((rest[mine] - posed.rest_joints[0, j]) @ G[:, :3].T + G[:, 3:].T)  # (K_j, N)
    return torch.cat(heights).T


def floor_penetration(heights: torch.Tensor, floor: float) -> torch.Tensor:
    """Mean depth [m] below `floor` of sole point heights (N, K) (0 for points above it)."""
    return torch.relu(floor - heights).mean()
