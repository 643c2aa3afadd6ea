"""Fingers through the retarget: a 52-joint motion drives the finger bones of other rigs, rolled
the way the source's hands are, and a 24-joint motion still turns the hands of a rig with fingers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.body import load_body_model
from pipeline.core.body.model import SMPL_JOINT_NAMES, SMPLH_FINGERS
from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.rig.mapping import FINGER_JOINTS, map_joints
from pipeline.core.rig.motion import Skeleton, SkeletalMotion
from pipeline.core.rig.smpl_from_bvh import body_skeleton
from pipeline.core.rig.transfer import direction_errors, knuckle_roll_errors, transfer_motion
from stages.retarget import retarget
from stages.solve.hand_poses import with_moving_fingers

FRAMES = 40


@pytest.fixture(scope="module")
def hands_model():
    return load_body_model("default", hands=True)


@pytest.fixture(scope="module")
def motion(hands_model) -> SkeletalMotion:
    """40 frames on the 52-joint body: a random body pose per frame, both hands open -> fist ->
    point -> pinch (the solve's own finger poses)."""
    skeleton = body_skeleton(hands_model)
    rng = np.random.default_rng(3)
    rotvecs = rng.normal(scale=0.35, size=(FRAMES * skeleton.joint_count, 3))
    local = Rotation.from_rotvec(rotvecs).as_quat().reshape(FRAMES, -1, 4)
    local = with_moving_fingers(hands_model, local, ["open", "fist", "point", "pinch"])
    root = skeleton.rest_positions[0] + rng.normal(scale=0.1, size=(FRAMES, 3))
    return SkeletalMotion.from_skeleton(skeleton, local, root, 30.0)


def _finger_errors(errors: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in errors.items() if any(f in k.split("->")[0] for f in SMPLH_FINGERS)}


def _knuckle_error_deg(source: SkeletalMotion, source_map, target: SkeletalMotion, target_map) -> float:
    """Largest knuckle-line angle [deg] over frames and both hands (the hand's roll)."""
    errors = knuckle_roll_errors(source, source_map, target, target_map)
    assert set(errors) == {"left", "right"}
    return max(errors.values())


MIXAMO_NAMES = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head",
    "hip": "UpLeg", "knee": "Leg", "ankle": "Foot", "foot": "ToeBase", "collar": "Shoulder", "shoulder": "Arm",
    "elbow": "ForeArm", "wrist": "Hand",
}


def _mixamo_name(canonical: str) -> str:
    for side in ("left", "right"):
        if canonical.startswith(side + "_"):
            stem = canonical[len(side) + 1:]
            word = MIXAMO_NAMES.get(stem) or "Hand" + stem[:-1].capitalize() + stem[-1]
            return f"mixamorig:{side.capitalize()}{word}"
    return "mixamorig:" + MIXAMO_NAMES[canonical]


def _rotate_subtree(positions: np.ndarray, parents: np.ndarray, joint: int, rotation: Rotation) -> None:
    """Turn `joint`'s descendants about `joint` in place (a different rest pose of the same rig)."""
    members = [j for j in range(len(parents)) if _is_below(parents, j, joint)]
    positions[members] = positions[joint] + rotation.apply(positions[members] - positions[joint])


def _is_below(parents: np.ndarray, j: int, joint: int) -> bool:
    while parents[j] >= 0:
        j = int(parents[j])
        if j == joint:
            return True
    return False


def mixamo_rig_palms_turned(hands_model) -> Skeleton:
    """The 52-joint body renamed to Mixamo's convention, with a tip bone on every finger, the arms
    lowered 40 degrees (an A-pose) and each hand rolled 90 degrees about its forearm (palms forward)."""
    base = body_skeleton(hands_model)
    names = [_mixamo_name(c) for c in base.joint_names]
    parents = list(base.parents)
    rest = list(base.rest_positions)
    for side in ("left", "right"):
        for finger in SMPLH_FINGERS:
            last = base.joint_names.index(f"{side}_{finger}3")
            bone = base.rest_positions[last] - base.rest_positions[base.parents[last]]
            names.append(_mixamo_name(f"{side}_{finger}3")[:-1] + "4")
            parents.append(last)
            rest.append(base.rest_positions[last] + 0.8 * bone)
    parents, rest = np.asarray(parents), np.asarray(rest)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        shoulder, elbow, wrist = (base.joint_names.index(f"{side}_{n}") for n in ("shoulder", "elbow", "wrist"))
        _rotate_subtree(rest, parents, shoulder, Rotation.from_rotvec([0.0, 0.0, -sign * np.radians(40.0)]))
        forearm = rest[wrist] - rest[elbow]
        _rotate_subtree(rest, parents, wrist, Rotation.from_rotvec(np.radians(90.0) * forearm / np.linalg.norm(forearm)))
    return Skeleton(joint_names=tuple(names), parents=parents, rest_positions=rest, name="mixamo_palms")


def test_the_52_joint_motion_drives_the_anny_rigs_fingers(motion):
    """Anny's 104 bones (metacarpals between wrist and fingers): every finger bone points where
    the source's does, and the knuckle line rolls with the source's."""
    result = retarget(motion, load_anny_rig())
    assert result.mapping.finger_count == 30 and result.source_mapping.finger_count == 30
    assert result.metrics["mapping"]["fingers"] == 30
    raw = transfer_motion(motion, result.rig.skeleton)
    errors = direction_errors(motion, result.source_mapping, raw, result.mapping)
    fingers = _finger_errors(errors)
    assert len(fingers) == 20  # two bones per finger, five fingers, two hands
    assert max(fingers.values()) < 0.01
    assert _knuckle_error_deg(motion, result.source_mapping, raw, result.mapping) < 0.5


