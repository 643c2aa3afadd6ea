"""Triangle-mesh tools for garments: areas, topology queries, cutting along a scalar field.

All functions take and return plain numpy arrays: vertices (N, 3) float64 [m], faces (T, 3) int64
(counter-clockwise seen from outside). Isotropic remeshing is `remesh.py`; vertex normals are
`pipeline.core.normals`.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

__all__ = [
    "unique_edges",
    "edge_face_counts",
    "boundary_edges",
    "boundary_loops",
    "manifold_problems",
    "connected_components",
    "remove_unreferenced",
    "cut_mesh",
    "keep_component",
    "bending_pairs",
    "vertex_areas",
    "triangle_areas",
]


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(T,) triangle areas [m^2]."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    return 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) one third of the area of the triangles around each vertex [m^2] (sums to the total)."""
    areas = np.zeros(len(vertices))
    tri = triangle_areas(vertices, faces) / 3.0
    for k in range(3):
        np.add.at(areas, faces[:, k], tri)
    return areas


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(E, 2) sorted vertex pairs of every edge, each once, in lexicographic order."""
    return edge_face_counts(faces)[0]


def edge_face_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique sorted edges (E, 2) in lexicographic order and how many faces hold each (E,)."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    low, high = e.min(1), e.max(1)
    base = int(high.max()) + 1
    keys, counts = np.unique(low * base + high, return_counts=True)  # 1-D: much faster than axis=0
    return np.stack([keys // base, keys % base], 1), counts


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) sorted vertex pairs of the edges held by one face only."""
    edges, counts = edge_face_counts(faces)
    return edges[counts == 1]


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Closed boundary loops as vertex id arrays, in the order the boundary half-edges run.

    Raises ValueError when the boundary is not a set of simple loops (a non-manifold boundary).
    """
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = {(int(a), int(b)) for a, b in directed}
    nxt: dict[int, int] = {}
    for a, b in directed:
        a, b = int(a), int(b)
        if (b, a) not in key:
            if a in nxt:
                raise ValueError(f"vertex {a} starts two boundary edges")
            nxt[a] = b
    loops = []
    seen: set[int] = set()
    for start in nxt:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt[start]
        while v != start:
            if v in seen or v not in nxt:
                raise ValueError(f"boundary through vertex {v} is not a simple loop")
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def manifold_problems(vertices: np.ndarray, faces: np.ndarray) -> list[str]:
    """Why the mesh is not an oriented 2-manifold with boundary ([] = it is)."""
    problems = []
    faces = np.asarray(faces)
    if len(faces) == 0:
        return ["no faces"]
    if np.any(faces[:, 0] == faces[:, 1]) or np.any(faces[:, 1] == faces[:, 2]) or np.any(faces[:, 0] == faces[:, 2]):
        problems.append("degenerate face (repeated vertex)")
    _, counts = edge_face_counts(faces)
    if np.any(counts > 2):
        problems.append(f"{int(np.sum(counts > 2))} edges shared by more than two faces")
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    if len(np.unique(directed, axis=0)) != len(directed):
        problems.append("inconsistent face orientation (a directed edge used twice)")
    try:
        boundary_loops(faces)
    except ValueError as err:
        problems.append(str(err))
    # every vertex's faces must form one fan (no bow-tie vertices)
    vf: dict[int, list[int]] = defaultdict(list)
    for f, tri in enumerate(faces):
        for v in tri:
            vf[int(v)].append(f)
    bowties = 0
    for v, fs in vf.items():
        # faces around v connect through edges containing v
        parent = {f: f for f in fs}

        def find(a):
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        by_other: dict[int, list[int]] = defaultdict(list)
        for f in fs:
            for u in faces[f]:
                if u != v:
                    by_other[int(u)].append(f)
        for group in by_other.values():
            for f in group[1:]:
                parent[find(f)] = find(group[0])
        if len({find(f) for f in fs}) > 1:
            bowties += 1
    if bowties:
        problems.append(f"{bowties} non-manifold (bow-tie) vertices")
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} unreferenced vertices")
    if not np.all(np.isfinite(vertices)):
        problems.append("non-finite vertex positions")
    return problems


def connected_components(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(N,) component label of every vertex (by shared edges); unreferenced vertices get their own."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(vertex_count, vertex_count))
    return cc(graph, directed=False)[1]


def remove_unreferenced(vertices: np.ndarray, faces: np.ndarray, *arrays: np.ndarray):
    """Drop vertices no face uses; returns (vertices, faces, *arrays re-indexed the same way)."""
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return (vertices[used], remap[faces], *(a[used] for a in arrays))


def keep_component(vertices: np.ndarray, faces: np.ndarray, seed: int | None = None, *arrays: np.ndarray):
    """Keep the connected component containing vertex `seed` (None: the largest by faces)."""
    labels = connected_components(faces, len(vertices))
    face_labels = labels[faces[:, 0]]
    keep = labels[seed] if seed is not None else np.bincount(face_labels).argmax()
    return remove_unreferenced(vertices, faces[face_labels == keep], *arrays)


def cut_mesh(vertices: np.ndarray, faces: np.ndarray, field: np.ndarray, *attributes: np.ndarray, snap: float = 1e-3):
    """Keep the part of the mesh where the per-vertex scalar `field` <= 0, cutting triangles exactly.

    The field is linear on each triangle; new vertices are put where it crosses zero on an edge.
    Vertices within `snap` (relative to the field's range along their edges) of zero are moved
    onto the cut first, so no sliver triangles appear. Per-vertex `attributes` (N, ...) are
    interpolated the same way. Returns (vertices, faces, *attributes) without unused vertices.
    """
    field = np.asarray(field, np.float64).copy()
    verts = [np.asarray(vertices, np.float64)]
    attrs = [[np.asarray(a, np.float64)] for a in attributes]
    # snap nearly-zero values so that cuts never create near-degenerate pieces
    scale = np.zeros(len(field))
    e = unique_edges(faces)
    spread = np.abs(field[e[:, 0]] - field[e[:, 1]])
    np.maximum.at(scale, e[:, 0], spread)
    np.maximum.at(scale, e[:, 1], spread)
    field[np.abs(field) < snap * 50 * np.maximum(scale, 1e-12)] = 0.0

    new_index: dict[tuple[int, int], int] = {}
    extra_pos: list[np.ndarray] = []
    extra_attr: list[list[np.ndarray]] = [[] for _ in attributes]
    base = len(field)

    def crossing(a: int, b: int) -> int:
        key = (a, b) if a < b else (b, a)
        idx = new_index.get(key)
        if idx is None:
            t = field[a] / (field[a] - field[b])
            extra_pos.append(verts[0][a] * (1 - t) + verts[0][b] * t)
            for k in range(len(attributes)):
                extra_attr[k].append(attrs[k][0][a] * (1 - t) + attrs[k][0][b] * t)
            idx = base + len(extra_pos) - 1
            new_index[key] = idx
        return idx

    fv = field[faces]
    keep_all = np.all(fv <= 0, axis=1)
    drop_all = np.all(fv >= 0, axis=1)
    out_faces = [faces[keep_all]]
    mixed = np.nonzero(~keep_all & ~drop_all)[0]
    new_faces = []
    for f in mixed:
        tri = [int(v) for v in faces[f]]
        poly = []
        for k in range(3):
            a, b = tri[k], tri[(k + 1) % 3]
            fa, fb = field[a], field[b]
            if fa <= 0:
                poly.append(a)
            if (fa < 0 < fb) or (fb < 0 < fa):
                poly.append(crossing(a, b))
        for k in range(1, len(poly) - 1):
            new_faces.append((poly[0], poly[k], poly[k + 1]))
    if new_faces:
        out_faces.append(np.array(new_faces, dtype=np.int64))
    all_faces = np.concatenate(out_faces).astype(np.int64)
    all_verts = np.concatenate([verts[0], np.array(extra_pos).reshape(-1, 3)])
    all_attrs = []
    for k, a in enumerate(attributes):
        extra = np.array(extra_attr[k]).reshape((-1,) + np.shape(a)[1:])
        all_attrs.append(np.concatenate([attrs[k][0], extra]))
    # drop zero-area triangles (all three vertices on the cut)
    area = triangle_areas(all_verts, all_faces)
    all_faces = all_faces[area > 1e-14]
    return remove_unreferenced(all_verts, all_faces, *all_attrs)


def bending_pairs(faces: np.ndarray) -> np.ndarray:
    """(B, 2) the two vertices opposite each interior edge (the ends of its bending 'cross edge')."""
    opposite: dict[tuple[int, int], list[int]] = defaultdict(list)
    for a, b, c in faces.tolist():
        for u, v, w in ((a, b, c), (b, c, a), (c, a, b)):
            opposite[(u, v) if u < v else (v, u)].append(w)
    pairs = [(o[0], o[1]) for o in opposite.values() if len(o) == 2 and o[0] != o[1]]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)
