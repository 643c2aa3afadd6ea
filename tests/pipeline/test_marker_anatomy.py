"""Every label of every shipped layout sits on the body segment that the marker glossary names.

The table below is written from `../shared/markers/LABELS.md` (not from `anatomy.py`, which authored
the patches): a patch is on a segment when the joint that moves its vertices most (their summed
skinning weight) is one of the joints that rotate that segment in SMPL's layout.
"""

import numpy as np
import pytest

from pipeline.core.body import load_body_model
from pipeline.core.markers.layout import load_layout, set_labels_to_superset
from pipeline.core.markers.vocabulary import SUPERSET_LABELS

# segment -> the SMPL joints whose rotation moves it (left side; right mirrors)
SEGMENT_JOINTS = {
    "head": {"head", "neck"},
    "upper trunk": {"spine3", "neck", "spine2"},
    "trunk": {"spine1", "spine2", "spine3"},
    "pelvis": {"pelvis", "spine1"},
    "buttock": {"pelvis", "left_hip"},
    "shoulder": {"left_collar", "left_shoulder"},
    "upper arm": {"left_shoulder"},
    "elbow": {"left_shoulder", "left_elbow"},
    "forearm": {"left_elbow"},
    "wrist": {"left_elbow", "left_wrist"},
    "hand": {"left_wrist", "left_hand"},
    "thigh": {"left_hip"},
    "knee": {"left_hip", "left_knee"},
    "shank": {"left_knee"},
    "ankle": {"left_knee", "left_ankle"},
    "foot": {"left_ankle", "left_foot"},
}

# superset label (left or midline) -> segment, from the glossary's "where" column
GLOSSARY_SEGMENT = {
    "LFHD": "head", "LBHD": "head", "ARIEL": "head", "LCHEECK": "head",
    "C7": "upper trunk", "T8": "upper trunk", "T10": "trunk", "CLAV": "upper trunk", "STRN": "trunk",
    "RBAK": "upper trunk", "LBAK": "upper trunk", "LSCAP": "upper trunk", "LBUST": "trunk", "LBUSTLO": "trunk",
    "MBLLY": "pelvis", "LBLLY": "pelvis", "LNWST": "pelvis", "MFWT": "pelvis", "MBWT": "pelvis",
    "LASI": "pelvis", "LPSI": "pelvis", "LBUM": "buttock",
    "LSHO": "shoulder", "LBSH": "shoulder", "LUPA": "upper arm", "LBCEP": "upper arm",
    "LELB": "elbow", "LELBIN": "elbow", "LFRM": "forearm", "LFRM2": "forearm", "LFRM2IN": "forearm",
    "LWRA": "wrist", "LWRB": "wrist", "LFIN": "hand", "LTHMB": "hand",
    "LTHI": "thigh", "LFTHI": "thigh", "LFTHIIN": "thigh", "LKNE": "knee", "LKNI": "knee",
    "LSHIN": "shank", "LSHNIN": "shank", "LTIB": "shank", "LTIBIN": "shank",
    "LANK": "ankle", "LHEE": "foot", "LTOE": "foot", "LMT5": "foot", "LMT1": "foot",
    "LRSTBEEF": "foot",  # a forefoot marker (the glossary's corrected row), not a forearm one
}  # fmt: skip


def _glossary_joints(superset_label: str) -> set[str]:
    """The joints allowed for a superset label (right-side labels mirror the left's)."""
    if superset_label in GLOSSARY_SEGMENT:
        return SEGMENT_JOINTS[GLOSSARY_SEGMENT[superset_label]]
    left = "L" + superset_label[1:]
    assert superset_label.startswith("R") and left in GLOSSARY_SEGMENT, f"{superset_label}: not in the glossary table"
    return {j.replace("left_", "right_") for j in SEGMENT_JOINTS[GLOSSARY_SEGMENT[left]]}


def test_glossary_covers_the_superset():
    """Give every superset label a glossary segment."""
    for label in SUPERSET_LABELS:
        assert _glossary_joints(label)


@pytest.mark.parametrize("set_name", ["cmu41", "pig39", "mosh", "superset"])
def test_patches_lie_on_their_glossary_segment(set_name):
    """Put each label's patch on the segment its glossary row names (dominant skinning joint)."""
    body = load_body_model("default")
    layout = load_layout(set_name)
    to_super = set_labels_to_superset(set_name)
    weights = np.asarray(body.weights)
    wrong = []
    for label, patch in zip(layout.labels, layout.patches):
        dominant = body.joint_names[int(weights[np.asarray(patch)].sum(0).argmax())]
        allowed = _glossary_joints(to_super[label])
        if dominant not in allowed:
            wrong.append(f"{label}: on {dominant}, glossary segment joints {sorted(allowed)}")
    assert not wrong, "\n".join(wrong)


def test_forefoot_marker_in_front_of_mt5():
    """Place RSTBEEF on the forefoot: in front of MT5, near the floor, on the outer half of the foot."""
    body = load_body_model("default")
    layout = load_layout("mosh")
    pos = dict(zip(layout.labels, layout.marker_positions(body.v_template, body.rest_normals)))
    floor = body.v_template[:, 1].min()
    for side, sign in (("L", 1), ("R", -1)):
        beef, mt5, mt1, toe = (pos[side + n] for n in ("RSTBEEF", "MT5", "MT1", "TOE"))
        assert 0.02 < beef[2] - mt5[2] < 0.08  # in front of MT5
        assert beef[1] - floor < 0.05  # close to the floor
        assert sign * (beef[0] - toe[0]) > 0.01 and sign * (beef[0] - mt1[0]) > 0.03  # lateral


def test_hand_markers_sit_on_their_bones_of_the_52_joint_body():
    """THMB on the thumb's last bone near its tip, FIN on the back of the hand just below the index
    knuckle (the 2nd metacarpal head): the 52-joint body of the same surface tells fingers apart,
    where the 24-joint body's whole hand is one segment."""
    from pipeline.core.markers.hands import load_hand_layout

    hands = load_body_model("default", hands=True)
    weights = np.asarray(hands.weights)
    for set_name in ("superset", "mosh", "cmu41", "pig39"):
        layout = load_layout(set_name)
        to_super = set_labels_to_superset(set_name)
        spots = dict(zip(layout.labels, layout.marker_positions(hands.v_template, hands.rest_normals)))
        for side, word in (("L", "left"), ("R", "right")):
            knuckles = load_hand_layout("full", side)
            sites = dict(zip(knuckles.labels, knuckles.marker_positions(hands.v_template, hands.rest_normals)))
            for label in layout.labels:
                patch = np.asarray(layout.patches[layout.index(label)])
                dominant = hands.joint_names[int(weights[patch].sum(0).argmax())]
                if to_super[label] == f"{side}THMB":
                    assert dominant == f"{word}_thumb3", (set_name, label, dominant)
                    assert np.linalg.norm(spots[label] - sites[f"{side}THBT"]) < 0.01
                if to_super[label] == f"{side}FIN":
                    assert dominant == f"{word}_wrist", (set_name, label, dominant)
                    assert np.linalg.norm(spots[label] - sites[f"{side}IDXK"]) < 0.02, (set_name, label)
