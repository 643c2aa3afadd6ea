"""UsdSkel rigs and motions read from .usd/.usda/.usdc/.usdz files, and the full `--rig` loader.

What is read (any prim layout; the first Skeleton is taken unless a path is given):

    <SkelRoot>                      SkelRoot (optional: without one no mesh is read)
        <Skeleton>                  Skeleton: joints (paths, one root, listed first), jointNames
                                    (optional: the rig's own names, else the joint paths' leaves),
                                    bindTransforms (world) and/or restTransforms (local);
                                    skel:animationSource -> a SkelAnimation (motions only)
        <Mesh> ...                  Mesh with SkelBindingAPI: primvars:skel:jointIndices /
                                    jointWeights (vertex or constant), optional skel:joints (the
                                    mesh's own joint order), primvars:skel:geomBindTransform

The rest pose is the bind pose when bindTransforms are authored (the mesh is modelled in it), else
the rest transforms. Joint orientations are kept as `rest_orientations`; positions are converted to
metres (stage metersPerUnit) and to Y-up. Every skinned Mesh bound to the skeleton is merged into
one `RigMesh`. A retarget layer (`usd_out.retarget`) reads back as a rig and a motion.

`load_rig` is `pipeline.core.rig.rig.load_rig` with `read_usd_rig` added for the USD suffixes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

try:
    from pxr import Tf, Usd, UsdGeom, UsdSkel
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline.core.errors import InputError
from pipeline.core.rig.motion import Skeleton, SkeletalMotion, world_to_local_rotations
from pipeline.core.rig.quat import rotmat_to_unitquat, unitquat_conjugate, unitquat_multiply, unitquat_normalize
from pipeline.core.rig.rig import RIG_FILE_READERS, Rig, RigMesh, rig_label
from pipeline.core.rig.rig import load_rig as _load_core_rig
from pipeline.core.rig.rig import rig_reader as _core_rig_reader

__all__ = ["USD_SUFFIXES", "read_usd_rig", "read_usd_motion", "load_rig", "rig_reader"]

USD_SUFFIXES: tuple[str, ...] = (".usd", ".usda", ".usdc", ".usdz")
"""File suffixes read as UsdSkel rigs / motions."""

_Z_UP_TO_OURS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _open(path: Path):
    if not path.is_file():
        raise InputError(f"{path}: USD file not found")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as err:
        first = str(err).strip().splitlines()[-1] if str(err).strip() else "unreadable"
        raise InputError(f"{path}: cannot open as USD ({first[:160]})") from None
    if stage is None:
        raise InputError(f"{path}: cannot open as USD")
    return stage


class _Frame:
    """Stage units/up axis -> metres, Y-up."""

    def __init__(self, stage):
        self.scale = float(UsdGeom.GetStageMetersPerUnit(stage)) or 1.0
        self.C = _Z_UP_TO_OURS if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else np.eye(3)

    def points(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, dtype=np.float64) @ self.C.T) * self.scale

    def rotations(self, R: np.ndarray) -> np.ndarray:
        return self.C @ R @ self.C.T


def _decompose(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-vector (Gf) matrices (..., 4, 4) -> column-vector rotations (..., 3, 3) without scale, translations."""
    A = np.swapaxes(M[..., :3, :3], -1, -2)
    U, _, Vt = np.linalg.svd(A)
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if np.any(flip):
        U[flip, :, -1] *= -1
        R = U @ Vt
    return R, M[..., 3, :3]


