"""Unit quaternions (xyzw, as Warp and roma) and Euler angles, vectorised over leading axes (numpy).

Conventions: Hamilton product, `unitquat_multiply(a, b)` applies `b` first; rotations act on column
vectors (`v' = R v`). Euler angles follow BVH: `axes="ZXY"` with angles `(a, b, c)` means
`R = R_z(a) @ R_x(b) @ R_y(c)` (intrinsic rotations in the listed order), angles in radians.

This is the one home of the project's numpy quaternion helpers (the torch ones are in
`warp_kernels.rotations`; axis-angle -> matrix is `pipeline.core.body.forward.rotvec_to_rotmat`,
below `pipeline.core.rig` in the imports). Where scipy is as fast or faster the helper is
`scipy.spatial.transform.Rotation` on the flattened array (`unitquat_to_rotmat`,
`rotvec_to_unitquat`): scipy takes N-D arrays only from 1.17 (the project allows 1.11), and its
N-D call measured slower than the flat one (1.7 ms vs 0.27 ms for quat -> matrix). The rest are
written here for the measured reason given. Timings on (600, 24) rotations, numpy 2.4 and scipy
1.17, best of 7 x 20 calls (timeit), scipy on the (14400, 4) flattened array:

    helper                     here      scipy     kept because
    unitquat_multiply          0.34 ms   7.3 ms    21x faster; broadcasts (F, 1, 4) x (F, J, 4)
    unitquat_angle(a, b)       0.92 ms   7.5 ms    8x faster (scipy: inv, product, magnitude)
    unitquat_to_rotvec         1.2 ms    4.1 ms    3.5x faster
    rotmat_to_unitquat         3.3 ms    5.1 ms    1.6x faster (scipy with canonical=True: w >= 0)
    euler_to_unitquat          1.8 ms    13.6 ms   8x faster; any number of axes, repeats allowed
    unitquat_to_euler          4.2 ms    1.7 ms    exact near the gimbal lock: scipy's angles for a
                                                   middle angle 1e-9 rad off the lock compose back
                                                   2e-9 rad wrong (here 8e-16 rad); 1 or 2 axes;
                                                   continuous branches across frames
    unitquat_rotate            0.53 ms   0.60 ms   broadcasts q (..., 4) against v (..., 3)
    unitquat_conjugate         0.15 ms   0.28 ms   a sign flip
    unitquat_slerp, _nlerp     1.5, 0.75 ms  -     pairwise (..., 4) interpolation: scipy's Slerp
                                                   interpolates along one key sequence
    unitquat_from_two_vectors  -         -         pairwise too: scipy's align_vectors fits one
                                                   rotation to a whole set of vectors
    unitquat_twist_angle       -         -         no swing-twist split in scipy
    now scipy: unitquat_to_rotmat 1.2 ms -> 0.41 ms, rotvec_to_unitquat 0.68 ms -> 0.36 ms
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "unitquat_identity",
    "unitquat_multiply",
    "unitquat_conjugate",
    "unitquat_normalize",
    "unitquat_rotate",
    "unitquat_to_rotmat",
    "rotmat_to_unitquat",
    "rotvec_to_unitquat",
    "unitquat_to_rotvec",
    "unitquat_from_two_vectors",
    "unitquat_angle",
    "unitquat_twist_angle",
    "unitquat_slerp",
    "unitquat_nlerp",
    "euler_to_unitquat",
    "unitquat_to_euler",
]

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def unitquat_identity(*shape: int) -> np.ndarray:
    """Identity rotations of shape (*shape, 4)."""
    q = np.zeros((*shape, 4))
    q[..., 3] = 1.0
    return q


def unitquat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product `a * b` of (..., 4) xyzw quaternions (rotation `b` then `a`)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def unitquat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse rotation of unit quaternions (..., 4)."""
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., :3] *= -1.0
    return out


def unitquat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit-norm copy of (..., 4) quaternions with a non-negative w (canonical sign)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-300)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def unitquat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) by unit quaternions (..., 4) (broadcasting)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def unitquat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) (scipy; normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*q.shape[:-1], 3, 3)


