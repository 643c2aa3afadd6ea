"""Where each marker sits on the solved body, and the marker residuals.

A marker is attached to one point of the body surface for the whole take (as MoSh's latent
markers): a triangle of the mesh and barycentric coordinates, plus the layout's distance from the
skin along the surface normal there. Calibration unposes the observed markers of every frame with the
solved pose (exact inverse skinning), takes their median rest position per label and projects it
onto the shaped rest mesh, restricted to the label's patch grown by eight rings of triangles (real
markers sit a few cm off the nominal spot: CMU places some asymmetrically on purpose).

The marker's distance from the skin is the layout's (9.5 mm) or, when the take shows the marker
sits further out (a head cap, a suit, a pad, a wand), its median height over the surface, at most
50 mm more. The fitted marker of a frame is that surface point on the posed mesh (its triangle skinned)
pushed out by that distance along the normal interpolated from the triangle's vertex normals; the
residual is the distance from the observed marker to it [m], NaN where the marker was not observed.

Why interpolated normals: a marker whose spot moves to the next triangle (the calibration after
each alignment pass re-chooses it) would jump by distance x the angle between the two face normals
with a face normal. Those jumps made the solve chaotic: markers moved by 1 um gave the same take
a 4.06 or a 4.28 mm median (p95 23.4 or 18.2 mm) with face normals, 3.72 / 18.2 either way with
interpolated ones (cmu_basketball_dribble_shoot, feed-forward). For the same reason a
re-calibration keeps each marker's spot in its basin (`RegionFaces.closest`): from a marker far
off the skin two spots can be equally close.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pipeline.core.body.model import BodyModel
from pipeline.core.markers.layout import MarkerLayout

from .body import PosedBody, SolveBody, _pick, _wk_attached, _wk_unpose

__all__ = [
    "Attachments",
    "PatchSurfaces",
    "RegionFaces",
    "calibrate_attachments",
    "closest_on_triangles",
    "fitted_markers",
    "layout_spot",
    "patch_regions",
    "patch_triangles",
    "placement_triangles",
    "residuals",
]


@dataclass(frozen=True)
class Attachments:
    """Per marker: a triangle (M, 3) of vertex ids, barycentric weights (M, 3) and skin distance (M,) [m]."""

    triangles: torch.Tensor
    barycentric: torch.Tensor
    distance: torch.Tensor

    def subset(self, columns: torch.Tensor) -> Attachments:
        """The attachments of some markers only (columns (K,) int64)."""
        return Attachments(self.triangles[columns], self.barycentric[columns], self.distance[columns])


def patch_regions(model: BodyModel, layout: MarkerLayout, rings: int = 8) -> list[np.ndarray]:
    """Per marker, the ids of the faces touching its patch grown by `rings` rings of vertices."""
    faces = model.faces
    regions = []
    for patch in layout.patches:
        vertices = np.asarray(patch)
        for _ in range(rings):
            touching = np.isin(faces, vertices).any(axis=1)
            vertices = np.unique(faces[touching])
        regions.append(np.nonzero(np.isin(faces, vertices).all(axis=1))[0])
    return regions


def layout_spot(vertices: np.ndarray, patch) -> int:
    """The vertex of a patch nearest the patch's mean position: where the layout puts the marker."""
    patch = np.asarray(patch)
    centre = vertices[patch].mean(0)
    return int(patch[np.argmin(np.linalg.norm(vertices[patch] - centre, axis=1))])


