"""Motion transfer between skeletons through the canonical (SMPL) joints.

For each canonical joint mapped in both skeletons the target joint's world rotation is the source
joint's world rotation times a constant rest offset `O`, chosen so that the target bone points
where the source bone points (world bone directions match, so a T-pose source drives an A-pose
target correctly):

    W_t(f) = E_s(f) O,      O = swing(A d_t -> d_s) A

with `d_s`, `d_t` the rest vectors from the joint to its next mapped canonical joint, `A` the
rotation that turns the target's rest facing (hip axis) onto the source's, and `E_s` the source's
world rotation corrected so that it also accounts for any unmapped source joints between the two
(the actual bone direction, keeping the source's twist). The wrist and finger joints, where both
skeletons have fingers, turn the target's whole rest frame (bone direction, knuckle line) onto the
source's instead: `O = F_s F_t^T` (see `HAND_JOINTS`). Unmapped target joints keep their rest
rotation relative to their parent (they follow it). The root moves so that the target's hip centre
(the midpoint of its hip joints, else its pelvis) follows the source's, scaled by the leg-length
ratio: feet then land on the same floor whatever each rig calls its pelvis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.body.model import SMPLH_FINGERS

from .mapping import CANONICAL_JOINTS, CANONICAL_PARENTS, JointMapping, map_joints
from .motion import Skeleton, SkeletalMotion, forward_kinematics, world_to_local_rotations
from .quat import (
    rotmat_to_unitquat,
    unitquat_from_two_vectors,
    unitquat_multiply,
    unitquat_normalize,
    unitquat_rotate,
)

__all__ = [
    "DIRECTION_CHAINS",
    "HAND_JOINTS",
    "knuckle_roll_errors",
    "RestAlignment",
    "align_rest",
    "transfer_motion",
    "direction_errors",
    "leg_length",
]

# Successors along which a canonical joint's bone direction is measured (first one mapped on both sides).
DIRECTION_CHAINS: dict[str, tuple[str, ...]] = {
    "spine1": ("spine2", "spine3", "neck", "head"),
    "spine2": ("spine3", "neck", "head"),
    "spine3": ("neck", "head"),
    "neck": ("head",),
}
for _side in ("left", "right"):
    DIRECTION_CHAINS[f"{_side}_hip"] = (f"{_side}_knee", f"{_side}_ankle", f"{_side}_foot")
    DIRECTION_CHAINS[f"{_side}_knee"] = (f"{_side}_ankle", f"{_side}_foot")
    DIRECTION_CHAINS[f"{_side}_ankle"] = (f"{_side}_foot",)
    DIRECTION_CHAINS[f"{_side}_collar"] = (f"{_side}_shoulder", f"{_side}_elbow", f"{_side}_wrist", f"{_side}_hand")
    DIRECTION_CHAINS[f"{_side}_shoulder"] = (f"{_side}_elbow", f"{_side}_wrist", f"{_side}_hand")
    DIRECTION_CHAINS[f"{_side}_elbow"] = (f"{_side}_wrist", f"{_side}_hand")
    DIRECTION_CHAINS[f"{_side}_wrist"] = (f"{_side}_hand", f"{_side}_middle1")
    for _finger in SMPLH_FINGERS:
        DIRECTION_CHAINS[f"{_side}_{_finger}1"] = (f"{_side}_{_finger}2", f"{_side}_{_finger}3")
        DIRECTION_CHAINS[f"{_side}_{_finger}2"] = (f"{_side}_{_finger}3",)

# The hand's joints take their twist from the knuckle line (index base -> pinky base, else ring
# base): a bone direction alone leaves the roll about it free, and rigs hold their palms down,
# forward or towards the thighs in their rest poses, so a finger would curl sideways.
HAND_JOINTS: dict[str, tuple[str, ...]] = {
    side: (f"{side}_wrist",) + tuple(f"{side}_{finger}{k}" for finger in SMPLH_FINGERS for k in (1, 2, 3))
    for side in ("left", "right")
}
_KNUCKLES = (("index1", "pinky1"), ("index1", "ring1"), ("middle1", "pinky1"))
_MIN_ROLL_SINE = 0.3  # a knuckle line closer than ~17 degrees to the bone defines no roll

_MIN_BONE = 1e-3  # [m] shorter rest vectors define no direction (zero-length BVH offsets)


def leg_length(skeleton: Skeleton, mapping: JointMapping) -> float | None:
    """Mean hip-knee-ankle rest length of the two legs [m], or None if no leg is mapped."""
    lengths = []
    for side in ("left", "right"):
        chain = [mapping.joint(f"{side}_{n}") for n in ("hip", "knee", "ankle")]
        if None in chain:
            continue
        p = skeleton.rest_positions[chain]
        lengths.append(float(np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[1])))
    return float(np.mean(lengths)) if lengths else None


def _pelvis_height(skeleton: Skeleton, mapping: JointMapping) -> float:
    j = mapping.joint("pelvis")
    j = 0 if j is None else j
    return float(skeleton.rest_positions[j, 1] - skeleton.rest_positions[:, 1].min())


def _facing(skeleton: Skeleton, mapping: JointMapping) -> np.ndarray:
    """Rest frame (3, 3) columns x = subject's left (hip axis, horizontal), y = up, z = forward."""
    lateral = None
    for a, b in (("left_hip", "right_hip"), ("left_shoulder", "right_shoulder"), ("left_collar", "right_collar")):
        ja, jb = mapping.joint(a), mapping.joint(b)
        if ja is not None and jb is not None:
            v = skeleton.rest_positions[ja] - skeleton.rest_positions[jb]
            v[1] = 0.0
            if np.linalg.norm(v) > _MIN_BONE:
                lateral = v
                break
    if lateral is None:
        lateral = np.array([1.0, 0.0, 0.0])
    x = lateral / np.linalg.norm(lateral)
    y = np.array([0.0, 1.0, 0.0])
    z = np.cross(x, y)
    return np.stack((x, y, z), axis=1)


