"""The body motion that drives the cloth, its interpolation, and skinning of the collision body.

`DrivingMotion` is what the simulate stage needs from the solve stage's body layer: shape
coefficients, per-frame local joint rotations (xyzw, SMPL order, relative to the rest pose), root
translation and the frame rate. `procedural_motion` makes plausible test motions without a solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.body.forward import global_transforms
from pipeline.core.normals import vertex_normals
from pipeline.core.rig.quat import rotvec_to_unitquat, unitquat_nlerp, unitquat_to_rotmat

from .garments import body_collision_mesh

__all__ = [
    "DrivingMotion",
    "BodySkinner",
    "procedural_motion",
    "PROCEDURAL_MOTIONS",
    "motion_from_body_layer",
    "motion_from_bvh",
]


@dataclass(frozen=True, eq=False)
class DrivingMotion:
    """The body motion that drives the cloth, sampled at any time between its frames.

    Attributes:
        betas: (B,) shape coefficients.
        rotations: (F, J, 4) local joint rotations, unit quaternions xyzw.
        translation: (F, 3) root translation [m].
        fps: frame rate [Hz].
        start_time: time [s] of frame 0 (the take's first frame).
    """

    betas: np.ndarray
    rotations: np.ndarray
    translation: np.ndarray
    fps: float
    start_time: float = 0.0

    @property
    def frame_count(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def duration(self) -> float:
        """Time [s] from the first to the last frame."""
        return (self.frame_count - 1) / self.fps

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Pose at time t [s] after frame 0: rotations (J, 4) xyzw and translation (3,) [m]."""
        f = float(np.clip(t * self.fps, 0.0, self.frame_count - 1))
        i = min(int(np.floor(f)), self.frame_count - 1)
        j = min(i + 1, self.frame_count - 1)
        a = f - i
        return unitquat_nlerp(self.rotations[i], self.rotations[j], a), self.translation[i] * (1 - a) + self.translation[j] * a
_HAND_JOINTS = (20, 21, 22, 23)
"""SMPL wrists and hands: what `exclude_hands` leaves out of the collision body."""

_LIMB_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11, 16, 17, 18, 19, 20, 21, 22, 23)
"""SMPL hips, knees, ankles, feet, shoulders, elbows, wrists and hands: the limbs (the rest is
the trunk: pelvis, spine, collars, neck and head)."""


