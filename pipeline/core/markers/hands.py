"""Hand markers: their vocabulary, vendor names and anatomical sites on the 52-joint hand body.

The hand vocabulary is separate from the body sets (`vocabulary.SET_LABELS`): the body networks
read a fixed list of body labels, the fingers are solved on top of the solved wrist (or, for a
take of a hand alone, on the wrist frame the back-of-hand markers give).

Labels are `{side}{finger}{part}`: side L / R; finger THB, IDX, MID, RNG, PNK; part

    K  over the finger's first joint (the knuckle: MCP; for the thumb its base, the CMC)
    M  the middle of the finger's first free phalanx (proximal; for the thumb between MCP and IP)
    P  over the second joint (PIP; for the thumb the MCP)
    D  over the third joint (DIP; for the thumb the IP)
    T  the tip, on the nail

and `{side}HND{T,R,U}` on the back of the hand: T over the third metacarpal towards the knuckles,
R on its radial (thumb) side near the wrist, U on its ulnar side near the wrist. Every marker sits
on the dorsal side (the back of the hand and fingers), where gloves and templates put them.

`HAND_SETS` are the layouts shipped: the paper's 8 per hand (`paper8`: thumb K, P, D, T and the
four fingertips; DeepMurf section 4.3.4), a glove of 3 back-of-hand markers and a tip and a middle
marker per finger (`glove`: the Qualisys hand recordings), and every label (`full`).
"""

from __future__ import annotations

import re
from typing import Iterable

import numpy as np

__all__ = [
    "BODY_HAND_SITES", "HANDS_ONLY", "hand_labels_of", "FINGERS", "FINGER_CODES", "HAND_PARTS", "HAND_LABELS", "HAND_SETS", "HandSite", "HAND_SITES",
    "hand_label", "hand_side_of", "hand_site_ray", "hand_site_limb", "finger_joint", "dominant_hand_joint",
    "load_hand_layout",
]

HANDS_ONLY = "hands"
"""The marker set name of a take with hand markers and no body set (a glove alone)."""

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
"""SMPL-H's finger names (their joint names are `{side}_{finger}{1,2,3}`)."""
FINGER_CODES: dict[str, str] = {"thumb": "THB", "index": "IDX", "middle": "MID", "ring": "RNG", "pinky": "PNK"}
HAND_PARTS: tuple[str, ...] = ("K", "M", "P", "D", "T")
BACK_PARTS: tuple[str, ...] = ("HNDT", "HNDR", "HNDU")


def _side_labels(side: str) -> tuple[str, ...]:
    return (*(f"{side}{p}" for p in BACK_PARTS),
            *(f"{side}{FINGER_CODES[f]}{part}" for f in FINGERS for part in HAND_PARTS))


HAND_LABELS: tuple[str, ...] = (*_side_labels("L"), *_side_labels("R"))
"""Every hand label, left hand first (3 back-of-hand + 25 finger labels per hand)."""


def _both(*labels: str) -> tuple[str, ...]:
    return tuple(f"{side}{label}" for side in "LR" for label in labels)


HAND_SETS: dict[str, tuple[str, ...]] = {
    "paper8": _both("THBK", "THBP", "THBD", "THBT", "IDXT", "MIDT", "RNGT", "PNKT"),
    "glove": _both("HNDT", "HNDR", "HNDU", *(f"{FINGER_CODES[f]}{p}" for f in FINGERS for p in ("M", "T"))),
    "full": HAND_LABELS,
}

BODY_HAND_SITES: dict[str, str] = {"THMB": "THBT"}
"""Body-set markers that sit on a finger (`vocabulary`, unsided) -> the hand site they share: the
thumb marker near the thumb's tip, on its last bone. The 24-joint body has no fingers, so there it
holds the hand; where a take's hand is solved on the 52-joint body it joins that fit on its bone
(`with_hands.add_hands`), unless the take has the site's own hand marker. FIN (just below the
head of the 2nd metacarpal) is not here: the metacarpals move with SMPL-H's wrist, the bone the
body solve already fits it on, and fitted again as the index knuckle (`IDXK`) it made the hands
demo's hand vertices worse (p95 9.9 -> 12.0 mm: its skin there follows the index finger a little)."""

# Unsided vendor names (a glove per hand: the side comes from the take, `hand_side_of`).
_FINGER_WORDS = {"thumb": "THB", "index": "IDX", "middle": "MID", "ring": "RNG", "little": "PNK", "pinky": "PNK"}
_PART_WORDS = {"tip": "T", "middle": "M", "mid": "M", "knuckle": "K", "base": "K", "pip": "P", "dip": "D"}
# Back-of-hand names of the Qualisys hand glove, for a right hand seen palm down: "left" is the
# thumb (radial) side; on a left hand it is the little-finger (ulnar) side.
_BACK_WORDS = {"right": {"top": "HNDT", "left": "HNDR", "right": "HNDU"},
               "left": {"top": "HNDT", "left": "HNDU", "right": "HNDR"}}
