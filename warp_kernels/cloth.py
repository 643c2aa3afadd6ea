"""Cloth constraints: an XPBD solver for a triangle-mesh garment (stretch, shear, bending).

The solver follows "small steps" XPBD (Macklin et al. 2019): every substep predicts positions
under gravity, runs a few Gauss-Seidel sweeps over the constraints and derives velocities from
the position change. Gauss-Seidel without races: the constraints are sorted by colour (no two
constraints of one colour share a vertex) and each colour is one launch.

Constraints (all compliances are inverse stiffnesses, `alpha`, and enter as `alpha / dt^2`):
- distance: mesh edges (stretch) and the diagonal of every pair of adjacent triangles
  (bending, a "cross-edge" spring that resists folding much more softly), C = |xi - xj| - L;
- shear: per triangle, the off-diagonal Green strain of its in-plane deformation gradient,
  C = F0 . F1 with F = [x1 - x0, x2 - x0] Dm^-1 (zero for any rest-angle-preserving motion).

Every kernel here is forward-only: the module is built with `enable_backward` off.
A numpy twin of each constraint projection (`*_reference`) documents and tests the formulas.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

from ._common import ensure_init  # noqa: E402 - Warp starts quiet, as for the other kernel modules

ensure_init()

__all__ = [
    "ClothSolverData",
    "color_constraints",
    "distance_constraint_reference",
    "shear_constraint_reference",
    "predict_positions",
    "solve_distance_constraints",
    "solve_shear_constraints",
    "update_velocities",
    "limit_strain",
    "edge_strain",
    "strain_limit_reference",
]

DEVICE = "cpu"


# ----------------------------------------------------------------------------------------------
# Helpers


@wp.func
def _shear_value_and_gradients(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, dm_inv: wp.mat22):
    """Shear constraint C = F0 . F1 and its gradients with respect to x1 and x2."""
    e1 = x1 - x0
    e2 = x2 - x0
    f0 = e1 * dm_inv[0, 0] + e2 * dm_inv[1, 0]
    f1 = e1 * dm_inv[0, 1] + e2 * dm_inv[1, 1]
    c = wp.dot(f0, f1)
    g1 = f1 * dm_inv[0, 0] + f0 * dm_inv[0, 1]
    g2 = f1 * dm_inv[1, 0] + f0 * dm_inv[1, 1]
    return c, g1, g2


# ----------------------------------------------------------------------------------------------
# Kernels


@wp.kernel
def _predict_kernel(
    inv_mass: wp.array(dtype=float),
    gravity: wp.vec3,
    damping: float,
    dt: float,
    x_prev_out: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    x = x_out[i]
    x_prev_out[i] = x
    if inv_mass[i] == 0.0:
        return
    v = (v_out[i] + gravity * dt) * wp.max(0.0, 1.0 - damping * dt)
    v_out[i] = v
    x_out[i] = x + v * dt


@wp.kernel
def _distance_kernel(
    pairs: wp.array(dtype=wp.vec2i),
    rest_length: wp.array(dtype=float),
    compliance: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    offset: int,
    inv_dt2: float,
    x_out: wp.array(dtype=wp.vec3),
    lambda_out: wp.array(dtype=float),
):
    c = wp.tid() + offset
    i = pairs[c][0]
    j = pairs[c][1]
    wi = inv_mass[i]
    wj = inv_mass[j]
    alpha = compliance[c] * inv_dt2
    denominator = wi + wj + alpha
    if denominator == 0.0:
        return
    d = x_out[i] - x_out[j]
    length = wp.length(d)
    if length < 1.0e-9:
        return
    n = d / length
    lam = lambda_out[c]
    dlam = (rest_length[c] - length - alpha * lam) / denominator
    lambda_out[c] = lam + dlam
    x_out[i] = x_out[i] + n * (wi * dlam)
    x_out[j] = x_out[j] - n * (wj * dlam)


@wp.kernel
def _shear_kernel(
    triangles: wp.array(dtype=wp.vec3i),
    dm_inv: wp.array(dtype=wp.mat22),
    compliance: float,
    inv_mass: wp.array(dtype=float),
    offset: int,
    inv_dt2: float,
    x_out: wp.array(dtype=wp.vec3),
    lambda_out: wp.array(dtype=float),
):
    t = wp.tid() + offset
    a = triangles[t][0]
    b = triangles[t][1]
    d = triangles[t][2]
    x0 = x_out[a]
    x1 = x_out[b]
    x2 = x_out[d]
    c, g1, g2 = _shear_value_and_gradients(x0, x1, x2, dm_inv[t])
    g0 = -(g1 + g2)
    w0 = inv_mass[a]
    w1 = inv_mass[b]
    w2 = inv_mass[d]
    alpha = compliance * inv_dt2
    denominator = w0 * wp.dot(g0, g0) + w1 * wp.dot(g1, g1) + w2 * wp.dot(g2, g2) + alpha
    if denominator < 1.0e-12:
        return
    lam = lambda_out[t]
    dlam = (-c - alpha * lam) / denominator
    lambda_out[t] = lam + dlam
    x_out[a] = x0 + g0 * (w0 * dlam)
    x_out[b] = x1 + g1 * (w1 * dlam)
    x_out[d] = x2 + g2 * (w2 * dlam)


PRESSED_COS = wp.constant(-0.5)
"""A particle whose two contact planes (trunk, limb) have normals with a cosine below this is
pressed between the parts (their half-spaces exclude each other): the contact-aware strain limit
moves it only within the gap, along the plane between the two surfaces."""


@wp.func
def _into_half_spaces(x: wp.vec3, x_before: wp.vec3, i: int, plane_point: wp.array(dtype=wp.vec3, ndim=2),
                      plane_normal: wp.array(dtype=wp.vec3, ndim=2), slack: float):
    """x moved back into particle i's contact half-spaces (zero normal: none); a particle
    pressed between two parts slides from x_before within the gap only (the move's component
    across it, along n0 - n1, removed): squeezed cloth slides between the surfaces, never into
    either, and the crease's crushed edges can lengthen along it."""
    n0 = plane_normal[i, 0]
    n1 = plane_normal[i, 1]
    if wp.dot(n0, n1) < PRESSED_COS:
        across = wp.normalize(n0 - n1)
        move = x - x_before
        return x_before + move - across * wp.dot(move, across)
    for k in range(2):
        n = plane_normal[i, k]
        depth = wp.dot(plane_point[i, k] - x, n) - slack
        if depth > 0.0:
            x = x + n * depth
    return x


