"""Differentiable cloth kernels: the XPBD substep of `cloth.py` and `collision.py`, out of place.

The forward cloth solver updates positions in place (Gauss-Seidel, colour by colour), which a
Warp tape cannot differentiate: an adjoint kernel replays its forward code on inputs that a later
launch has overwritten. Here every launch reads one array and writes a fresh one, so the tape
holds the whole substep and `Tape.backward` gives exact gradients of it:

- `rest_geometry`: rest positions (the garment offset along its normals by the ease), rest
  lengths, inverse rest frames and inverse masses from the material (so the size and the areal
  density are differentiable);
- `predict`: gravity, damping and air drag (drag / areal density);
- `solve_colour`: one colour of distance (stretch, bend) or shear constraints, one thread per
  vertex: a vertex looks its constraint of the colour up in a table and moves by its share of the
  projection, so a colour is one launch with no scatter;
- `collide`: the body collision of `collision.collide_particle` (the forward solver's own
  function, so both give the same cloth), with the friction coefficient from the material;
- `limit_colour`: one colour of the strain limit's hard projection (`cloth.limit_strain`), with
  the contact half-spaces;
- `velocities`.

Every value of the material (`MATERIAL`) is one entry of a float32 array with `requires_grad`:
the tape's gradient with respect to it is the gradient with respect to that parameter.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": True})

from ._common import ensure_init  # noqa: E402 - Warp starts quiet, as for the other kernel modules
from .cloth import _shear_value_and_gradients, clamped_velocity, limit_edge  # noqa: E402 - built with this module's adjoints
from .collision import collide_particle  # noqa: E402 - likewise

ensure_init()

__all__ = [
    "MATERIAL",
    "ColourTables",
    "rest_geometry",
    "predict",
    "solve_colour",
    "collide",
    "limit_colour",
    "velocities",
    "pair_lengths",
]

DEVICE = "cpu"

MATERIAL = (
    "stretch_compliance", "shear_compliance", "bend_compliance", "areal_density", "damping", "friction",
    "air_drag", "garment_ease",
)
"""The entries of the material array, in order (units as in `[simulate]`)."""

STRETCH, SHEAR, BEND, DENSITY, DAMPING, FRICTION, AIR_DRAG, EASE = (wp.constant(k) for k in range(len(MATERIAL)))


# ----------------------------------------------------------------------------------------------
# Kernels


@wp.kernel
def _rest_positions_kernel(
    base: wp.array(dtype=wp.vec3),
    normal: wp.array(dtype=wp.vec3),
    material: wp.array(dtype=float),
    base_ease: float,
    out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    out[i] = base[i] + normal[i] * (material[EASE] - base_ease)


@wp.kernel
def _pair_length_kernel(pairs: wp.array(dtype=wp.vec2i), x: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    c = wp.tid()
    out[c] = wp.length(x[pairs[c][0]] - x[pairs[c][1]])


@wp.kernel
def _rest_frame_kernel(
    triangles: wp.array(dtype=wp.vec3i),
    x: wp.array(dtype=wp.vec3),
    dm_inv_out: wp.array(dtype=wp.mat22),
    vertex_area_out: wp.array(dtype=float),
):
    # as cloth._rest_frames_inverse: the rest edge matrix in an orthonormal in-plane frame
    t = wp.tid()
    a = triangles[t][0]
    b = triangles[t][1]
    d = triangles[t][2]
    e1 = x[b] - x[a]
    e2 = x[d] - x[a]
    u = e1 / wp.max(wp.length(e1), 1.0e-12)
    normal = wp.cross(e1, e2)
    w = wp.cross(normal, u)
    w = w / wp.max(wp.length(w), 1.0e-12)
    m00 = wp.dot(e1, u)
    m01 = wp.dot(e2, u)
    m10 = wp.dot(e1, w)
    m11 = wp.dot(e2, w)
    det = m00 * m11 - m01 * m10
    if wp.abs(det) < 1.0e-14:
        det = 1.0e-14
    dm_inv_out[t] = wp.mat22(m11 / det, -m01 / det, -m10 / det, m00 / det)
    third = wp.length(normal) / 6.0
    wp.atomic_add(vertex_area_out, a, third)
    wp.atomic_add(vertex_area_out, b, third)
    wp.atomic_add(vertex_area_out, d, third)


@wp.kernel
def _inv_mass_kernel(vertex_area: wp.array(dtype=float), material: wp.array(dtype=float), out: wp.array(dtype=float)):
    i = wp.tid()
    mass = material[DENSITY] * vertex_area[i]
    w = float(0.0)
    if mass > 0.0:
        w = 1.0 / mass
    out[i] = w


@wp.kernel
def _predict_kernel(
    inv_mass: wp.array(dtype=float),
    material: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
    x_in: wp.array(dtype=wp.vec3),
    v_in: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    x = x_in[i]
    v = v_in[i]
    if inv_mass[i] != 0.0:
        damping = material[DAMPING] + material[AIR_DRAG] / material[DENSITY]
        v = (v + gravity * dt) * wp.max(0.0, 1.0 - damping * dt)
        x = x + v * dt
    x_out[i] = x
    v_out[i] = v


@wp.kernel
def _distance_colour_kernel(
    slot: wp.array(dtype=wp.vec2i),
    pairs: wp.array(dtype=wp.vec2i),
    rest_length: wp.array(dtype=float),
    is_bend: wp.array(dtype=int),
    material: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    inv_dt2: float,
    x_in: wp.array(dtype=wp.vec3),
    lambda_in: wp.array(dtype=float),
    x_out: wp.array(dtype=wp.vec3),
    lambda_out: wp.array(dtype=float),
):
    # slot[v] = (constraint of this colour at vertex v or -1, the vertex's end 0 / 1)
    v = wp.tid()
    c = slot[v][0]
    x = x_in[v]
    if c >= 0:
        i = pairs[c][0]
        j = pairs[c][1]
        wi = inv_mass[i]
        wj = inv_mass[j]
        kind = STRETCH
        if is_bend[c] != 0:
            kind = BEND
        alpha = material[kind] * inv_dt2
        lam = lambda_in[c]
        d = x_in[i] - x_in[j]
        length = wp.length(d)
        dlam = float(0.0)
        if wi + wj + alpha != 0.0 and length >= 1.0e-9:
            dlam = (rest_length[c] - length - alpha * lam) / (wi + wj + alpha)
            n = d / length
            if slot[v][1] == 0:
                x = x + n * (wi * dlam)
            else:
                x = x - n * (wj * dlam)
        if slot[v][1] == 0:
            lambda_out[c] = lam + dlam
    x_out[v] = x


@wp.kernel
def _shear_colour_kernel(
    slot: wp.array(dtype=wp.vec2i),
    triangles: wp.array(dtype=wp.vec3i),
    dm_inv: wp.array(dtype=wp.mat22),
    material: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    inv_dt2: float,
    x_in: wp.array(dtype=wp.vec3),
    lambda_in: wp.array(dtype=float),
    x_out: wp.array(dtype=wp.vec3),
    lambda_out: wp.array(dtype=float),
):
    v = wp.tid()
    t = slot[v][0]
    x = x_in[v]
    if t >= 0:
        corner = slot[v][1]
        a = triangles[t][0]
        b = triangles[t][1]
        d = triangles[t][2]
        c, g1, g2 = _shear_value_and_gradients(x_in[a], x_in[b], x_in[d], dm_inv[t])
        g0 = -(g1 + g2)
        w0 = inv_mass[a]
        w1 = inv_mass[b]
        w2 = inv_mass[d]
        alpha = material[SHEAR] * inv_dt2
        denominator = w0 * wp.dot(g0, g0) + w1 * wp.dot(g1, g1) + w2 * wp.dot(g2, g2) + alpha
        lam = lambda_in[t]
        dlam = float(0.0)
        if denominator >= 1.0e-12:
            dlam = (-c - alpha * lam) / denominator
            if corner == 0:
                x = x + g0 * (w0 * dlam)
            elif corner == 1:
                x = x + g1 * (w1 * dlam)
            else:
                x = x + g2 * (w2 * dlam)
        if corner == 0:
            lambda_out[t] = lam + dlam
    x_out[v] = x


@wp.kernel
def _limit_colour_kernel(
    slot: wp.array(dtype=wp.vec2i),
    pairs: wp.array(dtype=wp.vec2i),
    rest_length: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    max_stretch: float,
    max_compression: float,
    use_planes: int,
    plane_point: wp.array(dtype=wp.vec3, ndim=2),
    plane_normal: wp.array(dtype=wp.vec3, ndim=2),
    plane_slack: float,
    x_in: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
):
    # one colour of cloth._strain_limit_kernel, per vertex
    v = wp.tid()
    c = slot[v][0]
    x = x_in[v]
    if c >= 0:
        i = pairs[c][0]
        j = pairs[c][1]
        moved, xi, xj = limit_edge(x_in[i], x_in[j], inv_mass[i], inv_mass[j], i, j, rest_length[c], max_stretch,
                                   max_compression, use_planes, plane_point, plane_normal, plane_slack)
        if moved != 0:
            if slot[v][1] == 0:
                x = xi
            else:
                x = xj
    x_out[v] = x


@wp.kernel
def _collide_kernel(
    faces: wp.array(dtype=wp.vec3i),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    points_prev: wp.array(dtype=wp.vec3),
    inv_mass: wp.array(dtype=float),
    material: wp.array(dtype=float),
    thickness: float,
    pinch_friction: float,
    pinch_hold: int,
    face_in: wp.array(dtype=wp.vec2i),
    x_prev_in: wp.array(dtype=wp.vec3),
    x_in: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    plane_point_out: wp.array(dtype=wp.vec3, ndim=2),
    plane_normal_out: wp.array(dtype=wp.vec3, ndim=2),
):
    i = wp.tid()
    x = x_in[i]
    if inv_mass[i] == 0.0:
        for k in range(2):
            plane_normal_out[i, k] = wp.vec3(0.0)
    else:
        x = collide_particle(faces, points, normals, points_prev, thickness, material[FRICTION], pinch_friction,
                             pinch_hold, face_in[i], x, x_prev_in[i], i, plane_point_out, plane_normal_out)
    x_out[i] = x


@wp.kernel
def _velocity_kernel(
    inv_dt: float,
    max_speed: float,
    x_prev_in: wp.array(dtype=wp.vec3),
    x_in: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    v_out[i] = clamped_velocity(x_prev_in[i], x_in[i], inv_dt, max_speed)


# ----------------------------------------------------------------------------------------------
# Host side


class ColourTables:
    """Per colour of the forward solver's constraints, each vertex's constraint in it.

    Attributes: distance, shear, limit: lists of (N,) vec2i Warp arrays, one per colour in the
    forward solver's order: (constraint id in the colour-sorted arrays or -1, the vertex's corner).
    """

    def __init__(self, data):
        """Args: data: the forward solver's `cloth.ClothSolverData` (its colour-sorted pairs,
        triangles and strain-limit edges and their colour boundaries)."""
        n = data.vertex_count
        self.distance = _tables(n, data.pairs.numpy(), data.distance_offsets)
        self.shear = _tables(n, data.triangles.numpy(), data.shear_offsets)
        self.limit = _tables(n, data.limit_pairs.numpy(), data.limit_offsets)


def _tables(vertex_count: int, constraints: np.ndarray, offsets) -> list:
    out = []
    for c in range(len(offsets) - 1):
        lo, hi = int(offsets[c]), int(offsets[c + 1])
        if hi <= lo:
            continue
        slot = np.full((vertex_count, 2), -1, np.int32)
        ids = np.arange(lo, hi)
        for corner in range(constraints.shape[1]):
            slot[constraints[lo:hi, corner], 0] = ids
            slot[constraints[lo:hi, corner], 1] = corner
        out.append(wp.array(slot, dtype=wp.vec2i, device=DEVICE))
    return out


def _launch(kernel, dim: int, inputs: list, outputs: list) -> None:
    wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=DEVICE)


def pair_lengths(pairs, x):
    """(D,) float |x[p0] - x[p1]| of each pair (D,) vec2i, differentiable."""
    out = wp.empty(pairs.shape[0], dtype=float, requires_grad=True, device=DEVICE)
    _launch(_pair_length_kernel, pairs.shape[0], [pairs, x], [out])
    return out


def rest_geometry(material, base, normal, base_ease: float, pairs, triangles):
    """Rest positions (N,) vec3 = base + normal (ease - base_ease), the rest lengths (D,) of
    `pairs`, the inverse rest frames (T,) mat22 of `triangles` and the inverse masses (N,) from
    the material's areal density (all differentiable)."""
    n = base.shape[0]
    rest = wp.empty(n, dtype=wp.vec3, requires_grad=True, device=DEVICE)
    _launch(_rest_positions_kernel, n, [base, normal, material, float(base_ease)], [rest])
    rest_length = pair_lengths(pairs, rest)
    dm_inv = wp.empty(triangles.shape[0], dtype=wp.mat22, requires_grad=True, device=DEVICE)
    area = wp.zeros(n, dtype=float, requires_grad=True, device=DEVICE)
    _launch(_rest_frame_kernel, triangles.shape[0], [triangles, rest], [dm_inv, area])
    inv_mass = wp.empty(n, dtype=float, requires_grad=True, device=DEVICE)
    _launch(_inv_mass_kernel, n, [area, material], [inv_mass])
    return rest, rest_length, dm_inv, inv_mass


