"""Author the shipped marker layouts on the default body from the anatomical definitions.

    python -m pipeline.core.markers.build_layouts   # writes pipeline/assets/markers/{cmu41,pig39,mosh,superset}.json

For each superset label: cast the ray of its `anatomy.SITES` definition from inside the body,
take the first exit point on the skin, and collect as its patch the surface vertices within
PATCH_RADIUS of that point whose normals face the ray direction. Each set's layout then takes the
patches of its labels through the set -> superset mapping (synonyms share one patch).
"""

from __future__ import annotations

import sys

import numpy as np

from pipeline.core.body import SMPL_JOINT_NAMES, BodyModel, load_body_model
from .anatomy import site_ray
from .layout import DEFAULT_DISTANCE_FROM_SKIN, LAYOUT_DIR, MarkerLayout, set_labels_to_superset, write_layout_file
from .vocabulary import SET_LABELS, SUPERSET_LABELS

__all__ = ["author_superset", "main"]

PATCH_RADIUS = 0.022  # [m]; patches of ~10-40 vertices on the default mesh
PATCH_MIN, PATCH_MAX = 8, 60
FACING_MIN = 0.35  # cos of the largest angle between a patch normal and the ray direction


def _skin_faces(model: BodyModel) -> np.ndarray:
    """Faces of the body's largest connected component (the skin; eyes and inner parts dropped)."""
    import trimesh

    mesh = trimesh.Trimesh(model.v_template, model.faces, process=False)
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(model.faces))
    return model.faces[labels == np.argmax(np.bincount(labels))]


def first_exit(origin: np.ndarray, direction: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Nearest intersection of a ray with a triangle mesh (Moller-Trumbore over all faces)."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(direction, e2)
    det = np.einsum("fc,fc->f", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - v0
    u = np.einsum("fc,fc->f", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ direction) * inv
    t = np.einsum("fc,fc->f", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not hit.any():
        return None
    return origin + t[hit].min() * direction


def author_superset(model: BodyModel) -> MarkerLayout:
    skin = _skin_faces(model)
    joints = dict(zip(SMPL_JOINT_NAMES, model.rest_joints()))
    normals = model.rest_normals
    on_skin = np.zeros(model.vertex_count, dtype=bool)
    on_skin[np.unique(skin)] = True
    patches = []
    for label in SUPERSET_LABELS:
        origin, direction = site_ray(label, joints)
        point = first_exit(origin, direction, model.v_template, skin)
        if point is None:
            raise RuntimeError(f"{label}: ray from {origin} along {direction} meets no surface")
        dist = np.linalg.norm(model.v_template - point, axis=1)
        facing = normals @ direction
        candidates = np.flatnonzero(on_skin & (facing > FACING_MIN))
        order = candidates[np.argsort(dist[candidates])]
        inside = order[dist[order] <= PATCH_RADIUS]
        patch = order[: max(PATCH_MIN, min(PATCH_MAX, len(inside)))]
        patches.append(np.sort(patch))
    return MarkerLayout(
        name="superset",
        labels=SUPERSET_LABELS,
        patches=tuple(patches),
        distance_from_skin=np.full(len(SUPERSET_LABELS), DEFAULT_DISTANCE_FROM_SKIN),
        surface_model_type="default",
    )


# CMU's wrist markers sit on a wrist bar: LWRA-LWRB measure ~146 mm apart in the CMU takes against a
# ~66 mm wrist, i.e. ~40 mm off the skin each (Plug-in Gait's measure ~95 mm: skin markers).
STICK_DISTANCE = {"cmu41": ({"LWRA", "LWRB", "RWRA", "RWRB"}, 0.039)}


def layouts_for_sets(superset: MarkerLayout) -> dict[str, MarkerLayout]:
    out = {"superset": superset}
    for name, labels in SET_LABELS.items():
        to_super = set_labels_to_superset(name)
        picked = superset.subset([to_super[l] for l in labels], name=name)
        distance = picked.distance_from_skin.copy()
        stick_labels, stick_distance = STICK_DISTANCE.get(name, (set(), 0.0))
        for i, label in enumerate(labels):
            if label in stick_labels:
                distance[i] = stick_distance
        out[name] = MarkerLayout(
            name=name, labels=labels, patches=picked.patches,
            distance_from_skin=distance, surface_model_type="default",
        )
    return out


def main(argv: list[str] | None = None) -> int:
    model = load_body_model("default")
    layouts = layouts_for_sets(author_superset(model))
    for name, layout in layouts.items():
        path = write_layout_file(layout, LAYOUT_DIR / f"{name}.json")
        sizes = [len(p) for p in layout.patches]
        print(f"{path.name:16s} {layout.marker_count:3d} markers, patch sizes {min(sizes)}-{max(sizes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