@wp.func
def limit_edge(xi: wp.vec3, xj: wp.vec3, wi: float, wj: float, i: int, j: int, rest: float, max_stretch: float,
               max_compression: float, use_planes: int, plane_point: wp.array(dtype=wp.vec3, ndim=2),
               plane_normal: wp.array(dtype=wp.vec3, ndim=2), plane_slack: float):
    """(1, xi', xj') for edge (i, j) projected back to its length limits, (0, xi, xj) when within
    them (also the differentiable solver's and its probe's)."""
    w = wi + wj
    d = xi - xj
    length = wp.length(d)
    limit = rest * (1.0 + max_stretch)
    project = int(0)
    if w != 0.0:
        if length > limit:
            project = 1
        else:
            # compressed beyond its limit (a crumple: cloth buckles, its edges barely shorten)
            shortest = rest * (1.0 - max_compression)
            if max_compression > 0.0 and length < shortest and length >= 1.0e-9:
                limit = shortest
                project = 1
    if project == 0:
        return int(0), xi, xj
    # a hard projection back to the limit (Provot 1995): only edges beyond it move
    n = d / length
    excess = (length - limit) / w
    yi = xi - n * (wi * excess)
    yj = xj + n * (wj * excess)
    if use_planes != 0:
        # after the collision: slide along the body, never into it
        yi = _into_half_spaces(yi, xi, i, plane_point, plane_normal, plane_slack)
        yj = _into_half_spaces(yj, xj, j, plane_point, plane_normal, plane_slack)
    return int(1), yi, yj