def test_a_rig_with_its_palms_turned_still_curls_its_fingers_the_source_way(motion, hands_model):
    """A Mixamo-named A-pose rig whose hands are rolled 90 degrees in its rest pose: the hand's
    rest frame (bone and knuckle line) is aligned, so fingers curl in the source's plane."""
    target = mixamo_rig_palms_turned(hands_model)
    out = transfer_motion(motion, target)
    source_map = map_joints(motion.joint_names, motion.parents)
    target_map = map_joints(target.joint_names, target.parents)
    assert target_map.convention == "mixamo_humanik" and target_map.finger_count == 30
    fingers = _finger_errors(direction_errors(motion, source_map, out, target_map))
    assert len(fingers) == 20 and max(fingers.values()) < 0.01
    assert _knuckle_error_deg(motion, source_map, out, target_map) < 0.5
    # The tips (unmapped Mixamo bones) follow their distal joint, curled with it.
    _, pt = out.world()
    _, ps = motion.world()
    for side in ("left", "right"):
        tip = target.joint_names.index(_mixamo_name(f"{side}_index3")[:-1] + "4")
        distal = target_map.joints[f"{side}_index3"]
        proximal = target_map.joints[f"{side}_index2"]
        bend_t = _angle(pt[:, distal] - pt[:, proximal], pt[:, tip] - pt[:, distal])
        source_distal = motion.joint_names.index(f"{side}_index3")
        source_proximal = motion.joint_names.index(f"{side}_index2")
        flex_s = Rotation.from_quat(motion.local_rotations[:, source_distal]).magnitude()
        assert np.abs(bend_t - np.degrees(flex_s)).max() < 1.0, side
        assert np.linalg.norm(ps[:, source_distal] - ps[:, source_proximal], axis=-1).min() > 0.005


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_a_24_joint_motion_turns_the_hands_of_a_rig_with_fingers(motion, hands_model):
    """SMPL's 24 joints onto the finger rig: the wrist points at the middle finger's base as the
    source's points at its hand joint (the alias), and the fingers keep their rest shape."""
    body = body_skeleton(load_body_model("default"))
    keep = [motion.joint_names.index(n) if n in motion.joint_names else None for n in SMPL_JOINT_NAMES]
    local = np.stack([motion.local_rotations[:, j] if j is not None else np.tile([0, 0, 0, 1.0], (FRAMES, 1)) for j in keep], 1)
    source = SkeletalMotion.from_skeleton(body, local, motion.root_translation, motion.fps)
    target = mixamo_rig_palms_turned(hands_model)
    out = transfer_motion(source, target)
    source_map = map_joints(source.joint_names, source.parents)
    target_map = map_joints(target.joint_names, target.parents)
    errors = direction_errors(source, source_map, out, target_map)
    assert errors["left_wrist->left_hand"] < 0.01 and errors["right_wrist->right_hand"] < 0.01
    assert not _finger_errors(errors)  # the source has no fingers to compare
    _, pt = out.world()
    for side in ("left", "right"):
        chain = [target_map.joints[f"{side}_index{k}"] for k in (1, 2, 3)]
        rest = target.rest_positions[chain]
        bend = _angle(pt[:, chain[1]] - pt[:, chain[0]], pt[:, chain[2]] - pt[:, chain[1]])
        assert np.abs(bend - _angle(rest[1] - rest[0], rest[2] - rest[1])).max() < 1e-6


def test_finger_retarget_onto_the_body_rig_is_the_identity(motion, hands_model):
    """The 52-joint motion onto the 52-joint body's own skeleton gives back its rotations."""
    out = transfer_motion(motion, motion.skeleton)
    angle = Rotation.from_quat(out.local_rotations.reshape(-1, 4)).inv() * Rotation.from_quat(motion.local_rotations.reshape(-1, 4))
    assert np.degrees(angle.magnitude()).max() < 1e-6
    assert set(FINGER_JOINTS) <= set(map_joints(motion.joint_names, motion.parents).joints)


def test_the_stage_retargets_a_body_solved_with_fingers(motion, hands_model, tmp_path):
    """A 52-joint body layer through the retarget stage onto Anny and the body itself: the layers
    are valid, 30 finger joints are driven, and the fingers move in the written USD."""
    from pipeline.core.config import Config
    from pipeline.core.take import Take
    from stages.retarget import run
    from usd_out.body import SolvedBody, write_body_layer
    from usd_out.rig import read_usd_motion
    from usd_out.stage import Provenance
    from usd_out.validate import validate_layer

    take = Take.from_directory(tmp_path / "hands_take")
    solved = SolvedBody(
        betas=np.zeros(hands_model.shape_count), local_rotations=motion.local_rotations,
        translation=motion.root_translation - motion.rest_positions[0], fps=motion.fps,
        frame_numbers=np.arange(1, FRAMES + 1),
    )
    write_body_layer(take.layer("body"), solved, Provenance(stage="solve"), model=hands_model)
    layers = run(take, Config().replace("retarget", rigs=["anny", "body"], clean_feet=False))
    metrics = take.read_metrics()["retarget"]
    for layer, name in zip(layers, ("anny", "body")):
        assert validate_layer(layer) == []
        m = metrics[name]
        assert m["mapped_fingers"] == 30 and m["mapped_joints"] == 52
        assert m["finger_direction_error_deg"] < 0.05 and m["direction_error_deg"] < 0.05
        assert m["knuckle_roll_error_deg"] < 0.5
        written = read_usd_motion(layer)
        for finger in ("finger2-2.L", "finger2-2.R") if name == "anny" else ("left_index2", "right_index2"):
            j = written.joint_names.index(finger)
            spread = Rotation.from_quat(written.local_rotations[:, j]).magnitude()
            assert np.ptp(spread) > np.radians(30), (name, finger)  # open -> fist
