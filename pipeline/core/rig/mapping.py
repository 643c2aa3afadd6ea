"""Joint mapping: which joint of a rig plays which canonical joint.

The canonical vocabulary is SMPL's 24 joints followed by SMPL-H's 30 finger joints
(`left_index1` ... `right_thumb3`, three per finger, palm to tip). Automatic by naming conventions
(SMPL / SMPL-H, CMU cgspeed and CMU ASF-style BVH, Mixamo / HumanIK, Unreal, Bandai-Namco / Unity
humanoid, Daz, 3ds Max biped, Anny/MakeHuman), insensitive to case, to namespaces and prefixes
(`mixamorig:`, `Bip01 `, `J_Bip_`, ...) and to how the side is written (`Left`, `L`, `_l`, `.L`,
`lhand`). The convention that explains most body joints wins (then most fingers); unambiguous
synonyms fill its gaps; every match must sit below the match of its canonical parent in the rig's
tree. A TOML file overrides any entry. Fewer than `min_core_joints` core joints found is an
`InputError` listing the missing.

SMPL's `left_hand` sits where SMPL-H's `left_middle1` does (the middle finger's base). Fingers are
matched first; a rig whose middle finger is mapped but that has no other hand joint gets
`left_hand` as an alias of `left_middle1` (the same rig joint), so a 24-joint motion still turns
the hand of a rig with fingers, and a motion with fingers drives each finger.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pipeline.core.body.model import SMPL_JOINT_NAMES, SMPL_PARENTS, SMPLH_FINGERS, SMPLH_JOINT_NAMES, SMPLH_PARENTS
from pipeline.core.config import RetargetConfig
from pipeline.core.errors import InputError

__all__ = [
    "CANONICAL_JOINTS",
    "CANONICAL_PARENTS",
    "BODY_JOINTS",
    "FINGER_JOINTS",
    "CORE_JOINTS",
    "DEFAULT_MIN_CORE_JOINTS",
    "CONVENTIONS",
    "JointMapping",
    "map_joints",
    "load_mapping_file",
    "split_side",
]

BODY_JOINTS: tuple[str, ...] = SMPL_JOINT_NAMES
"""SMPL's 24 joints: the canonical body."""

FINGER_JOINTS: tuple[str, ...] = SMPLH_JOINT_NAMES[22:]
"""SMPL-H's 30 finger joints in SMPL-H's order (left index1-3, middle, pinky, ring, thumb; then right)."""

CANONICAL_JOINTS: tuple[str, ...] = BODY_JOINTS + FINGER_JOINTS
"""The canonical joint vocabulary: SMPL's 24 joints, then SMPL-H's 30 finger joints."""

CANONICAL_PARENTS: tuple[int, ...] = SMPL_PARENTS + tuple(
    p if p < 22 else p + 2 for p in SMPLH_PARENTS[22:]  # SMPL-H index -> canonical (SMPL's two hands come first)
)
"""Parent of each canonical joint: SMPL's for the body; a finger's first joint on its wrist."""

CORE_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "spine3", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)
"""Joints without which a retarget is meaningless (spine3 may be stood in for by spine1/spine2)."""

DEFAULT_MIN_CORE_JOINTS = RetargetConfig().min_core_joints

# Fingers first: several conventions name SMPL's hand joint after the middle finger's base.
_MATCH_ORDER = FINGER_JOINTS + BODY_JOINTS


def _fingers(pattern: str, names: Mapping[str, str] | None = None, steps: Sequence[str] = ("1", "2", "3")) -> dict[str, tuple[str, ...]]:
    """Finger stems ("index1") -> candidate keys from a pattern of {finger} and {k}: `names` renames
    fingers ("middle" -> "mid"), `steps` spells the three bones palm to tip ("proximal", ...)."""
    names = names or {}
    return {
        f"{finger}{k}": (pattern.format(finger=names.get(finger, finger), k=step),)
        for finger in SMPLH_FINGERS for k, step in zip((1, 2, 3), steps)
    }