def _find_skeleton(stage, path: Path, skeleton_path: str | None):
    if skeleton_path:
        prim = stage.GetPrimAtPath(skeleton_path)
        if not prim or not prim.IsA(UsdSkel.Skeleton):
            raise InputError(f"{path}: no UsdSkel Skeleton at {skeleton_path}")
        return UsdSkel.Skeleton(prim)
    skeletons = [UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    if not skeletons:
        raise InputError(f"{path}: no UsdSkel Skeleton prim (a rig needs a Skeleton with joints)")
    return skeletons[0]


def _skeleton_arrays(stage, skel, path: Path):
    """Names, parents, world rest rotations (J,3,3) and positions (J,3) in stage units."""
    joints = skel.GetJointsAttr().Get()
    if not joints:
        raise InputError(f"{path}: Skeleton {skel.GetPath()} has no joints")
    topology = UsdSkel.Topology(joints)
    ok, reason = topology.Validate()
    if not ok:
        raise InputError(f"{path}: Skeleton {skel.GetPath()}: bad joint hierarchy ({reason.strip()})")
    parents = np.array(topology.GetParentIndices(), dtype=np.int64)
    if (parents < 0).sum() != 1 or parents[0] != -1:
        raise InputError(f"{path}: Skeleton {skel.GetPath()} must have exactly one root joint, listed first")
    names_attr = skel.GetJointNamesAttr().Get()
    names = [str(n) for n in names_attr] if names_attr and len(names_attr) == len(joints) else [str(j).split("/")[-1] for j in joints]
    if len(set(names)) != len(names):
        names = [str(j) for j in joints]
    J = len(joints)
    bind = skel.GetBindTransformsAttr().Get()
    rest = skel.GetRestTransformsAttr().Get()
    if bind and len(bind) == J:
        M = np.array(bind, dtype=np.float64)
    elif rest and len(rest) == J:
        local = np.array(rest, dtype=np.float64)
        M = np.empty_like(local)
        for j in range(J):
            M[j] = local[j] if parents[j] < 0 else local[j] @ M[parents[j]]
        to_world = np.array(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
        M = M @ to_world
    else:
        raise InputError(f"{path}: Skeleton {skel.GetPath()} has neither bindTransforms nor restTransforms for its {J} joints")
    if not np.all(np.isfinite(M)):
        raise InputError(f"{path}: Skeleton {skel.GetPath()} has non-finite transforms")
    R, t = _decompose(M)
    return names, parents, R, t


def _open_skeleton(path: Path, skeleton_path: str | None):
    """(stage, frame conversion, Skeleton, names, parents, rest rotations, rest translations)."""
    stage = _open(path)
    skel = _find_skeleton(stage, path, skeleton_path)
    return (stage, _Frame(stage), skel, *_skeleton_arrays(stage, skel, path))


def read_usd_rig(path: str | Path, *, skeleton_path: str | None = None) -> Rig:
    """A rig from a UsdSkel file: the first Skeleton (or `skeleton_path`) and its skinned meshes."""
    path = Path(path)
    stage, frame, skel, names, parents, R, t = _open_skeleton(path, skeleton_path)
    rest_positions = frame.points(t)
    orientations = rotmat_to_unitquat(frame.rotations(R))
    if np.all(np.abs(orientations[:, :3]) < 1e-7):
        orientations = None
    label = rig_label(path)
    skeleton = Skeleton(joint_names=tuple(names), parents=parents, rest_positions=rest_positions, rest_orientations=orientations, name=label)
    mesh = _skinned_mesh(stage, skel, frame, path)
    return Rig(name=label, skeleton=skeleton, mesh=mesh, source=str(path))


def _skinned_mesh(stage, skel, frame: _Frame, path: Path) -> RigMesh | None:
    root = UsdSkel.Root.Find(skel.GetPrim())
    if not root:
        return None
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    binding = next((b for b in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate) if b.GetSkeleton().GetPrim() == skel.GetPrim()), None)
    if binding is None:
        return None
    skel_joints = [str(j) for j in skel.GetJointsAttr().Get()]
    parts = []
    for query in binding.GetSkinningTargets():
        prim = query.GetPrim()
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        points = np.array(mesh.GetPointsAttr().Get() or [], dtype=np.float64)
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int32)
        indices = np.array(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int32)
        influences = query.ComputeJointInfluences()
        if not points.size or not influences:
            continue
        joint_ids, weights = influences
        k = query.GetNumInfluencesPerComponent()
        joint_ids = np.array(joint_ids, dtype=np.int64).reshape(-1, k)
        weights = np.array(weights, dtype=np.float64).reshape(-1, k)
        order = query.GetJointOrder()
        if order:
            lookup = {j: i for i, j in enumerate(skel_joints)}
            missing = [str(j) for j in order if str(j) not in lookup]
            if missing:
                raise InputError(f"{path}: mesh {prim.GetPath()} refers to joints not in the skeleton: {', '.join(missing[:5])}")
            remap = np.array([lookup[str(j)] for j in order], dtype=np.int64)
            joint_ids = remap[joint_ids]
        if query.GetInterpolation() == UsdGeom.Tokens.constant:
            joint_ids = np.repeat(joint_ids, len(points), axis=0)
            weights = np.repeat(weights, len(points), axis=0)
        if len(joint_ids) != len(points):
            raise InputError(f"{path}: mesh {prim.GetPath()} has {len(joint_ids)} skin influences for {len(points)} points")
        bind = np.array(query.GetGeomBindTransform(), dtype=np.float64)
        world = np.concatenate((points, np.ones((len(points), 1))), axis=1) @ bind
        parts.append((frame.points(world[:, :3]), counts, indices, joint_ids, weights, prim.GetName()))
    if not parts:
        return None
    k = max(p[3].shape[1] for p in parts)
    all_points, all_counts, all_indices, all_j, all_w = [], [], [], [], []
    base = 0
    for points, counts, indices, joint_ids, weights, _ in parts:
        pad = k - joint_ids.shape[1]
        all_points.append(points)
        all_counts.append(counts)
        all_indices.append(indices + base)
        all_j.append(np.pad(joint_ids, ((0, 0), (0, pad))))
        all_w.append(np.pad(weights, ((0, 0), (0, pad))))
        base += len(points)
    weights = np.concatenate(all_w)
    total = weights.sum(axis=1, keepdims=True)
    weights = np.where(total > 0, weights / np.where(total > 0, total, 1.0), 0.0)
    return RigMesh(
        points=np.concatenate(all_points),
        face_vertex_counts=np.concatenate(all_counts),
        face_vertex_indices=np.concatenate(all_indices),
        joint_indices=np.concatenate(all_j).astype(np.int32),
        joint_weights=weights.astype(np.float32),
        name=parts[0][5] if len(parts) == 1 else "meshes",
    )


