"""Cloth kernels: constraint projections against their numpy twins, colouring, a hanging strip
against the catenary, and body collision against its twin."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import warp as wp

from warp_kernels import cloth, collision, self_collision

TOLERANCE = 1e-5
"""Kernel (float32) vs numpy reference (float64), metres."""


def _strip(length: float, width: float, n_long: int, n_wide: int):
    xs, zs = np.meshgrid(np.linspace(0, length, n_long), np.linspace(0, width, n_wide), indexing="ij")
    v = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], 1)
    f = []
    for i in range(n_long - 1):
        for j in range(n_wide - 1):
            a = i * n_wide + j
            f += [(a, a + 1, a + n_wide), (a + 1, a + n_wide + 1, a + n_wide)]
    return v, np.array(f)


def _edges(f):
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def test_colouring_separates_constraints_sharing_a_vertex():
    """Colour a grid's edges: no colour holds two constraints with a common vertex."""
    v, f = _strip(1.0, 0.5, 9, 5)
    e = _edges(f)
    order, offsets = cloth.color_constraints(e, len(v))
    assert sorted(order.tolist()) == list(range(len(e)))
    for c in range(len(offsets) - 1):
        ids = e[order[offsets[c]:offsets[c + 1]]].ravel()
        assert len(ids) == len(np.unique(ids))


def _data(v, f, masses, edges, bends, **compliance):
    return cloth.ClothSolverData(v, f, masses, edges, bends, **compliance)


def test_distance_kernel_matches_reference():
    """Project one stretched edge with compliance: kernel == numpy twin."""
    rest = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.1, 0]])
    f = np.array([[0, 1, 2]])
    data = _data(rest, f, np.array([0.01, 0.02, 0.0]), np.array([[0, 1]]), np.zeros((0, 2), int),
                 stretch_compliance=1e-4, bend_compliance=0.0, shear_compliance=0.0)
    x_np = np.array([[-0.01, 0.0, 0.005], [0.12, 0.01, 0.0], [0.0, 0.1, 0.0]])
    x = wp.array(x_np.astype(np.float32), dtype=wp.vec3)
    dt = 1.0 / 240
    cloth.solve_distance_constraints(data, dt, x)
    xi, xj, lam = cloth.distance_constraint_reference(x_np[0], x_np[1], 100.0, 50.0, 0.1, 1e-4, dt)
    np.testing.assert_allclose(x.numpy()[:2], [xi, xj], atol=TOLERANCE)
    assert data.distance_lambda.numpy()[0] == pytest.approx(lam, rel=1e-4)


def test_shear_kernel_matches_reference_and_ignores_rigid_motion():
    """Project a sheared triangle: kernel == twin; a rotated rest triangle is not sheared."""
    rest = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.1, 0]])
    f = np.array([[0, 1, 2]])
    w = np.array([100.0, 50.0, 25.0])
    data = _data(rest, f, 1.0 / w, np.zeros((0, 2), int), np.zeros((0, 2), int),
                 stretch_compliance=0.0, bend_compliance=0.0, shear_compliance=1e-3)
    dm_inv = data.dm_inv.numpy()[0].astype(np.float64)
    sheared = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.03, 0.1, 0.01]])
    x = wp.array(sheared.astype(np.float32), dtype=wp.vec3)
    dt = 1.0 / 240
    cloth.solve_shear_constraints(data, dt, x)
    expected, _, c = cloth.shear_constraint_reference(sheared, w, dm_inv, 1e-3, dt)
    assert abs(c) > 0.1
    np.testing.assert_allclose(x.numpy(), expected, atol=TOLERANCE)
    angle = 0.7
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    assert cloth.shear_constraint_reference(rest @ R.T + 0.3, w, dm_inv, 1e-3, dt)[2] == pytest.approx(0, abs=1e-12)


def _catenary_sag(length: float, span: float) -> float:
    """Sag of an inextensible chain of `length` hung between two points `span` apart."""
    from scipy.optimize import brentq

    a = brentq(lambda a: 2 * a * np.sinh(span / (2 * a)) - length, 1e-3, 1e3)
    return a * (np.cosh(span / (2 * a)) - 1)