def closest_on_triangles(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest points of triangles (a, b, c: (..., 3)) to points p (..., 3), broadcast.

    Returns barycentric weights (..., 3) and squared distances (...). (Ericson, Real-Time
    Collision Detection, 5.1.5, with the regions tested in its order: later ones win.)
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    total = va + vb + vc
    denom = torch.where(total.abs() > 1e-30, total, torch.full_like(total, 1e-30))
    v, w = vb / denom, vc / denom
    bary = torch.stack([1 - v - w, v, w], -1)
    zero = torch.zeros_like(d1)

    def safe(num, den):
        return (num / torch.where(den != 0, den, torch.ones_like(den))).clamp(0, 1)

    def put(mask, values):
        return torch.where(mask.unsqueeze(-1), values.expand_as(bary), bary)

    t = safe(d4 - d3, (d4 - d3) + (d5 - d6))
    bary = put((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), torch.stack([zero, 1 - t, t], -1))
    t = safe(d2, d2 - d6)
    bary = put((vb <= 0) & (d2 >= 0) & (d6 <= 0), torch.stack([1 - t, zero, t], -1))
    t = safe(d1, d1 - d3)
    bary = put((vc <= 0) & (d1 >= 0) & (d3 <= 0), torch.stack([1 - t, t, zero], -1))
    corner = lambda k: torch.nn.functional.one_hot(torch.tensor(k), 3).to(bary.dtype)
    bary = put((d6 >= 0) & (d5 <= d6), corner(2))
    bary = put((d3 >= 0) & (d4 <= d3), corner(1))
    bary = put((d1 <= 0) & (d2 <= 0), corner(0))
    closest = bary[..., :1] * a + bary[..., 1:2] * b + bary[..., 2:] * c
    return bary, (closest - p).square().sum(-1)


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """numpy `closest_on_triangles` (broadcast, float64): barycentric weights and squared distances."""
    t = lambda x: torch.as_tensor(np.asarray(x, np.float64))
    bary, d2 = closest_on_triangles(t(p), t(a), t(b), t(c))
    return bary.numpy(), d2.numpy()


def _unit_normals(corners: torch.Tensor) -> torch.Tensor:
    """Unit normals (..., 3) of triangles (..., 3 corners, 3)."""
    normal = torch.linalg.cross(corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 0, :])
    return normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _triangle_frame(corners: torch.Tensor, bary: torch.Tensor, distance: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
    """Surface point + distance * unit normal (..., 3) for triangles (..., 3 corners, 3)."""
    return (bary.unsqueeze(-1) * corners).sum(-2) + distance.unsqueeze(-1) * normal


def _attachment_weights(body: SolveBody, triangles: np.ndarray, bary: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Sparse skin weights (M, 3K) of points given by triangles (M, 3) and barycentric weights (M, 3)."""
    idx = body.skin_indices[torch.as_tensor(triangles)]  # (M, 3, K)
    w = body.skin_weights[torch.as_tensor(triangles)] * torch.as_tensor(bary, dtype=body.skin_weights.dtype).unsqueeze(-1)
    return idx.reshape(idx.shape[0], -1), w.reshape(w.shape[0], -1)


KEEP_RADIUS = 0.002
"""`RegionFaces.closest`: the faces within this of a marker's previous spot [m] are its local ones."""
KEEP_TOLERANCE = 5e-5
"""`RegionFaces.closest`: a face away from the previous spot must be this much closer [m]."""


@dataclass(frozen=True)
class RegionFaces:
    """Every marker's region of the rest mesh at once: the regions' faces one after the other.

    Attributes:
        triangles: (F, 3) vertex ids; a, b, c: (F, 3) their corners [m]; centroid (F, 3) and
            radius (F,): each face's bounding sphere; owner (F,): the marker each belongs to;
            starts (M,): where each marker's faces begin.
    """

    triangles: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    centroid: np.ndarray
    radius: np.ndarray
    owner: np.ndarray
    starts: np.ndarray

    @classmethod
    def build(cls, vertices: np.ndarray, faces: np.ndarray, regions: list[np.ndarray]) -> RegionFaces:
        """From mesh vertices (V, 3), faces (T, 3) and per marker its face ids (non-empty)."""
        sizes = np.array([len(r) for r in regions])
        tris = faces[np.concatenate(regions)]
        a, b, c = vertices[tris[:, 0]], vertices[tris[:, 1]], vertices[tris[:, 2]]
        centroid = (a + b + c) / 3.0
        radius = np.sqrt(np.max([((x - centroid) ** 2).sum(-1) for x in (a, b, c)], axis=0))
        return cls(tris, a, b, c, centroid, radius, np.repeat(np.arange(len(regions)), sizes), np.concatenate([[0], np.cumsum(sizes)[:-1]]))

    def closest(self, points: np.ndarray, spots: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The closest face of each marker's region to its point (M, 3): the face's index into the
        regions' faces (M,) (the first of equal distances) and its barycentric weights (M, 3).
        With `spots` (M, 3), each marker's previous point on the skin (NaN: none), the closest of
        the faces within `KEEP_RADIUS` of it, unless another face is `KEEP_TOLERANCE` closer.

        Why keep the previous spot: from a point far off the skin (a wrist bar's marker 35 mm out)
        two spots 6 mm apart on a saddle of the skin can be equally close, and which of them wins
        must not hang on a micrometre of the markers (it turned the demo's left wrist 3 degrees
        in the solve after the next alignment pass). Once chosen, a spot follows its own basin.

        Only faces that can be closest are tested exactly: a face's distance lies between
        |p - centroid| - radius and |p - centroid|, so a face whose lower bound exceeds the
        smallest centroid distance of its region is never the closest (same answer as testing all).
        """
        owner, centroid, radius = self.owner, self.centroid, self.radius
        to_centroid = np.linalg.norm(points[owner] - centroid, axis=-1)
        bound = np.minimum.reduceat(to_centroid, self.starts)
        cand = np.flatnonzero(to_centroid - radius <= bound[owner])
        if spots is not None:  # the faces near the previous spot are candidates too
            cand = np.union1d(cand, np.flatnonzero(np.linalg.norm(spots[owner] - centroid, axis=-1) - radius <= KEEP_RADIUS))
        cand_owner = owner[cand]
        a, b, c = self.a[cand], self.b[cand], self.c[cand]
        bary, d2 = _closest_on_triangles(points[cand_owner], a, b, c)
        firsts = np.searchsorted(cand_owner, np.arange(len(self.starts)))  # every region keeps its centroid-nearest face
        score = d2
        if spots is not None:
            _, spot_d2 = _closest_on_triangles(spots[cand_owner], a, b, c)
            local = spot_d2 <= KEEP_RADIUS**2
            near = np.sqrt(np.minimum.reduceat(np.where(local, d2, np.inf), firsts))
            keep = np.isfinite(near) & (near <= np.sqrt(np.minimum.reduceat(d2, firsts)) + KEEP_TOLERANCE)
            score = np.where(keep[cand_owner] & ~local, np.inf, d2)
        hits = np.flatnonzero(score == np.minimum.reduceat(score, firsts)[cand_owner])
        _, first = np.unique(cand_owner[hits], return_index=True)
        k = hits[first]
        return cand[k], bary[k]


def calibrate_attachments(
    body: SolveBody,
    betas: torch.Tensor,
    posed: PosedBody,
    markers: torch.Tensor,
    valid: torch.Tensor,
    regions: list[np.ndarray],
    *,
    max_extra: float = 0.05,
    iterations: int = 2,
    previous: Attachments | None = None,
) -> Attachments:
    """Attachments that fit the observed markers of a solved take best (see the module docstring).

    Args:
        betas: (B,) the take's shape; posed: the solved frames (N of them).
        markers: (N, M, 3) observed markers [m]; valid: (N, M).
        regions: per marker the candidate face ids (`patch_regions`).
        max_extra: how much further than the layout's distance from the skin a marker may sit [m]
            (50 mm: on cmu_85_12, refined with 300 steps, the median residual is 6.7 mm with 20 mm, 5.9 with 50).
        iterations: the first unposes the markers with their patch's median-vertex skin weights,
            each further one with the weights of the point found (a marker a few cm off its
            nominal spot may move with another bone).
        previous: the attachments so far (None: none): a marker keeps the best point near its
            previous spot unless a point elsewhere in its region fits more than `KEEP_TOLERANCE`
            better (`RegionFaces.closest`).
    """
    faces = body.model.faces
    with torch.no_grad():
        _, inverse = _pick(_wk_unpose, "unpose_joints")(body.parents, posed.rotmats, posed.joints, None)
        root_shift = posed.joints[:, :1] - posed.rest_joints[:, :1]
        rest_vertices = (body.v_template + torch.einsum("b,vbc->vc", betas, body.shapedirs)).numpy().astype(np.float64)
    valid_np = valid.numpy()
    dist = body.distance_from_skin.numpy().astype(np.float64)
    M = markers.shape[1]
    faces_of = RegionFaces.build(rest_vertices, faces, regions)
    tris = faces_of.triangles
    n = np.cross(faces_of.b - faces_of.a, faces_of.c - faces_of.a)
    n_mean = np.add.reduceat(n, faces_of.starts, axis=0)
    n_mean /= np.maximum(np.linalg.norm(n_mean, axis=-1, keepdims=True), 1e-12)
    seen = valid_np.any(0)

    vertex_normals = body.vertex_normals.numpy().astype(np.float64)

    def smooth_normal(k: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(M, 3) unit normals interpolated from the vertex normals of faces k at barycentric bary."""
        n = np.einsum("mk,mkc->mc", bary, vertex_normals[tris[k]])
        return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)

    # a marker never observed sits at its patch's centre
    centres = np.stack([rest_vertices[p].mean(0) for p in body.layout.patches])
    centre_k, centre_bary = faces_of.closest(centres)
    skin_idx, skin_w = body.marker_skin_indices, body.marker_skin_weights
    spots = None  # (M, 3) each marker's last spot on the rest skin: its basin is kept
    if previous is not None:
        spots = np.einsum("mk,mkc->mc", previous.barycentric.numpy().astype(np.float64), rest_vertices[previous.triangles.numpy()])
    for it in range(max(1, iterations)):
        with torch.no_grad():
            # unpose_joints keeps the root where it is: move to the shape's rest root
            unposed = _pick(_wk_unpose, "inverse_skin_points")(skin_idx, skin_w, inverse, markers, "exact") - root_shift
        target = np.where(seen[:, None], _valid_median(unposed.numpy().astype(np.float64), valid_np), centres)
        # the marker centre is `dist` off the skin: project the point pulled back along the local
        # normal (the region's mean normal first, then the one interpolated at the point found: the
        # fitted marker's direction, continuous from one triangle to the next)
        k, bary_out = faces_of.closest(target - dist[:, None] * n_mean, spots)
        k, bary_out = faces_of.closest(target - dist[:, None] * smooth_normal(k, bary_out), spots)
        k = np.where(seen, k, centre_k)
        bary_out = np.where(seen[:, None], bary_out, centre_bary)
        # a marker base (cap, suit, pad) may hold it further off: up to `max_extra` more
        surface = np.einsum("mk,mkc->mc", bary_out, rest_vertices[tris[k]])
        height = np.einsum("mc,mc->m", target - surface, smooth_normal(k, bary_out))
        offsets = np.where(seen, np.clip(height, dist, dist + max_extra), dist)
        tri_out = tris[k]
        skin_idx, skin_w = _attachment_weights(body, tri_out, bary_out)
        spots = surface
    return Attachments(
        triangles=torch.as_tensor(tri_out),
        barycentric=torch.as_tensor(bary_out, dtype=torch.float32),
        distance=torch.as_tensor(offsets, dtype=torch.float32),
    )


def _valid_median(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(M, 3) per-marker median of points (N, M, 3) over the frames where valid (N, M); NaN for a
    marker never valid (sorting puts the invalid ones, as NaN, last)."""
    ordered = np.sort(np.where(valid[..., None], points, np.nan), axis=0)
    count = valid.sum(0)
    lo, hi = np.maximum(count - 1, 0) // 2, count // 2
    cols = np.arange(points.shape[1])
    median = 0.5 * (ordered[lo, cols] + ordered[hi, cols])
    return np.where((count > 0)[:, None], median, np.nan)


def patch_triangles(model: BodyModel, layout: MarkerLayout) -> list[np.ndarray]:
    """Per marker the faces (T, 3) inside its patch (all three corners in it; else those touching it)."""
    out = []
    for patch in layout.patches:
        inside = np.isin(model.faces, patch)
        tris = model.faces[inside.all(axis=1)]
        out.append(tris if tris.shape[0] else model.faces[inside.any(axis=1)])
    return out


PLACEMENT_FACING = 0.3
"""`placement_triangles` keeps vertices whose normal is within ~70 degrees of the patch's."""


def placement_triangles(model: BodyModel, layout: MarkerLayout, radius: float | None) -> list[np.ndarray]:
    """Per marker the faces (T, 3) where a marker of that label may be worn: its patch grown over
    the connected skin within `radius` [m] of the patch's centre that faces the patch's way
    (`PLACEMENT_FACING`); the patch itself where radius is None or the patch lies on the hand
    (neighbouring fingers are closer than a few centimetres: growing would reach them)."""
    patches = patch_triangles(model, layout)
    if radius is None:
        return patches
    faces, V, N = model.faces, model.v_template, model.rest_normals
    # the 24-joint body's wrists and hands (the solve's body has no finger joints)
    hand = np.isin(np.argmax(model.weights, 1), [i for i, n in enumerate(model.joint_names) if n.endswith(("wrist", "hand"))])
    out = []
    for patch, tris in zip(layout.patches, patches):
        patch = np.asarray(patch)
        if hand[patch].mean() > 0.5:
            out.append(tris)
            continue
        centre = V[patch].mean(0)
        normal = N[patch].mean(0)
        normal /= np.linalg.norm(normal)
        allowed = (np.linalg.norm(V - centre, axis=1) <= radius) & (N @ normal >= PLACEMENT_FACING)
        inside = np.zeros(len(V), dtype=bool)
        inside[patch] = True
        while True:  # grow through the mesh: skin across a gap (the other leg) is not reached
            touching = np.unique(faces[inside[faces].any(axis=1)])
            grown = inside.copy()
            grown[touching[allowed[touching]]] = True
            if grown.sum() == inside.sum():
                break
            inside = grown
        grown_tris = faces[inside[faces].all(axis=1)]
        out.append(grown_tris if len(grown_tris) >= len(tris) else tris)
    return out


@dataclass(frozen=True)
class PatchSurfaces:
    """Every marker's patch as a surface (its triangles), for fits without calibrated attachments.

    A single frame has no take to calibrate a marker's spot on: its marker may sit anywhere on its
    patch, `distance` off the skin. `fit` finds, per frame and marker, the patch triangle and point
    that explain the observed marker best; the fitted marker is that point pushed out along the
    triangle's normal (a continuous surface: the nearest patch *vertex* is centimetres off on a
    coarse patch).

    Attributes:
        vertex_ids: (S,) int64 body vertices of all patch triangles.
        triangles: (M, T, 3) int64 indices into `vertex_ids` (padded with the patch's first triangle).
    """

    vertex_ids: torch.Tensor
    triangles: torch.Tensor

    @classmethod
    def build(cls, model: BodyModel, layout: MarkerLayout) -> PatchSurfaces:
        tris = patch_triangles(model, layout)
        width = max(t.shape[0] for t in tris)
        padded = np.stack([np.concatenate([t, np.repeat(t[:1], width - t.shape[0], 0)]) for t in tris])
        ids, local = np.unique(padded, return_inverse=True)
        return cls(torch.as_tensor(ids), torch.as_tensor(local.reshape(padded.shape)))

    def vertices(self, body: SolveBody, betas: torch.Tensor, posed: PosedBody) -> torch.Tensor:
        """(N, S, 3) posed skin at `vertex_ids` for betas (N, B)."""
        return body.vertices(betas, posed, self.vertex_ids)

    @torch.no_grad()
    def assign(self, vertices: torch.Tensor, markers: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
        """(N, M) the patch triangle (index into T) that explains each marker (N, M, 3) best."""
        N, M, T = markers.shape[0], *self.triangles.shape[:2]
        corners = vertices[:, self.triangles.reshape(-1)].reshape(N, M, T, 3, 3)
        fitted = self._fitted(corners, markers.unsqueeze(2), distance[None, :, None])
        return (fitted - markers.unsqueeze(2)).square().sum(-1).argmin(-1)

    def fit(self, vertices: torch.Tensor, markers: torch.Tensor, distance: torch.Tensor, choice: torch.Tensor) -> torch.Tensor:
        """(N, M, 3) fitted markers on the assigned triangles `choice` (N, M) of posed `vertices`
        (N, S, 3); differentiable in the vertices (the point on the triangle is held fixed)."""
        N, M = choice.shape
        local = self.triangles[torch.arange(M)[None], choice]  # (N, M, 3)
        corners = torch.gather(vertices, 1, local.reshape(N, -1, 1).expand(-1, -1, 3)).reshape(N, M, 3, 3)
        return self._fitted(corners, markers, distance[None])

    @staticmethod
    def _fitted(corners: torch.Tensor, markers: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
        """Fitted markers for triangles (..., 3, 3): the point whose offset along the normal by
        `distance` comes closest to the marker (..., 3)."""
        normal = _unit_normals(corners)
        with torch.no_grad():
            bary, _ = closest_on_triangles(markers - distance.unsqueeze(-1) * normal, corners[..., 0, :], corners[..., 1, :], corners[..., 2, :])
        return _triangle_frame(corners, bary, distance, normal)


def fitted_markers(body: SolveBody, betas: torch.Tensor, posed: PosedBody, attachments: Attachments) -> torch.Tensor:
    """(N, M, 3) the attached markers on the posed bodies [m] (differentiable in betas and pose):
    each attachment triangle's corners skinned, its barycentric point pushed out along the normal
    interpolated from its corners' vertex normals (`warp_kernels.attached`)."""
    tris = attachments.triangles  # (M, 3)
    if betas.dim() == 1:  # one shape for all frames: skin the same rest corners (no (N, M, 3, 3) copy)
        rest = body.v_template[tris] + torch.einsum("b,mkbc->mkc", betas, body.shapedirs[tris])
    else:
        rest = body.v_template[tris] + torch.einsum("nb,mkbc->nmkc", betas, body.shapedirs[tris])
    return _pick(_wk_attached, "attached_points")(
        body.skin_indices[tris], body.skin_weights[tris], rest, body.vertex_normals[tris], attachments.barycentric, attachments.distance,
        posed.transforms, posed.rest_joints,
    )


def residuals(observed: torch.Tensor, valid: torch.Tensor, fitted: torch.Tensor) -> torch.Tensor:
    """(N, M) distance observed -> fitted [m], NaN where not observed."""
    d = (observed - fitted).norm(dim=-1)
    return torch.where(valid, d, torch.full_like(d, float("nan")))