def read_usd_motion(path: str | Path, *, skeleton_path: str | None = None) -> SkeletalMotion:
    """The animation of a UsdSkel Skeleton (its bound SkelAnimation) as a SkeletalMotion.

    Frames are the animation's time samples (or the single default pose); fps = the stage's
    timeCodesPerSecond.
    """
    path = Path(path)
    stage, frame, skel, names, parents, R_rest, t_rest = _open_skeleton(path, skeleton_path)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root.Find(skel.GetPrim())
    if root:
        cache.Populate(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(skel)
    if not query or not query.GetAnimQuery():
        raise InputError(f"{path}: Skeleton {skel.GetPath()} has no SkelAnimation bound (skel:animationSource)")
    times = list(query.GetAnimQuery().GetJointTransformTimeSamples()) or [Usd.TimeCode.Default().GetValue()]
    worlds = []
    for time in times:
        xf = UsdGeom.XformCache(time)
        worlds.append(np.array(query.ComputeJointWorldTransforms(xf), dtype=np.float64))
    M = np.stack(worlds)
    R, t = _decompose(M)
    O = rotmat_to_unitquat(frame.rotations(R_rest))
    G = unitquat_multiply(rotmat_to_unitquat(frame.rotations(R)), unitquat_conjugate(O)[None])
    local = world_to_local_rotations(parents, unitquat_normalize(G))
    orientations = None if np.all(np.abs(O[:, :3]) < 1e-7) else O
    fps = float(stage.GetTimeCodesPerSecond()) or 24.0
    return SkeletalMotion(
        joint_names=tuple(names),
        parents=parents,
        rest_positions=frame.points(t_rest),
        local_rotations=local,
        root_translation=frame.points(t[:, 0]),
        fps=fps,
        rest_orientations=orientations,
        name=rig_label(path),
    )


# One reader for all four suffixes: the loader's "unknown rig" message names each reader once
# by its first suffix ("a .bvh / .usd file").
_READERS = {**RIG_FILE_READERS, **{suffix: read_usd_rig for suffix in USD_SUFFIXES}}


def load_rig(spec: str | Path, *, body_model=None) -> Rig:
    """A rig by built-in name ("anny", "body") or file (.bvh, .usd, .usda, .usdc, .usdz).

    Raises InputError for an unknown name, an unsupported file type or a bad file.
    """
    return _load_core_rig(spec, body_model=body_model, readers=_READERS)


def rig_reader(spec: str | Path):
    """`pipeline.core.rig.rig.rig_reader` with the USD readers: None for a built-in rig, else the
    reader of the file's suffix; InputError for an unknown name or file type (nothing is read)."""
    return _core_rig_reader(spec, _READERS)