def _like(x, requires_grad: bool):
    return wp.empty(x.shape[0], dtype=x.dtype, requires_grad=requires_grad, device=DEVICE)


def predict(inv_mass, material, gravity, dt: float, x, v, requires_grad: bool = True):
    """(x', v') after gravity [m/s^2], damping and air drag over dt [s]."""
    x_out, v_out = _like(x, requires_grad), _like(v, requires_grad)
    _launch(_predict_kernel, x.shape[0], [inv_mass, material, wp.vec3(*gravity), float(dt), x, v], [x_out, v_out])
    return x_out, v_out


def solve_colour(kind: str, slot, constraints, rest, inv_mass, material, inv_dt2: float, x, lam_in, lam_out,
                 is_bend=None, requires_grad: bool = True):
    """x' after one colour (`slot`, from `ColourTables`) of the "distance" constraints (`constraints`:
    pairs, `rest`: rest lengths, `is_bend`) or the "shear" ones (triangles, inverse rest frames);
    writes the colour's multipliers into lam_out (read from lam_in)."""
    x_out = _like(x, requires_grad)
    if kind == "distance":
        _launch(_distance_colour_kernel, x.shape[0],
                [slot, constraints, rest, is_bend, material, inv_mass, float(inv_dt2), x, lam_in], [x_out, lam_out])
    else:
        _launch(_shear_colour_kernel, x.shape[0],
                [slot, constraints, rest, material, inv_mass, float(inv_dt2), x, lam_in], [x_out, lam_out])
    return x_out


