"""Anatomical definitions of every superset marker, for authoring patches on a body model.

Each marker is written for the subject's left side (or the midline); right-side markers mirror it.
A definition gives a point inside the body (from rest joints) and a direction in the body frame
(x = subject's left, y = up, z = forward). The marker's skin location is where the ray from the
point along the direction leaves the body; `limb` makes the direction perpendicular to that bone
(lateral epicondyle = outward from the elbow, perpendicular to the upper arm). Descriptions follow
`../shared/markers/LABELS.md` and the public Plug-in Gait / MoSh placement guides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.body.model import mirror_joint_name

__all__ = ["MarkerSite", "SITES", "site_for", "site_ray"]


@dataclass(frozen=True)
class MarkerSite:
    """Where one marker sits.

    Attributes:
        origin: (joint_a, joint_b, t): the point lerp(J[a], J[b], t) inside the body (b may equal a).
        offset: (3,) added to the origin [m], body frame, left side.
        direction: (3,) outward direction, body frame, left side.
        limb: (joint_a, joint_b) bone to which the direction is made perpendicular, or None.
        description: anatomical placement.
    """

    origin: tuple[str, str, float]
    offset: tuple[float, float, float]
    direction: tuple[float, float, float]
    limb: tuple[str, str] | None
    description: str


def _s(a, b, t, offset, direction, limb, description) -> MarkerSite:
    return MarkerSite((a, b, t), offset, direction, limb, description)


_UP, _FWD, _BACK, _OUT, _IN = (0, 1, 0), (0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0)
_ARM, _FOREARM = ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist")
_THIGH, _SHANK = ("left_hip", "left_knee"), ("left_knee", "left_ankle")
# Middle of the cranium at headband height (the head joint sits at the base of the skull).
_HEAD_CENTRE = (0.0, 0.09, 0.0)

# Left / midline sites by superset label (right side derived by mirroring).
SITES: dict[str, MarkerSite] = {
    # Head
    "LFHD": _s("head", "head", 0, _HEAD_CENTRE, (0.9, 0.05, 1.0), None, "front head, over the temple"),
    # Level with the front head markers per the glossary, but real headbands sit lower at the back
    # (over the occiput): on 7 held-out subjects of 3 labs (CMU, Plug-in Gait, Qualisys) the back
    # head markers' calibrated spots sat 23-57 mm (median 40) below the level spot.
    "LBHD": _s("head", "head", 0, _HEAD_CENTRE, (0.55, -0.45, -1.0), None, "back head, over the occiput (below the front head markers' level)"),
    "ARIEL": _s("head", "head", 0, _HEAD_CENTRE, _UP, None, "top of the head"),
    "LCHEECK": _s("head", "head", 0, (0.0, 0.03, 0.04), (0.6, -0.2, 1.0), None, "cheek"),
    # Spine and sternum (midline)
    "C7": _s("neck", "neck", 0, (0.0, -0.015, 0.0), (0.0, 0.25, -1.0), None, "spinous process of C7"),
    "T8": _s("spine3", "neck", 0.1, (0, 0, 0), _BACK, None, "spinous process of T8"),
    "T10": _s("spine2", "spine3", 0.6, (0, 0, 0), _BACK, None, "spinous process of T10"),
    "CLAV": _s("spine3", "neck", 0.6, (0, 0, 0), (0.0, 0.2, 1.0), None, "jugular notch"),
    "STRN": _s("spine2", "spine3", 0.8, (0, 0, 0), _FWD, None, "xiphoid process"),
    "MBLLY": _s("pelvis", "spine1", 0.75, (0, 0, 0), _FWD, None, "belly, at the navel"),
    "MFWT": _s("pelvis", "spine1", 0.25, (0, 0, 0), _FWD, None, "front waist, midline"),
    "MBWT": _s("pelvis", "spine1", 0.25, (0, 0, 0), _BACK, None, "back waist, midline (sacrum)"),
    # Trunk, left
    # 5 cm above the spine3 joint (6 cm higher than before): CMU's RBAC, Plug-in Gait's RBAK and
    # Qualisys's RSCAP sat 40-106 mm (median 89) above the previous spot on 5 held-out subjects of
    # 3 labs.
    "LSCAP": _s("spine3", "spine3", 0, (0.08, 0.05, 0.0), (0.1, 0.0, -1.0), None, "middle of the scapula"),
    "LBAK": _s("spine3", "spine3", 0, (0.04, 0.06, 0.0), (0.05, 0.1, -1.0), None, "upper back, between scapula and spine"),
    "LBUST": _s("spine3", "spine3", 0, (0.085, -0.01, 0.0), (0.15, 0.0, 1.0), None, "chest at nipple level"),
    "LBUSTLO": _s("spine2", "spine2", 0, (0.08, 0.0, 0.0), (0.2, 0.0, 1.0), None, "lower chest"),
    "LBLLY": _s("pelvis", "spine1", 0.75, (0.06, 0, 0), (0.6, 0.0, 1.0), None, "belly, left of the navel"),
    "LNWST": _s("spine1", "spine1", 0, (0, -0.01, 0), _OUT, None, "side of the natural waist"),
    "LASI": _s("pelvis", "pelvis", 0, (0.07, 0.06, 0.0), (0.25, 0.0, 1.0), None, "anterior superior iliac spine"),
    "LPSI": _s("pelvis", "pelvis", 0, (0.037, 0.07, 0.0), (0.2, 0.0, -1.0), None, "posterior superior iliac spine"),
    "LBUM": _s("pelvis", "pelvis", 0, (0.08, -0.06, 0.0), (0.15, 0.0, -1.0), None, "buttock"),
    # Shoulder and arm
    "LSHO": _s("left_collar", "left_shoulder", 0.8, (0, 0, 0), (0.25, 1.0, 0.0), None, "acromio-clavicular joint, top of the shoulder"),
    "LBSH": _s("left_shoulder", "left_shoulder", 0, (0.0, -0.03, 0.0), (0.3, 0.0, -1.0), None, "back of the shoulder (posterior deltoid)"),
    # The upper-arm marker sits behind the shoulder-elbow line in every shared take (9-36 mm, the
    # bent forearm pointing to the front; 15 arms, 4 labs): turned ~17 mm towards the back.
    "LUPA": _s(*_ARM, 0.5, (0, 0, 0), (1.0, 0.0, -0.3), _ARM, "lateral upper arm, a little behind its middle"),
    "LBCEP": _s(*_ARM, 0.5, (0, 0, 0), _FWD, _ARM, "front of the upper arm over the biceps"),
    "LELB": _s("left_elbow", "left_elbow", 0, (0, 0, 0), _OUT, _ARM, "lateral epicondyle of the humerus"),
    "LELBIN": _s("left_elbow", "left_elbow", 0, (0, 0, 0), _IN, _ARM, "medial epicondyle of the humerus"),
    "LFRM": _s(*_FOREARM, 0.5, (0, 0, 0), _OUT, _FOREARM, "lateral forearm"),
    "LFRM2": _s(*_FOREARM, 0.7, (0, 0, 0), _OUT, _FOREARM, "second lateral forearm marker"),
    "LFRM2IN": _s(*_FOREARM, 0.7, (0, 0, 0), _IN, _FOREARM, "medial forearm"),
    # In the rest pose the palms face the thighs: the thumb (radial) side points forward.
    "LWRA": _s("left_wrist", "left_wrist", 0, (0, 0, 0), _FWD, _FOREARM, "wrist, thumb (radial) side"),
    "LWRB": _s("left_wrist", "left_wrist", 0, (0, 0, 0), _BACK, _FOREARM, "wrist, little-finger (ulnar) side"),
    "LFIN": _s("left_wrist", "left_hand", 0.55, (0.0, 0.0, 0.012), _OUT, ("left_wrist", "left_hand"), "back of the hand below the 2nd metacarpal head"),
    "LTHMB": _s("left_wrist", "left_hand", 0.6, (0.0, 0.0, 0.03), (0.0, -0.3, 1.0), ("left_wrist", "left_hand"), "thumb, near its tip"),
    # Leg
    "LTHI": _s(*_THIGH, 0.65, (0, 0, 0), _OUT, _THIGH, "lateral thigh, lower third"),
    "LFTHI": _s(*_THIGH, 0.5, (0, 0, 0), _FWD, _THIGH, "front of the thigh"),
    "LFTHIIN": _s(*_THIGH, 0.5, (0, 0, 0), (-0.7, 0.0, 1.0), _THIGH, "front-inner thigh"),
    # The epicondyles are on the knee's flexion axis, which lies below the knee bone head that
    # `site_joints` places the leg sites from (the body's knee joint: 36 mm lower). 2 cm lower: on
    # straight legs of the shared takes the knee marker sits 0.51-0.57 of the way from the front
    # pelvis marker to the ankle marker (18 legs, 4 labs), the layout 0.53 (0.51 at the bone head).
    "LKNE": _s("left_knee", "left_knee", 0, (0, -0.02, 0), _OUT, _THIGH, "lateral epicondyle of the femur"),
    "LKNI": _s("left_knee", "left_knee", 0, (0, -0.02, 0), _IN, _THIGH, "medial epicondyle of the femur"),
    "LSHIN": _s(*_SHANK, 0.4, (0, 0, 0), _FWD, _SHANK, "front of the shin (tibia)"),
    # CMU's shin marker is not on the front of the tibia (MoSh's SHIN): on 3 held-out CMU subjects
    # it sat 74-87 mm lateral and 11-42 mm behind the front-of-shin spot, at its height (median).
    # Turned 20 mm back from straight lateral: it lies 14-34 mm off the knee-ankle marker line in
    # six CMU takes, the layout 22 mm (14 straight lateral).
    "LSHN": _s(*_SHANK, 0.4, (0, 0, 0), (1.0, 0.0, -0.2), _SHANK, "lateral shin, upper half (CMU's shin marker)"),
    "LSHNIN": _s(*_SHANK, 0.4, (0, 0, 0), (-0.7, 0.0, 1.0), _SHANK, "front-medial shin"),
    "LTIB": _s(*_SHANK, 0.65, (0, 0, 0), _OUT, _SHANK, "lateral shank, lower third"),
    "LTIBIN": _s(*_SHANK, 0.6, (0, 0, 0), _IN, _SHANK, "medial lower leg"),
    "LANK": _s("left_ankle", "left_ankle", 0, (0, -0.005, 0), _OUT, _SHANK, "lateral malleolus"),
    "LHEE": _s("left_ankle", "left_ankle", 0, (0.0, -0.045, 0.0), _BACK, None, "back of the heel, at toe-marker height"),
    "LTOE": _s("left_foot", "left_foot", 0, (-0.012, 0.0, -0.015), (0.0, 1.0, 0.25), None, "dorsum over the 2nd metatarsal head"),
    "LMT5": _s("left_foot", "left_foot", 0, (0.015, -0.005, -0.02), _OUT, None, "outside of the foot, 5th metatarsal head"),
    "LMT1": _s("left_foot", "left_foot", 0, (-0.02, -0.005, -0.02), _IN, None, "inside of the foot, 1st metatarsal head"),
    # a forefoot marker despite its name (MoSh's layouts): in front of MT5, level with the toe marker
    "LRSTBEEF": _s("left_foot", "left_foot", 0, (0.015, -0.01, 0.03), (1.0, 0.35, 0.25), None,
                   "outer edge of the forefoot near the base of the little toe, ~5 cm in front of MT5"),
}


def site_for(label: str) -> tuple[MarkerSite, bool]:
    """The site of a superset label and whether it is the mirrored (right-side) one."""
    if label in SITES:
        return SITES[label], False
    if label.startswith("R") and "L" + label[1:] in SITES:
        return SITES["L" + label[1:]], True
    raise KeyError(f"no anatomical definition for marker {label!r}")


def site_ray(label: str, joints: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Ray (origin (3,), unit direction (3,)) of a superset label on a body with rest `joints`."""
    site, mirrored = site_for(label)
    flip = np.array([-1.0, 1.0, 1.0]) if mirrored else np.ones(3)
    name = mirror_joint_name if mirrored else (lambda n: n)
    a, b, t = site.origin
    origin = (1 - t) * joints[name(a)] + t * joints[name(b)] + flip * np.asarray(site.offset)
    direction = flip * np.asarray(site.direction, dtype=np.float64)
    if site.limb is not None:
        axis = joints[name(site.limb[1])] - joints[name(site.limb[0])]
        axis /= np.linalg.norm(axis)
        direction = direction - direction.dot(axis) * axis
    return origin, direction / np.linalg.norm(direction)
