"""Write a retargeted rig as a UsdSkel layer: SkelRoot + Skeleton + SkelAnimation (+ skinned Mesh).

Layout of `retarget_<rig>.usdc` (defaultPrim `/Take`, like every layer of a take, so the layers
compose side by side; time codes = the take's frame numbers):

    /Take/Retarget_<rig>            SkelRoot
        Skeleton                    Skeleton: joints, jointNames (the rig's own names), rest/bind transforms
        Animation                   SkelAnimation: time-sampled rotations and translations
        Mesh                        Mesh with SkelBindingAPI (jointIndices / jointWeights primvars), if any

Joint frames keep the rig's rest orientations when it has them (UsdSkel rigs, Anny's bones), so a
DCC shows the bones as authored; otherwise they are world-aligned. Stage metadata: upAxis Y,
metersPerUnit 1, timeCodesPerSecond = framesPerSecond = the motion's rate, start/end time codes,
defaultPrim and the provenance in customLayerData, authored by `usd_out.stage.write_layer_stage`;
every written stage is checked with pxr.UsdValidation before it is saved (`stage.write_layer_stage`).
`usd_out.rig.load_rig` / `read_usd_motion` read such a layer back as a rig and a motion.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np

try:
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.quat import unitquat_conjugate, unitquat_multiply, unitquat_rotate, unitquat_to_rotmat
from pipeline.core.rig.rig import Rig

from .stage import Provenance, _to_vt, write_layer_stage

__all__ = ["write_rig_usd", "joint_paths", "usd_local_transforms", "rig_prim_path"]


def _identifier(name: str) -> str:
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return ident if ident and (ident[0].isalpha() or ident[0] == "_") else f"_{ident}"


def joint_paths(joint_names: tuple[str, ...], parents: np.ndarray) -> list[str]:
    """UsdSkel joint paths ("Hips/Spine/...") with valid, sibling-unique path elements."""
    paths: list[str] = []
    taken: set[str] = set()
    for j, name in enumerate(joint_names):
        base = _identifier(name)
        prefix = "" if parents[j] < 0 else paths[parents[j]] + "/"
        element, k = base, 1
        while prefix + element in taken:
            k += 1
            element = f"{base}_{k}"
        taken.add(prefix + element)
        paths.append(prefix + element)
    return paths


def _matrices(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """(N, 4, 4) row-vector matrices (Gf convention: translation in the last row)."""
    M = np.zeros((*rotations.shape[:-1], 4, 4))
    M[..., :3, :3] = np.swapaxes(unitquat_to_rotmat(rotations), -1, -2)
    M[..., 3, :3] = translations
    M[..., 3, 3] = 1.0
    return M


def usd_local_transforms(motion: SkeletalMotion, rest_orientations: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """UsdSkel joint-local rotations (F, J, 4) and translations (F, J, 3) of a motion.

    With oriented joint frames O (rest world orientations) a joint's local transform is
    rotation O_p^-1 q O_j and translation O_p^-1 offset; the root's is (q O_root, root position).
    """
    F, J = motion.frame_count, motion.joint_count
    O = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (J, 4)) if rest_orientations is None else rest_orientations
    parents = motion.parents
    Op_inv = unitquat_conjugate(O[np.maximum(parents, 0)])
    offsets = np.broadcast_to(motion.offsets(), (F, J, 3))
    rot = unitquat_multiply(Op_inv[None], unitquat_multiply(motion.local_rotations, O[None]))
    trans = unitquat_rotate(Op_inv[None], offsets)
    rot[:, 0] = unitquat_multiply(motion.local_rotations[:, 0], O[0][None])
    trans[:, 0] = motion.root_translation
    return rot, trans


def rig_prim_path(rig_name: str) -> str:
    """Path of a rig's SkelRoot in its retarget layer."""
    return f"/Take/Retarget_{_identifier(rig_name)}"