# Per convention: canonical stem -> candidate name keys (lowercase alphanumerics, side removed),
# best first.
CONVENTIONS: dict[str, dict[str, tuple[str, ...]]] = {
    "smpl": {
        "pelvis": ("pelvis",), "spine1": ("spine1",), "spine2": ("spine2",), "spine3": ("spine3",),
        "neck": ("neck",), "head": ("head",), "hip": ("hip",), "knee": ("knee",), "ankle": ("ankle",),
        "foot": ("foot",), "collar": ("collar",), "shoulder": ("shoulder",), "elbow": ("elbow",),
        "wrist": ("wrist",), "hand": ("hand",), **_fingers("{finger}{k}"),
    },
    "cmu_cgspeed": {
        "pelvis": ("hips",), "spine1": ("lowerback",), "spine2": ("spine",), "spine3": ("spine1",),
        "neck": ("neck",), "head": ("head",), "hip": ("upleg",), "knee": ("leg",), "ankle": ("foot",),
        "foot": ("toebase",), "collar": ("shoulder",), "shoulder": ("arm",), "elbow": ("forearm",),
        "wrist": ("hand",), "hand": ("fingerbase", "handindex1"),
    },
    # CMU ASF bone names and their BVH renamings (LeftHip/LeftKnee/.../lhand/LFingers).
    "cmu_asf": {
        "pelvis": ("hips", "root"), "spine1": ("lowerback",), "spine2": ("upperback", "chest"),
        "spine3": ("thorax", "chest2"), "neck": ("lowerneck",), "head": ("head",),
        "hip": ("femur", "hip"), "knee": ("tibia", "knee"), "ankle": ("foot", "ankle"),
        "foot": ("toes", "toe"), "collar": ("clavicle", "collar"), "shoulder": ("humerus", "shoulder"),
        "elbow": ("radius", "elbow"), "wrist": ("hand", "wrist"), "hand": ("fingers",),
    },
    "mixamo_humanik": {
        "pelvis": ("hips",), "spine1": ("spine",), "spine2": ("spine1",), "spine3": ("spine2",),
        "neck": ("neck",), "head": ("head",), "hip": ("upleg",), "knee": ("leg",), "ankle": ("foot",),
        "foot": ("toebase",), "collar": ("shoulder",), "shoulder": ("arm",), "elbow": ("forearm",),
        "wrist": ("hand",), "hand": ("handmiddle1", "fingerbase"), **_fingers("hand{finger}{k}"),
    },
    # Unreal Engine's mannequin (UE4 spine_01-03, UE5 spine_01-05; `thigh_l`, `index_01_l`).
    "unreal": {
        "pelvis": ("pelvis",), "spine1": ("spine01",), "spine2": ("spine02",), "spine3": ("spine05", "spine03"),
        "neck": ("neck01",), "head": ("head",), "hip": ("thigh",), "knee": ("calf",), "ankle": ("foot",),
        "foot": ("ball",), "collar": ("clavicle",), "shoulder": ("upperarm",), "elbow": ("lowerarm",),
        "wrist": ("hand",), "hand": ("middle01",), **_fingers("{finger}0{k}"),
    },
    "bandai_unity": {
        "pelvis": ("hips",), "spine1": ("spine",), "spine2": ("chest",), "spine3": ("upperchest",),
        "neck": ("neck",), "head": ("head",), "hip": ("upperleg",), "knee": ("lowerleg",),
        "ankle": ("foot",), "foot": ("toes", "toe"), "collar": ("shoulder",), "shoulder": ("upperarm",),
        "elbow": ("lowerarm",), "wrist": ("hand",), "hand": ("middleproximal", "middle1"),
        **_fingers("{finger}{k}", steps=("proximal", "intermediate", "distal")),
    },
    "daz": {
        "pelvis": ("hip",), "spine1": ("abdomen", "abdomenlower"), "spine2": ("abdomen2", "abdomenupper"),
        "spine3": ("chest", "chestlower"), "neck": ("neck", "necklower"), "head": ("head",),
        "hip": ("thigh", "thighbend"), "knee": ("shin",), "ankle": ("foot",), "foot": ("toe",),
        "collar": ("collar",), "shoulder": ("shldr", "shldrbend"), "elbow": ("forearm", "forearmbend"),
        "wrist": ("hand",), "hand": ("mid1",), **_fingers("{finger}{k}", {"middle": "mid"}),
    },
    "biped": {
        "pelvis": ("pelvis",), "spine1": ("spine",), "spine2": ("spine1",), "spine3": ("spine2",),
        "neck": ("neck",), "head": ("head",), "hip": ("thigh",), "knee": ("calf",), "ankle": ("foot",),
        "foot": ("toe0",), "collar": ("clavicle",), "shoulder": ("upperarm",), "elbow": ("forearm",),
        "wrist": ("hand",), "hand": ("finger2",),
        **_fingers("finger{finger}{k}", {"thumb": "0", "index": "1", "middle": "2", "ring": "3", "pinky": "4"}, ("", "1", "2")),
    },
    # Anny / MakeHuman default skeleton (the default body is built with exactly this mapping).
    "anny": {
        "pelvis": ("root",), "spine1": ("spine03",), "spine2": ("spine02",), "spine3": ("spine01",),
        "neck": ("neck01",), "head": ("head",), "hip": ("upperleg01",), "knee": ("lowerleg01",),
        "ankle": ("foot",), "foot": ("toe31",), "collar": ("clavicle",), "shoulder": ("upperarm01",),
        "elbow": ("lowerarm01",), "wrist": ("wrist",), "hand": ("finger31",),
        **_fingers("finger{finger}{k}", {"thumb": "1", "index": "2", "middle": "3", "ring": "4", "pinky": "5"}),
    },
}
"""Naming conventions: canonical stem -> candidate keys, best first (see `split_side`)."""

