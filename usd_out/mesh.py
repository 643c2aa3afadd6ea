"""A triangle mesh read from someone else's USD file (a user's garment), and fan triangulation.

What is read (any prim layout; the file is not one the pipeline wrote):

    <any path>/<Mesh>           the first UsdGeom.Mesh in traversal order
        points                  at the earliest time code (the default value when not sampled)
        faceVertexCounts / faceVertexIndices    polygons, fan-triangulated
        (ancestors' xformOps)   baked in: the points come back in world space
    stage metadata              upAxis (Z-up is turned to Y-up), metersPerUnit (reported, not applied)

The points stay in the file's units: the caller decides the unit (`metersPerUnit` where authored,
else a guess from the size), so a file without the metadata is not silently taken as metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

try:
    from pxr import Tf, Usd, UsdGeom
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline.core.errors import InputError

__all__ = ["read_usd_mesh", "fan_triangulate"]


def fan_triangulate(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Triangles (T, 3) int64 of polygons given by vertex counts (P,) and flat indices (sum of counts,).

    Each polygon becomes a fan around its first vertex; polygons with fewer than three vertices
    give no triangle.
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if counts.size and np.all(counts == 3):
        return indices.reshape(-1, 3)
    faces = []
    start = 0
    for n in counts.tolist():
        poly = indices[start:start + n]
        faces.extend((poly[0], poly[k], poly[k + 1]) for k in range(1, n - 1))
        start += n
    return np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def read_usd_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray, float | None]:
    """The first mesh of a USD file: vertices (N, 3) float64 in file units, world space, Y-up;
    faces (T, 3) int64; metres per unit when the file authors it, else None.

    Raises InputError (its message starts with the path) when USD cannot open the file, it has
    no mesh, or the mesh's face counts and indices disagree.
    """
    path = Path(path)
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as err:
        raise InputError(f"{path}: USD cannot open it ({' '.join(str(err).split())[:200]})") from None
    if stage is None:
        raise InputError(f"{path}: USD cannot open it")
    mesh_prim = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)), None)
    if mesh_prim is None:
        raise InputError(f"{path}: the stage has no UsdGeom.Mesh")
    mesh = UsdGeom.Mesh(mesh_prim)
    time = Usd.TimeCode.EarliestTime()
    points = np.array(mesh.GetPointsAttr().Get(time) or [], np.float64).reshape(-1, 3)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int64)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int64)
    if counts.sum() != len(indices):
        raise InputError(f"{path}: {mesh_prim.GetPath()} has inconsistent faceVertexCounts and indices")
    xform = np.array(UsdGeom.Xformable(mesh_prim).ComputeLocalToWorldTransform(time), np.float64)
    if len(points):
        points = points @ xform[:3, :3] + xform[3, :3]  # USD matrices act on row vectors
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        points = points[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])  # Z-up -> Y-up, keeping handedness
    unit = UsdGeom.GetStageMetersPerUnit(stage) if stage.HasAuthoredMetadata("metersPerUnit") else None
    return points, fan_triangulate(counts, indices), unit