def test_hanging_strip_sags_like_a_catenary():
    """Hang a soft 60 cm strip from two points 45 cm apart: its sag matches the catenary within 7 %."""
    length, span = 0.6, 0.45
    v, f = _strip(length, 0.03, 41, 3)
    edges = _edges(f)
    masses = np.full(len(v), 0.18 * length * 0.03 / len(v))
    ends = (v[:, 0] == 0.0) | (v[:, 0] == length)
    masses[ends] = 0.0  # pinned
    data = _data(v, f, masses, edges, np.zeros((0, 2), int), stretch_compliance=0.0, bend_compliance=0.0,
                 shear_compliance=1e-2)
    start = v.copy()
    start[:, 0] *= span / length  # compress to the span; it falls into shape
    start[:, 1] = -0.01 * np.sin(np.pi * start[:, 0] / span)
    x = wp.array(start.astype(np.float32), dtype=wp.vec3)
    x_prev = wp.zeros_like(x)
    vel = wp.zeros_like(x)
    dt = 1.0 / 600
    for _ in range(3000):
        cloth.predict_positions(data, (0.0, -9.81, 0.0), 4.0, dt, x_prev, x, vel)
        data.distance_lambda.zero_()
        data.shear_lambda.zero_()
        for _ in range(8):
            cloth.solve_distance_constraints(data, dt, x)
            cloth.solve_shear_constraints(data, dt, x)
        cloth.update_velocities(data, dt, 20.0, x_prev, x, vel)
    sag = -x.numpy()[:, 1].min()
    expected = _catenary_sag(length, span)
    assert sag == pytest.approx(expected, rel=0.07)
    strain = cloth.edge_strain(data, x)
    assert np.abs(strain).max() < 0.05


def test_collision_kernel_matches_reference_and_keeps_particles_out():
    """Push particles out of a moving ground quad with friction: kernel == twin."""
    ground = np.array([[-1.0, 0, -1], [1.0, 0, -1], [1.0, 0, 1], [-1.0, 0, 1]])
    faces = np.array([[0, 2, 1], [0, 3, 2]])  # normals +y
    body = collision.BodyCollider(ground - [0.0, 0.0, 0.01], faces)
    body.set_points(
        wp.array((ground - [0.0, 0.0, 0.01]).astype(np.float32), dtype=wp.vec3),
        wp.array(ground.astype(np.float32), dtype=wp.vec3), 1.0,
    )
    assert body.normals.numpy()[0] == pytest.approx([0, 1, 0])
    x_prev = np.array([[0.1, 0.01, 0.0], [0.2, 0.002, 0.1], [0.3, 0.2, 0.0], [0.0, 0.01, 0.2]])
    x_now = np.array([[0.13, -0.004, 0.0], [0.2, -0.002, 0.2], [0.3, 0.15, 0.0], [0.0, 0.05, 0.2]])
    inv_mass = wp.array(np.ones(4, np.float32), dtype=float)
    x = wp.array(x_now.astype(np.float32), dtype=wp.vec3)
    collision.collide_with_body(body, inv_mass, 0.003, 0.4, 0.05, wp.array(x_prev.astype(np.float32), dtype=wp.vec3), x)
    out = x.numpy()
    for k in range(4):
        p = np.array([x_now[k, 0], 0.0, x_now[k, 2]])
        expected = collision.collide_reference(x_now[k], x_prev[k], p, p - [0, 0, 0.01], [0, 1, 0], 0.003, 0.4)
        np.testing.assert_allclose(out[k], expected, atol=TOLERANCE)
    assert (out[:2, 1] >= 0.003 - 1e-6).all()
    np.testing.assert_allclose(out[2:], x_now[2:], atol=1e-7)  # far ones untouched
    d = collision.signed_distance(body, wp.array(np.array([[0, -0.02, 0], [0, 0.03, 0]], np.float32), dtype=wp.vec3), 0.05)
    np.testing.assert_allclose(d, [-0.02, 0.03], atol=1e-6)


def test_self_collision_separates_close_layers():
    """Two overlapping sheets 1 mm apart end at least close to the radius apart."""
    v, f = _strip(0.1, 0.1, 6, 6)
    top = v + [0.0, 0.001, 0.0]
    rest = np.concatenate([v, v + [0.0, 0.5, 0.0]])  # far apart at rest
    pts = np.concatenate([v, top]).astype(np.float32)
    x = wp.array(pts, dtype=wp.vec3)
    out = wp.zeros_like(x)
    inv_mass = wp.array(np.ones(len(pts), np.float32), dtype=float)
    grid = wp.HashGrid(16, 16, 16)
    radius = 0.004
    for _ in range(10):
        grid.build(x, radius)
        self_collision.self_collide(grid, wp.array(rest.astype(np.float32), dtype=wp.vec3), inv_mass, radius, x, out)
        wp.copy(x, out)
    gap = x.numpy()[len(v):, 1] - x.numpy()[: len(v), 1]
    assert gap.min() > 0.8 * radius


