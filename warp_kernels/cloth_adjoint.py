"""The cloth solver's Gauss-Seidel sweeps as one launch, with a hand-written adjoint.

`cloth_grad.solve_colour` gives exact gradients through the constraint sweeps with one taped
launch per colour; the Python cost of ~70 launches per substep (and as many adjoint launches)
then outweighs the arithmetic. Warp runs a CPU launch on one thread, so here one launch runs all
sweeps of a substep in the forward solver's order (`iterations` x [stretch and bend pairs in
colour order, shear triangles in colour order]) and keeps every constraint's inputs (its
vertices and multiplier before the projection); the adjoint launch goes through them in reverse
and applies each projection's vector-Jacobian product, derived by hand below. `DiffSweeps`
records the pair on a Warp tape (`Tape.record_func`), so it composes with the taped kernels.

The projections are those of `cloth.py` (XPBD, Macklin et al. 2016):
- distance: d = xi - xj, L = |d|, n = d / L, D = wi + wj + a, a = compliance / dt^2,
  dl = (L0 - L - a l) / D, xi' = xi + wi dl n, xj' = xj - wj dl n, l' = l + dl;
- shear: f0 = e1 A00 + e2 A10, f1 = e1 A01 + e2 A11 (e1 = x1 - x0, e2 = x2 - x0, A the inverse
  rest frame), C = f0 . f1, g1 = f1 A00 + f0 A01, g2 = f1 A10 + f0 A11, g0 = -(g1 + g2),
  D = sum wk |gk|^2 + a, dl = (-C - a l) / D, xk' = xk + wk gk dl.
Both are checked against the per-colour taped kernels in the tests.

Forward-only module: the adjoints here are explicit kernels.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

from ._common import ensure_init  # noqa: E402 - Warp starts quiet, as for the other kernel modules
from .cloth import limit_edge  # noqa: E402

ensure_init()

__all__ = ["DiffSweeps", "probe_limits"]

DEVICE = "cpu"
SHEAR, BEND, DENSITY = 1, 2, 3  # entries of cloth_grad.MATERIAL (0: stretch)


@wp.struct
class _Constraints:
    pairs: wp.array(dtype=wp.vec2i)
    rest_length: wp.array(dtype=float)
    is_bend: wp.array(dtype=int)
    triangles: wp.array(dtype=wp.vec3i)
    dm_inv: wp.array(dtype=wp.mat22)
    inv_mass: wp.array(dtype=float)
    material: wp.array(dtype=float)


@wp.struct
class _Saved:
    xi: wp.array(dtype=wp.vec3, ndim=2)
    xj: wp.array(dtype=wp.vec3, ndim=2)
    pair_lambda: wp.array(dtype=float, ndim=2)
    x0: wp.array(dtype=wp.vec3, ndim=2)
    x1: wp.array(dtype=wp.vec3, ndim=2)
    x2: wp.array(dtype=wp.vec3, ndim=2)
    shear_lambda: wp.array(dtype=float, ndim=2)
    lam_d: wp.array(dtype=float)
    lam_s: wp.array(dtype=float)


@wp.func
def _zero_multipliers(s: _Saved):
    for c in range(s.lam_d.shape[0]):
        s.lam_d[c] = 0.0
    for t in range(s.lam_s.shape[0]):
        s.lam_s[t] = 0.0


@wp.func
def _pair_terms(k: _Constraints, c: int, i: int, j: int, xi: wp.vec3, xj: wp.vec3, lam: float, inv_dt2: float):
    """The distance projection's values (see the module docstring): (1 if it projects, wi, wj,
    a, D, n, L, dl); (0, ...) for a pinned pair or a degenerate edge."""
    wi = k.inv_mass[i]
    wj = k.inv_mass[j]
    alpha = k.material[0] * inv_dt2
    if k.is_bend[c] != 0:
        alpha = k.material[BEND] * inv_dt2
    denominator = wi + wj + alpha
    d = xi - xj
    length = wp.length(d)
    if denominator == 0.0 or length < 1.0e-9:
        return int(0), wi, wj, alpha, denominator, wp.vec3(0.0), length, float(0.0)
    return int(1), wi, wj, alpha, denominator, d / length, length, (k.rest_length[c] - length - alpha * lam) / denominator


@wp.func
def _shear_terms(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, A: wp.mat22, w0: float, w1: float, w2: float, alpha: float):
    """The shear projection's intermediate values (see the module docstring): e1, e2, f0, f1, C,
    g0, g1, g2 and its denominator."""
    e1 = x1 - x0
    e2 = x2 - x0
    f0 = e1 * A[0, 0] + e2 * A[1, 0]
    f1 = e1 * A[0, 1] + e2 * A[1, 1]
    g1 = f1 * A[0, 0] + f0 * A[0, 1]
    g2 = f1 * A[1, 0] + f0 * A[1, 1]
    g0 = -(g1 + g2)
    denominator = w0 * wp.dot(g0, g0) + w1 * wp.dot(g1, g1) + w2 * wp.dot(g2, g2) + alpha
    return e1, e2, f0, f1, wp.dot(f0, f1), g0, g1, g2, denominator


@wp.kernel
def _sweeps_kernel(k: _Constraints, s: _Saved, inv_dt2: float, iterations: int,
                   x_in: wp.array(dtype=wp.vec3), x_out: wp.array(dtype=wp.vec3)):
    for v in range(x_in.shape[0]):
        x_out[v] = x_in[v]
    pair_count = k.pairs.shape[0]
    tri_count = k.triangles.shape[0]
    _zero_multipliers(s)
    alpha_s = k.material[SHEAR] * inv_dt2
    for it in range(iterations):
        for c in range(pair_count):
            i = k.pairs[c][0]
            j = k.pairs[c][1]
            xi = x_out[i]
            xj = x_out[j]
            lam = s.lam_d[c]
            s.xi[it, c] = xi
            s.xj[it, c] = xj
            s.pair_lambda[it, c] = lam
            active, wi, wj, alpha, denominator, n, length, dlam = _pair_terms(k, c, i, j, xi, xj, lam, inv_dt2)
            if active != 0:
                s.lam_d[c] = lam + dlam
                x_out[i] = xi + n * (wi * dlam)
                x_out[j] = xj - n * (wj * dlam)
        for t in range(tri_count):
            a = k.triangles[t][0]
            b = k.triangles[t][1]
            e = k.triangles[t][2]
            x0 = x_out[a]
            x1 = x_out[b]
            x2 = x_out[e]
            lam = s.lam_s[t]
            s.x0[it, t] = x0
            s.x1[it, t] = x1
            s.x2[it, t] = x2
            s.shear_lambda[it, t] = lam
            A = k.dm_inv[t]
            w0 = k.inv_mass[a]
            w1 = k.inv_mass[b]
            w2 = k.inv_mass[e]
            e1, e2, f0, f1, cval, g0, g1, g2, denominator = _shear_terms(x0, x1, x2, A, w0, w1, w2, alpha_s)
            if denominator >= 1.0e-12:
                dlam = (-cval - alpha_s * lam) / denominator
                s.lam_s[t] = lam + dlam
                x_out[a] = x0 + g0 * (w0 * dlam)
                x_out[b] = x1 + g1 * (w1 * dlam)
                x_out[e] = x2 + g2 * (w2 * dlam)


@wp.kernel
def _sweeps_adjoint_kernel(
    k: _Constraints, s: _Saved, inv_dt2: float, iterations: int,
    adj_x: wp.array(dtype=wp.vec3),  # in: adjoint of x_out; out: of x_in (in place)
    adj_rest: wp.array(dtype=float),
    adj_dm: wp.array(dtype=wp.mat22),
    adj_inv_mass: wp.array(dtype=float),
    adj_material: wp.array(dtype=float),
    adj_x_in: wp.array(dtype=wp.vec3),
):
    pair_count = k.pairs.shape[0]
    tri_count = k.triangles.shape[0]
    # the multipliers' adjoints live in the saved multiplier scratch (the forward is done with it)
    _zero_multipliers(s)
    alpha_s = k.material[SHEAR] * inv_dt2
    for back in range(iterations):
        it = iterations - 1 - back
        for u in range(tri_count):
            t = tri_count - 1 - u
            a = k.triangles[t][0]
            b = k.triangles[t][1]
            e = k.triangles[t][2]
            x0 = s.x0[it, t]
            x1 = s.x1[it, t]
            x2 = s.x2[it, t]
            lam = s.shear_lambda[it, t]
            A = k.dm_inv[t]
            w0 = k.inv_mass[a]
            w1 = k.inv_mass[b]
            w2 = k.inv_mass[e]
            e1, e2, f0, f1, cval, g0, g1, g2, denominator = _shear_terms(x0, x1, x2, A, w0, w1, w2, alpha_s)
            if denominator >= 1.0e-12:
                dlam = (-cval - alpha_s * lam) / denominator
                G0 = adj_x[a]
                G1 = adj_x[b]
                G2 = adj_x[e]
                lam_bar = s.lam_s[t]
                dlam_bar = w0 * wp.dot(G0, g0) + w1 * wp.dot(G1, g1) + w2 * wp.dot(G2, g2) + lam_bar
                g0_bar = G0 * (w0 * dlam)
                g1_bar = G1 * (w1 * dlam)
                g2_bar = G2 * (w2 * dlam)
                w0_bar = dlam * wp.dot(G0, g0)
                w1_bar = dlam * wp.dot(G1, g1)
                w2_bar = dlam * wp.dot(G2, g2)
                c_bar = -dlam_bar / denominator
                alpha_bar = -dlam_bar * (lam + dlam) / denominator
                den_bar = -dlam_bar * dlam / denominator  # of the mass terms of the denominator
                w0_bar += den_bar * wp.dot(g0, g0)
                w1_bar += den_bar * wp.dot(g1, g1)
                w2_bar += den_bar * wp.dot(g2, g2)
                g0_bar += g0 * (2.0 * den_bar * w0)
                g1_bar += g1 * (2.0 * den_bar * w1)
                g2_bar += g2 * (2.0 * den_bar * w2)
                g1_bar -= g0_bar
                g2_bar -= g0_bar
                f0_bar = g1_bar * A[0, 1] + g2_bar * A[1, 1] + f1 * c_bar
                f1_bar = g1_bar * A[0, 0] + g2_bar * A[1, 0] + f0 * c_bar
                a00 = wp.dot(g1_bar, f1) + wp.dot(f0_bar, e1)
                a01 = wp.dot(g1_bar, f0) + wp.dot(f1_bar, e1)
                a10 = wp.dot(g2_bar, f1) + wp.dot(f0_bar, e2)
                a11 = wp.dot(g2_bar, f0) + wp.dot(f1_bar, e2)
                adj_dm[t] = adj_dm[t] + wp.mat22(a00, a01, a10, a11)
                e1_bar = f0_bar * A[0, 0] + f1_bar * A[0, 1]
                e2_bar = f0_bar * A[1, 0] + f1_bar * A[1, 1]
                adj_x[a] = G0 - e1_bar - e2_bar
                adj_x[b] = G1 + e1_bar
                adj_x[e] = G2 + e2_bar
                s.lam_s[t] = lam_bar - alpha_s * dlam_bar / denominator
                adj_inv_mass[a] = adj_inv_mass[a] + w0_bar
                adj_inv_mass[b] = adj_inv_mass[b] + w1_bar
                adj_inv_mass[e] = adj_inv_mass[e] + w2_bar
                adj_material[SHEAR] = adj_material[SHEAR] + alpha_bar * inv_dt2
        for u in range(pair_count):
            c = pair_count - 1 - u
            i = k.pairs[c][0]
            j = k.pairs[c][1]
            xi = s.xi[it, c]
            xj = s.xj[it, c]
            lam = s.pair_lambda[it, c]
            active, wi, wj, alpha, denominator, n, length, dlam = _pair_terms(k, c, i, j, xi, xj, lam, inv_dt2)
            if active != 0:
                Gi = adj_x[i]
                Gj = adj_x[j]
                lam_bar = s.lam_d[c]
                dlam_bar = wi * wp.dot(Gi, n) - wj * wp.dot(Gj, n) + lam_bar
                n_bar = (Gi * wi - Gj * wj) * dlam
                mass_bar = -dlam_bar * dlam / denominator
                length_bar = -dlam_bar / denominator
                d_bar = (n_bar - n * wp.dot(n, n_bar)) / length + n * length_bar
                adj_x[i] = Gi + d_bar
                adj_x[j] = Gj - d_bar
                s.lam_d[c] = lam_bar - alpha * dlam_bar / denominator
                adj_rest[c] = adj_rest[c] + dlam_bar / denominator
                adj_inv_mass[i] = adj_inv_mass[i] + dlam * wp.dot(Gi, n) + mass_bar
                adj_inv_mass[j] = adj_inv_mass[j] - dlam * wp.dot(Gj, n) + mass_bar
                alpha_bar = -dlam_bar * (lam + dlam) / denominator
                if k.is_bend[c] != 0:
                    adj_material[BEND] = adj_material[BEND] + alpha_bar * inv_dt2
                else:
                    adj_material[0] = adj_material[0] + alpha_bar * inv_dt2
    for v in range(adj_x.shape[0]):
        adj_x_in[v] = adj_x_in[v] + adj_x[v]


@wp.kernel
def _limit_probe_kernel(
    pairs: wp.array(dtype=wp.vec2i),
    rest_length: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    ranges: wp.array(dtype=wp.vec2i),
    sweeps: int,
    max_stretch: float,
    max_compression: float,
    use_planes: int,
    plane_point: wp.array(dtype=wp.vec3, ndim=2),
    plane_normal: wp.array(dtype=wp.vec3, ndim=2),
    plane_slack: float,
    x: wp.array(dtype=wp.vec3),
    moved_out: wp.array(dtype=int),
):
    colours = ranges.shape[0]
    for sweep in range(sweeps):
        for c in range(colours):
            flag = int(0)
            for e in range(ranges[c][0], ranges[c][1]):
                i = pairs[e][0]
                j = pairs[e][1]
                moved, xi, xj = limit_edge(x[i], x[j], inv_mass[i], inv_mass[j], i, j, rest_length[e], max_stretch,
                                           max_compression, use_planes, plane_point, plane_normal, plane_slack)
                if moved != 0:
                    x[i] = xi
                    x[j] = xj
                    flag = 1
            moved_out[sweep * colours + c] = flag


def probe_limits(pairs, rest_length, inv_mass, ranges, sweeps: int, max_stretch: float, max_compression: float,
                 planes, plane_slack: float, x):
    """(sweeps, colours) bool: which colour of which sweep of `cloth.limit_strain` moves any edge
    from positions x (N,) vec3, updated in place as the forward solver would (one launch; the
    differentiable solver tapes only those). ranges: (colours,) vec2i edge ranges of the
    non-empty colours of `pairs`; planes: (points, normals) or None."""
    colours = ranges.shape[0]
    moved = wp.zeros(max(sweeps * colours, 1), dtype=int, device=DEVICE)
    use = 0 if planes is None else 1
    if planes is None:
        planes = (wp.zeros((1, 2), dtype=wp.vec3, device=DEVICE),) * 2
    wp.launch(_limit_probe_kernel, dim=1,
              inputs=[pairs, rest_length, inv_mass, ranges, int(sweeps), float(max_stretch), float(max_compression), use,
                      planes[0], planes[1], float(plane_slack), x], outputs=[moved], device=DEVICE, record_tape=False)
    return moved.numpy()[: sweeps * colours].reshape(sweeps, colours).astype(bool)


class DiffSweeps:
    """`iterations` Gauss-Seidel sweeps of the stretch, bend and shear constraints of one substep
    as one launch, recorded on a Warp tape with its hand-written adjoint.

    Args (Warp arrays; those of the material and rest geometry with `requires_grad`): pairs (D,)
    vec2i and triangles (T,) vec3i sorted by colour as the forward solver's, is_bend (D,) int,
    rest_length (D,), dm_inv (T,) mat22, inv_mass (N,), material (`cloth_grad.MATERIAL`)."""

    def __init__(self, pairs, rest_length, is_bend, triangles, dm_inv, inv_mass, material, iterations: int):
        k = _Constraints()
        k.pairs, k.rest_length, k.is_bend = pairs, rest_length, is_bend
        k.triangles, k.dm_inv, k.inv_mass, k.material = triangles, dm_inv, inv_mass, material
        self.constraints = k
        self.iterations = int(iterations)
        self._arrays = (rest_length, dm_inv, inv_mass, material)

    def _saved(self) -> _Saved:
        it, d, t = self.iterations, self.constraints.pairs.shape[0], self.constraints.triangles.shape[0]
        s = _Saved()
        s.xi, s.xj = (wp.empty((it, d), dtype=wp.vec3, device=DEVICE) for _ in range(2))
        s.pair_lambda = wp.empty((it, d), dtype=float, device=DEVICE)
        s.x0, s.x1, s.x2 = (wp.empty((it, t), dtype=wp.vec3, device=DEVICE) for _ in range(3))
        s.shear_lambda = wp.empty((it, t), dtype=float, device=DEVICE)
        s.lam_d = wp.empty(d, dtype=float, device=DEVICE)
        s.lam_s = wp.empty(t, dtype=float, device=DEVICE)
        return s

    def __call__(self, dt: float, x, tape):
        """Positions (N,) vec3 after the sweeps of a substep dt [s] from x; on `tape` (with the
        adjoint) when given."""
        inv_dt2 = 1.0 / (dt * dt)
        saved = self._saved()
        x_out = wp.empty(x.shape[0], dtype=wp.vec3, requires_grad=tape is not None, device=DEVICE)
        wp.launch(_sweeps_kernel, dim=1, inputs=[self.constraints, saved, inv_dt2, self.iterations, x], outputs=[x_out],
                  device=DEVICE, record_tape=False)
        if tape is not None:
            rest_length, dm_inv, inv_mass, material = self._arrays

            def backward() -> None:
                adj = wp.clone(x_out.grad)
                wp.launch(_sweeps_adjoint_kernel, dim=1,
                          inputs=[self.constraints, saved, inv_dt2, self.iterations, adj, rest_length.grad, dm_inv.grad,
                                  inv_mass.grad, material.grad, x.grad], device=DEVICE, record_tape=False)

            tape.record_func(backward, [x, x_out, *self._arrays])
        return x_out
