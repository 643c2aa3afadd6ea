"""User garments: reading .obj / .usd[a|c] meshes, unit detection and placement on the rest body.

Placement scales the file to metres (USD `metersPerUnit` where authored, else the unit that gives
a garment-sized mesh: m, cm, mm or inch), centres it on the torso, puts its top at the body's
shoulder line and widens it where its torso part is narrower than the body's. Overlaps left after
that are resolved by the stage's fitting pre-simulation (`Garment.needs_fitting`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.errors import InputError

from . import mesh as meshops
from .garments import Garment, body_collision_mesh

__all__ = ["GARMENT_SUFFIXES", "read_mesh_file", "detect_unit_scale", "place_on_body", "load_user_garment"]

GARMENT_SUFFIXES = (".obj", ".usd", ".usda", ".usdc")

_UNITS = ((1.0, "m"), (0.01, "cm"), (0.001, "mm"), (0.0254, "inch"))
"""Candidate file units, in order of preference, with their size in metres."""

_GARMENT_SIZE = (0.25, 2.5)
"""Plausible largest extent [m] of a garment's bounding box."""


def read_mesh_file(path: str | Path) -> tuple[np.ndarray, np.ndarray, float | None]:
    """Read a triangle mesh: (vertices (N, 3) in file units, Y-up; faces (T, 3); metres per unit
    when the file says so, else None). Polygons are fan-triangulated. Raises InputError."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in GARMENT_SUFFIXES:
        raise InputError(f"garment {path}: unsupported file type {path.suffix!r}; use one of {', '.join(GARMENT_SUFFIXES)}")
    if not path.is_file():
        raise InputError(f"garment {path}: no such file")
    if suffix == ".obj":
        vertices, faces, unit = _read_obj(path), None, None
        vertices, faces = vertices
    else:
        vertices, faces, unit = _read_usd(path)
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError(f"garment {path}: no mesh with vertices and faces in the file")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"garment {path}: non-finite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"garment {path}: a face refers to vertex {int(faces.max()) + 1} of {len(vertices)}")
    return vertices, faces, unit


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    vertices: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    try:
        text = path.read_text(errors="strict")
    except UnicodeDecodeError:
        raise InputError(f"garment {path}: not a text OBJ file") from None
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                vertices.append([float(parts[1]), float(parts[2]), float(parts[3])])
            elif parts[0] == "f":
                ids = []
                for token in parts[1:]:
                    i = int(token.split("/")[0])
                    ids.append(i - 1 if i > 0 else len(vertices) + i)
                if len(ids) < 3:
                    raise ValueError("a face needs three vertices")
                for k in range(1, len(ids) - 1):
                    faces.append((ids[0], ids[k], ids[k + 1]))
        except (ValueError, IndexError) as err:
            raise InputError(f"garment {path}: line {number} is not valid OBJ ({err}): {line.strip()[:60]!r}") from None
    return np.array(vertices, np.float64).reshape(-1, 3), np.array(faces, np.int64).reshape(-1, 3)


def _read_usd(path: Path) -> tuple[np.ndarray, np.ndarray, float | None]:
    from pxr import Tf, Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as err:
        raise InputError(f"garment {path}: USD cannot open it ({' '.join(str(err).split())[:200]})") from None
    if stage is None:
        raise InputError(f"garment {path}: USD cannot open it")
    mesh_prim = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)), None)
    if mesh_prim is None:
        raise InputError(f"garment {path}: the stage has no UsdGeom.Mesh")
    mesh = UsdGeom.Mesh(mesh_prim)
    time = Usd.TimeCode.EarliestTime()
    points = np.array(mesh.GetPointsAttr().Get(time) or [], np.float64).reshape(-1, 3)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int64)
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int64)
    if counts.sum() != len(indices):
        raise InputError(f"garment {path}: {mesh_prim.GetPath()} has inconsistent faceVertexCounts and indices")
    xform = np.array(UsdGeom.Xformable(mesh_prim).ComputeLocalToWorldTransform(time), np.float64)
    if len(points):
        points = points @ xform[:3, :3] + xform[3, :3]  # USD matrices act on row vectors
    faces = []
    start = 0
    for c in counts:
        poly = indices[start:start + c]
        faces.extend((poly[0], poly[k], poly[k + 1]) for k in range(1, c - 1))
        start += c
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        points = points[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])  # Z-up -> Y-up, keeping handedness
    unit = UsdGeom.GetStageMetersPerUnit(stage) if stage.HasAuthoredMetadata("metersPerUnit") else None
    return points, np.array(faces, np.int64).reshape(-1, 3), unit


def detect_unit_scale(vertices: np.ndarray, meters_per_unit: float | None = None) -> tuple[float, str]:
    """Metres per file unit and its name: the file's own unit if given, else the first of m, cm,
    mm, inch that makes the mesh garment-sized. Raises InputError when none does."""
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    if meters_per_unit is not None:
        return float(meters_per_unit), f"{meters_per_unit:g} m (from the file)"
    for scale, name in _UNITS:
        if _GARMENT_SIZE[0] <= extent * scale <= _GARMENT_SIZE[1]:
            return scale, name
    raise InputError(
        f"garment is {extent:g} units across: no unit (m, cm, mm, inch) makes that a garment "
        f"between {_GARMENT_SIZE[0]} and {_GARMENT_SIZE[1]} m"
    )


def place_on_body(vertices: np.ndarray, model: BodyModel, betas=None, *, clearance: float = 0.015) -> np.ndarray:
    """Move a garment (N, 3) [m] onto the rest body: centred on the torso, its top at the shoulder
    line, widened (at most 30 %) where its torso part is narrower than the body plus clearance."""
    _, _, body = body_collision_mesh(model, betas)
    joints = model.rest_joints(None if betas is None else np.asarray(betas))
    pelvis, neck = joints[0], joints[12]
    torso_band = (body[:, 1] > pelvis[1]) & (body[:, 1] < 0.5 * (pelvis[1] + neck[1]) + 0.1) & (np.abs(body[:, 0]) < 0.2)
    torso = body[torso_band]
    shoulder_band = (np.abs(body[:, 0]) > 0.06) & (np.abs(body[:, 0]) < 0.11) & (np.abs(body[:, 2] - neck[2]) < 0.12) & (body[:, 1] < neck[1])
    top = float(body[shoulder_band, 1].max()) + clearance
    out = vertices.copy()
    out[:, 1] += top - out[:, 1].max()
    # centre horizontally on the torso (garment centre = that of its torso band)
    height = out[:, 1].max() - out[:, 1].min()
    band = (out[:, 1] < out[:, 1].max() - 0.35 * height) & (out[:, 1] > out[:, 1].min() + 0.1 * height)
    if band.sum() < 10:
        band = np.ones(len(out), bool)
    centre = 0.5 * (out[band].min(0) + out[band].max(0))
    target = 0.5 * (torso.min(0) + torso.max(0))
    out[:, [0, 2]] += (target - centre)[[0, 2]]
    # widen where needed
    need = np.ptp(torso, axis=0) + 2 * clearance
    have = np.maximum(np.ptp(out[band], axis=0), 1e-6)
    for axis in (0, 2):
        factor = float(np.clip(need[axis] / have[axis], 1.0, 1.3))
        out[:, axis] = target[axis] + (out[:, axis] - target[axis]) * factor
    return out


def load_user_garment(path: str | Path, model: BodyModel, betas=None) -> Garment:
    """A garment file read, converted to metres, cleaned and placed on the rest body."""
    path = Path(path)
    vertices, faces, unit = read_mesh_file(path)
    try:
        scale, _ = detect_unit_scale(vertices, unit)
    except InputError as err:
        raise InputError(f"garment {path}: {err}") from None
    vertices = vertices * scale
    area = meshops.triangle_areas(vertices, faces)
    faces = faces[(area > 1e-12) & (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    if len(faces) == 0:
        raise InputError(f"garment {path}: every face is degenerate")
    vertices, faces = meshops.remove_unreferenced(vertices, faces)
    if len(vertices) < 10:
        raise InputError(f"garment {path}: only {len(vertices)} vertices; not a garment")
    edges = meshops.unique_edges(faces)
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    if lengths.min() < 1e-5:
        raise InputError(f"garment {path}: has edges shorter than 0.01 mm (duplicated vertices?); weld it first")
    placed = place_on_body(vertices, model, betas)
    return Garment(name=_safe_name(path.stem), vertices=placed, faces=faces, source=str(path), needs_fitting=True)


def _safe_name(stem: str) -> str:
    import re

    name = re.sub(r"[^A-Za-z0-9_]", "_", stem)
    return name if name[:1].isalpha() else f"garment_{name}"