@wp.kernel
def _strain_limit_kernel(
    pairs: wp.array(dtype=wp.vec2i),
    rest_length: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    offset: int,
    max_stretch: float,
    max_compression: float,
    use_planes: int,
    plane_point: wp.array(dtype=wp.vec3, ndim=2),
    plane_normal: wp.array(dtype=wp.vec3, ndim=2),
    plane_slack: float,
    x_out: wp.array(dtype=wp.vec3),
):
    c = wp.tid() + offset
    i = pairs[c][0]
    j = pairs[c][1]
    moved, xi, xj = limit_edge(x_out[i], x_out[j], inv_mass[i], inv_mass[j], i, j, rest_length[c], max_stretch,
                               max_compression, use_planes, plane_point, plane_normal, plane_slack)
    if moved != 0:
        x_out[i] = xi
        x_out[j] = xj


@wp.func
def clamped_velocity(x_prev: wp.vec3, x: wp.vec3, inv_dt: float, max_speed: float):
    """(x - x_prev) / dt, no faster than max_speed (also the differentiable solver's)."""
    v = (x - x_prev) * inv_dt
    speed = wp.length(v)
    if speed > max_speed:
        v = v * (max_speed / speed)
    return v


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


@wp.kernel
def _edge_strain_kernel(
    pairs: wp.array(dtype=wp.vec2i),
    rest_length: wp.array(dtype=float),
    x_in: wp.array(dtype=wp.vec3),
    strain_out: wp.array(dtype=float),
):
    c = wp.tid()
    d = x_in[pairs[c][0]] - x_in[pairs[c][1]]
    strain_out[c] = wp.length(d) / rest_length[c] - 1.0


# ----------------------------------------------------------------------------------------------
# Host-side data and launchers


