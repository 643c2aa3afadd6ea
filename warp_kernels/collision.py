"""Collision of cloth particles with an animated body mesh, and particle self-collision.

The body is a `wp.Mesh` over the (1 cm-inflated) skinned body whose points are rewritten and
refitted every substep. A particle closer than `thickness` to the body surface, measured along
the body's interpolated vertex normal at the closest point, is pushed out to `thickness`, and its
displacement relative to the body surface point is reduced by Coulomb friction (position-based:
static while the tangential slip is below `friction` times the push-out, else shortened by that
amount). The smooth normal also gives the inside/outside sign, which is robust for particles
near the surface without a closed mesh.

Self-collision (optional) keeps particles that are far apart on the rest garment at least
`radius` apart, found with a `wp.HashGrid`; each particle moves only itself (Jacobi), so the
kernel is race-free on any device.

Forward-only kernels: the module is built with `enable_backward` off.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

__all__ = [
    "BodyCollider",
    "lerp_points",
    "vertex_normals",
    "collide_with_body",
    "signed_distance",
    "self_collide",
    "closest_points",
    "collide_reference",
]

DEVICE = "cpu"


# ----------------------------------------------------------------------------------------------
# Helpers


@wp.func
def _surface_frame(
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    face: int,
    u: float,
    v: float,
):
    """Closest surface point and the interpolated unit normal there (barycentric u, v, 1-u-v)."""
    f = faces[face]
    w = 1.0 - u - v
    p = points[f[0]] * u + points[f[1]] * v + points[f[2]] * w
    n = normals[f[0]] * u + normals[f[1]] * v + normals[f[2]] * w
    return p, wp.normalize(n)


# ----------------------------------------------------------------------------------------------
# Kernels


@wp.kernel
def _lerp_kernel(
    a_in: wp.array(dtype=wp.vec3),
    b_in: wp.array(dtype=wp.vec3),
    alpha: float,
    out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    out[i] = a_in[i] * (1.0 - alpha) + b_in[i] * alpha


@wp.kernel
def _face_normal_kernel(
    faces: wp.array(dtype=wp.vec3i),
    points_in: wp.array(dtype=wp.vec3),
    normals_out: wp.array(dtype=wp.vec3),
):
    t = wp.tid()
    f = faces[t]
    n = wp.cross(points_in[f[1]] - points_in[f[0]], points_in[f[2]] - points_in[f[0]])
    wp.atomic_add(normals_out, f[0], n)
    wp.atomic_add(normals_out, f[1], n)
    wp.atomic_add(normals_out, f[2], n)


@wp.kernel
def _normalize_kernel(normals_out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    normals_out[i] = wp.normalize(normals_out[i])


@wp.kernel
def _collide_kernel(
    mesh: wp.uint64,
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    points_prev: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    thickness: float,
    friction: float,
    query_distance: float,
    x_prev_in: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    if inv_mass[i] == 0.0:
        return
    x = x_out[i]
    query = wp.mesh_query_point_no_sign(mesh, x, query_distance)
    if not query.result:
        return
    p, n = _surface_frame(faces, points, normals, query.face, query.u, query.v)
    depth = thickness - wp.dot(x - p, n)
    if depth <= 0.0:
        return
    x = x + n * depth
    # friction against the body's own motion at the contact point over this substep
    p_prev, n_prev = _surface_frame(faces, points_prev, normals, query.face, query.u, query.v)
    slip = (x - x_prev_in[i]) - (p - p_prev)
    tangential = slip - n * wp.dot(slip, n)
    length = wp.length(tangential)
    if length > 0.0:
        limit = friction * depth
        if length <= limit:
            x = x - tangential
        else:
            x = x - tangential * (limit / length)
    x_out[i] = x


@wp.kernel
def _signed_distance_kernel(
    mesh: wp.uint64,
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    query_distance: float,
    x_in: wp.array(dtype=wp.vec3),
    distance_out: wp.array(dtype=float),
):
    i = wp.tid()
    x = x_in[i]
    query = wp.mesh_query_point_no_sign(mesh, x, query_distance)
    if not query.result:
        distance_out[i] = query_distance
        return
    p, n = _surface_frame(faces, points, normals, query.face, query.u, query.v)
    d = wp.length(x - p)
    if wp.dot(x - p, n) < 0.0:
        d = -d
    distance_out[i] = d


@wp.kernel
def _closest_point_kernel(
    mesh: wp.uint64,
    query_distance: float,
    x_in: wp.array(dtype=wp.vec3),
    closest_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    x = x_in[i]
    query = wp.mesh_query_point_no_sign(mesh, x, query_distance)
    if query.result:
        closest_out[i] = wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    else:
        closest_out[i] = x


@wp.kernel
def _self_collide_kernel(
    grid: wp.uint64,
    rest: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    radius: float,
    x_in: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
):
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)
    if i == -1:
        return
    x = x_in[i]
    if inv_mass[i] == 0.0:
        x_out[i] = x
        return
    correction = wp.vec3(0.0, 0.0, 0.0)
    count = int(0)
    neighbors = wp.hash_grid_query(grid, x, radius)
    for j in neighbors:
        if j != i:
            d = x - x_in[j]
            length = wp.length(d)
            if length < radius and length > 1.0e-9:
                if wp.length(rest[i] - rest[j]) > 2.0 * radius:
                    correction = correction + d * (0.5 * (radius - length) / length)
                    count += 1
    if count > 0:
        x = x + correction / float(count)
    x_out[i] = x


# ----------------------------------------------------------------------------------------------
# Host side


class BodyCollider:
    """The animated collision body: a refittable `wp.Mesh` plus its previous points and normals.

    Attributes:
        faces: (F,) vec3i triangles; points: (V,) vec3 current positions [m] (the mesh's own
        array); points_prev: positions at the previous substep; normals: (V,) unit normals.
        mesh: the `wp.Mesh` (refit after every change of `points`).
    """

    def __init__(self, points: np.ndarray, faces: np.ndarray):
        points = np.asarray(points, np.float32)
        faces = np.asarray(faces, np.int32)
        self.vertex_count = points.shape[0]
        self.faces = wp.array(faces, dtype=wp.vec3i, device=DEVICE)
        self.points = wp.array(points, dtype=wp.vec3, device=DEVICE)
        self.points_prev = wp.array(points, dtype=wp.vec3, device=DEVICE)
        self.normals = wp.zeros(self.vertex_count, dtype=wp.vec3, device=DEVICE)
        self.mesh = wp.Mesh(points=self.points, indices=wp.array(faces.ravel(), dtype=int, device=DEVICE))
        vertex_normals(self.faces, self.points, self.normals)

    def set_points(self, points_a, points_b, alpha: float, normals_a=None, normals_b=None) -> None:
        """Move the body to lerp(a, b, alpha) (Warp arrays (V,) vec3 [m]), keep the old points
        as `points_prev`, refit; normals are lerped from `normals_a/b` when given, else rebuilt."""
        wp.copy(self.points_prev, self.points)
        lerp_points(points_a, points_b, alpha, self.points)
        if normals_a is not None and normals_b is not None:
            lerp_points(normals_a, normals_b, alpha, self.normals)
        else:
            vertex_normals(self.faces, self.points, self.normals)
        self.mesh.refit()

    def reset_points(self, points) -> None:
        """Teleport the body to `points` (Warp (V,) vec3 or numpy (V, 3)) with zero velocity."""
        if isinstance(points, np.ndarray):
            points = wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=DEVICE)
        wp.copy(self.points, points)
        wp.copy(self.points_prev, points)
        vertex_normals(self.faces, self.points, self.normals)
        self.mesh.refit()


def lerp_points(a, b, alpha: float, out) -> None:
    """out = (1 - alpha) a + alpha b; arrays (V,) vec3."""
    if out.shape[0] == 0:
        return
    wp.launch(_lerp_kernel, dim=out.shape[0], inputs=[a, b, float(alpha)], outputs=[out], device=DEVICE)


def vertex_normals(faces, points, out) -> None:
    """Area-weighted unit vertex normals of a triangle mesh: faces (F,) vec3i, points/out (V,) vec3."""
    if out.shape[0] == 0:
        return
    out.zero_()
    wp.launch(_face_normal_kernel, dim=faces.shape[0], inputs=[faces, points], outputs=[out], device=DEVICE)
    wp.launch(_normalize_kernel, dim=out.shape[0], inputs=[], outputs=[out], device=DEVICE)


def collide_with_body(
    body: BodyCollider, inv_mass, thickness: float, friction: float, query_distance: float, x_prev, x
) -> None:
    """Push particles x (N,) vec3 [m] out to `thickness` [m] from the body, with friction.

    Args:
        inv_mass: (N,) float inverse masses (0 = pinned, untouched).
        friction: Coulomb coefficient (dimensionless).
        query_distance: particles farther than this [m] from the surface are not looked at; it
            also bounds how deep inside a particle can be and still be found.
        x_prev: (N,) vec3 positions at the substep's start (for the friction slip).
    """
    if x.shape[0] == 0:
        return
    wp.launch(
        _collide_kernel, dim=x.shape[0],
        inputs=[body.mesh.id, body.faces, body.points, body.normals, body.points_prev, inv_mass, float(thickness),
                float(friction), float(query_distance), x_prev],
        outputs=[x], device=DEVICE,
    )


def signed_distance(body: BodyCollider, x, query_distance: float, out=None) -> np.ndarray:
    """(N,) signed distance [m] of points x (N,) vec3 to the body surface, negative inside;
    `query_distance` for points farther than that."""
    count = x.shape[0]
    if out is None:
        out = wp.empty(count, dtype=float, device=DEVICE)
    if count:
        wp.launch(
            _signed_distance_kernel, dim=count,
            inputs=[body.mesh.id, body.faces, body.points, body.normals, float(query_distance), x],
            outputs=[out], device=DEVICE,
        )
    return out.numpy().copy()


def closest_points(body: BodyCollider, points: np.ndarray, query_distance: float) -> np.ndarray:
    """(N, 3) closest points [m] on the body surface to `points` (N, 3) [m]; points farther than
    `query_distance` come back unchanged."""
    points = np.asarray(points, np.float32)
    if len(points) == 0:
        return points.astype(np.float64)
    x = wp.array(points, dtype=wp.vec3, device=DEVICE)
    out = wp.empty(len(points), dtype=wp.vec3, device=DEVICE)
    wp.launch(_closest_point_kernel, dim=len(points), inputs=[body.mesh.id, float(query_distance), x], outputs=[out], device=DEVICE)
    return out.numpy().astype(np.float64)


def self_collide(grid, rest, inv_mass, radius: float, x_in, x_out) -> None:
    """Separate particles closer than `radius` [m] whose rest positions are over 2 radius apart.

    `grid` must have been built on x_in with a cell size >= radius. Arrays (N,) vec3 / float;
    x_out receives every particle (moved or not).
    """
    if x_in.shape[0] == 0:
        return
    wp.launch(
        _self_collide_kernel, dim=x_in.shape[0], inputs=[grid.id, rest, inv_mass, float(radius), x_in],
        outputs=[x_out], device=DEVICE,
    )


def collide_reference(x, x_prev, p, p_prev, n, thickness, friction):
    """Numpy twin of one particle's body collision response (contact point p, unit normal n)."""
    x, x_prev, p, p_prev, n = (np.asarray(a, np.float64) for a in (x, x_prev, p, p_prev, n))
    depth = thickness - (x - p) @ n
    if depth <= 0:
        return x
    x = x + n * depth
    slip = (x - x_prev) - (p - p_prev)
    tangential = slip - n * (slip @ n)
    length = np.linalg.norm(tangential)
    if length > 0:
        limit = friction * depth
        x = x - tangential * (1.0 if length <= limit else limit / length)
    return x