@dataclass(frozen=True)
class RestAlignment:
    """The constant part of a transfer from one skeleton to another.

    Attributes:
        common: canonical joints mapped in both skeletons (SMPL order).
        source_joint / target_joint: canonical -> joint index in each skeleton.
        direction: canonical -> the canonical joint its bone points to (both rest vectors >= 1 mm).
        offsets: canonical -> (4,) rest offset rotation O (target world = source world * O).
        facing: (4,) rotation A turning the target's rest facing onto the source's.
        root_scale: target / source leg-length ratio applied to the hip-centre translation.
        source_anchor / target_anchor: joint indices whose mean is the hip centre in each skeleton.
    """

    common: tuple[str, ...]
    source_joint: dict[str, int]
    target_joint: dict[str, int]
    direction: dict[str, str]
    offsets: dict[str, np.ndarray]
    facing: np.ndarray
    root_scale: float
    source_anchor: tuple[int, ...]
    target_anchor: tuple[int, ...]


def align_rest(
    source: Skeleton, source_mapping: JointMapping, target: Skeleton, target_mapping: JointMapping
) -> RestAlignment:
    """Rest offsets, facing and root scale for transferring `source` motion onto `target`."""
    common = tuple(c for c in CANONICAL_JOINTS if c in source_mapping.joints and c in target_mapping.joints)
    sj = {c: source_mapping.joints[c] for c in common}
    tj = {c: target_mapping.joints[c] for c in common}
    Fs, Ft = _facing(source, source_mapping), _facing(target, target_mapping)
    facing = rotmat_to_unitquat(Fs @ Ft.T)

    direction: dict[str, str] = {}
    for c in common:
        nxt = next((n for n in DIRECTION_CHAINS.get(c, ()) if n in sj), None)
        if nxt is None:
            continue
        d_s = source.rest_positions[sj[nxt]] - source.rest_positions[sj[c]]
        d_t = target.rest_positions[tj[nxt]] - target.rest_positions[tj[c]]
        if np.linalg.norm(d_s) >= _MIN_BONE and np.linalg.norm(d_t) >= _MIN_BONE:
            direction[c] = nxt

    knuckles = {side: _knuckle_lines(source, sj, target, tj, side) for side in HAND_JOINTS}
    hand_of = {c: side for side, members in HAND_JOINTS.items() for c in members}
    offsets: dict[str, np.ndarray] = {}
    for ci, c in enumerate(CANONICAL_JOINTS):  # parents first: a joint without a bone takes its parent's
        if c not in sj:
            continue
        if c in direction:
            n = direction[c]
            d_s = source.rest_positions[sj[n]] - source.rest_positions[sj[c]]
            d_t = target.rest_positions[tj[n]] - target.rest_positions[tj[c]]
            lines = knuckles.get(hand_of.get(c))
            frames = (_frame(d_s, lines[0]), _frame(d_t, lines[1])) if lines is not None else (None, None)
            if frames[0] is not None and frames[1] is not None:
                offsets[c] = rotmat_to_unitquat(frames[0] @ frames[1].T)
            else:
                swing = unitquat_from_two_vectors(unitquat_rotate(facing, d_t), d_s)
                offsets[c] = unitquat_normalize(unitquat_multiply(swing, facing))
        else:
            a = CANONICAL_PARENTS[ci]
            while a >= 0 and CANONICAL_JOINTS[a] not in offsets:
                a = CANONICAL_PARENTS[a]
            offsets[c] = offsets[CANONICAL_JOINTS[a]] if a >= 0 else facing

    ls, lt = leg_length(source, source_mapping), leg_length(target, target_mapping)
    hs, ht = _pelvis_height(source, source_mapping), _pelvis_height(target, target_mapping)
    if ls and lt:
        scale = lt / ls
    elif hs > _MIN_BONE and ht > _MIN_BONE:
        scale = ht / hs
    else:
        scale = 1.0
    return RestAlignment(
        common=common, source_joint=sj, target_joint=tj, direction=direction, offsets=offsets,
        facing=facing, root_scale=float(scale),
        source_anchor=_anchor(sj), target_anchor=_anchor(tj),
    )


