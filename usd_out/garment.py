"""The garment layer: the simulated garment as a UsdGeom.Mesh with time-sampled points, written and read.

Layout (`/Take` is the defaultPrim; time code k = output frame k, timeCodesPerSecond = the
simulation's output rate, start/end = the first/last frame):

    /Take/Garment               Mesh
        faceVertexCounts/Indices    the garment's triangles (uniform)
        points                      time-sampled (vertex_count,) [m]
        normals                     time-sampled, vertex interpolation (or subdivisionScheme "loop"
                                    when normals are not written; else "none")
        extent                      time-sampled bounds
        primvars:displayColor       constant colour
        customData                  {"garment": {name, source, vertexCount, outputFps, material: {...}}}

`read_garment_layer` reads this layout back, and also a garment layer authored elsewhere: the Mesh
at /Take/Garment when it has time-sampled points, else the first Mesh that has them (polygons
fan-triangulated, points scaled to metres by the stage's metersPerUnit).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol

import numpy as np

try:
    from pxr import Gf, Tf, UsdGeom, Vt
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline.core.config import SimulateConfig
from pipeline.core.errors import InputError
from pipeline.core.normals import vertex_normals

from .mesh import fan_triangulate
from .stage import Provenance, plain_data, open_layer_stage, write_layer_stage

__all__ = [
    "GARMENT_PRIM_PATH",
    "GarmentFrames",
    "GarmentLayer",
    "material_params",
    "write_garment_layer",
    "read_garment_layer",
    "read_garment_points",
    "read_static_points",
]

GARMENT_PRIM_PATH = "/Take/Garment"

_MATERIAL_KEYS = (
    "areal_density", "stretch_compliance", "shear_compliance", "bend_compliance", "damping",
    "air_drag", "friction", "thickness", "body_inflation",
)


class _GarmentMesh(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def source(self) -> str: ...

    @property
    def faces(self) -> np.ndarray: ...

    @property
    def vertex_count(self) -> int: ...


class GarmentFrames(Protocol):
    """What `write_garment_layer` writes (the simulate stage's `SimulatedGarment` is one).

    Attributes:
        garment: name, source, faces (T, 3) and vertex_count N of the garment.
        points: (K, N, 3) vertex positions per output frame [m].
        fps: output rate [Hz] (the layer's timeCodesPerSecond).
        frame_count: K.
        times: (K,) seconds of each frame after the first (frame k at time code start + times[k] * fps).
    """

    @property
    def garment(self) -> _GarmentMesh: ...

    @property
    def points(self) -> np.ndarray: ...

    @property
    def fps(self) -> float: ...

    @property
    def frame_count(self) -> int: ...

    @property
    def times(self) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class GarmentLayer:
    """A garment layer read back.

    Attributes:
        points: (K, N, 3) float32 vertex positions per time sample [m].
        faces: (T, 3) int64 triangles.
        time_codes: (K,) float64 time code of each sample.
        fps: the stage's timeCodesPerSecond.
        name: the mesh prim's name.
        custom_data: the prim's customData["garment"] as plain data ({} when absent).
    """

    points: np.ndarray
    faces: np.ndarray
    time_codes: np.ndarray
    fps: float
    name: str = "Garment"
    custom_data: dict[str, Any] = field(default_factory=dict)

    @property
    def times(self) -> np.ndarray:
        """(K,) seconds of each sample (time code / timeCodesPerSecond)."""
        return self.time_codes / self.fps


def material_params(config: SimulateConfig) -> dict[str, float]:
    """The fabric parameters of a simulation (customData of the garment prim)."""
    return {key: float(getattr(config, key)) for key in _MATERIAL_KEYS}


def write_garment_layer(
    path: str | Path,
    animation: GarmentFrames,
    config: SimulateConfig,
    *,
    provenance: Provenance | None = None,
    start_time_code: float = 0.0,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write `animation` to `path` (.usdc), atomically, and return the path.

    Args:
        animation: the garment and its (K, N, 3) points per output frame [m].
        config: the [simulate] section (normals on or off, the material recorded).
        provenance: recorded in customLayerData (None: one for the [simulate] section alone).
        start_time_code: time code of output frame 0 (frame k is at start + times[k] * fps).
        extra: more entries for the garment's customData.
    """
    if provenance is None:
        provenance = Provenance.for_config("simulate", {"simulate": config}, "")
    path = Path(path)
    garment = animation.garment
    frames = animation.frame_count
    faces = np.asarray(garment.faces, np.int32)
    # Rounded to microframes: the last sample sits on the motion's end, between two grid codes.
    codes = np.round(start_time_code + np.asarray(animation.times, np.float64) * animation.fps, 6)
    with write_layer_stage(
        path, provenance, time_codes_per_second=animation.fps, start_time_code=start_time_code,
        end_time_code=float(codes[-1]) if frames else start_time_code, default_prim="Take",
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
            time = float(codes[k])
            p = np.ascontiguousarray(animation.points[k], np.float32)
            points_attr.Set(Vt.Vec3fArray.FromNumpy(p), time)
            extent_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, p.min(0))), Gf.Vec3f(*map(float, p.max(0)))]), time)
            if normals_attr is not None:
                n = vertex_normals(p.astype(np.float64), faces).astype(np.float32)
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