_SIDE_PREFIX = re.compile(r"^(left|right|l|r)[_\- ]+(.*)$")
_CODE = re.compile(r"^([LR])(HND[TRU]|(?:THB|IDX|MID|RNG|PNK)[KMPDT])$")


def hand_label(label: str, side: str = "right") -> str | None:
    """The hand label a file's label names, or None: `LIDXT` as it is, `thumb_tip` / `index_middle`
    / `hand_top` (a glove's names) on the hand `side` ("left" / "right") unless the label has its
    own side (`left_thumb_tip`, `R_index_tip`)."""
    text = label.strip()
    text = text.split(":")[-1].split("|")[-1].strip()  # subject prefix
    if _CODE.match(text.upper()):
        return text.upper()
    words = text.lower().replace("-", "_").replace(" ", "_")
    match = _SIDE_PREFIX.match(words)
    if match and match.group(2).split("_")[0] in (*_FINGER_WORDS, "hand"):
        side = "left" if match.group(1) in ("left", "l") else "right"
        words = match.group(2)
    parts = [w for w in words.split("_") if w]
    if len(parts) != 2:
        return None
    letter = "L" if side == "left" else "R"
    if parts[0] == "hand":
        code = _BACK_WORDS[side].get(parts[1])
        return f"{letter}{code}" if code else None
    finger, part = _FINGER_WORDS.get(parts[0]), _PART_WORDS.get(parts[1])
    return f"{letter}{finger}{part}" if finger and part else None


def hand_labels_of(labels: Iterable[str], side: str | None = None) -> list[str]:
    """The hand labels among a take's (normalised) labels, of one side ("L" / "R") if given."""
    return [l for l in labels if _CODE.match(l) and (side is None or l[0] == side)]


def hand_side_of(labels: Iterable[str]) -> str:
    """The hand an unsided glove belongs to, from the take's other labels (a Qualisys hand take
    labels its arm markers `right_elbow`, `right_shoulder`): the side named most; right if none."""
    counts = {"left": 0, "right": 0}
    for label in labels:
        words = label.strip().lower().replace("-", "_")
        match = _SIDE_PREFIX.match(words)
        if match:
            counts["left" if match.group(1) in ("left", "l") else "right"] += 1
    return "left" if counts["left"] > counts["right"] else "right"


def finger_joint(side: str, finger: str, index: int) -> str:
    """SMPL-H joint name: `finger_joint("L", "index", 1)` -> "left_index1"."""
    return f"{'left' if side == 'L' else 'right'}_{finger}{index}"


class HandSite:
    """Where a hand marker sits: a point inside the hand (`origin`: lerp of two joints, t may
    extrapolate past the second) and the dorsal direction perpendicular to the bone `limb`."""

    def __init__(self, a: str, b: str, t: float, limb: tuple[str, str], dorsal: tuple[float, float, float],
                 description: str, across: float = 0.0):
        self.origin = (a, b, t)
        self.limb = limb
        self.dorsal = dorsal
        self.description = description
        self.across = across  # share of the knuckle line (pinky to index base) added: + radial, - ulnar


# In the rest pose (an A-pose, palms facing the thighs, thumbs forward) the back of the left hand
# faces outward (+x); the thumb's nail faces outward and forward.
_DORSAL = (1.0, 0.0, 0.0)
_THUMB_DORSAL = (1.0, 0.0, 0.8)
# The fingertip marker sits on the nail, past the last joint by ~60 % of the phalanx before it
# (a finger's distal phalanx is ~0.8 of its middle one; the thumb's ~0.75 of its proximal one).
_TIP_T = {"thumb": 1.45}
_FINGER_TIP_T = 1.6


