"""User garments: reading .obj / .usd[a|c] meshes, unit detection and placement on the rest body.

OBJ files are parsed here; USD files are read by `usd_out.mesh.read_usd_mesh` (the first Mesh,
transforms baked in, Y-up, in file units).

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
from usd_out.mesh import read_usd_mesh

from . import mesh as meshops
from .garments import Garment, body_collision_mesh

__all__ = ["GARMENT_SUFFIXES", "UNIT_NAMES", "read_mesh_file", "detect_unit_scale", "check_user_garment", "place_on_body",
           "load_user_garment"]

GARMENT_SUFFIXES = (".obj", ".usd", ".usda", ".usdc")

_UNITS = ((1.0, "m"), (0.01, "cm"), (0.001, "mm"), (0.0254, "inch"))
"""Candidate file units, in order of preference, with their size in metres."""

UNIT_NAMES: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
"""`[simulate] garment_units` / `--garment-units` values besides "auto" (metres per unit)."""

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
        (vertices, faces), unit = _read_obj(path), None
    else:
        try:
            vertices, faces, unit = read_usd_mesh(path)
        except InputError as err:  # its message starts with the path: say what the file was for
            raise InputError(f"garment {err}") from None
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


def detect_unit_scale(vertices: np.ndarray, meters_per_unit: float | None = None, units: str = "auto") -> tuple[float, str]:
    """Metres per file unit and its name: `units` when not "auto" (m, cm, mm, in), else the
    file's own unit if given, else the first of m, cm, mm, inch that makes the mesh
    garment-sized. Raises InputError when none does, or when the given unit makes it no garment."""
    extent = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    if units != "auto":
        if units not in UNIT_NAMES:
            raise InputError(f"garment units {units!r}: expected auto, {', '.join(UNIT_NAMES)}")
        size = extent * UNIT_NAMES[units]
        if not _GARMENT_SIZE[0] <= size <= _GARMENT_SIZE[1]:
            raise InputError(f"is {extent:g} units across, {size:.3g} m read as {units} (--garment-units): "
                             f"not a garment between {_GARMENT_SIZE[0]} and {_GARMENT_SIZE[1]} m")
        return UNIT_NAMES[units], units
    if meters_per_unit is not None:
        return float(meters_per_unit), f"{meters_per_unit:g} m (from the file)"
    for scale, name in _UNITS:
        if _GARMENT_SIZE[0] <= extent * scale <= _GARMENT_SIZE[1]:
            return scale, name
    raise InputError(
        f"is {extent:g} units across: no unit (m, cm, mm, inch) makes that a garment "
        f"between {_GARMENT_SIZE[0]} and {_GARMENT_SIZE[1]} m (--garment-units to say which it is)"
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


def check_user_garment(path: str | Path, units: str = "auto") -> tuple[np.ndarray, np.ndarray, str]:
    """Read a garment file and decide its unit, before any stage runs: (vertices (N, 3) [m],
    faces (T, 3), the unit's name). Raises InputError naming the file (and the unit assumed)."""
    path = Path(path)
    vertices, faces, meters_per_unit = read_mesh_file(path)
    try:
        scale, unit = detect_unit_scale(vertices, meters_per_unit, units)
    except InputError as err:
        raise InputError(f"garment {path}: {err}") from None
    return vertices * scale, faces, unit


def load_user_garment(path: str | Path, model: BodyModel, betas=None, *, units: str = "auto") -> Garment:
    """A garment file read, converted to metres, cleaned and placed on the rest body."""
    path = Path(path)
    vertices, faces, unit = check_user_garment(path, units)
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
    return Garment(name=_safe_name(path.stem), vertices=placed, faces=faces, source=str(path), needs_fitting=True, unit=unit)


def _safe_name(stem: str) -> str:
    import re

    name = re.sub(r"[^A-Za-z0-9_]", "_", stem)
    return name if name[:1].isalpha() else f"garment_{name}"
