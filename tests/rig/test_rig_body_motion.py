"""BVH motions onto the 24-joint body: SMPL-layout rotations, T-pose to A-pose, CMU there and back."""

from __future__ import annotations


import numpy as np
import pytest

from pipeline.core.body import DEFAULT_MODEL_PATH, SMPL_JOINT_NAMES, load_body_model
from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.rig.bvh import read_bvh
from pipeline.core.rig.mapping import map_joints
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.smpl_from_bvh import bvh_to_body_motion, canonical_skeleton, motion_to_body, smpl_translation
from pipeline.core.rig.transfer import direction_errors, transfer_motion
from testdata import shared_file as shared



def default_body():
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("needs pipeline/assets/body_default.npz (not built yet)")
    return load_body_model("default")


def anny_a_pose_skeleton():
    """The 24 SMPL joints of Anny's rig: the default body's A-pose skeleton, always available."""
    rig = load_anny_rig()
    return canonical_skeleton(rig.skeleton, map_joints(rig.skeleton.joint_names, rig.skeleton.parents))


# A CMU-style skeleton in a T-pose (arms straight out along X), 1 frame of rest.
T_POSE_BVH = """HIERARCHY
ROOT Hips
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
 JOINT LeftHip { OFFSET 1.8 -1.6 0 CHANNELS 3 Zrotation Yrotation Xrotation
  JOINT LeftKnee { OFFSET 0 -7.3 0 CHANNELS 3 Zrotation Yrotation Xrotation
   JOINT LeftAnkle { OFFSET 0 -7.0 0 CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftToe { OFFSET 0 -0.8 2.2 CHANNELS 3 Zrotation Yrotation Xrotation End Site { OFFSET 0 0 1 } } } } }
 JOINT RightHip { OFFSET -1.8 -1.6 0 CHANNELS 3 Zrotation Yrotation Xrotation
  JOINT RightKnee { OFFSET 0 -7.3 0 CHANNELS 3 Zrotation Yrotation Xrotation
   JOINT RightAnkle { OFFSET 0 -7.0 0 CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT RightToe { OFFSET 0 -0.8 2.2 CHANNELS 3 Zrotation Yrotation Xrotation End Site { OFFSET 0 0 1 } } } } }
 JOINT lowerback { OFFSET 0 0.5 0 CHANNELS 3 Zrotation Yrotation Xrotation
  JOINT Chest { OFFSET 0 2 0 CHANNELS 3 Zrotation Yrotation Xrotation
   JOINT Chest2 { OFFSET 0 2 0 CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT lowerneck { OFFSET 0 2.5 0 CHANNELS 3 Zrotation Yrotation Xrotation
     JOINT Head { OFFSET 0 1.8 0 CHANNELS 3 Zrotation Yrotation Xrotation End Site { OFFSET 0 1.6 0 } } }
    JOINT LeftCollar { OFFSET 0.4 1.8 0 CHANNELS 3 Zrotation Yrotation Xrotation
     JOINT LeftShoulder { OFFSET 2.8 0 0 CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT LeftElbow { OFFSET 4.9 0 0 CHANNELS 3 Zrotation Yrotation Xrotation
       JOINT lhand { OFFSET 4.4 0 0 CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT LFingers { OFFSET 1.6 0 0 CHANNELS 3 Zrotation Yrotation Xrotation End Site { OFFSET 1 0 0 } } } } } }
    JOINT RightCollar { OFFSET -0.4 1.8 0 CHANNELS 3 Zrotation Yrotation Xrotation
     JOINT RightShoulder { OFFSET -2.8 0 0 CHANNELS 3 Zrotation Yrotation Xrotation
      JOINT RightElbow { OFFSET -4.9 0 0 CHANNELS 3 Zrotation Yrotation Xrotation
       JOINT rhand { OFFSET -4.4 0 0 CHANNELS 3 Zrotation Yrotation Xrotation
        JOINT RFingers { OFFSET -1.6 0 0 CHANNELS 3 Zrotation Yrotation Xrotation End Site { OFFSET -1 0 0 } } } } } } } } }
}
MOTION
Frames: 1
Frame Time: 0.0083333
""" + " ".join(["0", "17", "0"] + ["0"] * 72) + "\n"


def test_t_pose_bvh_drives_the_a_pose_body_into_a_t_pose(tmp_path):
    """Give the A-pose body horizontal arms when the T-pose source stands at rest."""
    path = tmp_path / "tpose.bvh"
    path.write_text(T_POSE_BVH)
    target = anny_a_pose_skeleton()
    rest_arm = target.rest_positions[18] - target.rest_positions[16]  # left elbow - shoulder
    assert np.degrees(np.arcsin(-rest_arm[1] / np.linalg.norm(rest_arm))) > 20  # the body's rest: A-pose
    motion = motion_to_body(read_bvh(path), skeleton=target)
    positions = motion.world_positions()[0]
    for shoulder, elbow, wrist, side in ((16, 18, 20, 1.0), (17, 19, 21, -1.0)):
        for a, b in ((shoulder, elbow), (elbow, wrist)):
            bone = positions[b] - positions[a]
            assert np.degrees(np.arccos(side * bone[0] / np.linalg.norm(bone))) < 1.0
    # Legs point down and the feet stand on the source's floor level.
    knee_to_ankle = positions[7] - positions[4]
    assert knee_to_ankle[1] / np.linalg.norm(knee_to_ankle) < -0.99


def test_cmu_bvh_onto_the_body_and_back_keeps_world_directions():
    """Map CMU 131_01 onto the default body and back within 5 degrees for every mapped bone."""
    path = shared("bvh/cmu_131_01.bvh")
    model = default_body()
    body = bvh_to_body_motion(path, model)
    assert body.joint_names == SMPL_JOINT_NAMES
    assert body.local_rotations.shape == (994, 24, 4) and body.root_translation.shape == (994, 3)
    assert np.allclose(np.linalg.norm(body.local_rotations, axis=-1), 1.0, atol=1e-9)
    assert np.allclose(body.rest_positions, model.rest_joints())
    assert 0.6 < body.root_translation[:, 1].mean() < 1.1
    assert np.allclose(smpl_translation(body), body.root_translation - model.rest_joints()[0])
    assert body.world_positions()[..., 1].min() > -0.05  # feet on (not under) the floor

    source = read_bvh(path)
    source_mapping = map_joints(source.joint_names, source.parents)
    body_mapping = map_joints(body.joint_names, body.parents)
    onto = direction_errors(source, source_mapping, body, body_mapping)
    back = transfer_motion(body, source.skeleton, source_mapping=body_mapping, target_mapping=source_mapping)
    again = direction_errors(source, source_mapping, back, source_mapping, only=tuple(body_mapping.joints))
    assert len(onto) >= 15 and len(again) >= 15
    assert max(onto.values()) < 5.0 and max(again.values()) < 5.0


def test_training_poses_at_another_rate():
    """Resample to 30 fps with unit quaternions and the same duration."""
    path = shared("bvh/cmu_131_02.bvh")
    poses = bvh_to_body_motion(path, default_body(), fps=30.0)
    source = read_bvh(path)
    assert poses.fps == 30.0
    motion_length_gap = abs(poses.duration - source.duration)  # seconds of motion, not wall time
    assert motion_length_gap < 1.0 / 30.0
    assert np.allclose(np.linalg.norm(poses.local_rotations, axis=-1), 1.0, atol=1e-9)
    assert isinstance(poses, SkeletalMotion)
