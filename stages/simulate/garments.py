"""Garments: built-in ones generated from the body model itself, and the Garment container.

A built-in garment is cut out of the (shaped) rest body mesh along smooth scalar fields - a hem
plane, a neck ellipse, a plane across each sleeve - so its boundaries are clean loops, moved
outward along the body normals by the ease, smoothed, pushed clear of the collision body and
remeshed to an even triangle size with the requested vertex count.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.errors import InputError
from pipeline.core.normals import vertex_normals

from . import mesh as meshops
from .remesh import remesh_to_vertex_count

__all__ = ["Garment", "GarmentSpec", "BUILTIN_GARMENTS", "build_builtin_garment", "body_collision_mesh", "offset_garment"]


@dataclass(frozen=True, eq=False)
class Garment:
    """A garment mesh in the body's rest frame.

    Attributes:
        name: built-in name or the file stem.
        vertices: (N, 3) rest positions on the rest body [m], the cloth's rest shape.
        faces: (T, 3) int64 triangles, counter-clockwise seen from outside.
        source: "builtin:<name>" or the file path it came from.
        needs_fitting: True for user garments: the stage resolves overlaps with the body in a
            short pre-simulation (the body grows from its bones) before the regular pre-roll.
        unit: the unit a user file was read in ("cm", "inch", "0.01 m (from the file)"; "m").
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    source: str
    needs_fitting: bool = False
    unit: str = "m"

    @property
    def vertex_count(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def area(self) -> float:
        """Total rest area [m^2]."""
        return float(meshops.triangle_areas(self.vertices, self.faces).sum())


def offset_garment(garment: Garment, offset: float) -> Garment:
    """The garment moved `offset` metres along its rest vertex normals (positive = looser): a
    size change with the same mesh (`[simulate] garment_offset`)."""
    if offset == 0.0:
        return garment
    normals = vertex_normals(garment.vertices.astype(np.float64), garment.faces)
    return dataclasses.replace(garment, vertices=garment.vertices + offset * normals)


@dataclass(frozen=True, kw_only=True)
class GarmentSpec:
    """Where a built-in garment is cut from the body (lengths in metres, relative to joints).

    Attributes:
        hem_below_pelvis: the hem plane lies this far below the pelvis joint.
        sleeve: sleeve end as a fraction of the upper arm (shoulder -> elbow), or None for a
            sleeve down the forearm ending `cuff_above_wrist` before the wrist.
        cuff_above_wrist: see `sleeve`.
        neck_half_width, neck_front, neck_back: half axes of the neck ellipse (x, +z, -z)
            around the neck joint, seen from above.
    """

    hem_below_pelvis: float
    sleeve: float | None
    cuff_above_wrist: float = 0.04
    neck_half_width: float = 0.085
    neck_front: float = 0.085
    neck_back: float = 0.055


BUILTIN_GARMENTS: dict[str, GarmentSpec] = {
    "tshirt": GarmentSpec(hem_below_pelvis=0.06, sleeve=0.5),
    "longsleeve": GarmentSpec(hem_below_pelvis=0.06, sleeve=None),
    "tanktop": GarmentSpec(hem_below_pelvis=0.06, sleeve=0.0, neck_half_width=0.075, neck_front=0.1),
}
"""The built-in garments by name."""

# SMPL joint ids used below
_PELVIS, _SPINE2, _NECK = 0, 6, 12
_ARMS = {"left": (16, 18, 20, 22), "right": (17, 19, 21, 23)}


def body_collision_mesh(model: BodyModel, betas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The body's largest connected component (eyes etc. dropped) in the rest pose.

    Returns:
        vertex_ids (M,) ids into the model's vertices, faces (F', 3) indexing those M vertices,
        rest vertices (M, 3) [m] for `betas` (None = mean shape).
    """
    labels = meshops.connected_components(model.faces, model.vertex_count)
    main = np.bincount(labels[model.faces[:, 0]]).argmax()
    face_mask = labels[model.faces[:, 0]] == main
    vertex_ids = np.nonzero(labels == main)[0]
    remap = np.full(model.vertex_count, -1, np.int64)
    remap[vertex_ids] = np.arange(len(vertex_ids))
    rest = model.v_template if betas is None else model.shaped_vertices(np.asarray(betas))
    return vertex_ids, remap[model.faces[face_mask]], rest[vertex_ids]


def _arm_fields(model: BodyModel, rest: np.ndarray, joints: np.ndarray, spec: GarmentSpec, weights: np.ndarray):
    """Scalar fields (> 0 = cut away) that end each sleeve."""
    fields = []
    for side, (shoulder, elbow, wrist, hand) in _ARMS.items():
        arm_weight = weights[:, [shoulder, elbow, wrist, hand]].sum(1)
        if spec.sleeve is not None:
            axis = joints[elbow] - joints[shoulder]
            length = np.linalg.norm(axis)
            t = (rest - joints[shoulder]) @ (axis / length) / length
            along = (t - spec.sleeve) * length
        else:
            axis = joints[wrist] - joints[elbow]
            length = np.linalg.norm(axis)
            along = (rest - joints[wrist]) @ (axis / length) + spec.cuff_above_wrist
        # cut only where the arm dominates the skinning, never across the torso side
        fields.append(np.minimum(along, (arm_weight - 0.6) * 0.2))
    return fields


def build_builtin_garment(
    name: str,
    model: BodyModel,
    betas: np.ndarray | None = None,
    *,
    vertex_count: int = 4000,
    ease: float = 0.02,
    clearance: float = 0.015,
    remesh_iterations: int = 6,
    cache_dir: str | Path | None = None,
) -> Garment:
    """Generate a built-in garment on the rest body (or read it from `cache_dir`).

    Args:
        name: one of BUILTIN_GARMENTS.
        model, betas: the body and its shape coefficients (None = mean shape).
        vertex_count: requested vertex count (the result is within a few percent).
        ease: distance [m] of the garment from the skin before draping.
        clearance: minimum distance [m] from the skin after smoothing (keep it above the
            collision body's inflation plus the cloth thickness).
        remesh_iterations: isotropic remeshing rounds.
        cache_dir: folder of built garments (`garment_cache`); None builds every time. With a
            cache the garment is built for the betas rounded to `garment_cache.BETA_DECIMALS`.
    """
    spec = BUILTIN_GARMENTS.get(name)
    if spec is None:
        raise InputError(f"unknown built-in garment {name!r}; choose one of {', '.join(BUILTIN_GARMENTS)} or a .obj/.usd path")
    if vertex_count < 100:
        raise InputError(f"simulate.garment_vertices = {vertex_count}: need at least 100 vertices")
    options = dict(vertex_count=int(vertex_count), ease=float(ease), clearance=float(clearance),
                   remesh_iterations=int(remesh_iterations))
    if cache_dir is None:
        vertices, faces = _generate(spec, model, betas, **options)
        return Garment(name=name, vertices=vertices, faces=faces, source=f"builtin:{name}")
    from . import garment_cache

    key = garment_cache.garment_cache_key(name, model, betas, **options)
    cached = garment_cache.load_cached_garment(cache_dir, key)
    if cached is None:
        cached = _generate(spec, model, garment_cache.rounded_betas(betas), **options)
        garment_cache.store_garment(cache_dir, key, *cached)
    return Garment(name=name, vertices=cached[0], faces=cached[1], source=f"builtin:{name}")


def _generate(spec: GarmentSpec, model: BodyModel, betas, *, vertex_count: int, ease: float, clearance: float,
              remesh_iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut, offset, smooth, push clear and remesh: (vertices (N, 3) [m], faces (T, 3))."""
    ids, faces, rest = body_collision_mesh(model, betas)
    weights = model.weights[ids]
    normals = vertex_normals(rest, faces)
    joints = model.rest_joints(None if betas is None else np.asarray(betas))

    fields = [(joints[_PELVIS, 1] - spec.hem_below_pelvis) - rest[:, 1]]  # hem: keep above
    neck = joints[_NECK]
    dz = rest[:, 2] - neck[2]
    ellipse = (rest[:, 0] / spec.neck_half_width) ** 2 + (dz / np.where(dz > 0, spec.neck_front, spec.neck_back)) ** 2
    chest = 0.5 * (joints[_SPINE2, 1] + neck[1])
    fields.append(np.minimum((1.0 - ellipse) * 0.05, rest[:, 1] - chest))  # neck hole
    fields += _arm_fields(model, rest, joints, spec, weights)

    from scipy.spatial import cKDTree

    rest_tree = cKDTree(rest)
    verts, tris, nrm = rest, faces, normals
    for field in fields:
        field_now = _field_on(verts, rest, field, rest_tree)
        verts, tris, nrm = meshops.cut_mesh(verts, tris, field_now, nrm)
    seed = int(np.argmin(np.linalg.norm(verts - (joints[_SPINE2] + [0, 0, 0.15]), axis=1)))
    verts, tris, nrm = meshops.keep_component(verts, tris, seed, nrm)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    surface = _offset_and_smooth(verts, tris, nrm, ease)
    skin = _Skin(rest, faces, rest_tree)
    surface = skin.push_clear(surface, clearance)

    out_v, out_f = remesh_to_vertex_count(surface, tris, vertex_count, iterations=remesh_iterations)
    return skin.push_clear(out_v, clearance), out_f


def _field_on(verts: np.ndarray, rest: np.ndarray, field: np.ndarray, rest_tree) -> np.ndarray:
    """A rest-vertex field evaluated on (possibly cut) vertices: exact on original vertices,
    inverse-distance weighted over the 3 nearest originals (`rest_tree`, a cKDTree of `rest`)
    for the new ones."""
    if len(verts) == len(rest) and np.array_equal(verts, rest):
        return field
    dist, idx = rest_tree.query(verts, k=3)
    w = 1.0 / np.maximum(dist, 1e-9)
    exact = dist[:, 0] < 1e-9
    value = (field[idx] * w).sum(1) / w.sum(1)
    value[exact] = field[idx[exact, 0]]
    return value


def _offset_and_smooth(verts: np.ndarray, faces: np.ndarray, normals: np.ndarray, ease: float, rounds: int = 10) -> np.ndarray:
    """Offset along normals by `ease`, then Taubin-smooth (interior) to remove crease folds."""
    out = verts + ease * normals
    edges = meshops.unique_edges(faces)
    boundary = np.zeros(len(out), bool)
    boundary[meshops.boundary_edges(faces).ravel()] = True
    for k in range(2 * rounds):
        factor = 0.5 if k % 2 == 0 else -0.53
        sums = np.zeros_like(out)
        counts = np.zeros(len(out))
        np.add.at(sums, edges[:, 0], out[edges[:, 1]])
        np.add.at(sums, edges[:, 1], out[edges[:, 0]])
        np.add.at(counts, edges.ravel(), 1)
        delta = sums / np.maximum(counts, 1)[:, None] - out
        delta[boundary] = 0.0
        out = out + factor * delta
    return out


class _Skin:
    """The rest skin (the body's main component) for pushing garment points clear of it."""

    def __init__(self, rest: np.ndarray, faces: np.ndarray, rest_tree):
        from warp_kernels.collision import BodyCollider

        self.rest = rest
        self.tree = rest_tree
        self.collider = BodyCollider(rest, faces)
        self.normals = self.collider.normals.numpy().astype(np.float64)

    def push_clear(self, points: np.ndarray, clearance: float) -> np.ndarray:
        """Move points closer than `clearance` [m] to the skin out to it, along the skin normal."""
        from warp_kernels.collision import closest_points

        out = points.copy()
        for _ in range(3):
            closest = closest_points(self.collider, out, 0.2)
            # normal at the closest point: of the nearest body vertex (good enough for pushing out)
            n = self.normals[self.tree.query(closest)[1]]
            d = ((out - closest) * n).sum(1)
            low = d < clearance
            if not low.any():
                break
            out[low] = closest[low] + n[low] * clearance
        return out
