"""Anatomical joint limits: the table behind L_phi (DeepMurf Eq. 3) and the pose sampler.

Every limit is a range of angles about three axes of a per-joint anatomical frame built from the
body's rest skeleton (an A-pose for the default body):

- `twist`: along the bone, from the joint to its main child (the long axis of the thigh, the
  forearm, the spine segment...);
- `flex`: the flexion/extension hinge, a world axis made orthogonal to the bone (the body's
  lateral axis +X for legs, spine, neck and head; the elbow's own hinge for elbows and wrists);
- `side`: `flex x twist`, the abduction/adduction (side-bend) axis.

Signs: a positive angle turns right-handedly about the axis; the table's ranges are written so
that the anatomical names in the comments hold for the default body (checked by
`tests/stages/solve/test_limits.py`, which moves the child joints). A local joint rotation is
`R = F @ Rz(side) @ Ry(twist) @ Rx(flex) @ F^T` with F = [flex | twist | side] (columns), so the
limits do not depend on the rest pose being a T- or an A-pose.

`quaternion_bounds` turns each box into per-component bounds `B_l, B_u` (J, 4) on the xyzw unit
quaternion with w >= 0, by sampling the box densely (the paper: "checking valid angles of each
joint ... and converting them to quaternions"). The root (pelvis) is the global orientation and
is unbounded.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.core.body.model import SMPL_JOINT_NAMES, BodyModel
from pipeline.core.rig.quat import rotmat_to_unitquat

__all__ = [
    "JOINT_LIMITS_DEG",
    "JointLimits",
    "joint_frames",
    "joint_limits",
    "quaternion_bounds",
    "sample_limited_rotmats",
]

# (flex lo, flex hi, twist lo, twist hi, side lo, side hi) in degrees, relative to the rest pose.
# Left and middle joints are listed; a right joint has its left twin's ranges in the mirror image
# of its frame, so the same numbers mean the mirrored motion.
JOINT_LIMITS_DEG: dict[str, tuple[float, float, float, float, float, float]] = {
    # global orientation: unbounded (handled separately)
    "pelvis": (-180, 180, -180, 180, -180, 180),
    # hip: flexion (thigh forward) negative, extension positive; axial rotation; abduction
    # negative, adduction positive.
    "left_hip": (-125, 30, -45, 45, -50, 30),
    # spine segments: flexion forward positive; axial twist; lateral bend.
    "spine1": (-25, 45, -25, 25, -25, 25),
    # knee: flexion (shank backwards) positive, a little hyperextension; small twist / varus-valgus.
    "left_knee": (-5, 150, -15, 15, -5, 5),
    "spine2": (-15, 30, -20, 20, -20, 20),
    # ankle: plantarflexion (toes down) positive, dorsiflexion negative; inversion/eversion.
    "left_ankle": (-30, 55, -20, 20, -25, 25),
    "spine3": (-15, 30, -20, 20, -20, 20),
    # toes: flexion and extension, nearly no twist.
    "left_foot": (-40, 40, -5, 5, -10, 10),
    # neck and head: nodding, turning, tilting.
    "neck": (-45, 50, -50, 50, -35, 35),
    # collar (sterno-clavicular): elevation positive / depression; axial; retraction positive.
    "left_collar": (-15, 30, -15, 15, -20, 20),
    "head": (-35, 35, -45, 45, -25, 25),
    # shoulder, from the A-pose (arm ~47 deg below horizontal): abduction positive (up to above
    # the head), adduction; axial rotation; extension (backwards) positive, flexion forward negative.
    "left_shoulder": (-50, 130, -90, 90, -120, 50),
    # elbow, from the rest's ~40 deg bend: flexion positive, extension negative (straight + 5
    # deg); pronation/supination (twist).
    "left_elbow": (-45, 105, -80, 80, -10, 10),
    # wrist: flexion/extension, radial/ulnar deviation, some twist.
    "left_wrist": (-70, 70, -40, 40, -35, 35),
    # hand (metacarpals; the default body's hand joint carries the fingers).
    "left_hand": (-40, 40, -15, 15, -20, 20),
}


def _full_table() -> dict[str, tuple[float, ...]]:
    table = dict(JOINT_LIMITS_DEG)
    for name, ranges in JOINT_LIMITS_DEG.items():
        if name.startswith("left_"):
            table["right_" + name[5:]] = ranges
    missing = [n for n in SMPL_JOINT_NAMES if n not in table]
    if missing:  # pragma: no cover - the table above is complete
        raise RuntimeError(f"joint limit table misses {missing}")
    return table


# Main child of each joint (defines its bone axis); leaves use their own parent bone.
_MAIN_CHILD = {
    "pelvis": "spine1", "left_hip": "left_knee", "right_hip": "right_knee", "spine1": "spine2",
    "left_knee": "left_ankle", "right_knee": "right_ankle", "spine2": "spine3",
    "left_ankle": "left_foot", "right_ankle": "right_foot", "spine3": "neck",
    "neck": "head", "left_collar": "left_shoulder", "right_collar": "right_shoulder",
    "left_shoulder": "left_elbow", "right_shoulder": "right_elbow", "left_elbow": "left_wrist",
    "right_elbow": "right_wrist", "left_wrist": "left_hand", "right_wrist": "right_hand",
}
# World axis each joint's flex axis starts from (made orthogonal to the bone).
_FLEX_SEED = {"collar": (0.0, 0.0, 1.0), "shoulder": (0.0, 0.0, 1.0)}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def joint_frames(rest_joints: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(J, 3, 3) anatomical frames [flex | twist | side] (columns) from rest joints (J, 3) [m].

    Right-side frames are the mirror images (x -> -x) of the left ones (determinant -1).
    """
    names = SMPL_JOINT_NAMES
    idx = {n: i for i, n in enumerate(names)}
    frames = np.zeros((len(names), 3, 3))
    for j, name in enumerate(names):
        if name in _MAIN_CHILD:
            twist = _unit(rest_joints[idx[_MAIN_CHILD[name]]] - rest_joints[j])
        else:  # leaves (feet, head, hands): continue the parent's bone
            twist = _unit(rest_joints[j] - rest_joints[parents[j]])
        if name == "pelvis":
            twist = np.array([0.0, 1.0, 0.0])
        if name.startswith("right_"):
            continue  # mirrored from the left twin below
        side_name = name.split("_", 1)[-1]
        if side_name in ("elbow", "wrist", "hand"):
            # The elbow hinge: normal of the plane of upper arm and forearm.
            sh, el, wr = (idx[f"left_{k}"] for k in ("shoulder", "elbow", "wrist"))
            seed = np.cross(rest_joints[el] - rest_joints[sh], rest_joints[wr] - rest_joints[el])
        else:
            seed = np.asarray(_FLEX_SEED.get(side_name, (1.0, 0.0, 0.0)))
        flex = _unit(seed - np.dot(seed, twist) * twist)
        side = _unit(np.cross(flex, twist))
        frames[j] = np.stack([flex, twist, side], axis=1)
    mirror = np.diag([-1.0, 1.0, 1.0])  # +X is the subject's left
    for j, name in enumerate(names):
        if name.startswith("right_"):
            # A reflection frame: F @ R @ F^T is still a rotation, the mirror of the left one.
            frames[j] = mirror @ frames[idx["left_" + name[6:]]]
    return frames