def limit_colour(slot, pairs, rest_length, inv_mass, max_stretch: float, max_compression: float, planes,
                 plane_slack: float, x, requires_grad: bool = True):
    """x' after one colour (`slot`) of the strain limit of `cloth.limit_strain` (edges `pairs`
    sorted by their own colours, their rest lengths); planes: (points, normals) (N, 2) vec3 of the
    contact half-spaces, or None."""
    x_out = _like(x, requires_grad)
    use = 0 if planes is None else 1
    if planes is None:
        planes = (wp.zeros((1, 2), dtype=wp.vec3, device=DEVICE),) * 2
    _launch(_limit_colour_kernel, x.shape[0],
            [slot, pairs, rest_length, inv_mass, float(max_stretch), float(max_compression), use, planes[0], planes[1],
             float(plane_slack), x], [x_out])
    return x_out


def collide(collider, face, inv_mass, material, thickness: float, pinch_friction: float, pinch_hold: bool, x_prev, x,
            planes, requires_grad: bool = True):
    """x' after the body collision against each particle's closest faces `face` (N,) vec2i;
    writes the contact half-spaces into `planes` (`collision.ContactPlanes`)."""
    x_out = _like(x, requires_grad)
    _launch(_collide_kernel, x.shape[0],
            [collider.faces, collider.points, collider.normals, collider.points_prev, inv_mass, material,
             float(thickness), float(pinch_friction), int(bool(pinch_hold)), face, x_prev, x],
            [x_out, planes.points, planes.normals])
    return x_out


def velocities(dt: float, max_speed: float, x_prev, x, requires_grad: bool = True):
    """(x - x_prev) / dt, clamped to max_speed [m/s]."""
    v = _like(x, requires_grad)
    _launch(_velocity_kernel, x.shape[0], [1.0 / dt, float(max_speed), x_prev, x], [v])
    return v
