"""Foot contacts: detection on the source, two-bone IK pinning on the target, the skating metric."""

from __future__ import annotations

import numpy as np
import pytest
from testdata import shared_file

from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.rig.bvh import read_bvh
from pipeline.core.rig.mapping import map_joints
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.quat import unitquat_angle, unitquat_identity
from pipeline.core.rig.smpl_from_bvh import canonical_skeleton
from stages.retarget import ContactOptions, detect_contacts, foot_skating, pin_feet, retarget

LEFT_HIP, LEFT_KNEE, LEFT_ANKLE, LEFT_FOOT = 1, 4, 7, 10


def sliding_motion(frames: int = 40):
    """The A-pose SMPL skeleton gliding forward 5 mm per frame, rest pose throughout."""
    rig = load_anny_rig()
    skeleton = canonical_skeleton(rig.skeleton, map_joints(rig.skeleton.joint_names, rig.skeleton.parents))
    root = skeleton.rest_positions[0] + np.arange(frames)[:, None] * [0.0, 0.0, 0.005]
    motion = SkeletalMotion.from_skeleton(skeleton, unitquat_identity(frames, 24), root, 100.0)
    return motion, map_joints(skeleton.joint_names, skeleton.parents)


def test_pinning_stops_a_sliding_foot_and_keeps_the_leg_rigid():
    """Pin the left ankle over a planted stretch: no skating there, bones keep their lengths."""
    motion, mapping = sliding_motion()
    planted = np.zeros(motion.frame_count, dtype=bool)
    planted[10:30] = True
    contacts = {"left": planted}
    before = foot_skating(motion, mapping, contacts)
    assert before == pytest.approx(5.0, rel=1e-6)
    pinned = pin_feet(motion, mapping, contacts, ContactOptions(blend=0.03))
    assert foot_skating(pinned, mapping, contacts) < 1e-3
    p0, p1 = motion.world_positions(), pinned.world_positions()
    for a, b in ((LEFT_HIP, LEFT_KNEE), (LEFT_KNEE, LEFT_ANKLE), (LEFT_ANKLE, LEFT_FOOT)):
        assert np.allclose(np.linalg.norm(p1[:, b] - p1[:, a], axis=1), np.linalg.norm(p0[:, b] - p0[:, a], axis=1), atol=1e-9)
    assert np.allclose(p1[:, LEFT_HIP], p0[:, LEFT_HIP], atol=1e-12)  # the hips do not move
    assert np.allclose(p1[:5], p0[:5], atol=1e-12) and np.allclose(p1[-5:], p0[-5:], atol=1e-12)  # outside: untouched
    w0, _ = motion.world()
    w1, _ = pinned.world()
    assert np.degrees(unitquat_angle(w1[:, LEFT_ANKLE], w0[:, LEFT_ANKLE])).max() < 1e-6  # the foot keeps its orientation
    assert np.allclose(p1[:, 8], p0[:, 8], atol=1e-12)  # the other leg is untouched


def test_contacts_are_detected_where_the_ankle_rests_low():
    """Mark frames where an ankle is low and still; ignore a foot in the air or moving."""
    motion, mapping = sliding_motion(frames=60)
    root = motion.root_translation.copy()
    root[:, 2] = 0.0
    root[30:, 2] = np.arange(30) * 0.02  # still for 30 frames, then 2 m/s
    still_then_moving = motion.replace(root_translation=root)
    contacts = detect_contacts(still_then_moving, mapping, ContactOptions(speed=0.3, height=0.05))
    assert set(contacts) == {"left", "right"}
    assert contacts["left"][2:28].all() and not contacts["left"][33:].any()


def test_clean_up_on_a_real_take_reduces_skating():
    """Retarget CMU 131_01 onto Anny: planted feet skate at least 5 times less after clean-up."""
    result = retarget(read_bvh(shared_file("bvh/cmu_131_01.bvh")), load_anny_rig())
    skating = result.metrics["foot_skating_mm_per_frame"]
    assert sum(result.metrics["planted_frames"].values()) > 200
    assert skating["before"] > 0.2 and skating["after"] < skating["before"] / 5