def write_rig_usd(
    path: str | Path,
    rig: Rig,
    motion: SkeletalMotion,
    provenance=None,
    *,
    start_time_code: float = 0.0,
    custom_data: Mapping[str, Any] | None = None,
) -> Path:
    """Write `motion` (on `rig`'s skeleton) and the rig's mesh as a UsdSkel layer, atomically.

    Args:
        path: the .usdc (or .usda) file.
        rig: the rig (its skeleton must be the motion's; its mesh, if any, is bound to it).
        motion: the retargeted motion, (F, J, 4) local rotations and (F, 3) root translation [m].
        provenance: `usd_out.stage.Provenance` recorded in customLayerData (a bare one if None).
        start_time_code: time code of the first frame (the take's first frame number).
        custom_data: plain data stored in the SkelRoot's customData["retarget"] (metrics, mapping).
    """
    path = Path(path)
    skeleton = rig.skeleton
    if skeleton.joint_names != motion.joint_names:
        raise ValueError(f"motion joints do not match rig {rig.name!r}")
    if motion.frame_count == 0:
        raise ValueError("a retarget layer needs at least one frame")
    F, J = motion.frame_count, motion.joint_count
    root_path = rig_prim_path(rig.name)
    paths = joint_paths(skeleton.joint_names, skeleton.parents)
    O = skeleton.rest_orientations
    O_arr = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (J, 4)) if O is None else O

    rest_rot, rest_trans = usd_local_transforms(SkeletalMotion.rest(skeleton, 1, motion.fps), O)
    rest_local = _matrices(rest_rot[0], rest_trans[0])
    bind_world = _matrices(O_arr, skeleton.rest_positions)
    rot, trans = usd_local_transforms(motion, O)
    provenance = provenance or Provenance(stage="retarget")

    with write_layer_stage(
        path, provenance, time_codes_per_second=motion.fps, start_time_code=start_time_code,
        end_time_code=start_time_code + F - 1, default_prim="Take",
    ) as stage:
        root = UsdSkel.Root.Define(stage, root_path)
        data = {"rig": rig.name, "rigSource": rig.source, "fps": motion.fps} | dict(custom_data or {})
        root.GetPrim().SetCustomData(_to_vt({"retarget": data}))

        skel = UsdSkel.Skeleton.Define(stage, f"{root_path}/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray(paths))
        skel.CreateJointNamesAttr(Vt.TokenArray(list(skeleton.joint_names)))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest_local))
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind_world))

        anim = UsdSkel.Animation.Define(stage, f"{root_path}/Animation")
        anim.CreateJointsAttr(Vt.TokenArray(paths))
        rot_attr = anim.CreateRotationsAttr()
        trans_attr = anim.CreateTranslationsAttr()
        anim.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16)))
        # Vt quaternion arrays are laid out (i, j, k, real) = xyzw, our order.
        rot32 = rot.astype(np.float32)
        trans32 = trans.astype(np.float32)
        for f in range(F):
            time = Usd.TimeCode(start_time_code + f)
            rot_attr.Set(Vt.QuatfArray.FromNumpy(rot32[f]), time)
            trans_attr.Set(Vt.Vec3fArray.FromNumpy(trans32[f]), time)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

        if rig.mesh is not None:
            _write_mesh(stage, root_path, skel, rig, motion)
    return path


def _write_mesh(stage, root_path: str, skel, rig: Rig, motion: SkeletalMotion) -> None:
    mesh_data = rig.mesh
    mesh = UsdGeom.Mesh.Define(stage, f"{root_path}/Mesh")
    points = mesh_data.points.astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(mesh_data.face_vertex_counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh_data.face_vertex_indices.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    # Extent over the whole take: the rest mesh's box grown by the farthest joint excursion.
    _, world = motion.world()
    lo = np.minimum(points.min(axis=0), world.reshape(-1, 3).min(axis=0) - 0.3)
    hi = np.maximum(points.max(axis=0), world.reshape(-1, 3).max(axis=0) + 0.3)
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack((lo, hi)).astype(np.float32)))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    k = mesh_data.influence_count
    binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(mesh_data.joint_indices.astype(np.int32).reshape(-1)))
    binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(mesh_data.joint_weights.astype(np.float32).reshape(-1)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