# Synonyms that mean the same joint in every convention; used only to fill gaps.
_GENERIC: dict[str, tuple[str, ...]] = {
    "pelvis": ("pelvis", "hips"), "spine1": ("spine1", "spine", "lowerback", "abdomen"),
    "spine2": ("spine2", "chest"), "spine3": ("spine3", "upperchest", "chest2"),
    "neck": ("neck", "neck1"), "head": ("head",),
    "hip": ("thigh", "upperleg", "upleg", "femur"), "knee": ("knee", "shin", "calf", "lowerleg", "tibia"),
    "ankle": ("ankle",), "foot": ("toebase", "toes", "toe", "ball"), "collar": ("clavicle", "collar"),
    "shoulder": ("upperarm", "humerus"), "elbow": ("elbow", "forearm", "lowerarm"),
    "wrist": ("wrist",), "hand": ("handmiddle1", "middleproximal", "fingerbase", "fingers"),
}

_PREFIXES = (
    "mixamorig", "bip001", "bip01", "j_bip_c_", "j_bip_", "cc_base_", "def-", "def_", "org-",
    "jnt_", "joint_", "model_", "bn_", "sk_", "rig_",
)
_SIDE_WORDS = {"left": "left", "l": "left", "lt": "left", "lft": "left", "right": "right", "r": "right", "rt": "right", "rgt": "right"}
# Stems that follow a bare lowercase l/r in CMU ASF and Daz names ("lhand", "rfemur", "lshldr").
_LR_STEMS = {
    "femur", "tibia", "foot", "toes", "toe", "humerus", "radius", "wrist", "hand", "fingers", "thumb",
    "clavicle", "hipjoint", "collar", "shldr", "forearm", "thigh", "shin", "buttock", "shoulder",
    "elbow", "knee", "ankle", "hip", "arm", "leg", "upleg", "uparm",
}


def _key(text: str) -> str:
    return re.sub(r"[^a-z0-9]", "", text.lower())


def split_side(name: str) -> tuple[str | None, str]:
    """(side, key) of a joint name: side "left" / "right" / None, key = lowercase alphanumerics.

    `split_side("mixamorig:LeftUpLeg") == ("left", "upleg")`, `split_side("upperleg01.L") ==
    ("left", "upperleg01")`, `split_side("lhand") == ("left", "hand")`, `split_side("Hips") ==
    (None, "hips")`.
    """
    text = re.split(r"[:|]", name.strip())[-1]
    low = text.lower()
    for prefix in _PREFIXES:
        if low.startswith(prefix) and len(low) > len(prefix):
            text = text[len(prefix):]
            low = text.lower()
            break
    parts = [p for p in re.split(r"[\s_\-.]+", text) if p]
    if len(parts) > 1 and parts[0].lower() in _SIDE_WORDS:
        return _SIDE_WORDS[parts[0].lower()], _key("".join(parts[1:]))
    if len(parts) > 1 and parts[-1].lower() in _SIDE_WORDS:
        return _SIDE_WORDS[parts[-1].lower()], _key("".join(parts[:-1]))
    compact = "".join(parts)
    m = re.match(r"^(left|right)(?=.)", compact, flags=re.IGNORECASE)
    if m:
        return m.group(1).lower(), _key(compact[m.end():])
    m = re.match(r"^[LRlr](?=[A-Z][a-z0-9])", compact)
    if m:
        return ("left" if m.group(0).lower() == "l" else "right"), _key(compact[1:])
    m = re.search(r"(?<=[a-z0-9])(Left|Right|L|R)$", compact)
    if m:
        return ("left" if m.group(1)[0] == "L" else "right"), _key(compact[: m.start()])
    low = _key(compact)
    if low[:1] in ("l", "r") and low[1:] in _LR_STEMS:
        return ("left" if low[0] == "l" else "right"), low[1:]
    return None, low


