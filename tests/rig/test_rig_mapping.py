"""Automatic joint mapping by naming convention, overrides, the report and unmappable rigs."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.body.model import SMPL_JOINT_NAMES, SMPL_PARENTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS
from pipeline.core.errors import InputError
from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.rig.mapping import CORE_JOINTS, FINGER_JOINTS, map_joints, split_side


def tree(*pairs: str) -> tuple[list[str], np.ndarray]:
    """Names and parents from "child<parent" strings; {Side}/{S}/{s} expand to both sides."""
    names: list[str] = []
    parent_names: list[str | None] = []
    for pair in pairs:
        child, _, parent = pair.partition("<")
        if "{S}" in child or "{Side}" in child or "{s}" in child:
            for long, short, low in (("Left", "L", "l"), ("Right", "R", "r")):
                fill = lambda t: t.replace("{Side}", long).replace("{S}", short).replace("{s}", low)  # noqa: E731
                names.append(fill(child))
                parent_names.append(fill(parent) if parent else None)
        else:
            names.append(child)
            parent_names.append(parent or None)
    parents = np.array([-1 if p is None else names.index(p) for p in parent_names])
    return names, parents


CGSPEED = tree(
    "Hips", "{S}HipJoint<Hips", "{Side}UpLeg<{S}HipJoint", "{Side}Leg<{Side}UpLeg", "{Side}Foot<{Side}Leg",
    "{Side}ToeBase<{Side}Foot", "LowerBack<Hips", "Spine<LowerBack", "Spine1<Spine", "Neck<Spine1", "Neck1<Neck",
    "Head<Neck1", "{Side}Shoulder<Spine1", "{Side}Arm<{Side}Shoulder", "{Side}ForeArm<{Side}Arm",
    "{Side}Hand<{Side}ForeArm", "{Side}FingerBase<{Side}Hand", "{Side}HandIndex1<{Side}FingerBase", "{S}Thumb<{Side}Hand",
)
MIXAMO = tree(*(
    p.replace("@", "mixamorig:") for p in (
        "@Hips", "@Spine<@Hips", "@Spine1<@Spine", "@Spine2<@Spine1", "@Neck<@Spine2", "@Head<@Neck",
        "@{Side}Shoulder<@Spine2", "@{Side}Arm<@{Side}Shoulder", "@{Side}ForeArm<@{Side}Arm", "@{Side}Hand<@{Side}ForeArm",
        "@{Side}HandMiddle1<@{Side}Hand", "@{Side}UpLeg<@Hips", "@{Side}Leg<@{Side}UpLeg", "@{Side}Foot<@{Side}Leg",
        "@{Side}ToeBase<@{Side}Foot",
    )
))
HUMANIK = tree(
    "Reference", "Hips<Reference", "Spine<Hips", "Spine1<Spine", "Spine2<Spine1", "Spine3<Spine2", "Neck<Spine3",
    "Head<Neck", "{Side}Shoulder<Spine3", "{Side}Arm<{Side}Shoulder", "{Side}ForeArm<{Side}Arm", "{Side}Hand<{Side}ForeArm",
    "{Side}UpLeg<Hips", "{Side}Leg<{Side}UpLeg", "{Side}Foot<{Side}Leg", "{Side}ToeBase<{Side}Foot",
)
BANDAI = tree(
    "joint_Root", "Hips<joint_Root", "Spine<Hips", "Chest<Spine", "Neck<Chest", "Head<Neck", "Shoulder_{S}<Chest",
    "UpperArm_{S}<Shoulder_{S}", "LowerArm_{S}<UpperArm_{S}", "Hand_{S}<LowerArm_{S}", "UpperLeg_{S}<Hips",
    "LowerLeg_{S}<UpperLeg_{S}", "Foot_{S}<LowerLeg_{S}", "Toes_{S}<Foot_{S}",
)
CMU_ASF = tree(
    "Hips", "{S}HipJoint<Hips", "{Side}Hip<{S}HipJoint", "{Side}Knee<{Side}Hip", "{Side}Ankle<{Side}Knee",
    "{Side}Toe<{Side}Ankle", "lowerback<Hips", "Chest<lowerback", "Chest2<Chest", "lowerneck<Chest2", "Neck<lowerneck",
    "Head<Neck", "{Side}Collar<Chest2", "{Side}Shoulder<{Side}Collar", "{Side}Elbow<{Side}Shoulder",
    "{Side}Wrist<{Side}Elbow", "{s}hand<{Side}Wrist", "{S}Fingers<{s}hand", "{S}Thumb<{s}hand",
)
DAZ = tree(
    "hip", "abdomen<hip", "chest<abdomen", "neck<chest", "head<neck", "{s}Collar<chest", "{s}Shldr<{s}Collar",
    "{s}ForeArm<{s}Shldr", "{s}Hand<{s}ForeArm", "{s}Thigh<hip", "{s}Shin<{s}Thigh", "{s}Foot<{s}Shin",
)
BIPED = tree(
    "Bip01", "Bip01 Pelvis<Bip01", "Bip01 Spine<Bip01 Pelvis", "Bip01 Spine1<Bip01 Spine", "Bip01 Neck<Bip01 Spine1",
    "Bip01 Head<Bip01 Neck", "Bip01 {S} Clavicle<Bip01 Neck", "Bip01 {S} UpperArm<Bip01 {S} Clavicle",
    "Bip01 {S} Forearm<Bip01 {S} UpperArm", "Bip01 {S} Hand<Bip01 {S} Forearm", "Bip01 {S} Thigh<Bip01 Spine",
    "Bip01 {S} Calf<Bip01 {S} Thigh", "Bip01 {S} Foot<Bip01 {S} Calf", "Bip01 {S} Toe0<Bip01 {S} Foot",
)


@pytest.mark.parametrize(
    "rig, convention, expected",
    [
        (CGSPEED, "cmu_cgspeed", {"left_hip": "LeftUpLeg", "spine1": "LowerBack", "spine3": "Spine1", "left_collar": "LeftShoulder",
                                  "left_shoulder": "LeftArm", "left_wrist": "LeftHand", "left_hand": "LeftFingerBase", "right_foot": "RightToeBase"}),
        (MIXAMO, "mixamo_humanik", {"pelvis": "mixamorig:Hips", "spine3": "mixamorig:Spine2", "left_collar": "mixamorig:LeftShoulder",
                                    "left_elbow": "mixamorig:LeftForeArm", "right_hand": "mixamorig:RightHandMiddle1"}),
        (HUMANIK, "mixamo_humanik", {"pelvis": "Hips", "spine1": "Spine", "left_knee": "LeftLeg", "right_wrist": "RightHand"}),
        (BANDAI, "bandai_unity", {"pelvis": "Hips", "spine2": "Chest", "left_collar": "Shoulder_L", "left_shoulder": "UpperArm_L",
                                  "right_knee": "LowerLeg_R", "left_foot": "Toes_L"}),
        (CMU_ASF, "cmu_asf", {"left_hip": "LeftHip", "spine3": "Chest2", "neck": "lowerneck", "left_shoulder": "LeftShoulder",
                              "left_wrist": "lhand", "right_hand": "RFingers"}),
        (DAZ, "daz", {"pelvis": "hip", "left_hip": "lThigh", "right_shoulder": "rShldr", "left_ankle": "lFoot"}),
        (BIPED, "biped", {"pelvis": "Bip01 Pelvis", "left_hip": "Bip01 L Thigh", "right_knee": "Bip01 R Calf", "left_collar": "Bip01 L Clavicle"}),
    ],
    ids=["cgspeed", "mixamo", "humanik", "bandai", "cmu_asf", "daz", "biped"],
)
def test_conventions_are_recognised(rig, convention, expected):
    """Map each common naming convention, prefixes and side spellings included."""
    names, parents = rig
    mapping = map_joints(names, parents)
    assert mapping.convention == convention
    got = {c: names[j] for c, j in mapping.joints.items()}
    for canonical, name in expected.items():
        assert got.get(canonical) == name, (canonical, got.get(canonical))
    assert mapping.core_count == len(CORE_JOINTS)


def test_smpl_names_and_anny_bones_map_completely():
    """Map the SMPL joints onto themselves and Anny's 104 bones onto the 24 as the default body does."""
    smpl = map_joints(SMPL_JOINT_NAMES, SMPL_PARENTS)
    assert smpl.convention == "smpl" and all(smpl.joints[c] == j for j, c in enumerate(SMPL_JOINT_NAMES))
    rig = load_anny_rig()
    anny = map_joints(rig.skeleton.joint_names, rig.skeleton.parents)
    names = rig.skeleton.joint_names
    assert anny.convention == "anny" and len(anny.joints) == 54 and anny.finger_count == 30
    assert {c: names[anny.joints[c]] for c in ("pelvis", "left_hip", "left_ankle", "left_foot", "left_hand", "spine1", "neck")} == {
        "pelvis": "root", "left_hip": "upperleg01.L", "left_ankle": "foot.L", "left_foot": "toe3-1.L",
        "left_hand": "finger3-1.L", "spine1": "spine03", "neck": "neck01",
    }


