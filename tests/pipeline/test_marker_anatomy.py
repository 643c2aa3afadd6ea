"""Every label of every shipped layout sits on the body segment that the marker glossary names.

The table below is written from `../shared/markers/LABELS.md` (not from `anatomy.py`, which authored
the patches): a patch is on a segment when the joint that moves its vertices most (their summed
skinning weight) is one of the joints that rotate that segment in SMPL's layout.
"""

import functools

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
    "LSHIN": "shank", "LSHN": "shank", "LSHNIN": "shank", "LTIB": "shank", "LTIBIN": "shank",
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


def _rest_markers(set_name):
    """Label -> (3,) marker position of a shipped layout on the default body's rest mesh [m]."""
    body = load_body_model("default")
    layout = load_layout(set_name)
    return dict(zip(layout.labels, layout.marker_positions(body.v_template, body.rest_normals)))


@functools.lru_cache(maxsize=None)
def _shared_take(name):
    """The markers of a shared C3D take (read once per test session)."""
    from pipeline.core.config import Config
    from stages.ingest import ingest_file
    from testdata import shared_file

    return ingest_file(shared_file(f"c3d/{name}.c3d"), Config()).markers


def _median_over_frames(markers, labels, measure):
    """Median over the frames where every one of `labels` is seen of measure(*their positions)."""
    columns = [markers.labels.index(label) for label in labels]
    seen = markers.valid[:, columns].all(axis=1)
    values = measure(*(markers.positions[seen, c] for c in columns))
    return float(np.nanmedian(values)) if np.isfinite(values).any() else float("nan")


def _from_wrist(fin, a, b):
    """Distance of a hand marker from the middle of the two wrist markers [m] ((N, 3) or (3,))."""
    return np.linalg.norm(fin - (a + b) / 2, axis=-1)


def _off_line(p, a, b):
    """Distance of points p from the lines through a and b ((N, 3) or (3,)) [m]."""
    u = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    r = p - a
    return np.linalg.norm(r - (r * u).sum(-1, keepdims=True) * u, axis=-1)


def _along(p, a, b):
    """Where points p project on the segments a -> b, as a fraction of their length."""
    u = b - a
    return ((p - a) * u).sum(-1) / (u * u).sum(-1)


def _knee_height(asi, kne, ank):
    """Where the knee marker sits between the front pelvis marker (0) and the ankle marker (1),
    by the two segments' lengths; NaN where the leg bends (the path is >1 % longer than the line)."""
    upper, lower = np.linalg.norm(kne - asi, axis=-1), np.linalg.norm(ank - kne, axis=-1)
    straight = (upper + lower) / np.linalg.norm(ank - asi, axis=-1) < 1.01
    return np.where(straight, upper / (upper + lower), np.nan)


def _upper_arm_front(upa, sho, elb, wra, wrb):
    """How far [m] the upper-arm marker sits in front of the shoulder-elbow marker line, the front
    being where the bent forearm points (the elbow flexes forward); NaN where the elbow bends less
    than ~45 degrees (the forearm then points along the arm)."""
    axis = (elb - sho) / np.linalg.norm(elb - sho, axis=-1, keepdims=True)
    forearm = (wra + wrb) / 2 - elb
    across = forearm - (forearm * axis).sum(-1, keepdims=True) * axis
    bent = np.linalg.norm(across, axis=-1) / np.linalg.norm(forearm, axis=-1) > 0.7
    front = across / np.linalg.norm(across, axis=-1, keepdims=True)
    return np.where(bent, ((upa - sho) * front).sum(-1), np.nan)


