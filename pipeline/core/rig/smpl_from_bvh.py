"""Motions on the 24-joint body: BVH (CMU and other skeletons) -> SMPL-layout local rotations.

`bvh_to_body_motion(path, model)` reads a BVH, maps its joints onto SMPL's (`mapping.py`) and
transfers the motion onto the body's own rest pose (`transfer.py`: world bone directions match, so
a T-pose BVH drives the A-pose default body correctly). The result is a `SkeletalMotion` with SMPL's
joint names and order: `local_rotations` (F, 24, 4) xyzw relative to the parent in the body's
world-aligned rest frame (SMPL's convention), `root_translation` (F, 3) = the pelvis position [m],
Y-up, feet on the BVH's floor. SMPL's `trans` is `smpl_translation(motion)`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.core.body.model import SMPL_JOINT_NAMES, SMPL_PARENTS
from .bvh import read_bvh
from .corpus import leading_rest_frames
from .mapping import DEFAULT_MIN_CORE_JOINTS, JointMapping, map_joints
from .motion import Skeleton, SkeletalMotion
from .transfer import transfer_motion

__all__ = ["body_skeleton", "canonical_skeleton", "motion_to_body", "bvh_to_body_motion", "smpl_translation"]


def body_skeleton(model=None, betas: np.ndarray | None = None) -> Skeleton:
    """The body model's 24 joints in its rest pose (the default body if `model` is None)."""
    if model is None:
        from pipeline.core.body import load_body_model

        model = load_body_model("default")
    return Skeleton(
        joint_names=tuple(model.joint_names),
        parents=np.asarray(model.parents),
        rest_positions=model.rest_joints(betas),
        name=getattr(model, "name", "body"),
    )


def canonical_skeleton(skeleton: Skeleton, mapping: JointMapping) -> Skeleton:
    """A rig reduced to the 24 SMPL joints (their rest positions taken from the rig's mapped joints).

    Every canonical joint must be mapped; useful to get an SMPL-layout skeleton of any full rig
    (e.g. Anny's, whose reduction is the default body's skeleton).
    """
    missing = [c for c in SMPL_JOINT_NAMES if c not in mapping.joints]
    if missing:
        raise ValueError(f"{skeleton.name or 'rig'}: SMPL joints not mapped: {', '.join(missing)}")
    rest = skeleton.rest_positions[[mapping.joints[c] for c in SMPL_JOINT_NAMES]]
    return Skeleton(joint_names=SMPL_JOINT_NAMES, parents=np.asarray(SMPL_PARENTS), rest_positions=rest, name=f"{skeleton.name}_smpl")


def motion_to_body(
    motion: SkeletalMotion,
    model=None,
    *,
    betas: np.ndarray | None = None,
    skeleton: Skeleton | None = None,
    source_mapping: JointMapping | None = None,
) -> SkeletalMotion:
    """Any skeletal motion on the body's 24-joint skeleton (or on `skeleton`, an SMPL-layout one)."""
    target = skeleton if skeleton is not None else body_skeleton(model, betas)
    if target.joint_names != SMPL_JOINT_NAMES or not np.array_equal(target.parents, SMPL_PARENTS):
        raise ValueError("the target must be an SMPL-layout skeleton (24 joints, SMPL order)")
    if source_mapping is None:
        source_mapping = map_joints(motion.joint_names, motion.parents, source=motion.name or "motion")
    target_mapping = map_joints(target.joint_names, target.parents, source="body")
    out = transfer_motion(motion, target, source_mapping=source_mapping, target_mapping=target_mapping)
    return out.replace(name=motion.name)


def bvh_to_body_motion(
    path: str | Path,
    model=None,
    *,
    betas: np.ndarray | None = None,
    scale: float | str = "auto",
    up: str = "auto",
    mapping_file: str | Path | None = None,
    min_core_joints: int = DEFAULT_MIN_CORE_JOINTS,
    fps: float | None = None,
    drop_rest_frames: bool = False,
) -> SkeletalMotion:
    """A BVH motion as SMPL-layout local rotations on the body.

    Args:
        path: the .bvh file (any skeleton with a recognisable naming; CMU's is).
        model: the BodyModel (the shipped default if None); `betas` its shape (mean if None).
        scale / up: BVH units and vertical axis (see `read_bvh`; auto-detected by default).
        mapping_file: TOML override of the BVH joint mapping (see `mapping.load_mapping_file`).
        min_core_joints: refuse skeletons with fewer recognised core joints (InputError).
        fps: resample to this rate (slerp) if given, e.g. 30 for training poses.
        drop_rest_frames: leave out the first frames that are a synthetic rest pose (the T-pose
            frame 0 of the cgspeed CMU conversions, `corpus.leading_rest_frames`).
    Returns:
        SkeletalMotion on the body: local_rotations (F, 24, 4) xyzw, root_translation (F, 3) [m].
    """
    motion = read_bvh(path, scale=scale, up=up)
    if drop_rest_frames:
        motion = motion.frames(leading_rest_frames(motion.local_rotations))
    mapping = map_joints(
        motion.joint_names, motion.parents, override=mapping_file, min_core_joints=min_core_joints, source=str(path)
    )
    body = motion_to_body(motion, model, betas=betas, source_mapping=mapping)
    return body.resampled(fps) if fps else body


def smpl_translation(motion: SkeletalMotion) -> np.ndarray:
    """SMPL's `trans` (F, 3) [m] of a body motion: root position minus the rest root joint."""
    return motion.root_translation - motion.rest_positions[0]
