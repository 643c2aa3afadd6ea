"""The garment layer: the simulated garment as a UsdGeom.Mesh with time-sampled points.

Layout (`/Take` is the defaultPrim; time code k = output frame k, timeCodesPerSecond = the
simulation's output rate, start/end = the first/last frame):

    /Take/Garment               Mesh
        faceVertexCounts/Indices    the garment's triangles (uniform)
        points                      time-sampled (vertex_count,) [m]
        normals                     time-sampled, vertex interpolation (or subdivisionScheme "loop"
                                    when normals are not written; else "none")
        extent                      time-sampled bounds
        primvars:displayColor       constant colour
        customData                  {"garment": {name, source, vertexCount, material: {...}}}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pipeline.core.config import SimulateConfig

from .driver import GarmentAnimation

__all__ = ["GARMENT_PRIM_PATH", "write_garment_layer", "read_garment_points", "material_params"]

GARMENT_PRIM_PATH = "/Take/Garment"

_MATERIAL_KEYS = (
    "areal_density", "stretch_compliance", "shear_compliance", "bend_compliance", "damping",
    "friction", "thickness", "body_inflation",
)


def material_params(config: SimulateConfig) -> dict[str, float]:
    """The fabric parameters of a simulation (customData of the garment prim)."""
    return {key: float(getattr(config, key)) for key in _MATERIAL_KEYS}


def _vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v0, v1, v2 = (points[faces[:, k]] for k in range(3))
    fn = np.cross(v1 - v0, v2 - v0)
    n = np.zeros_like(points)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def write_garment_layer(
    path: str | Path,
    animation: GarmentAnimation,
    config: SimulateConfig,
    *,
    provenance: Any = None,
    start_time_code: float = 0.0,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write `animation` to `path` (.usdc), atomically, and return the path.

    Args:
        provenance: a `usd_out.stage.Provenance` (None: one for the [simulate] section alone).
        start_time_code: time code of output frame 0 (frame k is at start + k).
        extra: more entries for the garment's customData.
    """
    from pxr import Gf, Sdf, UsdGeom, Vt

    from usd_out.stage import Provenance, write_layer_stage

    if provenance is None:
        provenance = Provenance.for_config("simulate", {"simulate": config}, "")
    path = Path(path)
    garment = animation.garment
    frames = animation.frame_count
    faces = np.asarray(garment.faces, np.int32)
    with write_layer_stage(
        path, provenance, time_codes_per_second=animation.fps, start_time_code=start_time_code,
        end_time_code=start_time_code + max(frames - 1, 0), default_prim="Take",
    ) as stage:
        mesh = UsdGeom.Mesh.Define(stage, GARMENT_PRIM_PATH)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(faces.ravel().tolist()))
        mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        mesh.CreateDoubleSidedAttr(True)
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none if config.write_normals else UsdGeom.Tokens.loop)
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(0.25, 0.4, 0.8)]))
        points_attr = mesh.CreatePointsAttr()
        extent_attr = mesh.CreateExtentAttr()
        normals_attr = None
        if config.write_normals:
            normals_attr = mesh.CreateNormalsAttr()
            mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        for k in range(frames):
            time = start_time_code + k
            p = np.ascontiguousarray(animation.points[k], np.float32)
            points_attr.Set(Vt.Vec3fArray.FromNumpy(p), time)
            extent_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, p.min(0))), Gf.Vec3f(*map(float, p.max(0)))]), time)
            if normals_attr is not None:
                n = _vertex_normals(p.astype(np.float64), faces).astype(np.float32)
                normals_attr.Set(Vt.Vec3fArray.FromNumpy(n), time)
        data = {
            "name": garment.name,
            "source": garment.source,
            "vertexCount": int(garment.vertex_count),
            "outputFps": float(animation.fps),
            "material": material_params(config),
        }
        data.update(dict(extra or {}))
        mesh.GetPrim().SetCustomDataByKey("garment", data)
        stage.GetRootLayer().documentation = f"Garment {garment.name} simulated by the pipeline's simulate stage"
    return path


def read_garment_points(path: str | Path) -> tuple[np.ndarray, np.ndarray, float]:
    """Points (K, N, 3) float32, faces (T, 3) and timeCodesPerSecond of a garment layer."""
    from pxr import UsdGeom

    from usd_out.stage import open_layer_stage

    stage = open_layer_stage(path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(GARMENT_PRIM_PATH))
    attr = mesh.GetPointsAttr()
    times = attr.GetTimeSamples()
    points = np.stack([np.asarray(attr.Get(t), np.float32) for t in times]) if times else np.zeros((0, 0, 3), np.float32)
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
    return points, faces, float(stage.GetTimeCodesPerSecond())