def _stem_and_side(canonical: str) -> tuple[str, str | None]:
    for side in ("left", "right"):
        if canonical.startswith(side + "_"):
            return canonical[len(side) + 1:], side
    return canonical, None


@dataclass(frozen=True)
class JointMapping:
    """Which rig joint plays each canonical joint (SMPL's 24 and SMPL-H's fingers).

    Attributes:
        joint_names: the rig's joint names.
        joints: canonical joint name -> rig joint index, for the canonical joints found (canonical
            order; `left_hand` may share its rig joint with `left_middle1`, see the module doc).
        convention: the naming convention that matched best.
        how: canonical joint name -> "convention", "synonym" or "override".
        notes: matches that were dropped, and why.
        source: the rig (a file name) for messages.
    """

    joint_names: tuple[str, ...]
    joints: dict[str, int]
    convention: str
    how: dict[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    source: str = "rig"

    def joint(self, canonical: str) -> int | None:
        return self.joints.get(canonical)

    def canonical_of(self) -> dict[int, str]:
        """Rig joint index -> canonical name (a finger's name where `left_hand` is its alias)."""
        return {j: c for c, j in self.joints.items()}

    @property
    def missing_core(self) -> tuple[str, ...]:
        return tuple(c for c in CORE_JOINTS if c not in self.joints and not (c == "spine3" and self._any_spine()))

    def _any_spine(self) -> bool:
        return any(s in self.joints for s in ("spine1", "spine2", "spine3"))

    @property
    def finger_count(self) -> int:
        """How many of SMPL-H's 30 finger joints the rig has."""
        return sum(c in self.joints for c in FINGER_JOINTS)

    @property
    def core_count(self) -> int:
        return len(CORE_JOINTS) - len(self.missing_core)

    def report(self) -> str:
        """A readable table of the mapping."""
        lines = [f"joint mapping for {self.source}: convention {self.convention}, "
                 f"{sum(c in self.joints for c in BODY_JOINTS)}/{len(BODY_JOINTS)} SMPL joints, "
                 f"{self.finger_count}/{len(FINGER_JOINTS)} finger joints, "
                 f"{self.core_count}/{len(CORE_JOINTS)} core"]
        # A rig without fingers lists only the body (30 lines of "none" say nothing).
        for c in CANONICAL_JOINTS if self.finger_count else BODY_JOINTS:
            if c in self.joints:
                lines.append(f"  {c:15s} <- {self.joint_names[self.joints[c]]}  ({self.how.get(c, 'convention')})")
            else:
                lines.append(f"  {c:15s} <- (none: follows its parent)")
        unmapped = len(self.joint_names) - len(set(self.joints.values()))
        lines.append(f"  {unmapped} rig joints unmapped (they keep their rest rotation)")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "convention": self.convention,
            "joints": {c: self.joint_names[j] for c, j in self.joints.items()},
            "missing": [c for c in BODY_JOINTS if c not in self.joints],
            "fingers": self.finger_count,
            "missing_core": list(self.missing_core),
            "notes": list(self.notes),
        }