def test_side_spellings():
    """Read the side from prefixes, suffixes and CMU's lowercase letters, not from ordinary words."""
    assert split_side("mixamorig:LeftUpLeg") == ("left", "upleg")
    assert split_side("upperleg01.L") == ("left", "upperleg01")
    assert split_side("Shoulder_R") == ("right", "shoulder")
    assert split_side("rhand") == ("right", "hand")
    assert split_side("J_Bip_L_UpperArm") == ("left", "upperarm")
    assert split_side("ROOT") == (None, "root")
    assert split_side("lowerback") == (None, "lowerback")
    assert split_side("HandLeft") == ("left", "hand")


def test_override_file_wins_and_can_unmap(tmp_path):
    """Apply a TOML override: remap a joint, remove another, and report both."""
    names, parents = CGSPEED
    override = tmp_path / "map.toml"
    override.write_text('[joints]\nleft_hand = "LeftHandIndex1"\nright_hand = ""\n')
    mapping = map_joints(names, parents, override=override, source="cgspeed.bvh")
    assert names[mapping.joints["left_hand"]] == "LeftHandIndex1" and mapping.how["left_hand"] == "override"
    assert "right_hand" not in mapping.joints
    report = mapping.report()
    assert "cmu_cgspeed" in report and "LeftHandIndex1  (override)" in report and "right_hand      <- (none" in report