def color_constraints(constraints: np.ndarray, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Greedy colouring: no two constraints of one colour share a vertex.

    Args:
        constraints: (C, k) int vertex ids of each constraint (k = 2 for pairs, 3 for triangles).
        vertex_count: number of vertices the ids refer to.
    Returns:
        order (C,) int64: the constraint ids sorted by colour, and offsets (colour_count + 1,)
        int64: colour c is `order[offsets[c]:offsets[c + 1]]`.
    """
    constraints = np.asarray(constraints, dtype=np.int64)
    count = constraints.shape[0]
    if count == 0:
        return np.zeros(0, np.int64), np.zeros(1, np.int64)
    # used[v] = bit set of colours already touching vertex v (python ints: any colour count)
    used = [0] * vertex_count
    colors = np.empty(count, np.int64)
    # Visiting constraints by their first vertex keeps colours balanced on structured meshes.
    for c in np.argsort(constraints[:, 0], kind="stable"):
        ids = constraints[c].tolist()
        mask = 0
        for v in ids:
            mask |= used[v]
        color = (~mask & (mask + 1)).bit_length() - 1  # lowest free colour
        colors[c] = color
        bit = 1 << color
        for v in ids:
            used[v] |= bit
    order = np.argsort(colors, kind="stable")
    offsets = np.searchsorted(colors[order], np.arange(colors.max() + 2))
    return order, offsets.astype(np.int64)


class ClothSolverData:
    """The garment's constraint arrays on the Warp device, sorted by colour.

    Attributes (Warp arrays):
        inv_mass: (N,) float32 inverse vertex masses [1/kg]; 0 pins a vertex.
        pairs, rest_length, compliance, distance_lambda: (D,) distance constraints (stretch then
            bending, sorted by colour), vec2i vertex ids, rest lengths [m], compliances [m/N],
            Lagrange multipliers.
        triangles, dm_inv, shear_lambda: (T,) shear constraints, vec3i ids, inverse rest
            material frames (mat22) [1/m], multipliers.
        stretch_pairs, stretch_rest: the edges alone (for strain metrics), unsorted.
        distance_offsets, shear_offsets: colour boundaries (host int lists).
    """

    def __init__(
        self,
        rest_positions: np.ndarray,
        triangles: np.ndarray,
        masses: np.ndarray,
        edges: np.ndarray,
        bend_pairs: np.ndarray,
        *,
        stretch_compliance: float,
        bend_compliance: float,
        shear_compliance: float,
    ):
        """Args:
            rest_positions: (N, 3) rest vertices [m].
            triangles: (T, 3) int vertex ids.
            masses: (N,) vertex masses [kg] (0 = pinned).
            edges: (E, 2) mesh edges; bend_pairs: (B, 2) vertices opposite interior edges.
        """
        rest = np.asarray(rest_positions, np.float64)
        n = rest.shape[0]
        inv_mass = np.where(masses > 0, 1.0 / np.maximum(masses, 1e-30), 0.0)
        pairs = np.concatenate([edges, bend_pairs]).astype(np.int64)
        compliance = np.concatenate(
            [np.full(len(edges), stretch_compliance), np.full(len(bend_pairs), bend_compliance)]
        )
        rest_length = np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1)
        order, offsets = color_constraints(pairs, n)
        tri_order, tri_offsets = color_constraints(triangles, n)
        tris = np.asarray(triangles, np.int64)[tri_order]
        dm_inv = _rest_frames_inverse(rest, tris)

        self.vertex_count = n
        self.inv_mass = wp.array(inv_mass.astype(np.float32), dtype=float, device=DEVICE)
        self.pairs = wp.array(pairs[order].astype(np.int32), dtype=wp.vec2i, device=DEVICE)
        self.rest_length = wp.array(rest_length[order].astype(np.float32), dtype=float, device=DEVICE)
        self.compliance = wp.array(compliance[order].astype(np.float32), dtype=float, device=DEVICE)
        self.distance_lambda = wp.zeros(len(pairs), dtype=float, device=DEVICE)
        self.distance_offsets = offsets.tolist()
        self.triangles = wp.array(tris.astype(np.int32), dtype=wp.vec3i, device=DEVICE)
        self.dm_inv = wp.array(dm_inv.astype(np.float32), dtype=wp.mat22, device=DEVICE)
        self.shear_lambda = wp.zeros(len(tris), dtype=float, device=DEVICE)
        self.shear_offsets = tri_offsets.tolist()
        self.shear_compliance = float(shear_compliance)
        self.stretch_pairs = wp.array(np.asarray(edges, np.int32), dtype=wp.vec2i, device=DEVICE)
        self.stretch_rest = wp.array(rest_length[: len(edges)].astype(np.float32), dtype=float, device=DEVICE)
        self._strain = wp.zeros(len(edges), dtype=float, device=DEVICE)
        # the edges alone again, sorted by their own colours (strain limiting)
        edge_order, edge_offsets = color_constraints(np.asarray(edges, np.int64).reshape(-1, 2), n)
        # which constraints bend (1) and which stretch (0), in the colour order of `pairs`
        self.pair_is_bend = np.concatenate([np.zeros(len(edges), np.int32), np.ones(len(bend_pairs), np.int32)])[order]
        self.limit_pairs = wp.array(
            np.asarray(edges, np.int64).reshape(-1, 2)[edge_order].astype(np.int32), dtype=wp.vec2i, device=DEVICE
        )
        self.limit_rest = wp.array(rest_length[: len(edges)][edge_order].astype(np.float32), dtype=float, device=DEVICE)
        self.limit_offsets = edge_offsets.tolist()
        self._launches: dict[str, list] = {}
        self._no_planes = None  # placeholder plane arrays of `limit_strain` without planes

    def set_rest_shape(self, rest_positions: np.ndarray, masses: np.ndarray) -> None:
        """Rest lengths and frames of every constraint (and of the strain limit and the metrics)
        and the inverse masses from a new rest shape (N, 3) [m] and vertex masses (N,) [kg], same
        topology (a garment resized by `pipeline garment fit`)."""
        rest = np.asarray(rest_positions, np.float64)

        def lengths(pairs) -> np.ndarray:
            ids = pairs.numpy().astype(np.int64)
            return np.linalg.norm(rest[ids[:, 0]] - rest[ids[:, 1]], axis=1).astype(np.float32)

        self.rest_length.assign(lengths(self.pairs))
        self.stretch_rest.assign(lengths(self.stretch_pairs))
        self.limit_rest.assign(lengths(self.limit_pairs))
        self.dm_inv.assign(_rest_frames_inverse(rest, self.triangles.numpy().astype(np.int64)).astype(np.float32))
        masses = np.asarray(masses, np.float64)
        self.inv_mass.assign(np.where(masses > 0, 1.0 / np.maximum(masses, 1e-30), 0.0).astype(np.float32))

    def set_compliances(self, *, stretch_compliance: float, bend_compliance: float, shear_compliance: float) -> None:
        """New compliances of the stretch, bending and shear constraints (a fitted material)."""
        self.compliance.assign(np.where(self.pair_is_bend != 0, bend_compliance, stretch_compliance).astype(np.float32))
        self.shear_compliance = float(shear_compliance)
        self._launches.clear()  # the recorded shear launches hold the old compliance

    @property
    def color_count(self) -> int:
        return len(self.distance_offsets) - 1 + len(self.shear_offsets) - 1


def _rest_frames_inverse(rest: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T, 2, 2) inverse of each triangle's rest edge matrix in an orthonormal in-plane frame."""
    if len(triangles) == 0:
        return np.zeros((0, 2, 2))
    x0, x1, x2 = (rest[triangles[:, k]] for k in range(3))
    e1, e2 = x1 - x0, x2 - x0
    u = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-12)
    normal = np.cross(e1, e2)
    w = np.cross(normal, u)
    w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-12)
    dm = np.stack(
        [np.stack([(e1 * u).sum(1), (e2 * u).sum(1)], -1), np.stack([(e1 * w).sum(1), (e2 * w).sum(1)], -1)],
        axis=1,
    )  # dm[t] = [[e1.u, e2.u], [e1.w, e2.w]]
    det = dm[:, 0, 0] * dm[:, 1, 1] - dm[:, 0, 1] * dm[:, 1, 0]
    det = np.where(np.abs(det) < 1e-14, 1e-14, det)
    inv = np.empty_like(dm)
    inv[:, 0, 0] = dm[:, 1, 1] / det
    inv[:, 0, 1] = -dm[:, 0, 1] / det
    inv[:, 1, 0] = -dm[:, 1, 0] / det
    inv[:, 1, 1] = dm[:, 0, 0] / det
    return inv