class BodySkinner:
    """Skins the collision body: the largest component of the shaped body, inflated along its
    rest normals, linear blend skinned with the model's 4 strongest influences per vertex.

    Attributes:
        faces: (F, 3) triangles of the collision body.
        rest: (M, 3) inflated rest vertices [m].
        rest_joints: (J, 3) rest joints of the shaped body [m].
    """

    def __init__(self, model: BodyModel, betas: np.ndarray, inflation: float, *, exclude_hands: bool = False):
        betas = np.asarray(betas, np.float64)
        ids, self.faces, shaped = body_collision_mesh(model, betas)
        if exclude_hands:
            # drop the triangles skinned mostly to the hands (fingers snag cloth; garments end above)
            hand = model.weights[ids][:, list(_HAND_JOINTS)].sum(1) > 0.5
            self.faces = self.faces[~hand[self.faces].all(1)]
            used = np.zeros(len(ids), bool)
            used[self.faces.ravel()] = True
            remap = np.cumsum(used) - 1
            ids, shaped, self.faces = ids[used], shaped[used], remap[self.faces]
        self.vertex_ids = ids
        self.rest_skin = shaped
        self.rest = shaped + inflation * vertex_normals(shaped, self.faces)
        self.rest_joints = model.rest_joints(betas)
        self.parents = model.parents
        self.posedirs = model.posedirs[ids] if model.has_posedirs else None
        self._weights = model.weights[ids]
        order = np.argsort(-model.weights[ids], axis=1)[:, :4]
        w = np.take_along_axis(model.weights[ids], order, axis=1)
        self.joint_ids = order
        self.joint_weights = w / np.maximum(w.sum(1, keepdims=True), 1e-12)

    def limb_faces(self) -> np.ndarray:
        """(F,) bool: triangles skinned mostly to a limb (arms, legs) rather than the trunk."""
        limb = self._weights[:, list(_LIMB_JOINTS)].sum(1)
        return limb[self.faces].mean(1) > 0.5

    def pose(self, rotations: np.ndarray, translation: np.ndarray) -> np.ndarray:
        """Collision body vertices (M, 3) [m] for local rotations (J, 4) xyzw and a root translation (3,)."""
        rotmats = unitquat_to_rotmat(np.asarray(rotations, np.float64))
        rest = self.rest
        if self.posedirs is not None:
            feature = (rotmats[1:] - np.eye(3)).reshape(-1)
            rest = rest + self.posedirs @ feature
        G = global_transforms(self.parents, rotmats[None], self.rest_joints)[0]
        A = G[:, :3, :].copy()
        A[:, :, 3] -= np.einsum("jab,jb->ja", G[:, :3, :3], self.rest_joints)
        T = np.einsum("vk,vkab->vab", self.joint_weights, A[self.joint_ids])
        return np.einsum("vab,vb->va", T[:, :, :3], rest) + T[:, :, 3] + np.asarray(translation)

    def root_transform(self, rotations: np.ndarray, translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rigid motion (R (3, 3), t (3,)) of the root joint: x -> R x + t."""
        R = unitquat_to_rotmat(np.asarray(rotations[0], np.float64))
        j0 = self.rest_joints[0]
        return R, j0 - R @ j0 + np.asarray(translation)


# ----------------------------------------------------------------------------------------------
# Procedural motions (tests and benchmarks before a solved take exists)

PROCEDURAL_MOTIONS = ("walk", "arms", "still")


def procedural_motion(kind: str = "walk", *, duration: float = 2.0, fps: float = 60.0, betas=None, joint_count: int = 24) -> DrivingMotion:
    """A synthetic motion in SMPL joint order.

    kinds: "walk" (1.2 m/s forward, swinging arms and legs, torso twist, vertical bob),
    "arms" (arms raised sideways to near horizontal and forward, twice, with a torso bend),
    "still" (the rest pose).
    """
    if kind not in PROCEDURAL_MOTIONS:
        raise ValueError(f"unknown procedural motion {kind!r}; choose one of {PROCEDURAL_MOTIONS}")
    frames = int(round(duration * fps)) + 1
    t = np.arange(frames) / fps
    rotvec = np.zeros((frames, joint_count, 3))
    trans = np.zeros((frames, 3))
    if kind == "walk":
        phase = 2 * np.pi * 0.9 * t  # ~0.9 strides per second per leg
        ramp = np.clip(t / 0.5, 0, 1)
        swing = np.sin(phase) * ramp
        rotvec[:, 1, 0] = -0.45 * swing  # left hip
        rotvec[:, 2, 0] = 0.45 * swing
        rotvec[:, 4, 0] = 0.5 * np.clip(np.sin(phase + 1.2), 0, None) * ramp  # knees
        rotvec[:, 5, 0] = 0.5 * np.clip(-np.sin(phase + 1.2), 0, None) * ramp
        rotvec[:, 16, 0] = 0.5 * swing  # shoulders swing against the legs
        rotvec[:, 17, 0] = -0.5 * swing
        rotvec[:, 18, 1] = 0.3 + 0.2 * swing * ramp  # elbows bent
        rotvec[:, 19, 1] = -0.3 + 0.2 * swing * ramp
        rotvec[:, 3, 1] = 0.12 * swing  # torso twist
        rotvec[:, 9, 1] = 0.08 * swing
        trans[:, 2] = 1.2 * np.cumsum(ramp) / fps
        trans[:, 1] = 0.02 * np.abs(np.sin(phase)) * ramp
    elif kind == "arms":
        s = 0.5 - 0.5 * np.cos(2 * np.pi * t / max(duration, 1e-6) * 2)  # 0 -> 1 -> 0, twice
        rotvec[:, 16, 2] = 0.75 * s  # left arm up sideways (about +z)
        rotvec[:, 17, 2] = -0.75 * s
        rotvec[:, 16, 1] = -0.5 * s  # and forward
        rotvec[:, 17, 1] = 0.5 * s
        rotvec[:, 3, 0] = 0.2 * s  # bend forward
        rotvec[:, 6, 0] = 0.1 * s
    betas = np.zeros(10) if betas is None else np.asarray(betas, np.float64)
    return DrivingMotion(betas=betas, rotations=rotvec_to_unitquat(rotvec), translation=trans, fps=fps)


def motion_from_body_layer(layer) -> DrivingMotion:
    """The motion of a body layer read by `usd_out.body.read_body_layer`."""
    return DrivingMotion(
        betas=np.asarray(layer.betas, np.float64),
        rotations=np.asarray(layer.local_rotations, np.float64),
        translation=np.asarray(layer.translation, np.float64),
        fps=float(layer.fps),
        start_time=float(layer.frame_numbers[0]) / float(layer.fps) if len(layer.frame_numbers) else 0.0,
    )


def motion_from_bvh(path, model: BodyModel, *, betas=None, seconds: float | None = None) -> DrivingMotion:
    """A BVH motion (CMU or another recognisable skeleton) on the body, via `pipeline.core.rig`."""
    from pipeline.core.rig.smpl_from_bvh import bvh_to_body_motion, smpl_translation

    motion = bvh_to_body_motion(path, model, betas=betas)
    rotations = np.asarray(motion.local_rotations, np.float64)
    trans = np.asarray(smpl_translation(motion), np.float64)
    if seconds is not None:
        count = min(len(rotations), int(round(seconds * motion.fps)) + 1)
        rotations, trans = rotations[:count], trans[:count]
    betas = np.zeros(model.shape_count) if betas is None else np.asarray(betas, np.float64)
    return DrivingMotion(betas=betas, rotations=rotations, translation=trans, fps=float(motion.fps))