@pytest.mark.parametrize(
    "text, problem",
    [
        ('[joints]\nleft_toe = "LeftToeBase"\n', "unknown SMPL joint 'left_toe'"),
        ('[joints]\nleft_hand = "NoSuchJoint"\n', "'NoSuchJoint': no such joint"),
        ("[joints\n", "not valid TOML"),
        ('[joints]\nleft_knee = "RightLeg"\n', "is not below"),
    ],
)
def test_bad_override_files_are_input_errors(tmp_path, text, problem):
    """Reject unknown canonical names, unknown rig joints, broken TOML and impossible placements."""
    names, parents = CGSPEED
    override = tmp_path / "map.toml"
    override.write_text(text)
    with pytest.raises(InputError, match=problem):
        map_joints(names, parents, override=override)


def test_unmappable_rig_lists_the_missing_core_joints():
    """Refuse a rig with too few recognisable joints, listing what is missing."""
    names, parents = tree("Root", "Bone1<Root", "Bone2<Bone1", "LeftUpLeg<Bone2", "LeftLeg<LeftUpLeg", "Head<Bone2")
    with pytest.raises(InputError) as err:
        map_joints(names, parents, source="robot.usd")
    message = str(err.value)
    assert message.startswith("robot.usd: only")
    for joint in ("pelvis", "right_hip", "left_wrist", "right_elbow"):
        assert joint in message.split("missing:")[1]
    assert "Bone1" in message  # the rig's joints are shown to help writing an override


def test_matches_outside_their_parent_are_dropped():
    """Drop a name match that sits under the wrong SMPL parent instead of mapping it."""
    names, parents = MIXAMO
    names = list(names)
    # Move the left knee under the spine: it must not be taken as the left knee any more.
    knee = names.index("mixamorig:LeftLeg")
    parents = parents.copy()
    parents[knee] = names.index("mixamorig:Spine")
    mapping = map_joints(names, parents, min_core_joints=5)
    assert "left_knee" not in mapping.joints
    assert any("left_knee" in note for note in mapping.notes)


def _hand(pattern: str, fingers: dict[str, str], steps=("1", "2", "3"), hand: str = "{Side}Hand", tip: str | None = "4") -> list[str]:
    """Finger bones of both hands as "child<parent" strings: `pattern` of {finger} and {k}, each
    finger's first bone under `hand`, one more tip bone when `tip` is given."""
    pairs = []
    for finger in fingers.values():
        parent = hand
        for k in (*steps, *((tip,) if tip else ())):
            child = pattern.format(finger=finger, k=k)
            pairs.append(f"{child}<{parent}")
            parent = child
    return pairs