def predict_positions(data: ClothSolverData, gravity, damping: float, dt: float, x_prev, x, v) -> None:
    """Store x in x_prev, add gravity [m/s^2] and damping [1/s] to v [m/s], move x [m] by v dt.
    `damping` is the total velocity damping: internal damping plus air drag over areal density.

    Arrays: x_prev, x, v (N,) vec3 float32.
    """
    if data.vertex_count == 0:
        return
    wp.launch(
        _predict_kernel, dim=data.vertex_count, inputs=[data.inv_mass, wp.vec3(*gravity), float(damping), float(dt)],
        outputs=[x_prev, x, v], device=DEVICE,
    )


def _recorded(data: ClothSolverData, key: str, build) -> list:
    launches = data._launches.get(key)
    if launches is None:
        launches = build()
        data._launches[key] = launches
    return launches


def solve_distance_constraints(data: ClothSolverData, dt: float, x) -> None:
    """One Gauss-Seidel sweep over the stretch and bending constraints (colour by colour).

    Arrays: x (N,) vec3 positions [m], updated in place; `data.distance_lambda` accumulates the
    multipliers of the current substep (zero it at the substep's start).
    """
    offsets = data.distance_offsets

    def build():
        return [
            wp.launch(
                _distance_kernel, dim=offsets[c + 1] - offsets[c],
                inputs=[data.pairs, data.rest_length, data.compliance, data.inv_mass, offsets[c], 1.0],
                outputs=[x, data.distance_lambda], device=DEVICE, record_cmd=True,
            )
            for c in range(len(offsets) - 1)
            if offsets[c + 1] > offsets[c]
        ]

    inv_dt2 = 1.0 / (dt * dt)
    for launch in _recorded(data, f"distance{x.ptr}", build):
        launch.set_param_at_index(5, inv_dt2)
        launch.launch()


