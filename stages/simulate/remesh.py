"""Isotropic remeshing of garment surfaces: split long edges, collapse short ones, flip towards
valence 6, relax and project back onto the input surface (Botsch & Kobbelt's scheme).

Plain numpy arrays in and out, as in `mesh.py`: vertices (N, 3) float64 [m], faces (T, 3) int64.
The projection onto the input surface is a Warp BVH closest-point query (`warp_kernels.collision`).
"""

from __future__ import annotations

from itertools import chain

import numpy as np

from pipeline.core.normals import vertex_normals

from .mesh import boundary_edges, boundary_loops, edge_face_counts, triangle_areas

__all__ = ["isotropic_remesh", "remesh_to_vertex_count", "edge_for_vertex_count", "REMESH_EDGE_SCALE"]

# The operations are inherently sequential (each one changes the neighbourhood of the next), so
# the mesh lives in Python lists while they run: positions as [x, y, z] float lists (scalar math
# on them is much faster than on numpy rows), faces as [a, b, c] lists (None = deleted), vertex ->
# face sets. Whole-mesh work (edge lists, lengths, boundary flags, relaxation, projection) is numpy.


class _Remesher:
    def __init__(self, vertices: np.ndarray, faces: np.ndarray, reference_vertices, reference_faces):
        self.pos: list[list[float]] = np.asarray(vertices, np.float64).tolist()
        self.faces: list[list[int] | None] = np.asarray(faces, np.int64).tolist()
        self.vf: list[set[int]] = [set() for _ in self.pos]
        for f, tri in enumerate(self.faces):
            for v in tri:
                self.vf[v].add(f)
        self.alive = [True] * len(self.pos)
        self.boundary = [False] * len(self.pos)
        self.ref_vertices = np.asarray(reference_vertices, np.float64)
        self.ref_faces = np.asarray(reference_faces, np.int64)
        loops = boundary_loops(self.ref_faces)
        segments = [np.stack([loop, np.roll(loop, -1)], 1) for loop in loops]
        self.ref_segments = np.concatenate(segments) if segments else np.zeros((0, 2), np.int64)
        self._projector = None

    # --- whole-mesh views
    def face_array(self) -> np.ndarray:
        live = chain.from_iterable(f for f in self.faces if f is not None)
        return np.fromiter(live, dtype=np.int64).reshape(-1, 3)

    def positions(self) -> np.ndarray:
        return np.fromiter(chain.from_iterable(self.pos), dtype=np.float64, count=3 * len(self.pos)).reshape(-1, 3)

    def vertex_count(self) -> int:
        return int(np.count_nonzero([bool(s) for s in self.vf]))

    def _edges_and_lengths(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique edges (E, 2) of the live faces and their lengths; refreshes the boundary flags."""
        faces = self.face_array()
        edges, counts = edge_face_counts(faces)
        self.boundary = [False] * len(self.pos)
        for v in edges[counts == 1].ravel().tolist():
            self.boundary[v] = True
        pos = self.positions()
        return edges, np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)

    def neighbors(self, v: int) -> set[int]:
        out: set[int] = set()
        for f in self.vf[v]:
            out.update(self.faces[f])
        out.discard(v)
        return out

    def face_normal(self, tri, override: dict[int, list[float]] | None = None) -> tuple[float, float, float]:
        p0, p1, p2 = (override.get(v, self.pos[v]) if override else self.pos[v] for v in tri)
        ax, ay, az = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
        bx, by, bz = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
        return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)

    # --- operations
    def split_long(self, high: float) -> int:
        count = 0
        edges, lengths = self._edges_and_lengths()
        order = np.argsort(-lengths, kind="stable")
        order = order[lengths[order] > high]
        high2 = high * high
        for a, b in edges[order].tolist():
            fs = self.vf[a] & self.vf[b]
            if not fs:
                continue
            pa, pb = self.pos[a], self.pos[b]
            if _dist2(pa, pb) <= high2:
                continue
            m = len(self.pos)
            self.pos.append([0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1]), 0.5 * (pa[2] + pb[2])])
            self.vf.append(set())
            self.alive.append(True)
            self.boundary.append(len(fs) == 1)
            for f in fs:
                tri = self.faces[f]
                k = next(i for i in range(3) if {tri[i], tri[(i + 1) % 3]} == {a, b})
                p, q, r = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
                self.faces[f] = [p, m, r]
                self.vf[q].discard(f)
                self.vf[p].add(f)
                self.vf[m].add(f)
                self.vf[r].add(f)
                g = len(self.faces)
                self.faces.append([m, q, r])
                for v in (m, q, r):
                    self.vf[v].add(g)
            count += 1
        return count

    def collapse_short(self, low: float, high: float) -> int:
        count = 0
        edges, lengths = self._edges_and_lengths()
        order = np.argsort(lengths, kind="stable")
        order = order[lengths[order] < low]
        low2, high2 = low * low, high * high
        boundary = self.boundary
        for a, b in edges[order].tolist():
            if not (self.alive[a] and self.alive[b]):
                continue
            shared = self.vf[a] & self.vf[b]
            if not shared or _dist2(self.pos[a], self.pos[b]) >= low2:
                continue
            ba, bb = boundary[a], boundary[b]
            boundary_edge = len(shared) == 1
            if ba and bb and not boundary_edge:
                continue  # would pinch two boundary parts together
            if bb and not ba:
                a, b = b, a
                ba, bb = bb, ba
            pa, pb = self.pos[a], self.pos[b]
            if ba and not bb:
                target = list(pa)
            else:
                target = [0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1]), 0.5 * (pa[2] + pb[2])]
            na, nb = self.neighbors(a), self.neighbors(b)
            if len(na & nb) != len(shared):
                continue  # link condition
            if len(self.vf[a]) + len(self.vf[b]) - 2 * len(shared) < 3 - boundary_edge:
                continue
            if any(_dist2(self.pos[u], target) > high2 for u in (na | nb) - {a, b}):
                continue
            override = {a: target, b: target}
            ok = True
            for f in (self.vf[a] | self.vf[b]) - shared:
                tri = self.faces[f]
                n_old = self.face_normal(tri)
                n_new = self.face_normal(tri, override)
                dot = _dot(n_old, n_new)
                new2 = _dot(n_new, n_new)
                if dot <= 0 or dot * dot <= 0.09 * _dot(n_old, n_old) * new2 or new2 < 1e-28:
                    ok = False
                    break
            if not ok:
                continue
            # keep a at target, redirect b's faces to a
            for f in shared:
                for v in self.faces[f]:
                    self.vf[v].discard(f)
                self.faces[f] = None
            for f in list(self.vf[b]):
                self.faces[f] = [a if v == b else v for v in self.faces[f]]
                self.vf[a].add(f)
            self.vf[b] = set()
            self.alive[b] = False
            boundary[a] = ba or bb
            self.pos[a] = target
            count += 1
        return count

    def flip_for_valence(self) -> int:
        count = 0
        edges, _ = self._edges_and_lengths()
        valence_np = np.bincount(edges.ravel(), minlength=len(self.pos))
        target_np = np.where(self.boundary, 4, 6)
        # Only interior edges whose flip lowers the valence error at the pass's start are tried
        # (each is re-checked against the current valences before it flips).
        candidates = _interior_edge_opposites(self.face_array())
        off = valence_np - target_np
        gain = off[candidates[:, 0]] + off[candidates[:, 1]] - off[candidates[:, 2]] - off[candidates[:, 3]]
        candidates = candidates[gain > 2]
        valence = valence_np.tolist()
        target = target_np.tolist()
        edge_set = set(map(tuple, edges.tolist()))
        for a, b, _, _ in candidates.tolist():
            fs = self.vf[a] & self.vf[b]
            if len(fs) != 2:
                continue
            f1, f2 = fs
            t1, t2 = self.faces[f1], self.faces[f2]
            # orient so t1 holds a->b
            k1 = t1.index(a)
            if t1[(k1 + 1) % 3] != b:
                t1, t2, f1, f2 = t2, t1, f2, f1
                k1 = t1.index(a)
            c = t1[(k1 + 2) % 3]
            d = next(v for v in t2 if v != a and v != b)
            if c == d or ((c, d) if c < d else (d, c)) in edge_set:
                continue
            va, vb, vc, vd = valence[a], valence[b], valence[c], valence[d]
            ta, tb, tc, td = target[a], target[b], target[c], target[d]
            before = (va - ta) ** 2 + (vb - tb) ** 2 + (vc - tc) ** 2 + (vd - td) ** 2
            after = (va - 1 - ta) ** 2 + (vb - 1 - tb) ** 2 + (vc + 1 - tc) ** 2 + (vd + 1 - td) ** 2
            if after >= before or va - 1 < 3 or vb - 1 < 3:
                continue
            new1, new2 = [c, a, d], [d, b, c]
            o1, o2 = self.face_normal(t1), self.face_normal(t2)
            n_old = (o1[0] + o2[0], o1[1] + o2[1], o1[2] + o2[2])
            n1, n2 = self.face_normal(new1), self.face_normal(new2)
            if _dot(n1, n_old) <= 0 or _dot(n2, n_old) <= 0:
                continue
            d12 = _dot(n1, n2)
            if d12 <= 0 or d12 * d12 <= 0.09 * _dot(n1, n1) * _dot(n2, n2):
                continue
            for v in t1:
                self.vf[v].discard(f1)
            for v in t2:
                self.vf[v].discard(f2)
            self.faces[f1], self.faces[f2] = new1, new2
            for v in new1:
                self.vf[v].add(f1)
            for v in new2:
                self.vf[v].add(f2)
            valence[a] -= 1
            valence[b] -= 1
            valence[c] += 1
            valence[d] += 1
            edge_set.discard((a, b) if a < b else (b, a))
            edge_set.add((c, d) if c < d else (d, c))
            count += 1
        return count

    def relax_and_project(self, strength: float = 0.5) -> None:
        verts, faces, index = self.compact_arrays()
        n = len(verts)
        edges, counts = edge_face_counts(faces)
        boundary_edges = edges[counts == 1]
        is_b = np.zeros(n, bool)
        is_b[boundary_edges.ravel()] = True
        # interior: area-free uniform centroid of the one ring, moved in the tangent plane
        centroid = _ring_mean(verts, edges)
        normals = vertex_normals(verts, faces)
        delta = centroid - verts
        delta -= normals * (delta * normals).sum(1, keepdims=True)
        # boundary: centroid of the two boundary neighbours, along the boundary
        bdelta = _ring_mean(verts, boundary_edges) - verts
        delta[is_b] = bdelta[is_b]
        moved = verts + strength * delta
        moved[~is_b] = self.project_surface(moved[~is_b])
        moved[is_b] = self.project_boundary(moved[is_b])
        for v, p in zip(index.tolist(), moved.tolist()):
            self.pos[v] = p

    def run(self, target_edge: float, iterations: int) -> None:
        high, low = 4.0 / 3.0 * target_edge, 4.0 / 5.0 * target_edge
        for _ in range(iterations):
            self.split_long(high)
            self.collapse_short(low, high)
            self.flip_for_valence()
            self.relax_and_project()

    def project_surface(self, points: np.ndarray) -> np.ndarray:
        if self._projector is None:
            self._projector = _SurfaceProjector(self.ref_vertices, self.ref_faces)
        return self._projector(points)

    def project_boundary(self, points: np.ndarray) -> np.ndarray:
        if len(points) == 0 or len(self.ref_segments) == 0:
            return points
        a = self.ref_vertices[self.ref_segments[:, 0]]
        b = self.ref_vertices[self.ref_segments[:, 1]]
        ab = b - a
        out = np.empty_like(points)
        for start in range(0, len(points), 256):
            p = points[start:start + 256]
            t = np.clip(((p[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18)[None], 0, 1)
            q = a[None] + t[..., None] * ab[None]
            best = np.argmin(((q - p[:, None]) ** 2).sum(-1), axis=1)
            out[start:start + 256] = q[np.arange(len(p)), best]
        return out

    def compact_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        faces = self.face_array()
        used = np.zeros(len(self.pos), bool)
        used[faces.ravel()] = True
        index = np.nonzero(used)[0]
        remap = np.full(len(self.pos), -1)
        remap[index] = np.arange(len(index))
        verts = self.positions()[index]
        return verts, remap[faces], index


def _dist2(a, b) -> float:
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return dx * dx + dy * dy + dz * dz


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _ring_mean(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(N, 3) mean of each vertex's neighbours along `edges` (E, 2); the vertex itself if it has none."""
    n = len(vertices)
    sums = np.zeros((n, 3))
    counts = np.zeros(n)
    for k, other in ((0, 1), (1, 0)):
        for axis in range(3):
            sums[:, axis] += np.bincount(edges[:, k], weights=vertices[edges[:, other], axis], minlength=n)
        counts += np.bincount(edges[:, k], minlength=n)
    return np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], vertices)


