"""Collision of cloth particles with an animated body mesh.

The body is a `wp.Mesh` over the (1 cm-inflated) skinned body whose points are rewritten every
substep. A particle closer than `thickness` to the body surface, measured along the body's
interpolated vertex normal at the closest point, is pushed out to `thickness`, and its
displacement relative to the body surface point is reduced by Coulomb friction (position-based:
static while the tangential slip is below `friction` times the push-out, else shortened by that
amount). The smooth normal also gives the inside/outside sign, which is robust for particles
near the surface without a closed mesh.

Two ways to find the closest point:
- `collide_with_body`: a BVH query per particle (the mesh refit to the current points);
- `closest_faces` + `collide_with_faces` (the cloth solver's): the BVH is queried every few
  substeps for each particle's closest face on each of two body parts (trunk and limbs, one
  `wp.Mesh` each); in between, the closest point on those triangles stands in for the closest
  point on the body (exact while they stay the closest faces, which change slowly), so the
  substeps need neither a query nor a refit. Two parts keep the switch between an arm and the
  torso (cloth under the arm) immediate.
The query distance also bounds how deep inside a particle can be and still be pushed out: keep
it below a limb's radius. Deeper, a particle is through that limb (cloth squeezed between an arm
and the torso), and pushing it out of the far side wraps the cloth around the limb: the tug of
war between the edges and the collision that follows stretched armpit edges to 10 times their
rest length with a 5 cm query distance.

Particle self-collision (optional, off by default) is `self_collision.py`: a Warp module of its
own, so the default cloth path never compiles it.

Forward-only kernels: the module is built with `enable_backward` off.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

from ._common import ensure_init  # noqa: E402 - Warp starts quiet, as for the other kernel modules
from .cloth import PRESSED_COS  # noqa: E402 - the same test as the contact-aware strain limit's

ensure_init()

__all__ = [
    "BodyCollider",
    "ContactPlanes",
    "lerp_points",
    "vertex_normals",
    "collide_with_body",
    "closest_faces",
    "collide_with_faces",
    "closest_point_triangle",
    "signed_distance",
    "closest_points",
    "collide_reference",
    "collide_particle",
    "closest_point_triangle_reference",
]

DEVICE = "cpu"

QUERY_CHUNK = 2000
"""BVH queries worth a thread of their own (`closest_faces` splits larger batches)."""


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


@wp.func
def _closest_point_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Closest point to p on triangle (a, b, c) as vec3(u, v, squared distance): the point is
    u a + v b + (1 - u - v) c (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return wp.vec3(1.0, 0.0, wp.length_sq(ap))
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return wp.vec3(0.0, 1.0, wp.length_sq(bp))
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return wp.vec3(1.0 - t, t, wp.length_sq(p - (a + ab * t)))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return wp.vec3(0.0, 0.0, wp.length_sq(cp))
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return wp.vec3(1.0 - t, 0.0, wp.length_sq(p - (a + ac * t)))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.vec3(0.0, 1.0 - t, wp.length_sq(p - (b + (c - b) * t)))
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return wp.vec3(1.0 - v - w, v, wp.length_sq(p - (a + ab * v + ac * w)))


@wp.func
def _contact_response(
    x: wp.vec3, x_prev: wp.vec3, p: wp.vec3, p_prev: wp.vec3, n: wp.vec3, thickness: float, friction: float
):
    """Position of a particle at x after pushing it out to `thickness` along n from the surface
    point p (which was at p_prev at the substep's start), with position-based Coulomb friction."""
    depth = thickness - wp.dot(x - p, n)
    if depth <= 0.0:
        return x
    x = x + n * depth
    # friction against the body's own motion at the contact point over this substep
    slip = (x - x_prev) - (p - p_prev)
    tangential = slip - n * wp.dot(slip, n)
    length = wp.length(tangential)
    if length > 0.0:
        limit = friction * depth
        if length <= limit:
            x = x - tangential
        else:
            x = x - tangential * (limit / length)
    return x


@wp.func
def _held_in_pinch(
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    points_prev: wp.array(dtype=wp.vec3),
    f0: int,
    f1: int,
    x: wp.vec3,
    x_prev: wp.vec3,
    thickness: float,
):
    """(1, position) for a particle touching faces f0 and f1 of two parts that face each other
    (pressed between them: armpit, wrist on the hip), else (0, x). The pressed particle moves
    with the two parts (the mean of their surface points' motion over the substep) and sits
    halfway across the gap between them; where the parts overlap by more than `thickness`, on
    the surface of the part it is nearer leaving. Pushing it out of one part, into the other,
    squeezes the cloth out of the pinch and stretches it round the limb instead."""
    t0 = faces[f0]
    t1 = faces[f1]
    uv0 = _closest_point_triangle(x, points[t0[0]], points[t0[1]], points[t0[2]])
    uv1 = _closest_point_triangle(x, points[t1[0]], points[t1[1]], points[t1[2]])
    p0, n0 = _surface_frame(faces, points, normals, f0, uv0[0], uv0[1])
    p1, n1 = _surface_frame(faces, points, normals, f1, uv1[0], uv1[1])
    if wp.dot(n0, n1) >= PRESSED_COS:
        return int(0), x
    q0, _n0 = _surface_frame(faces, points_prev, normals, f0, uv0[0], uv0[1])
    q1, _n1 = _surface_frame(faces, points_prev, normals, f1, uv1[0], uv1[1])
    held = x_prev + ((p0 - q0) + (p1 - q1)) * 0.5
    # heights along the axis from part 0's surface (0) towards part 1's (gap)
    axis = wp.normalize(n0 - n1)
    gap = wp.dot(p1 - p0, axis)
    height = gap * 0.5
    if gap < -thickness:
        height = 0.0
        if wp.dot(held - p0, axis) < gap * 0.5:
            height = gap
    return int(1), held + axis * (height - wp.dot(held - p0, axis))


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
    if wp.dot(x - p, n) >= thickness:
        return
    p_prev, n_prev = _surface_frame(faces, points_prev, normals, query.face, query.u, query.v)
    x_out[i] = _contact_response(x, x_prev_in[i], p, p_prev, n, thickness, friction)


@wp.kernel
def _closest_faces_kernel(
    mesh_a: wp.uint64,
    faces_a: wp.array(dtype=int),
    mesh_b: wp.uint64,
    faces_b: wp.array(dtype=int),
    part_count: int,
    query_distance: float,
    offset: int,
    x_in: wp.array(dtype=wp.vec3),
    face_out: wp.array(dtype=wp.vec2i),
):
    i = wp.tid() + offset
    x = x_in[i]
    fa = int(-1)
    fb = int(-1)
    query = wp.mesh_query_point_no_sign(mesh_a, x, query_distance)
    if query.result:
        fa = faces_a[query.face]
    if part_count > 1:
        query = wp.mesh_query_point_no_sign(mesh_b, x, query_distance)
        if query.result:
            fb = faces_b[query.face]
    face_out[i] = wp.vec2i(fa, fb)


@wp.func
def collide_particle(
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    points_prev: wp.array(dtype=wp.vec3),
    thickness: float,
    friction: float,
    pinch_friction: float,
    pinch_hold: int,
    face: wp.vec2i,
    x: wp.vec3,
    x_prev: wp.vec3,
    i: int,
    plane_point_out: wp.array(dtype=wp.vec3, ndim=2),
    plane_normal_out: wp.array(dtype=wp.vec3, ndim=2),
):
    """Particle i at x after the collision with its (up to two) candidate faces (`face`, -1 =
    none); writes its contact half-spaces. One function for the forward kernel here and the
    differentiable one of `cloth_grad` (the same response, so both simulate the same cloth)."""
    for k in range(2):
        plane_normal_out[i, k] = wp.vec3(0.0)
    # the nearer of the closest points on the (up to two) candidate faces
    best = int(-1)
    best_uv = wp.vec3(0.0, 0.0, 1.0e30)
    touching = int(0)
    for k in range(2):
        f = face[k]
        if f >= 0:
            t = faces[f]
            uv = _closest_point_triangle(x, points[t[0]], points[t[1]], points[t[2]])
            pk, nk = _surface_frame(faces, points, normals, f, uv[0], uv[1])
            if wp.dot(x - pk, nk) < thickness:
                touching += 1
            # the half-space outside this part's tangent plane there, `thickness` off it
            # (`cloth.limit_strain` after the collision slides the particle along it)
            plane_point_out[i, k] = pk + nk * thickness
            plane_normal_out[i, k] = nk
            if uv[2] < best_uv[2]:
                best = f
                best_uv = uv
    if best < 0:
        return x
    if touching > 1 and pinch_hold != 0:
        pressed, held = _held_in_pinch(faces, points, normals, points_prev, face[0], face[1], x, x_prev, thickness)
        if pressed != 0:
            # free to slide in the contact-aware strain limit: the pinch moves it next substep
            for k in range(2):
                plane_normal_out[i, k] = wp.vec3(0.0)
            return held
    mu = friction
    if touching > 1 and pinch_friction >= 0.0:
        # pinched between two parts (armpit, wrist on the hip): the two frictions drag the cloth
        # apart as the parts slide over each other and tear it; let it slip out of the pinch
        mu = pinch_friction
    p, n = _surface_frame(faces, points, normals, best, best_uv[0], best_uv[1])
    y = x
    if wp.dot(x - p, n) < thickness:
        p_prev, n_prev = _surface_frame(faces, points_prev, normals, best, best_uv[0], best_uv[1])
        y = _contact_response(x, x_prev, p, p_prev, n, thickness, mu)
    # a particle behind a part's plane after the collision is beyond where that part curves away
    # (over the box's edge, round the arm) or inside it where two parts overlap: that plane does
    # not bound where the particle may go
    for k in range(2):
        if wp.dot(y - plane_point_out[i, k], plane_normal_out[i, k]) < -1.0e-6:
            plane_normal_out[i, k] = wp.vec3(0.0)
    return y


@wp.kernel
def _collide_faces_kernel(
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    points_prev: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    thickness: float,
    friction: float,
    pinch_friction: float,
    pinch_hold: int,
    face_in: wp.array(dtype=wp.vec2i),
    x_prev_in: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    plane_point_out: wp.array(dtype=wp.vec3, ndim=2),
    plane_normal_out: wp.array(dtype=wp.vec3, ndim=2),
):
    i = wp.tid()
    if inv_mass[i] == 0.0:
        for k in range(2):
            plane_normal_out[i, k] = wp.vec3(0.0)
        return
    x_out[i] = collide_particle(faces, points, normals, points_prev, thickness, friction, pinch_friction, pinch_hold,
                                face_in[i], x_out[i], x_prev_in[i], i, plane_point_out, plane_normal_out)


@wp.kernel
def _closest_point_triangle_kernel(
    triangles: wp.array(dtype=wp.vec3, ndim=2),
    x_in: wp.array(dtype=wp.vec3),
    uvd_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    uvd_out[i] = _closest_point_triangle(x_in[i], triangles[i, 0], triangles[i, 1], triangles[i, 2])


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


# ----------------------------------------------------------------------------------------------
# Host side


class BodyCollider:
    """The animated collision body: refittable `wp.Mesh`es plus the previous points and normals.

    The body may be split in two parts (trunk and limbs, say) whose surfaces can squeeze cloth
    between them; `closest_faces` then finds each particle's closest face on either part.

    Attributes:
        faces: (F,) vec3i triangles; points: (V,) vec3 current positions [m] (the meshes' own
        array); points_prev: positions at the previous substep; normals: (V,) unit normals.
        mesh: the `wp.Mesh` over all faces; part_meshes / part_faces: one mesh per part and the
        (F_part,) int32 ids of its faces in `faces`. Meshes are refit lazily, before a query.
    """

    def __init__(self, points: np.ndarray, faces: np.ndarray, parts: np.ndarray | None = None):
        """Args: points (V, 3) [m]; faces (F, 3) int; parts (F,) int part of each face (0 or 1),
        None = one part."""
        points = np.asarray(points, np.float32)
        faces = np.asarray(faces, np.int32)
        self.vertex_count = points.shape[0]
        self.faces = wp.array(faces, dtype=wp.vec3i, device=DEVICE)
        self.points = wp.array(points, dtype=wp.vec3, device=DEVICE)
        self.points_prev = wp.array(points, dtype=wp.vec3, device=DEVICE)
        self.normals = wp.zeros(self.vertex_count, dtype=wp.vec3, device=DEVICE)
        self._mesh = wp.Mesh(points=self.points, indices=wp.array(faces.ravel(), dtype=int, device=DEVICE))
        parts = np.zeros(len(faces), np.int64) if parts is None else np.asarray(parts, np.int64)
        ids = [np.nonzero(parts == k)[0].astype(np.int32) for k in (0, 1)]
        ids = [k for k in ids if len(k)] or [np.arange(len(faces), dtype=np.int32)]
        if len(ids) == 1:
            self.part_faces = [wp.array(ids[0], dtype=int, device=DEVICE)]
            self._part_meshes = [self._mesh]
        else:
            self.part_faces = [wp.array(k, dtype=int, device=DEVICE) for k in ids]
            self._part_meshes = [
                wp.Mesh(points=self.points, indices=wp.array(faces[k].ravel(), dtype=int, device=DEVICE)) for k in ids
            ]
        self._stale: set[int] = set()
        vertex_normals(self.faces, self.points, self.normals)

    @property
    def mesh(self) -> wp.Mesh:
        """The mesh over all faces, refit to the current points."""
        self._fresh(self._mesh)
        return self._mesh

    @property
    def part_meshes(self) -> list[wp.Mesh]:
        """One mesh per part, refit to the current points."""
        for mesh in self._part_meshes:
            self._fresh(mesh)
        return self._part_meshes

    def _fresh(self, mesh: wp.Mesh) -> None:
        if id(mesh) in self._stale:
            mesh.refit()
            self._stale.discard(id(mesh))

    def set_points(self, points_a, points_b, alpha: float, normals_a=None, normals_b=None) -> None:
        """Move the body to lerp(a, b, alpha) (Warp arrays (V,) vec3 [m]), keep the old points
        as `points_prev`; normals are lerped from `normals_a/b` when given, else rebuilt. The
        meshes are refit when next queried."""
        wp.copy(self.points_prev, self.points)
        lerp_points(points_a, points_b, alpha, self.points)
        if normals_a is not None and normals_b is not None:
            lerp_points(normals_a, normals_b, alpha, self.normals)
        else:
            vertex_normals(self.faces, self.points, self.normals)
        self._stale = {id(self._mesh)} | {id(m) for m in self._part_meshes}

    def reset_points(self, points) -> None:
        """Teleport the body to `points` (Warp (V,) vec3 or numpy (V, 3)) with zero velocity."""
        if isinstance(points, np.ndarray):
            points = wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=DEVICE)
        wp.copy(self.points, points)
        wp.copy(self.points_prev, points)
        vertex_normals(self.faces, self.points, self.normals)
        self._stale = {id(self._mesh)} | {id(m) for m in self._part_meshes}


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


def closest_faces(body: BodyCollider, query_distance: float, x, face_out) -> None:
    """For each particle x (N,) vec3 [m], its closest face on part 0 and on part 1 into face_out
    (N,) vec2i (ids into `body.faces`; -1 beyond `query_distance` [m], or for a missing part)."""
    if x.shape[0] == 0:
        return
    from ._common import chunk_bounds, run_chunks

    meshes = body.part_meshes
    mesh_b, faces_b = (meshes[1], body.part_faces[1]) if len(meshes) > 1 else (meshes[0], body.part_faces[0])

    def query(_, start: int, stop: int) -> None:
        wp.launch(
            _closest_faces_kernel, dim=stop - start,
            inputs=[meshes[0].id, body.part_faces[0], mesh_b.id, faces_b, len(meshes), float(query_distance), start, x],
            outputs=[face_out], device=DEVICE,
        )

    # the particles' queries are independent: split over threads (Warp's CPU launches release the GIL)
    run_chunks(chunk_bounds(x.shape[0], x.shape[0] * len(meshes), QUERY_CHUNK), query)


def collide_with_faces(
    body: BodyCollider, face, inv_mass, thickness: float, friction: float, x_prev, x, *, pinch_friction: float = -1.0,
    planes=None, pinch_hold: bool = False,
) -> None:
    """`collide_with_body` against given faces (from `closest_faces`): the nearer of the closest
    points on each particle's (up to two) triangles stands in for the closest point on the body.

    Arrays: face (N,) vec2i body face ids (-1 = none), inv_mass (N,) float (0 = pinned,
    untouched), x_prev (N,) vec3 positions at the substep's start (friction), x (N,) vec3 [m].
    pinch_friction: the friction coefficient of particles in contact with both parts at once
    (pinched between them); negative = `friction`.
    pinch_hold: a particle in contact with two parts that face each other is held between them
    and moves with them (`_held_in_pinch`) instead of being pushed out of the nearer.
    planes: optional `ContactPlanes` that receive per particle and part the half-space outside the
    tangent plane at its closest point, `thickness` off it (zero normal: no face).
    """
    if x.shape[0] == 0:
        return
    if planes is None:
        planes = ContactPlanes(x.shape[0])
    wp.launch(
        _collide_faces_kernel, dim=x.shape[0],
        inputs=[body.faces, body.points, body.normals, body.points_prev, inv_mass, float(thickness), float(friction),
                float(pinch_friction), int(bool(pinch_hold)), face, x_prev],
        outputs=[x, planes.points, planes.normals], device=DEVICE,
    )


class ContactPlanes:
    """Per particle and body part (trunk, limb) the half-space {y : (y - point) . normal >= 0}
    outside the tangent plane at its closest point on that part (`collide_with_faces`): (N, 2)
    vec3 arrays, a zero normal where the particle had no face of the part. A move that keeps a
    particle in its half-spaces does not push it into the body (up to the surface's curvature)."""

    def __init__(self, count: int):
        self.points = wp.zeros((count, 2), dtype=wp.vec3, device=DEVICE)
        self.normals = wp.zeros((count, 2), dtype=wp.vec3, device=DEVICE)


def closest_point_triangle(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) (u, v, squared distance [m^2]) of the closest point to points[i] (N, 3) [m] on
    triangles[i] (N, 3, 3) [m]: the point is u t0 + v t1 + (1 - u - v) t2 (the kernel helper)."""
    count = len(points)
    out = wp.empty(count, dtype=wp.vec3, device=DEVICE)
    if count:
        wp.launch(
            _closest_point_triangle_kernel, dim=count,
            inputs=[wp.array(np.asarray(triangles, np.float32), dtype=wp.vec3, device=DEVICE),
                    wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=DEVICE)],
            outputs=[out], device=DEVICE,
        )
    return out.numpy().astype(np.float64)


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


def closest_point_triangle_reference(p, a, b, c):
    """Numpy twin of `_closest_point_triangle` by another route: the projection onto the plane
    when it falls inside, else the closest of the three edges' clamped projections.
    Returns (u, v, squared distance) with the point u a + v b + (1 - u - v) c."""
    p, a, b, c = (np.asarray(q, np.float64) for q in (p, a, b, c))
    corners = np.stack([a, b, c])
    normal = np.cross(b - a, c - a)
    q = p - normal * ((p - a) @ normal) / (normal @ normal)
    # barycentric weights of the projection
    area = normal @ normal
    weights = np.array([np.cross(corners[(k + 1) % 3] - q, corners[(k + 2) % 3] - q) @ normal / area for k in range(3)])
    if (weights >= 0).all():
        return weights[0], weights[1], float((p - q) @ (p - q))
    best = None
    for k in range(3):
        s, e = corners[k], corners[(k + 1) % 3]
        t = np.clip((p - s) @ (e - s) / ((e - s) @ (e - s)), 0.0, 1.0)
        d2 = float(((s + t * (e - s)) - p) @ ((s + t * (e - s)) - p))
        if best is None or d2 < best[0]:
            w = np.zeros(3)
            w[k], w[(k + 1) % 3] = 1.0 - t, t
            best = (d2, w)
    return best[1][0], best[1][1], best[0]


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