def _knuckle_lines(
    source: Skeleton, sj: dict[str, int], target: Skeleton, tj: dict[str, int], side: str
) -> tuple[np.ndarray, np.ndarray] | None:
    """The rest knuckle line (3,) of one hand in each skeleton, from the first base pair both have."""
    for a, b in _KNUCKLES:
        a, b = f"{side}_{a}", f"{side}_{b}"
        if a in sj and b in sj:
            return (source.rest_positions[sj[a]] - source.rest_positions[sj[b]],
                    target.rest_positions[tj[a]] - target.rest_positions[tj[b]])
    return None


def _frame(bone: np.ndarray, across: np.ndarray) -> np.ndarray | None:
    """Orthonormal frame (3, 3), columns: bone direction, `across` made perpendicular to it, their
    cross product; None where `across` is (nearly) along the bone."""
    x = bone / max(np.linalg.norm(bone), 1e-12)
    y = across - np.dot(across, x) * x
    if np.linalg.norm(y) < _MIN_ROLL_SINE * np.linalg.norm(across) or np.linalg.norm(bone) < _MIN_BONE:
        return None
    y /= np.linalg.norm(y)
    return np.stack((x, y, np.cross(x, y)), axis=1)


def _anchor(joints: dict[str, int]) -> tuple[int, ...]:
    if "left_hip" in joints and "right_hip" in joints:
        return (joints["left_hip"], joints["right_hip"])
    return (joints.get("pelvis", 0),)


def _effective_source_rotations(
    alignment: RestAlignment, source: SkeletalMotion, world_rot: np.ndarray, world_pos: np.ndarray
) -> dict[str, np.ndarray]:
    """Source world rotations per canonical joint, corrected to the actual bone directions."""
    out: dict[str, np.ndarray] = {}
    rest = source.rest_positions
    for c in alignment.common:
        j = alignment.source_joint[c]
        G = world_rot[:, j]
        if c in alignment.direction:
            n = alignment.source_joint[alignment.direction[c]]
            predicted = unitquat_rotate(G, rest[n] - rest[j])
            actual = world_pos[:, n] - world_pos[:, j]
            G = unitquat_multiply(unitquat_from_two_vectors(predicted, actual), G)
        out[c] = G
    return out