FIVE = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "pinky": "Pinky"}
UNREAL = tree(
    "root", "pelvis<root", "spine_01<pelvis", "spine_02<spine_01", "spine_03<spine_02", "spine_04<spine_03",
    "spine_05<spine_04", "neck_01<spine_05", "head<neck_01", "clavicle_{s}<spine_05", "upperarm_{s}<clavicle_{s}",
    "lowerarm_{s}<upperarm_{s}", "hand_{s}<lowerarm_{s}", "thigh_{s}<pelvis", "calf_{s}<thigh_{s}", "foot_{s}<calf_{s}",
    "ball_{s}<foot_{s}",
    *(p for f in ("index", "middle", "ring", "pinky") for p in (f"{f}_metacarpal_{{s}}<hand_{{s}}",)),
    *(p for f in ("index", "middle", "ring", "pinky") for p in _hand("{finger}_0{k}_{{s}}", {f: f}, hand=f"{f}_metacarpal_{{s}}", tip=None)),
    *_hand("{finger}_0{k}_{{s}}", {"thumb": "thumb"}, hand="hand_{s}", tip=None),
)
MIXAMO_FINGERS = tree(
    *(p.replace("@", "mixamorig:") for p in (
        "@Hips", "@Spine<@Hips", "@Spine1<@Spine", "@Spine2<@Spine1", "@Neck<@Spine2", "@Head<@Neck",
        "@{Side}Shoulder<@Spine2", "@{Side}Arm<@{Side}Shoulder", "@{Side}ForeArm<@{Side}Arm", "@{Side}Hand<@{Side}ForeArm",
        "@{Side}UpLeg<@Hips", "@{Side}Leg<@{Side}UpLeg", "@{Side}Foot<@{Side}Leg", "@{Side}ToeBase<@{Side}Foot",
        *_hand("@{{Side}}Hand{finger}{k}", FIVE, hand="@{Side}Hand"),
    ))
)
DAZ_G8 = tree(
    "hip", "pelvis<hip", "abdomenLower<hip", "abdomenUpper<abdomenLower", "chestLower<abdomenUpper", "chestUpper<chestLower",
    "neckLower<chestUpper", "head<neckLower", "{s}Collar<chestUpper", "{s}ShldrBend<{s}Collar", "{s}ForearmBend<{s}ShldrBend",
    "{s}Hand<{s}ForearmBend", "{s}ThighBend<pelvis", "{s}Shin<{s}ThighBend", "{s}Foot<{s}Shin", "{s}Toe<{s}Foot",
    "{s}Carpal1<{s}Hand", "{s}Carpal2<{s}Hand", "{s}Carpal3<{s}Hand", "{s}Carpal4<{s}Hand",
    *_hand("{{s}}{finger}{k}", {"index": "Index"}, hand="{s}Carpal1", tip=None),
    *_hand("{{s}}{finger}{k}", {"middle": "Mid"}, hand="{s}Carpal2", tip=None),
    *_hand("{{s}}{finger}{k}", {"ring": "Ring"}, hand="{s}Carpal3", tip=None),
    *_hand("{{s}}{finger}{k}", {"pinky": "Pinky"}, hand="{s}Carpal4", tip=None),
    *_hand("{{s}}{finger}{k}", {"thumb": "Thumb"}, hand="{s}Hand", tip=None),
)
UNITY = tree(
    "Hips", "Spine<Hips", "Chest<Spine", "UpperChest<Chest", "Neck<UpperChest", "Head<Neck", "{Side}Shoulder<UpperChest",
    "{Side}UpperArm<{Side}Shoulder", "{Side}LowerArm<{Side}UpperArm", "{Side}Hand<{Side}LowerArm", "{Side}UpperLeg<Hips",
    "{Side}LowerLeg<{Side}UpperLeg", "{Side}Foot<{Side}LowerLeg", "{Side}Toes<{Side}Foot",
    *_hand("{{Side}}{finger}{k}", FIVE, steps=("Proximal", "Intermediate", "Distal"), hand="{Side}Hand", tip=None),
)
BIPED_FINGERS = tree(
    "Bip01", "Bip01 Pelvis<Bip01", "Bip01 Spine<Bip01 Pelvis", "Bip01 Spine1<Bip01 Spine", "Bip01 Neck<Bip01 Spine1",
    "Bip01 Head<Bip01 Neck", "Bip01 {S} Clavicle<Bip01 Neck", "Bip01 {S} UpperArm<Bip01 {S} Clavicle",
    "Bip01 {S} Forearm<Bip01 {S} UpperArm", "Bip01 {S} Hand<Bip01 {S} Forearm", "Bip01 {S} Thigh<Bip01 Spine",
    "Bip01 {S} Calf<Bip01 {S} Thigh", "Bip01 {S} Foot<Bip01 {S} Calf", "Bip01 {S} Toe0<Bip01 {S} Foot",
    *_hand("Bip01 {{S}} Finger{finger}{k}", {f: str(n) for f, n in zip(("thumb", "index", "middle", "ring", "pinky"), range(5))},
           steps=("", "1", "2"), hand="Bip01 {S} Hand", tip=None),
)


