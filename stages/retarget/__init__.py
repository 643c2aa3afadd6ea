"""Retarget: the solved motion on other rigs (the full Anny character, BVH skeletons, UsdSkel rigs).

    from stages.retarget import run, retarget, write_rig_usd
    layers = run(take, config)                      # stage entry: body.usdc -> retarget_<rig>.usdc
    result = retarget(motion, load_rig("anny"))     # any SkeletalMotion onto any rig, + metrics
    write_rig_usd("anny.usdc", result.rig, result.motion)

The transfer itself lives in `pipeline.core.rig.transfer` (shared with the solve stage, which turns BVH
motions into body poses); this package adds foot-contact clean-up, metrics, USD/BVH output and
the stage entry.
"""

from .contacts import ContactOptions, detect_contacts, foot_skating, pin_feet
from .core import RetargetOptions, RetargetResult, map_rig, retarget
from .stage import (
    EXPORT_FORMATS,
    STAGE_NAME,
    options_from_config,
    provenance_for,
    read_body_motion,
    retarget_file,
    run,
    write_retarget,
)
from .usd_writer import joint_paths, rig_prim_path, usd_local_transforms, write_rig_usd

__all__ = [
    "ContactOptions",
    "detect_contacts",
    "foot_skating",
    "pin_feet",
    "RetargetOptions",
    "RetargetResult",
    "map_rig",
    "retarget",
    "EXPORT_FORMATS",
    "STAGE_NAME",
    "options_from_config",
    "provenance_for",
    "read_body_motion",
    "retarget_file",
    "run",
    "write_retarget",
    "joint_paths",
    "rig_prim_path",
    "usd_local_transforms",
    "write_rig_usd",
]
