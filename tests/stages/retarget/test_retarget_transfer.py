"""Motion transfer: identity on the body's own skeleton, other rigs, facing, unmappable targets."""

from __future__ import annotations


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.core.body import DEFAULT_MODEL_PATH, load_body_model
from pipeline.core.errors import InputError
from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.rig.bvh import read_bvh
from pipeline.core.rig.mapping import map_joints
from pipeline.core.rig.motion import Skeleton, SkeletalMotion
from pipeline.core.rig.quat import euler_to_unitquat, unitquat_angle, unitquat_rotate
from pipeline.core.rig.rig import Rig, body_rig
from pipeline.core.rig.smpl_from_bvh import body_skeleton, canonical_skeleton
from pipeline.core.rig.transfer import direction_errors, transfer_motion
from stages.retarget import retarget
from testdata import shared_file as shared



def random_motion(skeleton: Skeleton, frames: int = 60, seed: int = 0) -> SkeletalMotion:
    rng = np.random.default_rng(seed)
    rotvec = rng.normal(scale=0.5, size=(frames, skeleton.joint_count, 3))
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(frames, -1, 4)
    root = skeleton.rest_positions[0] + rng.normal(scale=0.3, size=(frames, 3))
    return SkeletalMotion.from_skeleton(skeleton, local, root, 60.0)


def anny_smpl_skeleton() -> Skeleton:
    rig = load_anny_rig()
    return canonical_skeleton(rig.skeleton, map_joints(rig.skeleton.joint_names, rig.skeleton.parents))


def _identity_check(skeleton: Skeleton) -> None:
    motion = random_motion(skeleton)
    out = transfer_motion(motion, skeleton)
    assert np.degrees(unitquat_angle(out.local_rotations, motion.local_rotations)).max() <= 0.1
    assert np.abs(out.root_translation - motion.root_translation).max() < 1e-9


def test_identity_retarget_on_the_body_skeleton_reproduces_rotations():
    """Retarget the default body's motion onto its own skeleton: rotations within 0.1 degree."""
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("needs pipeline/assets/body_default.npz (not built yet)")
    _identity_check(body_skeleton(load_body_model("default")))


def test_identity_retarget_on_an_smpl_layout_skeleton():
    """The same on the A-pose SMPL layout of Anny's rig (no asset of another stage needed)."""
    _identity_check(anny_smpl_skeleton())


def test_cmu_onto_the_anny_rig_matches_world_directions():
    """Drive Anny's 104 bones from CMU: 24 mapped joints, bones pointing where CMU's point."""
    source = read_bvh(shared("bvh/cmu_131_01.bvh")).frames(0, 300)
    result = retarget(source, load_anny_rig())
    metrics = result.metrics
    assert metrics["mapped_joints"] == 24 and metrics["rig_joints"] == 104
    before = direction_errors(source, result.source_mapping, transfer_motion(source, result.rig.skeleton), result.mapping)
    assert max(before.values()) < 0.01
    assert metrics["direction_error_deg"] < 1.0  # after the foot clean-up's IK
    assert 0.9 < metrics["root_scale"] < 1.1


def test_target_facing_another_way_still_matches_world_directions():
    """Turn the target rig's rest pose by 180 degrees about Y: the motion still points the same way."""
    skeleton = anny_smpl_skeleton()
    turn = euler_to_unitquat(np.array([np.pi]), "Y")
    turned = skeleton.replace(rest_positions=unitquat_rotate(turn, skeleton.rest_positions))
    motion = random_motion(skeleton, frames=20, seed=1)
    out = transfer_motion(motion, turned)
    mapping = map_joints(skeleton.joint_names, skeleton.parents)
    errors = direction_errors(motion, mapping, out, mapping)
    assert max(errors.values()) < 1e-6


def test_root_follows_the_hips_scaled_by_leg_length():
    """Scale the target by 1.5: the hip centre travels 1.5 times as far."""
    skeleton = anny_smpl_skeleton()
    big = skeleton.replace(rest_positions=skeleton.rest_positions * 1.5)
    motion = random_motion(skeleton, frames=10, seed=2)
    out = transfer_motion(motion, big)
    hips = lambda m: m.world_positions()[:, [1, 2]].mean(axis=1)  # noqa: E731
    assert np.allclose(hips(out), 1.5 * hips(motion), atol=1e-9)


def test_unmapped_target_joints_keep_their_rest_rotation():
    """Leave Anny's fingers (the 24-joint source has none) and twist bones at rest relative to their parents."""
    source = random_motion(anny_smpl_skeleton(), frames=5, seed=3)
    rig = load_anny_rig()
    out = transfer_motion(source, rig.skeleton)
    mapping = map_joints(rig.skeleton.joint_names, rig.skeleton.parents)
    driven = {mapping.joints[c] for c in source.joint_names}
    unmapped = [j for j in range(rig.skeleton.joint_count) if j not in driven]
    assert len(unmapped) == 80
    assert np.degrees(unitquat_angle(out.local_rotations[:, unmapped])).max() < 1e-9


def test_unmappable_rig_is_an_input_error_listing_the_missing_joints():
    """Refuse a target rig whose joints are not recognisable, naming the missing core joints."""
    names = ("Base", "BoneA", "BoneB", "BoneC")
    skeleton = Skeleton(names, np.array([-1, 0, 1, 2]), np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], dtype=float))
    source = random_motion(anny_smpl_skeleton(), frames=3)
    with pytest.raises(InputError) as err:
        retarget(source, Rig(name="robot", skeleton=skeleton, source="robot.bvh"))
    message = str(err.value)
    assert message.startswith("robot.bvh: only 0 of 15 core joints found")
    assert "left_knee" in message and "right_wrist" in message


def test_body_rig_carries_its_skinned_mesh():
    """Build the body itself as a rig with its top-4 skin weights."""
    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("needs pipeline/assets/body_default.npz (not built yet)")
    rig = body_rig(load_body_model("default"))
    assert rig.skeleton.joint_count == 24 and rig.mesh.influence_count == 4
    assert np.allclose(rig.mesh.joint_weights.sum(axis=1), 1.0, atol=1e-5)