def _box_rotmats(frame: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Local rotation matrices (..., 3, 3) for (flex, twist, side) angles (..., 3) [rad].

    `Rz(side) @ Ry(twist) @ Rx(flex)` is scipy's intrinsic "ZYX" of the reversed angles.
    """
    angles = np.asarray(angles, dtype=np.float64)
    R = Rotation.from_euler("ZYX", angles.reshape(-1, 3)[:, ::-1]).as_matrix().reshape(*angles.shape[:-1], 3, 3)
    return frame @ R @ frame.T


@dataclass(frozen=True)
class JointLimits:
    """Joint limits of one body.

    Attributes:
        ranges: (J, 3, 2) lower/upper angle about (flex, twist, side) [rad].
        frames: (J, 3, 3) anatomical frames, columns (flex, twist, side).
        lower: (J, 4) quaternion lower bounds B_l (xyzw, w >= 0).
        upper: (J, 4) quaternion upper bounds B_u.
    """

    ranges: np.ndarray
    frames: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def quaternion_bounds(frames: np.ndarray, ranges: np.ndarray, samples: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Per-component bounds (J, 4) of the unit quaternions (w >= 0) of every joint's angle box.

    The root (joint 0) gets [-1, 1] for xyz and [0, 1] for w (unbounded orientation).
    """
    J = frames.shape[0]
    lower, upper = np.empty((J, 4)), np.empty((J, 4))
    for j in range(J):
        # each axis: an even grid plus the rest angle 0 (so the rest pose itself is a sample)
        axes = [np.union1d(np.linspace(lo, hi, samples), [0.0] if lo <= 0.0 <= hi else []) for lo, hi in ranges[j]]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        q = rotmat_to_unitquat(_box_rotmats(frames[j], g))
        lower[j], upper[j] = q.min(axis=0), q.max(axis=0)
    lower[0], upper[0] = (-1.0, -1.0, -1.0, 0.0), (1.0, 1.0, 1.0, 1.0)
    return lower, upper


@lru_cache(maxsize=4)
def _limits_for(key: bytes, parents_key: bytes) -> JointLimits:
    rest_joints = np.frombuffer(key).reshape(-1, 3)
    parents = np.frombuffer(parents_key, dtype=np.int64)
    table = _full_table()
    ranges = np.radians(np.array([table[n] for n in SMPL_JOINT_NAMES], dtype=np.float64).reshape(-1, 3, 2))
    frames = joint_frames(rest_joints, parents)
    lower, upper = quaternion_bounds(frames, ranges)
    return JointLimits(ranges=ranges, frames=frames, lower=lower, upper=upper)


def joint_limits(model: BodyModel) -> JointLimits:
    """The joint limits of `model` in its rest pose (cached per rest skeleton)."""
    rest = np.ascontiguousarray(model.rest_joints(), dtype=np.float64)
    return _limits_for(rest.tobytes(), np.ascontiguousarray(model.parents, dtype=np.int64).tobytes())


def sample_limited_rotmats(limits: JointLimits, count: int, rng: np.random.Generator, *, spread: float = 0.6) -> np.ndarray:
    """Random local rotations (count, J, 3, 3) inside the joint limits (root = identity).

    Angles are drawn from a truncated normal around the rest pose with a standard deviation of
    `spread` times each range's half width, so most poses are natural rather than extreme.
    """
    lo, hi = limits.ranges[..., 0], limits.ranges[..., 1]
    sigma = spread * 0.5 * (hi - lo)
    angles = rng.normal(0.0, 1.0, size=(count,) + lo.shape) * sigma
    angles = np.clip(angles, lo, hi)
    R = np.stack([_box_rotmats(limits.frames[j], angles[:, j]) for j in range(lo.shape[0])], axis=1)
    R[:, 0] = np.eye(3)
    return R