def transfer_motion(
    source: SkeletalMotion,
    target: Skeleton,
    *,
    source_mapping: JointMapping | None = None,
    target_mapping: JointMapping | None = None,
    alignment: RestAlignment | None = None,
) -> SkeletalMotion:
    """The source motion on the target skeleton.

    Args:
        source: any skeletal motion (BVH, the solved body, ...).
        target: the skeleton to drive (its rest pose may differ: T-pose vs A-pose, proportions).
        source_mapping / target_mapping: canonical joint maps (automatic by names if None).
        alignment: a precomputed `align_rest` result (else computed here).
    Returns:
        A SkeletalMotion on `target` at the source's rate: local rotations (F, J_t, 4), root
        translation (F, 3) [m].
    """
    if source_mapping is None:
        source_mapping = map_joints(source.joint_names, source.parents, source=source.name or "source")
    if target_mapping is None:
        target_mapping = map_joints(target.joint_names, target.parents, source=target.name or "target")
    if alignment is None:
        alignment = align_rest(source.skeleton, source_mapping, target, target_mapping)
    world_rot, world_pos = source.world()
    effective = _effective_source_rotations(alignment, source, world_rot, world_pos)

    F, J = source.frame_count, target.joint_count
    # In canonical order, so a finger's name wins over SMPL's hand joint aliased to the same joint.
    canonical_of = {j: c for c, j in alignment.target_joint.items()}
    W = np.empty((F, J, 4))
    for j in range(J):
        c = canonical_of.get(j)
        if c is not None:
            W[:, j] = unitquat_multiply(effective[c], alignment.offsets[c])
        elif j == 0:
            W[:, j] = (0.0, 0.0, 0.0, 1.0)
        else:
            W[:, j] = W[:, target.parents[j]]
    local = world_to_local_rotations(target.parents, W)

    # Root: the target's hip centre follows the source's, scaled by the leg-length ratio.
    wanted = alignment.root_scale * world_pos[:, list(alignment.source_anchor)].mean(axis=1)
    root_rest = np.repeat(target.rest_positions[:1], F, axis=0)
    _, pos = forward_kinematics(target.parents, local, target.rest_offsets, root_rest)
    root_translation = root_rest + (wanted - pos[:, list(alignment.target_anchor)].mean(axis=1))
    return SkeletalMotion.from_skeleton(target, local, root_translation, source.fps)


def direction_errors(
    reference: SkeletalMotion,
    reference_mapping: JointMapping,
    other: SkeletalMotion,
    other_mapping: JointMapping,
    *,
    only: tuple[str, ...] | None = None,
) -> dict[str, float]:
    """Mean angle [deg] between world bone directions of two motions, per canonical bone.

    A bone is canonical joint -> its next canonical joint mapped in both (as in the transfer),
    where both rest vectors are at least 1 mm; `only` restricts the canonical joints considered.
    Keys are "joint->child"; the frame counts must agree.
    """
    if reference.frame_count != other.frame_count:
        raise ValueError(f"{reference.frame_count} vs {other.frame_count} frames")
    rm = reference_mapping.joints
    om = other_mapping.joints
    if only is not None:
        rm = {c: j for c, j in rm.items() if c in only}
    _, pr = reference.world()
    _, po = other.world()
    out: dict[str, float] = {}
    for c in CANONICAL_JOINTS:
        if c not in rm or c not in om:
            continue
        nxt = next((n for n in DIRECTION_CHAINS.get(c, ()) if n in rm and n in om), None)
        if nxt is None:
            continue
        dr = reference.rest_positions[rm[nxt]] - reference.rest_positions[rm[c]]
        do = other.rest_positions[om[nxt]] - other.rest_positions[om[c]]
        if np.linalg.norm(dr) < _MIN_BONE or np.linalg.norm(do) < _MIN_BONE:
            continue
        a = pr[:, rm[nxt]] - pr[:, rm[c]]
        b = po[:, om[nxt]] - po[:, om[c]]
        cos = np.sum(a * b, axis=-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
        out[f"{c}->{nxt}"] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())
    return out


def knuckle_roll_errors(
    reference: SkeletalMotion, reference_mapping: JointMapping, other: SkeletalMotion, other_mapping: JointMapping
) -> dict[str, float]:
    """Largest angle [deg] over frames between the two motions' world knuckle lines (index base ->
    pinky base), per hand both map ("left" / "right"): how far a hand is rolled about its own
    axis, which bone directions alone do not show."""
    _, pr = reference.world()
    _, po = other.world()
    out: dict[str, float] = {}
    for side in ("left", "right"):
        a, b = f"{side}_index1", f"{side}_pinky1"
        if not all(c in m.joints for c in (a, b) for m in (reference_mapping, other_mapping)):
            continue
        u = pr[:, reference_mapping.joints[a]] - pr[:, reference_mapping.joints[b]]
        v = po[:, other_mapping.joints[a]] - po[:, other_mapping.joints[b]]
        cos = np.sum(u * v, -1) / np.maximum(np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-12)
        out[side] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())
    return out