def _head_tilt(lf, rf, lb, rb, c7):
    """Angle [deg] between the back-to-front head line and the line from C7 to the head's centre:
    lower back head markers make it smaller."""
    front, back = (lf + rf) / 2, (lb + rb) / 2
    x, y = front - back, (front + back) / 2 - c7
    cos = (x * y).sum(-1) / (np.linalg.norm(x, axis=-1) * np.linalg.norm(y, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_forefoot_marker_in_front_of_mt5():
    """Place RSTBEEF on the forefoot: in front of MT5, near the floor, on the outer half of the foot."""
    pos = _rest_markers("mosh")
    floor = load_body_model("default").v_template[:, 1].min()
    for side, sign in (("L", 1), ("R", -1)):
        beef, mt5, mt1, toe = (pos[side + n] for n in ("RSTBEEF", "MT5", "MT1", "TOE"))
        assert 0.02 < beef[2] - mt5[2] < 0.08  # in front of MT5
        assert beef[1] - floor < 0.05  # close to the floor
        assert sign * (beef[0] - toe[0]) > 0.01 and sign * (beef[0] - mt1[0]) > 0.03  # lateral


@pytest.mark.shared
@pytest.mark.parametrize("take", ["cmu_85_02", "cmu_02_05", "cmu_01_01"])
def test_fin_sits_as_far_from_the_wrist_as_in_the_cmu_takes(take):
    """The layout's FIN lies as far from the wrist markers' centre (rest pose, default body) as
    CMU's FIN does in its recordings (median over frames, mean of both hands), within 15 mm:
    measured 55-77 mm per hand, 76 mm on the body. (Plug-in Gait's FIN and the glossary's, "just
    below the 2nd metacarpal head", sit by the knuckles: 97-101 mm in pig_tennis_serve, 103 mm
    for a site there. One superset label holds one placement; the networks learnt CMU's.)"""
    markers = _shared_take(take)
    rest = _rest_markers("cmu41")
    observed, expected = [], []
    for side in "LR":
        labels = [side + name for name in ("FIN", "WRA", "WRB")]
        observed.append(_median_over_frames(markers, labels, _from_wrist))
        expected.append(_from_wrist(*(rest[label] for label in labels)))
    assert abs(np.mean(observed) - np.mean(expected)) < 0.015, (take, observed, expected)


@pytest.mark.shared
def test_cmu_shin_marker_sits_with_the_lateral_markers():
    """CMU's SHN sits on the lateral shank, by the line through the knee and ankle markers (14-34 mm
    from it in six CMU takes, 12 legs), not on the front of the tibia (76 mm from it: the layout's
    SHN before it had its own site). Measured from the markers alone, the layout within 20 mm."""
    rest = _rest_markers("cmu41")
    for take in ("cmu_85_02", "cmu_02_05", "cmu_01_01", "cmu_basketball_dribble_shoot"):
        markers = _shared_take(take)
        for side in "LR":
            labels = [side + n for n in ("SHN", "KNE", "ANK")]
            observed = _median_over_frames(markers, labels, _off_line)
            expected = float(_off_line(*(rest[label] for label in labels)))
            assert abs(observed - expected) < 0.02, (take, side, observed, expected)


@pytest.mark.shared
def test_scapula_and_back_head_markers_sit_where_the_takes_put_them():
    """Two placements measured from the markers alone, in every shared take that has them (CMU,
    Plug-in Gait, Vicon): the scapula marker's height between C7 and T10 (0 at C7, 1 at T10; the
    takes 0.28-0.56, the layout 0.57, 0.83 before) and how far the back head markers sit below the
    front ones (`_head_tilt`: takes 30-53 degrees, the layout 53, 69 before). The layout lies
    within the takes' range, widened by a little."""
    head = ("LFHD", "RFHD", "LBHD", "RBHD", "C7")
    fractions, tilts = [], []
    for take in ("cmu_85_02", "cmu_02_05", "cmu_01_01", "cmu_basketball_dribble_shoot", "pig_tennis_serve",
                 "vicon_zerowire_gaps_unlabelled"):  # fmt: skip
        markers = _shared_take(take)
        scapula = "RBAC" if "RBAC" in markers.labels else "RBAK"
        fractions.append(_median_over_frames(markers, (scapula, "C7", "T10"), _along))
        tilts.append(_median_over_frames(markers, head, _head_tilt))
    for set_name, scapula in (("cmu41", "RBAC"), ("pig39", "RBAK"), ("mosh", "RSCAP")):
        rest = _rest_markers(set_name)
        fraction = float(_along(rest[scapula], rest["C7"], rest["T10"]))
        tilt = float(_head_tilt(*(rest[label] for label in head)))
        assert min(fractions) - 0.05 < fraction < max(fractions) + 0.05, (set_name, fraction, fractions)
        assert min(tilts) - 5 < tilt < max(tilts) + 5, (set_name, tilt, tilts)


_LEG_AND_ARM_TAKES = ("cmu_85_02", "cmu_85_12", "cmu_02_05", "cmu_01_01", "cmu_basketball_dribble_shoot", "cmu_135_02",
                      "pig_tennis_serve", "vicon_zerowire_gaps_unlabelled", "qualisys")  # fmt: skip


@pytest.mark.shared
def test_knee_and_upper_arm_markers_sit_where_the_takes_put_them():
    """Two more placements measured from the markers alone (no solve), both sides of every shared
    take that has the markers (CMU, Plug-in Gait, Vicon, Qualisys; 18 legs, 15 arms):
    - the knee marker's height between the front pelvis marker and the ankle marker on a straight
      leg (`_knee_height`): takes 0.51-0.57 (middle half 0.516-0.548), the layout 0.53 (0.51
      before, when the lateral epicondyle sat at Anny's knee bone head, 2 cm above the body's
      knee axis);
    - the upper-arm marker's offset in front of the shoulder-elbow line (`_upper_arm_front`): takes
      9-36 mm behind it (middle half 12-22), the layout 18 mm behind (2 mm in front before).
    The layout lies in the middle half of the takes' values."""
    heights, fronts = [], []
    for take in _LEG_AND_ARM_TAKES:
        markers = _shared_take(take)
        pelvis = "LFWT" if "LFWT" in markers.labels else "LASI"
        for side in "LR":
            heights.append(_median_over_frames(markers, (side + pelvis[1:], side + "KNE", side + "ANK"), _knee_height))
            arm = tuple(side + name for name in ("UPA", "SHO", "ELB", "WRA", "WRB"))
            if all(label in markers.labels for label in arm):
                fronts.append(_median_over_frames(markers, arm, _upper_arm_front))
    fronts = [f for f in fronts if np.isfinite(f)]  # an arm that never bends has no front
    assert len(heights) == 18 and len(fronts) >= 12
    for set_name in ("cmu41", "pig39", "mosh"):
        rest = _rest_markers(set_name)
        pelvis = "LFWT" if "LFWT" in rest else "LASI"
        height = float(_knee_height(rest[pelvis], rest["LKNE"], rest["LANK"]))
        # the rest pose's arm hangs straight: its front is the body's forward, across the arm
        axis = (rest["LELB"] - rest["LSHO"]) / np.linalg.norm(rest["LELB"] - rest["LSHO"])
        forward = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
        front = float((rest["LUPA"] - rest["LSHO"]) @ (forward / np.linalg.norm(forward)))
        assert np.percentile(heights, 25) < height < np.percentile(heights, 75), (set_name, height, sorted(heights))
        assert np.percentile(fronts, 25) < front < np.percentile(fronts, 75), (set_name, front, sorted(fronts))
