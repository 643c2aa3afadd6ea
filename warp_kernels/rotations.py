"""Rotations: Warp helper functions for kernels and their pure-torch twins.

Quaternions are unit quaternions in xyzw order (as Warp and roma). Rotation matrices act on
column vectors (`x' = R @ x`). The Warp helper `unitquat_to_rotmat` and the torch function of
the same name use the same formula, so kernels and references agree to rounding, also in their
derivatives (neither normalises its input: callers pass unit quaternions).
"""


from typing import Any

import torch
import warp as wp

__all__ = [
    "unitquat_to_rotmat",
    "rotmat_to_unitquat",
    "rotvec_to_unitquat",
    "unitquat_to_rotvec",
    "rotvec_to_rotmat",
    "rotmat_to_rotvec",
    "random_unitquat",
    "canonical_unitquat",
    "unitquat_multiply",
    "unitquat_angle",
    "unitquat_slerp",
    "wp_unitquat_to_rotmat",
    "wp_rigid_transform",
    "wp_rotation_of",
    "wp_translation_of",
]


# ----------------------------------------------------------------------------------------------
# Warp helpers (generic over float32 / float64)


@wp.func
def wp_unitquat_to_rotmat(q: Any):
    """Rotation matrix (3, 3) of a unit quaternion xyzw."""
    one = type(q[0])(1.0)
    two = type(q[0])(2.0)
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    return wp.matrix(
        one - two * (y * y + z * z), two * (x * y - z * w), two * (x * z + y * w),
        two * (x * y + z * w), one - two * (x * x + z * z), two * (y * z - x * w),
        two * (x * z - y * w), two * (y * z + x * w), one - two * (x * x + y * y),
        shape=(3, 3),
    )  # fmt: skip


@wp.func
def wp_rigid_transform(R: Any, t: Any):
    """Homogeneous (4, 4) transform [R | t; 0 0 0 1] from a (3, 3) rotation and a translation."""
    zero = type(t[0])(0.0)
    one = type(t[0])(1.0)
    return wp.matrix(
        R[0, 0], R[0, 1], R[0, 2], t[0],
        R[1, 0], R[1, 1], R[1, 2], t[1],
        R[2, 0], R[2, 1], R[2, 2], t[2],
        zero, zero, zero, one,
        shape=(4, 4),
    )  # fmt: skip


@wp.func
def wp_rotation_of(G: Any):
    """Upper-left (3, 3) block of a (4, 4) transform."""
    return wp.matrix(
        G[0, 0], G[0, 1], G[0, 2],
        G[1, 0], G[1, 1], G[1, 2],
        G[2, 0], G[2, 1], G[2, 2],
        shape=(3, 3),
    )  # fmt: skip


@wp.func
def wp_translation_of(G: Any):
    """Translation column of a (4, 4) transform."""
    return wp.vector(G[0, 3], G[1, 3], G[2, 3])


# ----------------------------------------------------------------------------------------------
# torch conversions (any leading shape)


def unitquat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) xyzw -> rotation matrices (..., 3, 3)."""
    x, y, z, w = quats.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    xw, yw, zw = x * w, y * w, z * w
    rows = (
        1 - 2 * (yy + zz), 2 * (xy - zw), 2 * (xz + yw),
        2 * (xy + zw), 1 - 2 * (xx + zz), 2 * (yz - xw),
        2 * (xz - yw), 2 * (yz + xw), 1 - 2 * (xx + yy),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(quats.shape[:-1] + (3, 3))


def rotmat_to_unitquat(rotmats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) xyzw with w >= 0.

    Picks, per matrix, the best conditioned of the four classical formulas (largest diagonal term).
    """
    m = rotmats
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    candidates = torch.stack(
        [
            torch.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], -1),
            torch.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], -1),
            torch.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], -1),
            torch.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], -1),
        ],
        dim=-2,
    )  # (..., 4 cases, 4)
    diagonal = torch.stack([m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11, m00 + m11 + m22], -1)
    best = diagonal.argmax(dim=-1, keepdim=True)
    q = torch.gather(candidates, -2, best.unsqueeze(-1).expand(best.shape[:-1] + (1, 4))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:] < 0, -q, q)


def rotvec_to_unitquat(rotvecs: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (..., 3) [rad] (axis * angle) -> unit quaternions (..., 4) xyzw."""
    angle = rotvecs.norm(dim=-1, keepdim=True)
    small = angle < 1e-4
    safe = torch.where(small, torch.ones_like(angle), angle)
    # sin(a/2)/a, with its Taylor expansion near 0 so gradients stay finite
    scale = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(0.5 * safe) / safe)
    return torch.cat([rotvecs * scale, torch.cos(0.5 * angle)], dim=-1)


def unitquat_to_rotvec(quats: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) xyzw -> rotation vectors (..., 3) [rad], angle in [0, pi]."""
    q = torch.where(quats[..., 3:] < 0, -quats, quats)
    v, w = q[..., :3], q[..., 3:]
    sin_half = v.norm(dim=-1, keepdim=True)
    small = sin_half < 1e-6
    safe = torch.where(small, torch.ones_like(sin_half), sin_half)
    angle = 2.0 * torch.atan2(sin_half, w)
    scale = torch.where(small, 2.0 / w.clamp_min(1e-12), angle / safe)
    return v * scale


def rotvec_to_rotmat(rotvecs: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (..., 3) [rad] -> rotation matrices (..., 3, 3)."""
    return unitquat_to_rotmat(rotvec_to_unitquat(rotvecs))


def rotmat_to_rotvec(rotmats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3) [rad]."""
    return unitquat_to_rotvec(rotmat_to_unitquat(rotmats))


def random_unitquat(
    shape: tuple[int, ...],
    *,
    max_angle: float = torch.pi,
    dtype: torch.dtype = torch.float32,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Random unit quaternions (*shape, 4) xyzw: uniform axis, angle uniform in [0, max_angle] [rad]."""
    axis = torch.randn(shape + (3,), dtype=torch.float64, generator=generator)
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    angle = torch.rand(shape + (1,), dtype=torch.float64, generator=generator) * max_angle
    return rotvec_to_unitquat(axis * angle).to(dtype)


def canonical_unitquat(q: torch.Tensor) -> torch.Tensor:
    """Quaternions (..., 4) xyzw normalised to unit length with w >= 0 (one of the two signs)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return torch.where(q[..., 3:] < 0, -q, q)


def unitquat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of quaternions (..., 4) xyzw (broadcasting): b first, then a."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
         aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1,
    )  # fmt: skip


def unitquat_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rotation angle (...,) [rad] between unit quaternions (..., 4)."""
    return 2.0 * torch.acos((a * b).sum(-1).abs().clamp(max=1.0))


def unitquat_slerp(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Spherical interpolation (..., 4) from unit quaternions a to b at t (..., 1) in [0, 1], the shorter way."""
    dot = (a * b).sum(-1, keepdim=True)
    b = torch.where(dot < 0, -b, b)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    s = torch.sin(theta)
    small = s < 1e-6
    wa = torch.where(small, 1 - t, torch.sin((1 - t) * theta) / torch.where(small, torch.ones_like(s), s))
    wb = torch.where(small, t, torch.sin(t * theta) / torch.where(small, torch.ones_like(s), s))
    return canonical_unitquat(wa * a + wb * b)
