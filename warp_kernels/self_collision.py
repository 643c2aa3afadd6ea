"""Particle self-collision of the cloth (optional, `[simulate] self_collision`; off by default).

Keeps particles that are far apart on the rest garment (over 2 `radius`) at least `radius`
apart, the neighbours found with a `wp.HashGrid`; each particle moves only itself (Jacobi), so the
kernel is race-free on any device. A file of its own because Warp compiles one module per Python
file, the first time one of its kernels launches: the default cloth path (body collision in
`collision.py`) compiles nothing of this.

Forward-only kernels: the module is built with `enable_backward` off.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

from ._common import ensure_init  # noqa: E402 - Warp starts quiet, as for the other kernel modules

ensure_init()

__all__ = ["self_collide"]

DEVICE = "cpu"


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


def self_collide(grid, rest, inv_mass, radius: float, x_in, x_out) -> None:
    """Separate particles closer than `radius` [m] whose rest positions are over 2 radius apart.

    Args:
        grid: a `wp.HashGrid` built on `x_in` with a cell size >= radius.
        rest: (N,) wp.vec3 rest positions [m].
        inv_mass: (N,) float inverse masses (0: pinned, left where it is).
        x_in: (N,) wp.vec3 positions [m]; x_out: (N,) wp.vec3, receives every particle (moved or not).
    """
    if x_in.shape[0] == 0:
        return
    wp.launch(
        _self_collide_kernel, dim=x_in.shape[0], inputs=[grid.id, rest, inv_mass, float(radius), x_in],
        outputs=[x_out], device=DEVICE,
    )
