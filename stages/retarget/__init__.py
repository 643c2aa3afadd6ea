"""Retarget: the solved motion on other rigs (the full Anny character, BVH skeletons, UsdSkel rigs).

    from stages.retarget import STAGE, retarget
    from usd_out.retarget import write_rig_usd
    layers = STAGE.run(take, config, progress)      # stage entry: body.usdc -> retarget_<rig>.usdc
    result = retarget(motion, load_rig("anny"))     # any SkeletalMotion onto any rig, + metrics
    write_rig_usd("anny.usdc", result.rig, result.motion)

The transfer itself lives in `pipeline.core.rig.transfer` (shared with the solve stage, which turns BVH
motions into body poses); this package adds foot-contact clean-up, metrics, USD/BVH output and
the stage entry.
"""

from .contacts import ContactOptions, detect_contacts, foot_skating, pin_feet
from .core import RetargetOptions, RetargetResult, map_rig, retarget
from .stage import (
    RIG_EXPORT_FORMATS,
    STAGE,
    STAGE_NAME,
    provenance_for,
    read_body_motion,
    retarget_file,
    run,
    write_retarget,
)

__all__ = [
    "STAGE",
    "ContactOptions",
    "detect_contacts",
    "foot_skating",
    "pin_feet",
    "RetargetOptions",
    "RetargetResult",
    "map_rig",
    "retarget",
    "RIG_EXPORT_FORMATS",
    "STAGE_NAME",
    "provenance_for",
    "read_body_motion",
    "retarget_file",
    "run",
    "write_retarget",
]
