"""Retarget one motion onto one rig: mapping, transfer, optional foot clean-up, metrics."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.config import RetargetConfig
from pipeline.core.rig.mapping import BODY_JOINTS, DEFAULT_MIN_CORE_JOINTS, FINGER_JOINTS, JointMapping, map_joints
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.rig import Rig
from pipeline.core.rig.transfer import align_rest, direction_errors, knuckle_roll_errors, transfer_motion

from .contacts import ContactOptions, detect_contacts, foot_skating, pin_feet

__all__ = ["RetargetOptions", "RetargetResult", "retarget", "map_rig"]


@dataclass(frozen=True, kw_only=True)
class RetargetOptions:
    """Settings of the retarget stage.

    Attributes:
        clean_feet: pin the target's feet where the source's are planted (two-bone IK).
        mapping_file: TOML joint-mapping override for the target rig ("" = automatic).
        source_mapping_file: the same for the source motion ("" = automatic).
        min_core_joints: a rig with fewer core joints found is refused.
        contacts: contact detection / pinning settings.
    """

    clean_feet: bool = RetargetConfig().clean_feet
    mapping_file: str = RetargetConfig().mapping_file
    source_mapping_file: str = ""
    min_core_joints: int = DEFAULT_MIN_CORE_JOINTS
    contacts: ContactOptions = field(default_factory=ContactOptions)

    @classmethod
    def from_config(cls, section: RetargetConfig) -> RetargetOptions:
        """The options `[retarget]` asks for (a motion file's source mapping is not a config key)."""
        return cls(
            clean_feet=section.clean_feet, mapping_file=section.mapping_file, min_core_joints=section.min_core_joints,
            contacts=ContactOptions(height=section.contact_height, speed=section.contact_speed),
        )


@dataclass(frozen=True, eq=False)
class RetargetResult:
    """A retarget's outputs.

    Attributes:
        rig: the target rig.
        motion: the motion on the rig (after clean-up, if enabled).
        mapping / source_mapping: the joint mappings used.
        metrics: mapped joints and fingers, mean world-direction error of the mapped body limbs vs
            the source [deg] (after and before the clean-up) and of the finger bones, the largest
            roll of a hand's knuckle line against the source's [deg], foot skating of planted feet [mm/frame] on the source
            and on the target before/after the clean-up, frames per second of transfer + clean-up.
    """

    rig: Rig
    motion: SkeletalMotion
    mapping: JointMapping
    source_mapping: JointMapping
    metrics: dict[str, Any]


def map_rig(names, parents, *, mapping_file: str | Path = "", min_core_joints: int = DEFAULT_MIN_CORE_JOINTS, source: str = "rig") -> JointMapping:
    """`map_joints` with an optional override file."""
    return map_joints(names, parents, override=Path(mapping_file) if mapping_file else None, min_core_joints=min_core_joints, source=source)


def _mean(errors: dict[str, float]) -> float | None:
    return _finite(float(np.mean(list(errors.values())))) if errors else None


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 4)


def retarget(
    source: SkeletalMotion,
    rig: Rig,
    options: RetargetOptions = RetargetOptions(),
    *,
    source_mapping: JointMapping | None = None,
) -> RetargetResult:
    """Transfer `source` onto `rig`, clean its feet (if enabled) and measure the result."""
    if source_mapping is None:
        source_mapping = map_rig(
            source.joint_names, source.parents, mapping_file=options.source_mapping_file,
            min_core_joints=options.min_core_joints, source=source.name or "source motion",
        )
    skeleton = rig.skeleton
    mapping = map_rig(
        skeleton.joint_names, skeleton.parents, mapping_file=options.mapping_file,
        min_core_joints=options.min_core_joints, source=rig.source or rig.name,
    )
    start = time.perf_counter()
    alignment = align_rest(source.skeleton, source_mapping, skeleton, mapping)
    motion = transfer_motion(source, skeleton, source_mapping=source_mapping, target_mapping=mapping, alignment=alignment)
    transfer_seconds = time.perf_counter() - start

    raw_errors = direction_errors(source, source_mapping, motion, mapping, only=BODY_JOINTS)
    contacts = detect_contacts(source, source_mapping, options.contacts)
    skating_before = foot_skating(motion, mapping, contacts)
    skating_after = skating_before
    cleanup_seconds = 0.0
    if options.clean_feet and contacts:
        start = time.perf_counter()
        motion = pin_feet(motion, mapping, contacts, options.contacts)
        cleanup_seconds = time.perf_counter() - start
        skating_after = foot_skating(motion, mapping, contacts)

    bones = direction_errors(source, source_mapping, motion, mapping)  # keys "joint->child"
    errors = {k: v for k, v in bones.items() if k.split("->")[0] in BODY_JOINTS}
    finger_errors = {k: v for k, v in bones.items() if k not in errors}
    rolls = knuckle_roll_errors(source, source_mapping, motion, mapping)
    seconds = transfer_seconds + cleanup_seconds
    metrics = {
        "rig": rig.name,
        "rig_source": rig.source,
        "rig_joints": skeleton.joint_count,
        # Rig joints driven (SMPL's hand aliased to the middle finger's base is one joint).
        "mapped_joints": len(set(alignment.target_joint.values())),
        "mapped_fingers": sum(c in alignment.target_joint for c in FINGER_JOINTS),
        "mapping": mapping.to_dict(),
        "source_convention": source_mapping.convention,
        "root_scale": round(alignment.root_scale, 4),
        "direction_error_deg": _mean(errors),
        "direction_error_before_cleanup_deg": _mean(raw_errors),
        "finger_direction_error_deg": _mean(finger_errors),
        "knuckle_roll_error_deg": _finite(max(rolls.values())) if rolls else None,
        "direction_error_per_bone_deg": {k: round(v, 4) for k, v in bones.items()},
        "planted_frames": {side: int(mask.sum()) for side, mask in contacts.items()},
        "foot_skating_mm_per_frame": {"source": _finite(foot_skating(source, source_mapping, contacts)),
                                      "before": _finite(skating_before), "after": _finite(skating_after)},
        "clean_feet": bool(options.clean_feet),
        "frames": motion.frame_count,
        "fps": motion.fps,
        "frames_per_second": _finite(motion.frame_count / seconds) if seconds > 0 else None,
    }
    return RetargetResult(rig=rig, motion=motion, mapping=mapping, source_mapping=source_mapping, metrics=metrics)