def rotmat_to_unitquat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3) (Shepperd's method, w >= 0)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate formulas; use the one with the largest pivot for stability.
    cand = np.stack(
        (
            np.stack((1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 2, 1] - R[..., 1, 2]), -1),
            np.stack((R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1], R[..., 0, 2] - R[..., 2, 0]), -1),
            np.stack((R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22, R[..., 1, 0] - R[..., 0, 1]), -1),
            np.stack((R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1], 1 + trace), -1),
        ),
        axis=-2,
    )
    pivot = np.argmax(np.stack((m00, m11, m22, trace), -1), axis=-1)
    q = np.take_along_axis(cand, pivot[..., None, None], axis=-2)[..., 0, :]
    return unitquat_normalize(q)


def rotvec_to_unitquat(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation vectors (..., 3) [rad] (scipy; w < 0 past an angle of pi)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(*rotvec.shape[:-1], 4)


def unitquat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) [rad, angle in [0, pi]] of unit quaternions (..., 4)."""
    q = unitquat_normalize(q)
    xyz = q[..., :3]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:4])
    scale = np.where(s > 1e-8, angle / np.maximum(s, 1e-300), 2.0 + s**2 / 3.0)
    return xyz * scale


def unitquat_from_two_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (..., 4) taking direction `a` onto direction `b` (..., 3).

    Zero-length inputs give the identity; opposite directions turn by pi about an axis
    perpendicular to `a`.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    valid = (na > 1e-12) & (nb > 1e-12)
    a = np.where(valid, a / np.where(valid, na, 1.0), 0.0)
    b = np.where(valid, b / np.where(valid, nb, 1.0), 0.0)
    dot = np.sum(a * b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    q = np.concatenate((axis, 1.0 + dot), axis=-1)
    # Opposite directions: any axis perpendicular to a.
    opposite = valid[..., 0] & (dot[..., 0] < -1.0 + 1e-12)
    if np.any(opposite):
        ao = a[opposite]
        helper = np.where(np.abs(ao[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        perp = np.cross(ao, helper)
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        q[opposite] = np.concatenate((perp, np.zeros((len(perp), 1))), axis=-1)
    q = np.where(valid, q, np.array([0.0, 0.0, 0.0, 1.0]))
    return unitquat_normalize(q)


def unitquat_angle(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """Rotation angle [rad] of `a` (or of `a^-1 b`), in [0, pi]."""
    q = np.asarray(a, dtype=np.float64)
    if b is not None:
        q = unitquat_multiply(unitquat_conjugate(q), b)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


def unitquat_twist_angle(quat: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle [rad] in (-pi, pi] of the twist of xyzw quaternions (..., 4) about unit `axis` (3,).

    The twist is the part of the rotation about `axis` (swing-twist decomposition); for a
    rotation about `axis` itself it is exactly its angle.
    """
    q = np.asarray(quat, dtype=np.float64)
    angle = 2.0 * np.arctan2(q[..., :3] @ np.asarray(axis, dtype=np.float64), q[..., 3])
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def unitquat_slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical interpolation from `a` (t=0) to `b` (t=1) along the shorter arc; t broadcasts (...,)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(near, 1.0, sin_theta))
    wb = np.where(near, t, np.sin(t * theta) / np.where(near, 1.0, sin_theta))
    return unitquat_normalize(wa * a + wb * b)


def unitquat_nlerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Normalised linear interpolation from `a` (t=0) to `b` (t=1) along the shorter arc; t broadcasts (...,).

    Half the cost of `unitquat_slerp` and close to it between neighbouring frames (it differs by
    at most 4e-6 rad on a 0.1 rad step, 4e-3 rad on a 1 rad step): not constant speed.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    q = (1.0 - t) * a + t * sign * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    q = np.zeros((*angle.shape, 4))
    q[..., axis] = np.sin(0.5 * angle)
    q[..., 3] = np.cos(0.5 * angle)
    return q


def _parse_axes(axes: str) -> tuple[int, ...]:
    axes = axes.upper()
    if not axes or any(a not in _AXIS_INDEX for a in axes):
        raise ValueError(f"Euler axes must be letters of XYZ, got {axes!r}")
    return tuple(_AXIS_INDEX[a] for a in axes)


def euler_to_unitquat(angles: np.ndarray, axes: str) -> np.ndarray:
    """Rotations (..., 4) of Euler angles (..., n) [rad] about `axes` (n letters, e.g. "ZXY").

    `R = R_axes[0](angles[..., 0]) @ R_axes[1](angles[..., 1]) @ ...`; any number of axes, repeats allowed.
    """
    idx = _parse_axes(axes)
    angles = np.asarray(angles, dtype=np.float64)
    if angles.shape[-1] != len(idx):
        raise ValueError(f"{len(idx)} Euler axes but {angles.shape[-1]} angles")
    q = unitquat_identity(*angles.shape[:-1])
    for k, axis in enumerate(idx):
        q = unitquat_multiply(q, _axis_quat(axis, angles[..., k]))
    return q