def load_mapping_file(path: str | Path) -> dict[str, str]:
    """Read a TOML mapping override: `[joints]` table of `canonical = "rig joint"` ("" = unmap)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: mapping file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read mapping file ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML ({err})") from None
    table = data.get("joints", data)
    if not isinstance(table, Mapping) or not all(isinstance(v, str) for v in table.values()):
        raise InputError(f'{path}: expected a [joints] table of canonical = "rig joint name" strings')
    unknown = sorted(set(table) - set(CANONICAL_JOINTS))
    if unknown:
        raise InputError(f"{path}: unknown SMPL joint {unknown[0]!r}; valid: {', '.join(CANONICAL_JOINTS)}")
    return dict(table)


def _ancestors(parents: np.ndarray, j: int) -> set[int]:
    out = set()
    while parents[j] >= 0:
        j = int(parents[j])
        out.add(j)
    return out


def _match(keys: list[tuple[str | None, str]], table: Mapping[str, Sequence[str]], used: set[int]) -> dict[str, int]:
    found: dict[str, int] = {}
    for canonical in _MATCH_ORDER:
        stem, side = _stem_and_side(canonical)
        for candidate in table.get(stem, ()):
            hit = next((j for j, (s, k) in enumerate(keys) if s == side and k == candidate and j not in used), None)
            if hit is not None:
                found[canonical] = hit
                used.add(hit)
                break
    return found


def map_joints(
    joint_names: Sequence[str],
    parents: np.ndarray | Sequence[int],
    *,
    override: Mapping[str, str] | str | Path | None = None,
    min_core_joints: int = DEFAULT_MIN_CORE_JOINTS,
    source: str = "rig",
) -> JointMapping:
    """Map a rig's joints onto the canonical SMPL joints.

    Args:
        joint_names: (J,) the rig's joint names.
        parents: (J,) parent indices (-1 root), used to reject matches in the wrong place.
        override: canonical -> rig joint name entries (or a TOML file of them) that win over the
            automatic match; an empty name removes a canonical joint.
        min_core_joints: fewer core joints (`CORE_JOINTS`) found raises InputError.
        source: the rig's name for messages.
    """
    names = tuple(str(n) for n in joint_names)
    parents = np.asarray(parents, dtype=np.int64)
    keys = [split_side(n) for n in names]
    best_name, best, best_score = "", {}, (0, 0)
    for conv, table in CONVENTIONS.items():
        found = _match(keys, table, set())
        # Body joints decide; fingers break ties (CMU's cgspeed rigs have a Mixamo-like finger stub).
        # A hand found as the middle finger's base counts (it becomes the alias below).
        body = sum(c in found or (c.endswith("_hand") and c.replace("_hand", "_middle1") in found) for c in BODY_JOINTS)
        score = (body, sum(c in found for c in FINGER_JOINTS))
        if score > best_score:
            best_name, best, best_score = conv, found, score
    how = {c: "convention" for c in best}
    filled = _match(keys, _GENERIC, set(best.values()))
    for c, j in filled.items():
        if c not in best:
            best[c] = j
            how[c] = "synonym"

    overridden: set[str] = set()
    if override is not None:
        table = load_mapping_file(override) if isinstance(override, (str, Path)) else dict(override)
        origin = str(override) if isinstance(override, (str, Path)) else "mapping override"
        unknown = sorted(set(table) - set(CANONICAL_JOINTS))
        if unknown:
            raise InputError(f"{origin}: unknown SMPL joint {unknown[0]!r}; valid: {', '.join(CANONICAL_JOINTS)}")
        overridden = set(table)
        for c, joint_name in table.items():
            best.pop(c, None)
            how.pop(c, None)
            if not joint_name:
                continue
            if joint_name not in names:
                shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
                raise InputError(f"{origin}: {c} = {joint_name!r}: no such joint in {source} (joints: {shown})")
            j = names.index(joint_name)
            for other in [o for o, k in best.items() if k == j]:
                best.pop(other)
                how.pop(other, None)
            best[c] = j
            how[c] = "override"

    # Keep only matches that sit below their nearest matched SMPL ancestor.
    notes: list[str] = []
    joints: dict[str, int] = {}
    for ci, c in enumerate(CANONICAL_JOINTS):
        if c not in best:
            continue
        a = CANONICAL_PARENTS[ci]
        while a >= 0 and CANONICAL_JOINTS[a] not in joints:
            a = CANONICAL_PARENTS[a]
        if a >= 0 and joints[CANONICAL_JOINTS[a]] not in _ancestors(parents, best[c]):
            if how.get(c) == "override":
                raise InputError(
                    f"{source}: mapping {c} = {names[best[c]]!r} is not below "
                    f"{CANONICAL_JOINTS[a]} = {names[joints[CANONICAL_JOINTS[a]]]!r} in the rig"
                )
            notes.append(f"{c} <- {names[best[c]]} dropped: not below {names[joints[CANONICAL_JOINTS[a]]]}")
            how.pop(c, None)
            continue
        joints[c] = best[c]
    for side in ("left", "right"):
        hand, middle = f"{side}_hand", f"{side}_middle1"
        if hand not in joints and middle in joints and hand not in overridden:
            joints[hand] = joints[middle]
            how[hand] = f"alias of {middle}"
    joints = {c: joints[c] for c in CANONICAL_JOINTS if c in joints}
    mapping = JointMapping(
        joint_names=names, joints=joints, convention=best_name or "none",
        how={c: how[c] for c in joints}, notes=tuple(notes), source=source,
    )
    if mapping.core_count < min_core_joints:
        shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise InputError(
            f"{source}: only {mapping.core_count} of {len(CORE_JOINTS)} core joints found "
            f"(need {min_core_joints}); missing: {', '.join(mapping.missing_core)}; rig joints: {shown}; "
            "name them in a mapping file ([joints] left_knee = \"...\")"
        )
    return mapping