def test_body_collision_leaves_self_collision_uncompiled():
    """Import the body collision without self-collision's Warp module (it builds only when used)."""
    code = "import sys, warp_kernels.collision; print('warp_kernels.self_collision' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "False"


def test_closest_point_on_triangle_matches_reference():
    """Find the closest point on a triangle from all its Voronoi regions: kernel == numpy twin (another route)."""
    rng = np.random.default_rng(3)
    triangles = rng.normal(size=(400, 3, 3)) * 0.05
    points = triangles.mean(1) + rng.normal(size=(400, 3)) * 0.08  # faces, edges and corners all closest somewhere
    uvd = collision.closest_point_triangle(triangles, points)
    expected = np.array([collision.closest_point_triangle_reference(p, *t) for p, t in zip(points, triangles)])
    assert np.isfinite(uvd).all()
    np.testing.assert_allclose(uvd[:, 2], expected[:, 2], rtol=1e-3, atol=1e-9)
    w = np.stack([uvd[:, 0], uvd[:, 1], 1.0 - uvd[:, 0] - uvd[:, 1]], 1)
    closest = (w[:, :, None] * triangles).sum(1)
    w_ref = np.stack([expected[:, 0], expected[:, 1], 1.0 - expected[:, 0] - expected[:, 1]], 1)
    np.testing.assert_allclose(closest, (w_ref[:, :, None] * triangles).sum(1), atol=TOLERANCE)
    assert (w > -1e-5).all()  # on the triangle


def _box_body(size=0.2, n=6):
    """A closed box of (2 n^2) triangles per side, normals outward; part 1 = the +x side."""
    verts, faces = [], []
    ticks = np.linspace(-size, size, n + 1)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            base = len(verts)
            u, v = [a for a in range(3) if a != axis]
            for a in ticks:
                for b in ticks:
                    p = np.zeros(3)
                    p[axis], p[u], p[v] = sign * size, a, b
                    verts.append(p)
            for i in range(n):
                for j in range(n):
                    q = base + i * (n + 1) + j
                    tri = [(q, q + n + 1, q + 1), (q + 1, q + n + 1, q + n + 2)]
                    for t in tri:
                        e1 = verts[t[1]] - verts[t[0]]
                        e2 = verts[t[2]] - verts[t[0]]
                        if np.cross(e1, e2)[axis] * sign < 0:
                            t = (t[0], t[2], t[1])
                        faces.append(t)
    verts, faces = np.array(verts), np.array(faces)
    parts = (verts[faces].mean(1)[:, 0] > size - 1e-9).astype(np.int64)
    return verts, faces, parts


