"""Author the shipped marker layouts on the default body from the anatomical definitions.

    python -m pipeline.core.markers.build_layouts   # writes pipeline/assets/markers/{cmu41,pig39,mosh,superset,hands_*}.json

For each superset label: cast the ray of its `anatomy.SITES` definition from inside the body,
take the first exit point on the skin, and collect as its patch the surface vertices within
PATCH_RADIUS of that point whose normals face the ray direction. Each set's layout then takes the
patches of its labels through the set -> superset mapping (synonyms share one patch).
"""

from __future__ import annotations

import sys

import numpy as np

from pipeline.core.body import BodyModel, load_body_model
from pipeline.core.body.loaders import DEFAULT_MODEL_PATH
from .anatomy import site_ray
from .hands import HAND_LABELS, HAND_SETS, hand_site_limb, hand_site_ray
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
    distances = ray_hits(origin, direction, vertices, faces)
    return None if distances.size == 0 else origin + distances.min() * direction


def ray_hits(origin: np.ndarray, direction: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distances (H,) along a ray to its crossings of a triangle mesh (Moller-Trumbore)."""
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
    return t[hit]


def _ray_exit(model: BodyModel, skin: np.ndarray, joints: dict[str, np.ndarray], label: str):
    """(skin point, direction) of a body label: where its anatomical ray leaves the body."""
    origin, direction = site_ray(label, joints)
    point = first_exit(origin, direction, model.v_template, skin)
    if point is None:
        raise RuntimeError(f"{label}: ray from {origin} along {direction} meets no surface")
    return point, direction


# A finger is thinner than the error of a point inside it (a ray from there may leave through the
# side or miss the finger): a finger marker's skin point is the most dorsal skin vertex of the
# finger's cross-section at the site instead (the back of the hand's come from their rays).
HAND_SECTION_HALF_WIDTH = 0.004  # [m] along the bone
HAND_SECTION_RADIUS = {"finger": 0.012, "back": 0.04}  # [m] from the bone's axis
TIP_FRACTION = 0.6  # a fingertip marker sits this far from the last joint to the end of the finger


def _hand_section(model: BodyModel, skin: np.ndarray, joints: dict[str, np.ndarray], label: str):
    """(skin point, dorsal direction) of a hand label (`hands.HAND_SITES`)."""
    origin, dorsal = hand_site_ray(label, joints)
    if label[1:4] == "HND":
        # the back of the hand is thick enough for its ray; its most dorsal point would be the
        # ridge over the middle metacarpal for every back-of-hand site alike
        point = first_exit(origin, dorsal, model.v_template, skin)
        if point is not None:
            return point, dorsal
    a, b = hand_site_limb(label)
    axis = joints[b] - joints[a]
    axis /= np.linalg.norm(axis)
    vertices = model.v_template
    if label.endswith("T") and label[1:4] != "HND":  # the tip: from the finger's own skin, past its last joint
        last = model.joint_names.index(b)
        own = vertices[model.weights.argmax(1) == last]
        origin = joints[b] + TIP_FRACTION * float(((own - joints[b]) @ axis).max()) * axis
    on_skin = np.unique(skin)
    rel = vertices[on_skin] - origin
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    limit = HAND_SECTION_RADIUS["back" if label[1:4] == "HND" else "finger"]
    facing = model.rest_normals[on_skin] @ dorsal > FACING_MIN
    for reach in (1.0, 2.0, 3.0):  # a thumb's base sits deep in the thenar: widen until skin is found
        section = (np.abs(along) <= HAND_SECTION_HALF_WIDTH) & (radial <= reach * limit) & facing
        if section.any():
            pick = np.flatnonzero(section)[np.argmax(rel[section] @ dorsal)]
            return vertices[on_skin[pick]], dorsal
    raise RuntimeError(f"{label}: no dorsal skin around {origin}")


def site_joints(model: BodyModel) -> dict[str, np.ndarray]:
    """The rest joint positions (3,) by name that the anatomical sites are placed from: the default
    body's shipped `site_joints` (its knees at Anny's knee bone heads, `build_default.site_joints`),
    also for the body with hands (the same surface and body skeleton); else the rest joints."""
    joints = dict(zip(model.joint_names, model.rest_joints()))
    if model.name in ("default", "default_hands"):
        with np.load(DEFAULT_MODEL_PATH) as data:
            if "site_joints" in data.files:
                shipped = dict(zip((str(n) for n in data["joint_names"]), data["site_joints"].astype(np.float64)))
                joints.update({name: shipped[name] for name in joints if name in shipped})
    return joints


def _author(model: BodyModel, labels, site, radius: float, smallest: int, largest: int, name: str,
            surface_model_type: str) -> MarkerLayout:
    """A layout of `labels`: each one's patch is the skin vertices nearest to its skin point
    (`site(model, skin, joints, label) -> (point, direction)`), within `radius` [m] and facing
    the direction, `smallest`-`largest` of them."""
    skin = _skin_faces(model)
    joints = site_joints(model)
    normals = model.rest_normals
    on_skin = np.zeros(model.vertex_count, dtype=bool)
    on_skin[np.unique(skin)] = True
    patches = []
    for label in labels:
        point, direction = site(model, skin, joints, label)
        dist = np.linalg.norm(model.v_template - point, axis=1)
        facing = normals @ direction
        candidates = np.flatnonzero(on_skin & (facing > FACING_MIN))
        order = candidates[np.argsort(dist[candidates])]
        inside = order[dist[order] <= radius]
        patch = order[: max(smallest, min(largest, len(inside)))]
        patches.append(np.sort(patch))
    return MarkerLayout(
        name=name,
        labels=tuple(labels),
        patches=tuple(patches),
        distance_from_skin=np.full(len(labels), DEFAULT_DISTANCE_FROM_SKIN),
        surface_model_type=surface_model_type,
    )


def author_superset(model: BodyModel) -> MarkerLayout:
    return _author(model, SUPERSET_LABELS, _ray_exit, PATCH_RADIUS, PATCH_MIN, PATCH_MAX, "superset", "default")


HAND_PATCH_RADIUS = {"finger": 0.007, "back": 0.015}  # [m]: a finger is ~16 mm across
HAND_PATCH_MIN, HAND_PATCH_MAX = 3, 20


def author_hands(model: BodyModel) -> dict[str, MarkerLayout]:
    """The hand layouts (`hands.HAND_SETS`) on the 52-joint body (`load_body_model(hands=True)`:
    the same surface as the default body, so the vertex ids hold on both)."""
    back = [l for l in HAND_LABELS if l[1:4] == "HND"]
    fingers = [l for l in HAND_LABELS if l[1:4] != "HND"]
    parts = [_author(model, labels, _hand_section, HAND_PATCH_RADIUS[kind], HAND_PATCH_MIN, HAND_PATCH_MAX,
                     "hands_full", "default") for labels, kind in ((back, "back"), (fingers, "finger"))]
    full = MarkerLayout(name="hands_full", labels=parts[0].labels + parts[1].labels,
                        patches=parts[0].patches + parts[1].patches,
                        distance_from_skin=np.concatenate([p.distance_from_skin for p in parts]),
                        surface_model_type="default").subset(HAND_LABELS)
    return {f"hands_{name}": full.subset(labels, name=f"hands_{name}") for name, labels in HAND_SETS.items()}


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
    layouts.update(author_hands(load_body_model("default", hands=True)))
    for name, layout in layouts.items():
        path = write_layout_file(layout, LAYOUT_DIR / f"{name}.json")
        sizes = [len(p) for p in layout.patches]
        print(f"{path.name:16s} {layout.marker_count:3d} markers, patch sizes {min(sizes)}-{max(sizes)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