def _sampled_mesh(stage) -> UsdGeom.Mesh | None:
    """The garment Mesh: the one at GARMENT_PRIM_PATH if its points are time-sampled, else the first that is."""
    prim = stage.GetPrimAtPath(GARMENT_PRIM_PATH)
    candidates = [prim] if prim and prim.IsA(UsdGeom.Mesh) else []
    candidates += [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    for candidate in candidates:
        mesh = UsdGeom.Mesh(candidate)
        if mesh.GetPointsAttr().GetNumTimeSamples() > 0:
            return mesh
    return None


def read_garment_layer(path: str | os.PathLike) -> GarmentLayer:
    """Read a garment layer (see the module docstring for which mesh is taken).

    Raises InputError (one line, naming the file) when the file is not a USD layer or has no mesh
    with time-sampled points.
    """
    path = Path(path)
    try:
        stage = open_layer_stage(path)
    except (OSError, Tf.ErrorException) as err:
        raise InputError(f"{path}: not a USD layer ({' '.join(str(err).split())[:200]})") from None
    mesh = _sampled_mesh(stage)
    if mesh is None:
        raise InputError(f"{path}: no mesh with time-sampled points")
    attr = mesh.GetPointsAttr()
    times = attr.GetTimeSamples()
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    if counts.sum() != len(indices):
        raise InputError(f"{path}: {mesh.GetPath()} has inconsistent faceVertexCounts and indices")
    points = np.stack([np.asarray(attr.Get(t), dtype=np.float32) for t in times])
    scale = float(UsdGeom.GetStageMetersPerUnit(stage) or 1.0)
    if scale != 1.0:
        # A garment layer authored in another unit (the pipeline writes metres).
        points *= scale
    prim = mesh.GetPrim()
    custom = plain_data(dict(prim.GetCustomData())).get("garment", {})
    return GarmentLayer(
        points=points,
        faces=fan_triangulate(counts, indices),
        time_codes=np.asarray(times, dtype=np.float64),
        fps=float(stage.GetTimeCodesPerSecond() or 24.0),
        name=prim.GetName(),
        custom_data=custom if isinstance(custom, dict) else {},
    )


def read_garment_points(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, float]:
    """Points (K, N, 3) float32 [m], faces (T, 3) int64 and timeCodesPerSecond of a garment layer."""
    layer = read_garment_layer(path)
    return layer.points, layer.faces, layer.fps


def read_static_points(path: str | os.PathLike) -> np.ndarray:
    """(P, 3) float64 points [m] of the first mesh or point set (any `UsdGeom.PointBased`) of a
    USD file, at its default time (a scan or point cloud used as a fit target)."""
    path = Path(path)
    try:
        stage = open_layer_stage(path)
    except (OSError, Tf.ErrorException) as err:
        raise InputError(f"{path}: not a USD layer ({' '.join(str(err).split())[:200]})") from None
    scale = float(UsdGeom.GetStageMetersPerUnit(stage) or 1.0)
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.PointBased):
            points = UsdGeom.PointBased(prim).GetPointsAttr().Get()
            if points is not None and len(points):
                return np.asarray(points, dtype=np.float64).reshape(-1, 3) * scale
    raise InputError(f"{path}: no mesh or points with positions")