def test_closest_faces_per_part_and_collision_against_them():
    """Query a two-part box: the closest face of each part, -1 out of reach; colliding against them == per-particle BVH collision."""
    verts, faces, parts = _box_body()
    body = collision.BodyCollider(verts, faces, parts=parts)
    x_np = np.array([[0.21, 0.0, 0.05], [0.19, 0.186, 0.0], [0.0, 0.201, 0.0], [0.0, 0.5, 0.0], [0.05, -0.199, 0.1]])
    x = wp.array(x_np.astype(np.float32), dtype=wp.vec3)
    face = wp.zeros(len(x_np), dtype=wp.vec2i)
    collision.closest_faces(body, 0.05, x, face)
    ids = face.numpy()
    assert parts[ids[0, 1]] == 1 and parts[ids[0, 0]] == 0  # near the +x side: both parts found
    assert ids[2, 1] == -1 and ids[3].tolist() == [-1, -1]  # the +x side out of reach; nothing near
    # move the body 2 mm (the faces stay the closest), collide both ways from the same start
    moved = wp.array((verts + [0.002, 0.001, 0.0]).astype(np.float32), dtype=wp.vec3)
    body.set_points(wp.array(verts.astype(np.float32), dtype=wp.vec3), moved, 1.0)
    inv_mass = wp.array(np.ones(len(x_np), np.float32), dtype=float)
    x_prev = wp.array((x_np - [0.0, 0.0, 0.001]).astype(np.float32), dtype=wp.vec3)
    cached = wp.array(x_np.astype(np.float32), dtype=wp.vec3)
    planes = collision.ContactPlanes(len(x_np))
    collision.collide_with_faces(body, face, inv_mass, 0.003, 0.4, x_prev, cached, planes=planes)
    queried = wp.array(x_np.astype(np.float32), dtype=wp.vec3)
    collision.collide_with_body(body, inv_mass, 0.003, 0.4, 0.05, x_prev, queried)  # refits lazily
    np.testing.assert_allclose(cached.numpy(), queried.numpy(), atol=TOLERANCE)
    assert not np.allclose(cached.numpy()[:3], x_np[:3])  # the near ones were pushed out
    np.testing.assert_allclose(cached.numpy()[3], x_np[3])
    # contact half-spaces: per part with a face, the tangent plane at the closest point, 3 mm off;
    # a pushed-out particle ends on one of its planes; a plane the particle is behind (over the
    # box's edge, where that side does not bound the body) and a part without a face give none
    point, normal = planes.points.numpy(), planes.normals.numpy()  # (N, 2, 3)
    has = np.linalg.norm(normal, axis=2) > 0.5
    assert not has[ids < 0].any() and has[:3].any(axis=1).all()
    assert has[1].sum() == 1  # particle 1 is over the top, behind the +x side's plane
    np.testing.assert_allclose(np.linalg.norm(normal[has], axis=1), 1.0, atol=1e-5)
    clearance = np.einsum("ikj,ikj->ik", cached.numpy()[:, None] - point, normal)
    assert (clearance[has] >= -1e-4).all()
    pushed = np.linalg.norm(cached.numpy() - x_np, axis=1) > 1e-4
    assert pushed.any()
    np.testing.assert_allclose(np.where(has, np.abs(clearance), np.inf)[pushed].min(axis=1), 0.0, atol=1e-4)


def test_moved_body_is_refit_before_a_query():
    """Move the collision body with set_points: distances measured afterwards see the moved body."""
    verts, faces, parts = _box_body()
    body = collision.BodyCollider(verts, faces, parts=parts)
    x = wp.array(np.array([[0.0, 0.25, 0.0]], np.float32), dtype=wp.vec3)
    assert collision.signed_distance(body, x, 0.2)[0] == pytest.approx(0.05, abs=1e-5)
    up = wp.array((verts + [0.0, 0.01, 0.0]).astype(np.float32), dtype=wp.vec3)
    body.set_points(wp.array(verts.astype(np.float32), dtype=wp.vec3), up, 1.0)
    assert collision.signed_distance(body, x, 0.2)[0] == pytest.approx(0.04, abs=1e-5)
    face = wp.zeros(1, dtype=wp.vec2i)
    collision.closest_faces(body, 0.2, x, face)
    assert face.numpy()[0, 0] >= 0


def test_strain_limit_clamps_over_long_edges_and_leaves_the_rest():
    """One sweep on one edge == numpy twin; sweeps over a torn strip bring every edge to at most
    (1 + max_stretch) of its rest length, edges within the limit untouched, pinned vertices fixed."""
    rest = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.1, 0]])
    f = np.array([[0, 1, 2]])
    data = _data(rest, f, np.array([0.01, 0.02, 0.0]), np.array([[0, 1]]), np.zeros((0, 2), int),
                 stretch_compliance=0.0, bend_compliance=0.0, shear_compliance=0.0)
    x_np = np.array([[-0.05, 0.0, 0.01], [0.2, 0.02, 0.0], [0.0, 0.1, 0.0]])
    x = wp.array(x_np.astype(np.float32), dtype=wp.vec3)
    cloth.limit_strain(data, 0.1, x)
    xi, xj = cloth.strain_limit_reference(x_np[0], x_np[1], 100.0, 50.0, 0.1, 0.1)
    np.testing.assert_allclose(x.numpy()[:2], [xi, xj], atol=TOLERANCE)
    assert np.linalg.norm(xi - xj) == pytest.approx(0.11, rel=1e-6)

    v, f = _strip(0.5, 0.2, 11, 5)
    edges = _edges(f)
    masses = np.full(len(v), 0.01)
    masses[:5] = 0.0  # one end pinned
    data = _data(v, f, masses, edges, np.zeros((0, 2), int),
                 stretch_compliance=0.0, bend_compliance=0.0, shear_compliance=0.0)
    torn = v.copy()
    torn[30:] += [0.3, 0.0, 0.05]  # the far part pulled away: the edges between tear
    x = wp.array(torn.astype(np.float32), dtype=wp.vec3)
    before = cloth.edge_strain(data, x)
    assert before.max() > 2.0
    cloth.limit_strain(data, 0.15, x, sweeps=200)
    after = cloth.edge_strain(data, x)
    assert after.max() < 0.2  # from over 200 %: Gauss-Seidel converges on the limit
    assert np.quantile(after, 0.9) <= 0.16
    np.testing.assert_array_equal(x.numpy()[:5], torn[:5].astype(np.float32))
    # a cloth within the limit is left exactly as it is
    calm = (v * [1.1, 1.0, 0.9]).astype(np.float32)
    x = wp.array(calm, dtype=wp.vec3)
    cloth.limit_strain(data, 0.15, x, sweeps=3)
    np.testing.assert_array_equal(x.numpy(), calm)


