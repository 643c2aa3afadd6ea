"""Area-weighted vertex normals of triangle meshes (numpy): bodies, garments, written layers.

The Warp kernels that compute normals on the device every substep (`warp_kernels.collision`) are
the GPU counterpart; everything numpy calls `vertex_normals` here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["vertex_normals"]

_MIN_LENGTH = 1e-12
"""Floor of the summed normal's length: a vertex on no triangle (or only on degenerate ones) gets a
zero normal instead of a division by zero. Real meshes here sum to far more (1 mm edges give
1e-6 m^2), so unit normals are exact."""


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals: the sum of the normals of the triangles around each vertex, each
    weighted by its area.

    Args:
        vertices: (V, 3) or (N, V, 3) positions [m]; the dtype is kept.
        faces: (F, 3) vertex indices, counter-clockwise seen from outside.
    Returns:
        Unit normals of the same shape as `vertices` (zero for vertices on no triangle).
    """
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim == 3:
        return np.stack([vertex_normals(v, faces) for v in vertices])
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    face_n = np.cross(v1 - v0, v2 - v0)  # length = 2 * area, so summing weights by area
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    norm = np.linalg.norm(normals, axis=-1, keepdims=True)
    return normals / np.maximum(norm, _MIN_LENGTH)