def _interior_edge_opposites(faces: np.ndarray) -> np.ndarray:
    """(I, 4) for every edge shared by two faces: its vertices a < b and the two opposite vertices."""
    if len(faces) == 0:
        return np.zeros((0, 4), np.int64)
    e = np.concatenate([faces[:, [0, 1, 2]], faces[:, [1, 2, 0]], faces[:, [2, 0, 1]]])
    low, high = e[:, :2].min(1), e[:, :2].max(1)
    keys = low * (int(high.max()) + 1) + high
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    first = np.nonzero(keys[1:] == keys[:-1])[0]
    first = first[(first + 2 >= len(keys)) | (keys[np.minimum(first + 2, len(keys) - 1)] != keys[first])]
    first = first[(first == 0) | (keys[np.maximum(first - 1, 0)] != keys[first])]  # exactly two faces
    i, j = order[first], order[first + 1]
    return np.stack([low[i], high[i], e[i, 2], e[j, 2]], 1)


class _SurfaceProjector:
    """Closest points on a reference triangle mesh (a Warp BVH query)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from warp_kernels.collision import BodyCollider, closest_points

        self._collider = BodyCollider(vertices, faces)
        self._closest = closest_points
        self._span = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        if len(points) == 0:
            return points
        return self._closest(self._collider, points, self._span)


def isotropic_remesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    target_edge: float,
    *,
    iterations: int = 6,
) -> tuple[np.ndarray, np.ndarray]:
    """Remesh to nearly equilateral triangles with edges close to `target_edge` [m].

    Botsch & Kobbelt style: split edges above 4/3 target, collapse below 4/5, flip towards
    valence 6 (4 on the boundary), relax tangentially and project back onto the input surface
    (boundary vertices onto the input boundary). Boundary loops keep their number and course.
    """
    remesher = _Remesher(vertices, faces, vertices, faces)
    remesher.run(target_edge, iterations)
    remesher.flip_for_valence()
    verts, out_faces, _ = remesher.compact_arrays()
    return verts, out_faces


REMESH_EDGE_SCALE = 1.02
"""The remesher ends with about 4 % fewer vertices than the equilateral estimate on the built-in
garments (its edges come out ~2 % long): `remesh_to_vertex_count` asks for estimate / this."""


def edge_for_vertex_count(vertices: np.ndarray, faces: np.ndarray, vertex_count: int) -> float:
    """Edge length [m] of an equilateral triangulation of the surface with about `vertex_count`
    vertices: V = F / 2 + B / 2 (Euler, large meshes), F = area / (sqrt(3) / 4 e^2), B = boundary
    length / e."""
    area = float(triangle_areas(vertices, faces).sum())
    boundary = boundary_edges(faces)
    length = float(np.linalg.norm(vertices[boundary[:, 0]] - vertices[boundary[:, 1]], axis=1).sum())
    a, b = 2.0 * area / np.sqrt(3.0), 0.5 * length  # a u^2 + b u = V with u = 1 / e
    u = (-b + np.sqrt(b * b + 4.0 * a * vertex_count)) / (2.0 * a)
    return float(1.0 / u)


def remesh_to_vertex_count(
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_count: int,
    *,
    iterations: int = 6,
    tolerance: float = 0.03,
) -> tuple[np.ndarray, np.ndarray]:
    """`isotropic_remesh` with the edge length chosen for about `vertex_count` vertices.

    The first estimate comes from the area and boundary length; when the result is off by more
    than `tolerance` (relative), the edge length is corrected and two more rounds run on the
    remeshed surface (at most twice), instead of starting over.
    """
    edge = edge_for_vertex_count(vertices, faces, vertex_count) / REMESH_EDGE_SCALE
    remesher = _Remesher(vertices, faces, vertices, faces)
    remesher.run(edge, iterations)
    for _ in range(2):
        count = remesher.vertex_count()
        if abs(count / vertex_count - 1.0) <= tolerance:
            break
        edge *= np.sqrt(count / vertex_count)
        remesher.run(edge, 2)
    remesher.flip_for_valence()
    verts, out_faces, _ = remesher.compact_arrays()
    return verts, out_faces