def test_strain_limit_compression_and_contact_half_spaces():
    """A crushed edge is pushed back to (1 - max_compression) of its rest length; with contact
    planes a moved endpoint stays in its half-space (slides along the body) == numpy twin."""
    rest = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.1, 0]])
    f = np.array([[0, 1, 2]])
    data = _data(rest, f, np.array([0.01, 0.02, 0.0]), np.array([[0, 1]]), np.zeros((0, 2), int),
                 stretch_compliance=0.0, bend_compliance=0.0, shear_compliance=0.0)
    crushed = np.array([[0.0, 0.0, 0.0], [0.02, 0.001, 0.0], [0.0, 0.1, 0.0]])
    x = wp.array(crushed.astype(np.float32), dtype=wp.vec3)
    cloth.limit_strain(data, 0.1, x, max_compression=0.5)
    xi, xj = cloth.strain_limit_reference(crushed[0], crushed[1], 100.0, 50.0, 0.1, 0.1, 0.5)
    np.testing.assert_allclose(x.numpy()[:2], [xi, xj], atol=TOLERANCE)
    assert np.linalg.norm(xi - xj) == pytest.approx(0.05, rel=1e-5)
    x = wp.array(crushed.astype(np.float32), dtype=wp.vec3)
    cloth.limit_strain(data, 0.1, x)  # no compression limit: untouched
    np.testing.assert_array_equal(x.numpy(), crushed.astype(np.float32))

    # vertex 0 rests on a floor (y >= 0.05), pulled toward vertex 1 below it: it slides along the floor
    planes = collision.ContactPlanes(3)
    points, normals = np.zeros((3, 2, 3), np.float32), np.zeros((3, 2, 3), np.float32)
    points[0, 0], normals[0, 0] = (0.0, 0.05, 0.0), (0.0, 1.0, 0.0)
    planes.points.assign(points)
    planes.normals.assign(normals)
    stretched = np.array([[0.0, 0.05, 0.0], [0.3, -0.05, 0.0], [0.0, 0.1, 0.0]])
    x = wp.array(stretched.astype(np.float32), dtype=wp.vec3)
    cloth.limit_strain(data, 0.1, x, planes=planes)
    floor = ((0.0, 0.05, 0.0), (0.0, 1.0, 0.0))
    xi, xj = cloth.strain_limit_reference(stretched[0], stretched[1], 100.0, 50.0, 0.1, 0.1, planes=([floor], []))
    np.testing.assert_allclose(x.numpy()[:2], [xi, xj], atol=TOLERANCE)
    assert xi[1] == pytest.approx(0.05) and xi[0] > 0.05  # on the floor, moved along it
    free, _ = cloth.strain_limit_reference(stretched[0], stretched[1], 100.0, 50.0, 0.1, 0.1)
    assert free[1] < 0.04  # without the plane it would have gone through the floor
    # with slack it may go that far below the plane (still outside the body the plane is above)
    x = wp.array(stretched.astype(np.float32), dtype=wp.vec3)
    cloth.limit_strain(data, 0.1, x, planes=planes, plane_slack=0.003)
    xi, xj = cloth.strain_limit_reference(stretched[0], stretched[1], 100.0, 50.0, 0.1, 0.1, planes=([floor], []), slack=0.003)
    np.testing.assert_allclose(x.numpy()[:2], [xi, xj], atol=TOLERANCE)
    assert xi[1] == pytest.approx(0.047)