def solve_shear_constraints(data: ClothSolverData, dt: float, x) -> None:
    """One Gauss-Seidel sweep over the per-triangle shear constraints; see solve_distance_constraints."""
    offsets = data.shear_offsets

    def build():
        return [
            wp.launch(
                _shear_kernel, dim=offsets[c + 1] - offsets[c],
                inputs=[data.triangles, data.dm_inv, data.shear_compliance, data.inv_mass, offsets[c], 1.0],
                outputs=[x, data.shear_lambda], device=DEVICE, record_cmd=True,
            )
            for c in range(len(offsets) - 1)
            if offsets[c + 1] > offsets[c]
        ]

    inv_dt2 = 1.0 / (dt * dt)
    for launch in _recorded(data, f"shear{x.ptr}", build):
        launch.set_param_at_index(5, inv_dt2)
        launch.launch()


def limit_strain(
    data: ClothSolverData, max_stretch: float, x, sweeps: int = 1, planes=None, max_compression: float = 0.0,
    plane_slack: float = 0.0,
) -> None:
    """Clamp every mesh edge to at most (1 + max_stretch) times its rest length: `sweeps`
    Gauss-Seidel sweeps of a hard, mass-weighted projection that moves only the edges beyond the
    limit (shorter edges are left alone). Arrays: x (N,) vec3 [m], updated in place.
    max_compression > 0 also keeps every edge at least (1 - max_compression) times as long.

    planes: optional `collision.ContactPlanes` from the substep's collision; every moved endpoint
    is then put back into its contact half-spaces, so the projection slides cloth along the body
    (out of a pinch between two parts) instead of pulling it in; plane_slack [m] lets it that much
    past the planes (they are `thickness` outside the body: up to that, still not inside it).
    """
    offsets = data.limit_offsets
    if planes is None:
        if data._no_planes is None:
            data._no_planes = (wp.zeros((1, 2), dtype=wp.vec3, device=DEVICE),) * 2
        plane_arrays, use = data._no_planes, 0
    else:
        plane_arrays, use = (planes.points, planes.normals), 1

    def build():
        return [
            wp.launch(
                _strain_limit_kernel, dim=offsets[c + 1] - offsets[c],
                inputs=[data.limit_pairs, data.limit_rest, data.inv_mass, offsets[c], float(max_stretch),
                        float(max_compression), use,
                        *plane_arrays, float(plane_slack)],
                outputs=[x], device=DEVICE, record_cmd=True,
            )
            for c in range(len(offsets) - 1)
            if offsets[c + 1] > offsets[c]
        ]

    launches = _recorded(data, f"limit{x.ptr}-{use}-{plane_arrays[0].ptr}", build)
    for _ in range(sweeps):
        for launch in launches:
            launch.set_param_at_index(4, float(max_stretch))
            launch.set_param_at_index(5, float(max_compression))
            launch.set_param_at_index(9, float(plane_slack))
            launch.launch()


def update_velocities(data: ClothSolverData, dt: float, max_speed: float, x_prev, x, v) -> None:
    """v = (x - x_prev) / dt [m/s], clamped to `max_speed` [m/s]. Arrays (N,) vec3."""
    if data.vertex_count == 0:
        return
    wp.launch(
        _velocity_kernel, dim=data.vertex_count, inputs=[1.0 / dt, float(max_speed), x_prev, x],
        outputs=[v], device=DEVICE,
    )


def edge_strain(data: ClothSolverData, x) -> np.ndarray:
    """(E,) relative length change l / l0 - 1 of every mesh edge for positions x (N,) vec3 [m]."""
    count = data.stretch_pairs.shape[0]
    if count == 0:
        return np.zeros(0, np.float32)
    wp.launch(
        _edge_strain_kernel, dim=count, inputs=[data.stretch_pairs, data.stretch_rest, x],
        outputs=[data._strain], device=DEVICE,
    )
    return data._strain.numpy().copy()


