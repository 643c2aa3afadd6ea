"""The retarget layer: UsdSkel content that UsdSkel itself agrees with, metadata, validation, BVH export."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

from pipeline.core.rig.anny_rig import load_anny_rig
from pipeline.core.rig.bvh import read_bvh, write_bvh
from pipeline.core.rig.mapping import map_joints
from pipeline.core.rig.quat import unitquat_angle, unitquat_rotate
from pipeline.core.rig.smpl_from_bvh import canonical_skeleton
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.transfer import transfer_motion
from scipy.spatial.transform import Rotation
from usd_out.retarget import write_rig_usd
from usd_out.rig import load_rig, read_usd_motion
from usd_out.stage import Provenance, read_provenance
from usd_out.validate import validate_layer


@pytest.fixture(scope="module")
def anny_take(tmp_path_factory):
    """30 frames of random SMPL-layout motion retargeted onto the Anny rig, written at time codes 5..34."""
    rig = load_anny_rig()
    smpl = canonical_skeleton(rig.skeleton, map_joints(rig.skeleton.joint_names, rig.skeleton.parents))
    rng = np.random.default_rng(0)
    local = Rotation.from_rotvec(rng.normal(scale=0.4, size=(30 * 24, 3))).as_quat().reshape(30, 24, 4)
    root = smpl.rest_positions[0] + np.cumsum(rng.normal(scale=0.01, size=(30, 3)), axis=0)
    motion = transfer_motion(SkeletalMotion.from_skeleton(smpl, local, root, 50.0), rig.skeleton)
    path = tmp_path_factory.mktemp("usd") / "retarget_anny.usdc"
    write_rig_usd(path, rig, motion, Provenance(stage="retarget", input_hash="abc"), start_time_code=5)
    return rig, motion, path


def test_layer_is_valid_with_the_pipeline_metadata(anny_take):
    """Pass UsdValidation; Y-up, metres, the motion's rate and range, defaultPrim Take, provenance."""
    rig, motion, path = anny_take
    assert validate_layer(path) == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 50.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (5.0, 34.0)
    assert stage.GetDefaultPrim().GetPath() == "/Take"
    assert stage.GetPrimAtPath("/Take/Retarget_anny").IsA(UsdSkel.Root)
    provenance = read_provenance(path)
    assert provenance.stage == "retarget" and provenance.input_hash == "abc"


def test_usdskel_posing_and_skinning_agree_with_ours(anny_take):
    """Compare UsdSkel's joint world positions and skinned points with our FK and LBS."""
    rig, motion, path = anny_take
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Take/Retarget_anny"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Take/Retarget_anny/Skeleton")))
    skinning = cache.GetSkinningQuery(stage.GetPrimAtPath("/Take/Retarget_anny/Mesh"))
    rotations, positions = motion.world()
    mesh, rest = rig.mesh, rig.skeleton.rest_positions
    for f in (0, 17, 29):
        time = 5 + f
        world = np.array(query.ComputeJointWorldTransforms(UsdGeom.XformCache(time)))
        assert np.abs(world[:, 3, :3] - positions[f]).max() < 1e-5
        xforms = query.ComputeSkinningTransforms(time)
        points = UsdGeom.Mesh(skinning.GetPrim()).GetPointsAttr().Get()
        skinning.ComputeSkinnedPoints(xforms, points, time)
        ours = sum(
            mesh.joint_weights[:, k:k + 1]
            * (unitquat_rotate(rotations[f, mesh.joint_indices[:, k]], mesh.points - rest[mesh.joint_indices[:, k]]) + positions[f, mesh.joint_indices[:, k]])
            for k in range(mesh.influence_count)
        )
        assert np.abs(np.array(points) - ours).max() < 1e-4


def test_layer_reads_back_as_rig_and_motion(anny_take):
    """Load the written layer as a UsdSkel rig and motion: same bones, mesh and rotations."""
    rig, motion, path = anny_take
    again = load_rig(path)
    assert again.skeleton.joint_names == rig.skeleton.joint_names
    assert np.abs(again.skeleton.rest_positions - rig.skeleton.rest_positions).max() < 1e-6
    assert np.array_equal(again.mesh.joint_indices, rig.mesh.joint_indices)
    back = read_usd_motion(path)
    assert back.frame_count == 30 and back.fps == 50.0
    assert np.degrees(unitquat_angle(back.local_rotations, motion.local_rotations)).max() < 1e-3
    assert np.abs(back.root_translation - motion.root_translation).max() < 1e-6


def test_any_rig_exports_as_bvh(anny_take, tmp_path):
    """Export the Anny motion as BVH and read back 104 joints with the same motion."""
    rig, motion, _ = anny_take
    out = write_bvh(tmp_path / "anny.bvh", motion)
    back = read_bvh(out, scale="cm")
    assert back.joint_count == 104 and back.frame_count == 30
    assert np.degrees(unitquat_angle(back.local_rotations, motion.local_rotations)).max() < 1e-3
    assert np.abs(back.world_positions() - motion.world_positions()).max() < 1e-5
