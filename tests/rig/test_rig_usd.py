"""UsdSkel rigs from files: oriented joints, other units and up axis, skinned meshes, bad files."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from pipeline.core.errors import InputError
from usd_out.rig import load_rig, read_usd_motion, read_usd_rig


def _write_rig(path, *, animated: bool = False):
    """A Z-up, centimetre rig: 3 joints with rotated frames and a mesh bound with its own joint order."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetTimeCodesPerSecond(30)
    root = UsdSkel.Root.Define(stage, "/Char")
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    joints = ["Hips", "Hips/Spine", "Hips/Spine/Head"]
    skel.CreateJointsAttr(joints)
    # Each joint frame turned 90 degrees about Z relative to its parent (row-vector Gf matrices).
    turn = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 90))
    local = [Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, 0, 100)), turn * Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, 0, 20)),
             turn * Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, 0, 30))]
    world = [local[0]]
    for m in local[1:]:
        world.append(m * world[-1])
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(world))
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Body")
    mesh.CreatePointsAttr([(0, 0, 100), (10, 0, 120), (0, 10, 150)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointsAttr(["Hips/Spine/Head", "Hips"])  # the mesh's own joint order
    binding.CreateJointIndicesPrimvar(False, 1).Set([1, 0, 0])
    binding.CreateJointWeightsPrimvar(False, 1).Set([1.0, 1.0, 1.0])
    if animated:
        anim = UsdSkel.Animation.Define(stage, "/Char/Anim")
        anim.CreateJointsAttr(joints)
        for t in range(3):
            spine = Gf.Quatf(Gf.Rotation(Gf.Vec3d(1, 0, 0), 30 * t).GetQuat()) * Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 0, 1), 90).GetQuat())
            anim.CreateRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1), spine, Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 0, 1), 90).GetQuat())]), t)
            anim.CreateTranslationsAttr().Set(Vt.Vec3fArray([(5 * t, 0, 100), (0, 0, 20), (0, 0, 30)]), t)
        anim.CreateScalesAttr(Vt.Vec3hArray([(1, 1, 1)] * 3))
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().Save()
    return path


def test_usd_rig_converts_units_axes_and_mesh_joint_order(tmp_path):
    """Read the rig in metres, Y-up, its joint frames kept, the mesh's joints remapped."""
    rig = load_rig(_write_rig(tmp_path / "char.usda"))
    skeleton = rig.skeleton
    assert rig.name == "char" and skeleton.joint_names == ("Hips", "Spine", "Head")
    assert np.array_equal(skeleton.parents, [-1, 0, 1])
    assert np.allclose(skeleton.rest_positions, [[0, 1.0, 0], [0, 1.2, 0], [0, 1.5, 0]], atol=1e-9)
    assert skeleton.rest_orientations is not None
    assert np.allclose(rig.mesh.points[1], [0.1, 1.2, 0.0], atol=1e-9)
    assert rig.mesh.joint_indices[:, 0].tolist() == [0, 2, 2]  # mesh order [Head, Hips] -> skeleton ids


def test_usd_motion_reads_rotations_in_the_world_aligned_convention(tmp_path):
    """Turn oriented local transforms into world-aligned local rotations that UsdSkel's FK agrees with."""
    path = _write_rig(tmp_path / "anim.usda", animated=True)
    motion = read_usd_motion(path)
    assert motion.frame_count == 3 and motion.fps == 30
    assert np.allclose(motion.root_translation[2], [0.1, 1.0, 0.0], atol=1e-6)
    assert np.allclose(np.abs(motion.local_rotations[0, :, 3]), 1.0, atol=1e-6)  # t=0 is the rest pose
    stage = Usd.Stage.Open(str(path))
    query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Char/Skel")))
    positions = motion.world_positions()
    for t in range(3):
        world = np.array(query.ComputeJointWorldTransforms(UsdGeom.XformCache(t)))[:, 3, :3]
        expected = np.stack((world[:, 0], world[:, 2], -world[:, 1]), axis=1) * 0.01  # Z-up cm -> Y-up m
        assert np.allclose(positions[t], expected, atol=1e-6)
    assert not np.allclose(positions[2, 2], positions[0, 2] + [0.1, 0.0, 0.0], atol=1e-3)  # the head did turn


@pytest.mark.parametrize(
    "content, problem",
    [
        ("this is not usd", "cannot open as USD"),
        ("#usda 1.0\ndef Xform \"World\"\n{\n}\n", "no UsdSkel Skeleton"),
        ('#usda 1.0\ndef Skeleton "S"\n{\n    uniform token[] joints = ["a", "b/c"]\n}\n', "exactly one root joint"),
        ('#usda 1.0\ndef Skeleton "S"\n{\n    uniform token[] joints = ["a/b", "a"]\n}\n', "bad joint hierarchy"),
        ('#usda 1.0\ndef Skeleton "S"\n{\n    uniform token[] joints = ["a", "a/b"]\n}\n', "neither bindTransforms nor restTransforms"),
    ],
)
def test_bad_usd_rig_files_are_input_errors(tmp_path, content, problem):
    """Refuse files that are not USD, hold no skeleton, or an incomplete one."""
    path = tmp_path / "bad.usda"
    path.write_text(content)
    with pytest.raises(InputError, match=problem):
        read_usd_rig(path)
    with pytest.raises(InputError, match="not found"):
        read_usd_rig(tmp_path / "missing.usd")
    with pytest.raises(InputError, match="unsupported rig file type"):
        load_rig(tmp_path / "rig.fbx")


def test_core_loader_reads_no_usd_and_the_full_loader_names_every_suffix(tmp_path):
    """Core's `load_rig` knows built-ins and .bvh only (no pxr); `usd_out.rig.load_rig` adds .usd*."""
    from pipeline.core.rig.rig import load_rig as load_core_rig

    path = _write_rig(tmp_path / "char.usda")
    with pytest.raises(InputError, match=r"unsupported rig file type '\.usda' \(expected \.bvh\)"):
        load_core_rig(path)
    with pytest.raises(InputError, match=r"\(expected \.bvh, \.usd, \.usda, \.usdc, \.usdz\)"):
        load_rig(tmp_path / "rig.fbx")
    with pytest.raises(InputError, match=r"unknown rig; built-in rigs: anny, body, or a \.bvh / \.usd file"):
        load_rig("robot")
    with pytest.raises(InputError, match=r"unknown rig; built-in rigs: anny, body, or a \.bvh file"):
        load_core_rig("robot")
    assert load_rig(path).skeleton.joint_names == read_usd_rig(path).skeleton.joint_names