def _tait_bryan(R: np.ndarray, i: int, j: int, k: int) -> np.ndarray:
    """Angles (..., 3) with R = R_i(a) R_j(b) R_k(c) for distinct axes i, j, k; b in [-pi/2, pi/2]."""
    s = 1.0 if (j - i) % 3 == 1 else -1.0  # even permutation (XYZ, YZX, ZXY)
    cb = np.hypot(R[..., i, i], R[..., i, j])
    b = np.arctan2(s * R[..., i, k], cb)
    regular = cb > 1e-10
    a = np.arctan2(-s * R[..., j, k], R[..., k, k])
    if not np.all(regular):
        # Gimbal lock: only a combination of a and c is defined; read a from R @ R_j(b)^T = R_i(a).
        M = R @ unitquat_to_rotmat(_axis_quat(j, -b))
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        a = np.where(regular, a, np.arctan2(M[..., i2, i1], M[..., i1, i1]))
    # c from the residual (R_i(a) R_j(b))^T R = R_k(c): exact composition even near the lock.
    head = unitquat_multiply(_axis_quat(i, a), _axis_quat(j, b))
    M = np.swapaxes(unitquat_to_rotmat(head), -1, -2) @ R
    k1, k2 = (k + 1) % 3, (k + 2) % 3
    c = np.arctan2(M[..., k2, k1], M[..., k1, k1])
    return np.stack((a, b, c), axis=-1)


def _nearest_branch(angles: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Shift each angle by multiples of 2 pi to be nearest to `reference`."""
    return angles + 2.0 * np.pi * np.round((reference - angles) / (2.0 * np.pi))


def unitquat_to_euler(q: np.ndarray, axes: str, *, continuous: bool = False, reference: np.ndarray | None = None) -> np.ndarray:
    """Euler angles (..., n) [rad] about `axes` (1 to 3 distinct letters) of rotations `q` (..., 4).

    With fewer than three axes the rotation is assumed to be made of those axes only (the other
    angles of the full decomposition are dropped). `continuous=True` treats axis 0 of `q` as time
    and picks, frame after frame, the equivalent angles nearest to the previous frame's (starting
    from `reference` if given, else from the principal branch), so curves do not jump by 2 pi.
    """
    idx = _parse_axes(axes)
    if len(set(idx)) != len(idx) or len(idx) > 3:
        raise ValueError(f"decomposition needs 1 to 3 distinct axes, got {axes!r}")
    full = list(idx) + [a for a in range(3) if a not in idx]
    R = unitquat_to_rotmat(q)
    angles = _tait_bryan(R, *full)
    if continuous and angles.ndim >= 2 and angles.shape[0] > 0:
        # The other solution of a Tait-Bryan triple: (a + pi, pi - b, c + pi).
        alt = np.stack((angles[..., 0] + np.pi, np.pi - angles[..., 1], angles[..., 2] + np.pi), axis=-1)
        out = np.empty_like(angles)
        prev = None if reference is None else np.broadcast_to(_pad_reference(reference, len(idx)), angles.shape[1:])
        for f in range(angles.shape[0]):
            if prev is None:
                out[f] = angles[f]
            else:
                c1 = _nearest_branch(angles[f], prev)
                if len(idx) < 3:
                    # The dropped angles must stay zero: only 2 pi shifts are equivalent.
                    out[f] = c1
                else:
                    c2 = _nearest_branch(alt[f], prev)
                    d1 = np.sum((c1 - prev) ** 2, axis=-1, keepdims=True)
                    d2 = np.sum((c2 - prev) ** 2, axis=-1, keepdims=True)
                    out[f] = np.where(d2 < d1 - 1e-12, c2, c1)
            prev = out[f]
        angles = out
    elif reference is not None:
        angles = _nearest_branch(angles, _pad_reference(reference, len(idx)))
    return angles[..., : len(idx)]


def _pad_reference(reference: np.ndarray, count: int) -> np.ndarray:
    reference = np.asarray(reference, dtype=np.float64)
    if reference.shape[-1] == 3:
        return reference
    pad = np.zeros((*reference.shape[:-1], 3 - count))
    return np.concatenate((reference, pad), axis=-1)