# ----------------------------------------------------------------------------------------------
# Numpy references (one projection of a single constraint, as the kernels do it)


def distance_constraint_reference(xi, xj, wi, wj, rest_length, compliance, dt, lam=0.0):
    """One XPBD projection of C = |xi - xj| - L: returns (xi', xj', lambda')."""
    xi, xj = np.asarray(xi, np.float64), np.asarray(xj, np.float64)
    alpha = compliance / dt**2
    d = xi - xj
    length = np.linalg.norm(d)
    n = d / length
    dlam = (rest_length - length - alpha * lam) / (wi + wj + alpha)
    return xi + wi * dlam * n, xj - wj * dlam * n, lam + dlam


def shear_constraint_reference(x, w, dm_inv, compliance, dt, lam=0.0):
    """One XPBD projection of the triangle shear constraint C = F0 . F1.

    Args: x (3, 3) triangle vertices [m], w (3,) inverse masses, dm_inv (2, 2).
    Returns: (x' (3, 3), lambda', C before the projection).
    """
    x = np.asarray(x, np.float64)
    ds = np.stack([x[1] - x[0], x[2] - x[0]], axis=1)  # (3, 2)
    f = ds @ dm_inv
    c = float(f[:, 0] @ f[:, 1])
    dc_df = np.stack([f[:, 1], f[:, 0]], axis=1)  # dC/dF (3, 2)
    dc_dds = dc_df @ dm_inv.T  # (3, 2): gradients w.r.t. x1 and x2
    g = np.stack([-(dc_dds[:, 0] + dc_dds[:, 1]), dc_dds[:, 0], dc_dds[:, 1]])
    alpha = compliance / dt**2
    dlam = (-c - alpha * lam) / (float((np.asarray(w)[:, None] * g * g).sum()) + alpha)
    return x + np.asarray(w)[:, None] * g * dlam, lam + dlam, c


def strain_limit_reference(xi, xj, wi, wj, rest_length, max_stretch, max_compression=0.0, planes=None, slack=0.0):
    """One strain-limit projection of edge (xi, xj): returns (xi', xj'), unchanged when the edge
    is no longer than (1 + max_stretch) rest_length (and, with max_compression > 0, no shorter
    than (1 - max_compression) rest_length). planes: optional per endpoint its contact half-spaces,
    a sequence of (point, normal) (at most two: trunk and limb) that a moved endpoint is projected
    back into, up to `slack` [m] past them; an endpoint whose two normals face each other (cosine
    below PRESSED_COS) keeps only the part of its move along the gap (across it: n0 - n1)."""
    xi, xj = np.asarray(xi, np.float64), np.asarray(xj, np.float64)
    d = xi - xj
    length = np.linalg.norm(d)
    limit = rest_length * (1.0 + max_stretch)
    if wi + wj == 0 or length < 1e-9:
        return xi, xj
    if length <= limit:
        limit = rest_length * (1.0 - max_compression)
        if max_compression <= 0 or length >= limit:
            return xi, xj
    n = d / length
    excess = (length - limit) / (wi + wj)
    out = [xi - wi * excess * n, xj + wj * excess * n]
    for k, endpoint_planes in enumerate(planes or ()):
        half_spaces = [tuple(np.asarray(a, np.float64) for a in plane) for plane in endpoint_planes]
        if len(half_spaces) == 2 and np.dot(half_spaces[0][1], half_spaces[1][1]) < float(PRESSED_COS):
            across = half_spaces[0][1] - half_spaces[1][1]
            across /= np.linalg.norm(across)
            before = (xi, xj)[k]
            move = out[k] - before
            out[k] = before + move - across * np.dot(move, across)
            continue
        for point, normal in half_spaces:
            out[k] = out[k] + normal * max(0.0, float(np.dot(point - out[k], normal)) - slack)
    return out[0], out[1]
