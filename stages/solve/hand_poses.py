"""Finger poses: grasp-like synergies (open, fist, point, pinch, flat) and motions through them.

A pose is the flexion of each finger joint about its own axis (`HandChain.axes`: across the
finger and the back of the hand), plus the thumb's spread towards the palm; a motion moves through
a sequence of poses with smooth (cosine) transitions. Used to synthesise hand takes (tests,
`pipeline demo --hands`) and as the finger-pose prior's examples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .hands import HandChain

__all__ = ["SYNERGIES", "pose_rotvecs", "hand_motion", "with_moving_fingers", "SyntheticHandTake", "synthetic_hand_take"]

# Flexion [deg] per finger (index, middle, pinky, ring, thumb: SMPL-H's order) and joint (1, 2, 3),
# and the thumb's spread [deg] at its first joint (towards the palm: opposition).
SYNERGIES: dict[str, dict] = {
    "open": {"flex": {f: (0, 0, 0) for f in ("index", "middle", "pinky", "ring")} | {"thumb": (0, 0, 0)}, "thumb_spread": 0},
    "flat": {"flex": {f: (-5, 0, 0) for f in ("index", "middle", "pinky", "ring")} | {"thumb": (0, -5, 0)}, "thumb_spread": -5},
    "fist": {"flex": {f: (80, 95, 60) for f in ("index", "middle", "pinky", "ring")} | {"thumb": (20, 40, 40)}, "thumb_spread": 15},
    "point": {"flex": {"index": (0, 5, 0), "middle": (80, 95, 60), "ring": (80, 95, 60), "pinky": (80, 95, 60),
                       "thumb": (20, 40, 30)}, "thumb_spread": 15},
    "pinch": {"flex": {"index": (40, 45, 25), "middle": (20, 25, 10), "ring": (15, 20, 10), "pinky": (15, 20, 10),
                       "thumb": (25, 25, 20)}, "thumb_spread": 18},
}
_ORDER = ("index", "middle", "pinky", "ring", "thumb")


def pose_rotvecs(chain: HandChain, name: str) -> np.ndarray:
    """(15, 3) finger joint rotation vectors of a synergy, in the chain's axes."""
    synergy = SYNERGIES[name]
    out = np.zeros((15, 3))
    for f, finger in enumerate(_ORDER):
        for k in range(3):
            flexion, spread = np.radians(synergy["flex"][finger][k]), 0.0
            if finger == "thumb" and k == 0:
                spread = np.radians(synergy["thumb_spread"])
            out[3 * f + k] = flexion * chain.axes[3 * f + k, 0] + spread * chain.axes[3 * f + k, 1]
    return out


def hand_motion(chain: HandChain, poses: list[str], frames: int, *, hold: float = 0.3) -> np.ndarray:
    """(frames, 15, 3) rotation vectors moving through `poses` in order: each pose held for `hold`
    of its share of the take, then a cosine blend to the next (linear in the rotation vectors,
    which stay within one finger's plane of flexion, where that is exact enough)."""
    keys = np.stack([pose_rotvecs(chain, p) for p in poses])
    segments = len(poses) - 1
    if segments == 0:
        return np.broadcast_to(keys[0], (frames, 15, 3)).copy()
    u = np.linspace(0.0, segments, frames)
    index = np.minimum(u.astype(int), segments - 1)
    local = u - index
    blend = np.clip((local - hold / 2) / (1 - hold), 0.0, 1.0)
    blend = 0.5 - 0.5 * np.cos(np.pi * blend)
    return (1 - blend)[:, None, None] * keys[index] + blend[:, None, None] * keys[index + 1]


def with_moving_fingers(model, quats: np.ndarray, poses: list[str], *, betas: np.ndarray | None = None,
                        left_lag: int = 0) -> np.ndarray:
    """A copy of the 52-joint rotations `quats` (F, 52, 4) xyzw with both hands' fingers moving
    through `poses` (`hand_motion`), the left hand `left_lag` frames behind the right."""
    from pipeline.core.rig.quat import rotvec_to_unitquat

    quats = np.array(quats, dtype=np.float64)
    frames = quats.shape[0]
    for side, lag in (("R", 0), ("L", left_lag)):
        chain = HandChain.of(model, side, betas)
        quats[:, chain.joints[1:]] = rotvec_to_unitquat(hand_motion(chain, poses, frames + lag)[lag:])
    return quats


@dataclass(frozen=True)
class SyntheticHandTake:
    """A hand take made by the body's own skinning: markers (F, M, 3) [m] with noise, the posed
    vertices (F, V, 3) and joints (F, J, 3), the wrist's world rotation (F, 3, 3) and position
    (F, 3), and the hand's chain."""

    markers: np.ndarray
    vertices: np.ndarray
    joints: np.ndarray
    wrist_rotation: np.ndarray
    wrist_position: np.ndarray
    chain: HandChain


def synthetic_hand_take(model, layout, side: str, fingers: np.ndarray, *, noise_m: float,
                        rng: np.random.Generator) -> SyntheticHandTake:
    """The markers of `layout` (one hand's labels) on the 52-joint `model` (mean shape) whose
    `side` hand's fingers take the rotations `fingers` (F, 15, 3) while the wrist turns and the
    arm moves, from the full-body skinning (`pose_body`), with Gaussian noise `noise_m` [m]."""
    from pipeline.core.body.forward import global_transforms, pose_body, rotvec_to_rotmat
    from pipeline.core.normals import vertex_normals

    chain = HandChain.of(model, side)
    frames = fingers.shape[0]
    rotations = np.tile(np.eye(3), (frames, model.joint_count, 1, 1))
    rotations[:, chain.joints[1:]] = rotvec_to_rotmat(fingers)
    t = np.linspace(0.0, 1.0, frames)
    rotations[:, chain.joints[0]] = rotvec_to_rotmat(np.stack([0.6 * np.sin(2 * np.pi * t), 0.3 * np.cos(2 * np.pi * t), 0.2 * t], 1))
    translation = np.stack([0.1 * t, 0.05 * np.sin(3 * t), 0 * t], 1)
    vertices, joints = pose_body(model, np.zeros(10), rotations, translation)
    markers = np.stack([layout.marker_positions(v, vertex_normals(v, model.faces)) for v in vertices])
    markers += rng.normal(scale=noise_m, size=markers.shape)
    G = global_transforms(model.parents, rotations, model.rest_joints())[:, chain.joints[0]]
    return SyntheticHandTake(markers, vertices, joints, G[:, :3, :3], G[:, :3, 3] + translation, chain)
