"""Skeletons, motions and rigs: the common motion type, BVH I/O, joint mapping, transfer.

    from pipeline.core.rig import read_bvh, bvh_to_body_motion, load_rig, transfer_motion
    motion = bvh_to_body_motion("cmu_131_01.bvh", load_body_model())   # (F, 24, 4) + (F, 3)

Conventions (`motion.py`): rest frames world-aligned (SMPL's), local rotations xyzw relative to the
parent, metres, Y-up, +Z forward. UsdSkel rigs and motions are read by `usd_out.rig` (core imports
no pxr); its `load_rig` is this package's with the .usd* readers added. The Anny rig loads lazily.
"""

from .bvh import BvhLayout, UNIT_SCALES, default_bvh_layout, guess_unit_scale, read_bvh, write_bvh
from .mapping import (
    CANONICAL_JOINTS,
    CORE_JOINTS,
    DEFAULT_MIN_CORE_JOINTS,
    JointMapping,
    load_mapping_file,
    map_joints,
    split_side,
)
from .motion import Skeleton, SkeletalMotion, forward_kinematics, world_to_local_rotations
from .rig import BUILTIN_RIGS, Rig, RigMesh, body_rig, bvh_rig, load_rig, rig_label
from .smpl_from_bvh import body_skeleton, bvh_to_body_motion, canonical_skeleton, motion_to_body, smpl_translation
from .transfer import RestAlignment, align_rest, direction_errors, leg_length, transfer_motion

__all__ = [
    "BvhLayout",
    "UNIT_SCALES",
    "default_bvh_layout",
    "guess_unit_scale",
    "read_bvh",
    "write_bvh",
    "CANONICAL_JOINTS",
    "CORE_JOINTS",
    "DEFAULT_MIN_CORE_JOINTS",
    "JointMapping",
    "load_mapping_file",
    "map_joints",
    "split_side",
    "Skeleton",
    "SkeletalMotion",
    "forward_kinematics",
    "world_to_local_rotations",
    "BUILTIN_RIGS",
    "Rig",
    "RigMesh",
    "body_rig",
    "bvh_rig",
    "load_rig",
    "rig_label",
    "body_skeleton",
    "bvh_to_body_motion",
    "canonical_skeleton",
    "motion_to_body",
    "smpl_translation",
    "RestAlignment",
    "align_rest",
    "direction_errors",
    "leg_length",
    "transfer_motion",
    "load_anny_rig",
]


def __getattr__(name: str):
    if name == "load_anny_rig":
        from .anny_rig import load_anny_rig

        return load_anny_rig
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