@pytest.mark.parametrize(
    "rig, convention, expected",
    [
        (MIXAMO_FINGERS, "mixamo_humanik", {"left_thumb1": "mixamorig:LeftHandThumb1", "right_pinky3": "mixamorig:RightHandPinky3",
                                            "left_middle1": "mixamorig:LeftHandMiddle1", "left_wrist": "mixamorig:LeftHand"}),
        (UNREAL, "unreal", {"pelvis": "pelvis", "spine3": "spine_05", "left_hip": "thigh_l", "right_knee": "calf_r",
                            "left_foot": "ball_l", "left_index1": "index_01_l", "right_thumb3": "thumb_03_r"}),
        (DAZ_G8, "daz", {"left_middle2": "lMid2", "right_index1": "rIndex1", "left_thumb1": "lThumb1", "left_wrist": "lHand"}),
        (UNITY, "bandai_unity", {"left_index2": "LeftIndexIntermediate", "right_thumb1": "RightThumbProximal",
                                 "left_shoulder": "LeftUpperArm"}),
        (BIPED_FINGERS, "biped", {"left_thumb1": "Bip01 L Finger0", "left_thumb3": "Bip01 L Finger02",
                                  "right_pinky2": "Bip01 R Finger41", "left_middle1": "Bip01 L Finger2"}),
    ],
    ids=["mixamo", "unreal", "daz", "unity", "biped"],
)
def test_finger_bones_map_in_every_convention(rig, convention, expected):
    """All 30 finger joints map by name (metacarpal and tip bones left out), and SMPL's hand joint
    becomes an alias of the middle finger's base."""
    names, parents = rig
    mapping = map_joints(names, parents)
    assert mapping.convention == convention and mapping.core_count == len(CORE_JOINTS)
    assert mapping.finger_count == len(FINGER_JOINTS)
    got = {c: names[j] for c, j in mapping.joints.items()}
    for canonical, name in expected.items():
        assert got.get(canonical) == name, (canonical, got.get(canonical))
    for side in ("left", "right"):
        assert mapping.joints[f"{side}_hand"] == mapping.joints[f"{side}_middle1"]
        assert mapping.how[f"{side}_hand"] == f"alias of {side}_middle1"
        assert mapping.canonical_of()[mapping.joints[f"{side}_hand"]] == f"{side}_middle1"
    assert "30/30 finger joints" in mapping.report()


def test_smplh_names_map_onto_themselves():
    """SMPL-H's 52 joints: 22 body joints, 30 fingers, SMPL's hands as aliases."""
    mapping = map_joints(SMPLH_JOINT_NAMES, SMPLH_PARENTS)
    assert mapping.convention == "smpl" and mapping.finger_count == 30
    assert all(mapping.joints[c] == j for j, c in enumerate(SMPLH_JOINT_NAMES))
    assert mapping.joints["left_hand"] == SMPLH_JOINT_NAMES.index("left_middle1")


def test_an_override_can_unmap_the_hand_alias(tmp_path):
    """An override that empties `left_hand` keeps it unmapped (no alias is made)."""
    names, parents = MIXAMO_FINGERS
    mapping = map_joints(names, parents, override={"left_hand": ""})
    assert "left_hand" not in mapping.joints and "right_hand" in mapping.joints