def _finger_sites(finger: str) -> dict[str, HandSite]:
    j1, j2, j3 = (finger_joint("L", finger, k) for k in (1, 2, 3))
    dorsal = _THUMB_DORSAL if finger == "thumb" else _DORSAL
    code = FINGER_CODES[finger]
    first = "the thumb's base (CMC)" if finger == "thumb" else "the knuckle (MCP)"
    return {
        f"L{code}K": HandSite(j1, j1, 0.0, (j1, j2), dorsal, f"{finger}: over {first}"),
        f"L{code}M": HandSite(j1 if finger != "thumb" else j2, j2 if finger != "thumb" else j3, 0.5,
                              (j1, j2) if finger != "thumb" else (j2, j3), dorsal, f"{finger}: middle of the proximal phalanx"),
        f"L{code}P": HandSite(j2, j2, 0.0, (j2, j3), dorsal, f"{finger}: over the {'MCP' if finger == 'thumb' else 'PIP'} joint"),
        f"L{code}D": HandSite(j3, j3, 0.0, (j2, j3), dorsal, f"{finger}: over the {'IP' if finger == 'thumb' else 'DIP'} joint"),
        f"L{code}T": HandSite(j2, j3, _TIP_T.get(finger, _FINGER_TIP_T), (j2, j3), dorsal, f"{finger}: tip, on the nail"),
    }


HAND_SITES: dict[str, HandSite] = {
    "LHNDT": HandSite("left_wrist", "left_middle1", 0.7, ("left_wrist", "left_middle1"), _DORSAL,
                      "back of the hand over the 3rd metacarpal, towards the knuckles"),
    "LHNDR": HandSite("left_wrist", "left_middle1", 0.25, ("left_wrist", "left_middle1"), _DORSAL,
                      "back of the hand, radial (thumb) side near the wrist", across=0.3),
    "LHNDU": HandSite("left_wrist", "left_middle1", 0.25, ("left_wrist", "left_middle1"), _DORSAL,
                      "back of the hand, ulnar (little-finger) side near the wrist", across=-0.3),
    **{k: v for f in FINGERS for k, v in _finger_sites(f).items()},
}
"""Left-hand sites by label; the right hand's mirror them (x -> -x)."""


def hand_site_ray(label: str, joints: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Ray (origin (3,), unit dorsal direction (3,)) of a hand label on a body with rest `joints`
    (52 SMPL-H joint names -> (3,) positions)."""
    mirrored = label[0] == "R"
    site = HAND_SITES["L" + label[1:]]
    flip = np.array([-1.0, 1.0, 1.0]) if mirrored else np.ones(3)

    def joint(name: str) -> np.ndarray:
        return joints[name.replace("left_", "right_", 1) if mirrored else name]

    a, b, t = site.origin
    origin = (1.0 - t) * joint(a) + t * joint(b) + site.across * (joint("left_index1") - joint("left_pinky1"))
    direction = flip * np.asarray(site.dorsal, dtype=np.float64)
    axis = joint(site.limb[1]) - joint(site.limb[0])
    axis = axis / np.linalg.norm(axis)
    direction = direction - direction.dot(axis) * axis
    return origin, direction / np.linalg.norm(direction)


def hand_site_limb(label: str) -> tuple[str, str]:
    """The (joint, joint) bone a hand label's site lies along, on the label's own side."""
    a, b = HAND_SITES["L" + label[1:]].limb
    if label[0] == "R":
        a, b = a.replace("left_", "right_", 1), b.replace("left_", "right_", 1)
    return a, b


def dominant_hand_joint(label: str) -> str:
    """The joint whose bone a hand label's skin moves with. A marker over a joint sits on the head
    of the bone before it (the knuckle is the metacarpal's head): K and the back of the hand go
    with the wrist (SMPL-H's wrist carries the metacarpals), P with the finger's first joint (the
    proximal phalanx), D with its second, T with its third, M (on the proximal phalanx) with its
    first. The thumb's joints are one bone further in (thumb1 is its metacarpal): its P goes with
    thumb1, M and D with thumb2, T with thumb3."""
    side = "left" if label[0] == "L" else "right"
    if label[1:4] == "HND" or label[4] == "K":
        return f"{side}_wrist"
    finger = next(f for f, c in FINGER_CODES.items() if c == label[1:4])
    index = {"M": 1, "P": 1, "D": 2, "T": 3}[label[4]]
    if finger == "thumb" and label[4] == "M":
        index = 2
    return f"{side}_{finger}{index}"


def load_hand_layout(name: str = "full", side: str | None = None):
    """A shipped hand layout (`HAND_SETS`: paper8, glove, full) on the default body's surface
    (its vertex ids hold on the 52-joint body too), in `HAND_SETS` order; `side` "L" / "R" keeps
    one hand's labels."""
    from pipeline.core.errors import InputError

    from .layout import LAYOUT_DIR, read_layout_file

    if name not in HAND_SETS:
        raise InputError(f"unknown hand marker set {name!r}; known: {', '.join(HAND_SETS)}")
    layout = read_layout_file(LAYOUT_DIR / f"hands_{name}.json")
    labels = [l for l in HAND_SETS[name] if side is None or l[0] == side]
    return layout.subset(labels, name=f"hands_{name}")