def test_strain_limit_slides_a_pressed_particle_within_the_gap():
    """A particle pressed between two facing parts (planes on both sides) is moved by the contact
    strain limit only along the gap, never across it, and its crushed edge lengthens == numpy twin."""
    rest = np.array([[0.0, 0, 0], [0.0, 0.1, 0], [0.1, 0.0, 0]])
    f = np.array([[0, 1, 2]])
    data = _data(rest, f, np.array([0.01, 0.02, 0.0]), np.array([[0, 1]]), np.zeros((0, 2), int),
                 stretch_compliance=0.0, bend_compliance=0.0, shear_compliance=0.0)
    # vertex 0 in a gap between two parts at x = -0.002 (normal +x) and x = +0.002 (normal -x); the
    # crushed edge 0-1 runs at a slant across the gap, so the limit's move has a component across it
    crushed = np.array([[0.0, 0.0, 0.0], [0.01, 0.02, 0.0], [0.1, 0.0, 0.0]])
    left, right = ((-0.002, 0.0, 0.0), (1.0, 0.0, 0.0)), ((0.002, 0.0, 0.0), (-1.0, 0.0, 0.0))
    planes = collision.ContactPlanes(3)
    points, normals = np.zeros((3, 2, 3), np.float32), np.zeros((3, 2, 3), np.float32)
    (points[0, 0], normals[0, 0]), (points[0, 1], normals[0, 1]) = left, right
    planes.points.assign(points)
    planes.normals.assign(normals)
    x = wp.array(crushed.astype(np.float32), dtype=wp.vec3)
    cloth.limit_strain(data, 0.1, x, planes=planes, max_compression=0.5)
    xi, xj = cloth.strain_limit_reference(crushed[0], crushed[1], 100.0, 50.0, 0.1, 0.1, 0.5, planes=([left, right], []))
    np.testing.assert_allclose(x.numpy()[:2], [xi, xj], atol=TOLERANCE)
    assert xi[0] == pytest.approx(0.0, abs=1e-7)  # not moved across the gap
    assert xi[1] < -0.001  # moved along it, away from vertex 1
    assert np.linalg.norm(xi - xj) > np.linalg.norm(crushed[0] - crushed[1])


def _pinch_bodies(gap: float, size: float = 0.1):
    """Two boxes side by side along x, `gap` apart (negative: overlapping): part 0 and part 1."""
    verts, faces, _ = _box_body(size=size, n=2)
    other = verts + [2 * size + gap, 0.0, 0.0]
    both = np.concatenate([verts, other])
    return both, np.concatenate([faces, faces + len(verts)]), np.repeat([0, 1], len(faces)).astype(np.int64)


@pytest.mark.parametrize("gap", [0.004, -0.005])
def test_pinch_hold_keeps_a_pressed_particle_between_the_parts(gap):
    """A particle between two facing parts (closer than the thickness to both) is held halfway
    across the gap, or on the nearer surface where they overlap, and moves with them; without
    the hold it is pushed out of the nearer part only."""
    size, thickness = 0.1, 0.003
    verts, faces, parts = _pinch_bodies(gap, size)
    body = collision.BodyCollider(verts, faces, parts=parts)
    surface_a, surface_b = size, size + gap  # part 0's +x side, part 1's -x side
    start = np.array([[size + 0.3 * gap + 0.0002, 0.01, 0.0]], np.float32)
    shift = np.array([0.0, 0.002, 0.0])
    body.set_points(wp.array(verts.astype(np.float32), dtype=wp.vec3), wp.array((verts + shift).astype(np.float32), dtype=wp.vec3), 1.0)
    face = wp.zeros(1, dtype=wp.vec2i)
    collision.closest_faces(body, 0.05, wp.array(start, dtype=wp.vec3), face)
    assert (face.numpy() >= 0).all()
    inv_mass = wp.array(np.ones(1, np.float32), dtype=float)
    results = {}
    for hold in (True, False):
        x = wp.array(start, dtype=wp.vec3)
        collision.collide_with_faces(body, face, inv_mass, thickness, 0.4, wp.array(start, dtype=wp.vec3), x, pinch_hold=hold)
        results[hold] = x.numpy()[0]
    held, pushed = results[True], results[False]
    if gap > 0:
        assert held[0] == pytest.approx((surface_a + surface_b) / 2, abs=1e-5)
    else:  # nearer leaving part 0 (its surface is closer than part 1's): on part 0's surface
        assert held[0] == pytest.approx(surface_a, abs=1e-5)
    np.testing.assert_allclose(held[1:], start[0, 1:] + shift[1:], atol=1e-6)  # moved with the parts
    assert abs(pushed[0] - held[0]) > 1e-3  # the plain collision pushes it out of one part
