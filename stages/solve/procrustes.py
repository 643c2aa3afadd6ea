"""Procrustes pre-processing (paper Sec. 4.3.1, "impact of global orientation").

Each frame's observed markers are rigidly aligned (rotation + translation, no scale) to the same
markers of the template (the mean body in its rest pose), the network solves in that canonical
frame, and the result is turned back. Without the rotation (`rotate=False`) the frame is only
translated, as in the paper's base model.

A frame is mapped by `x = R (L - c_src) + c_dst` and back by `L = R^T x + offset` with
`offset = c_src - R^T c_dst`; `c_src` / `c_dst` are the centroids of the frame's observed markers
and of the same template markers.
"""

from __future__ import annotations

import torch

__all__ = ["best_rotation", "kabsch", "normalise_frames", "rotation_to_world", "to_world"]


def best_rotation(covariance: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation R (N, 3, 3) maximising trace(R H) for cross-covariances H = sum w s t^T
    (N, 3, 3), i.e. taking the centred points s onto t best (reflections excluded), and H's
    singular values (N, 3), largest first (the second near 0: the points are in line)."""
    U, S, Vh = torch.linalg.svd(covariance.double())
    V = Vh.transpose(-1, -2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return (V @ D @ U.transpose(-1, -2)).to(covariance.dtype), S.to(covariance.dtype)


def kabsch(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, *, min_points: int = 3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best rotation taking weighted `source` points onto `target` points, batched.

    Args:
        source: (N, M, 3) points [m].
        target: (N, M, 3) or (M, 3) points [m].
        weights: (N, M) non-negative weights (0 = ignore the point).
        min_points: frames with fewer weighted points get the identity rotation.
    Returns:
        rotation (N, 3, 3), source centroid (N, 3), target centroid (N, 3), such that
        `target ~ rotation @ (source - c_src) + c_dst`.
    """
    N = source.shape[0]
    target = target.expand(N, -1, -1) if target.dim() == 2 else target
    w = weights.to(source.dtype)
    total = w.sum(1, keepdim=True).clamp_min(1e-12)
    c_src = (w.unsqueeze(-1) * source).sum(1) / total
    c_dst = (w.unsqueeze(-1) * target).sum(1) / total
    s = source - c_src.unsqueeze(1)
    t = target - c_dst.unsqueeze(1)
    R, _ = best_rotation(torch.einsum("nm,nmi,nmj->nij", w, s, t))
    enough = (weights > 0).sum(1) >= min_points
    R = torch.where(enough[:, None, None], R, torch.eye(3, dtype=source.dtype).expand(N, 3, 3))
    return R, c_src, c_dst


@torch.no_grad()
def normalise_frames(
    markers: torch.Tensor,
    valid: torch.Tensor,
    template_markers: torch.Tensor,
    *,
    rotate: bool = True,
    marker_weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Markers in the canonical frame, and how to go back.

    Args:
        markers: (N, M, 3) observed markers [m] (any value where not valid).
        valid: (N, M) bool.
        template_markers: (M, 3) the template's markers [m].
        rotate: Procrustes rotation (True) or translation only (False).
        marker_weights: (M,) weight of each marker in the fit (None: all equal). Weighting the
            nearly rigid pelvis and trunk markers makes the canonical frame the pelvis's frame.
    Returns:
        canonical markers (N, M, 3) (0 where not valid), rotation R (N, 3, 3) and offset (N, 3)
        with `world = R^T @ canonical + offset`.
    """
    mask = valid.to(markers.dtype)
    markers = markers * mask.unsqueeze(-1)
    w = mask if marker_weights is None else mask * marker_weights.to(markers.dtype)
    if rotate:
        R, c_src, c_dst = kabsch(markers, template_markers, w)
        # too few weighted markers (e.g. only limbs seen): fall back to all observed markers
        if marker_weights is not None:
            few = (w >= 0.3).sum(1) < 3
            if few.any():
                R2, s2, d2 = kabsch(markers[few], template_markers, mask[few])
                R[few], c_src[few], c_dst[few] = R2, s2, d2
    else:
        N = markers.shape[0]
        total = w.sum(1, keepdim=True).clamp_min(1e-12)
        c_src = (w.unsqueeze(-1) * markers).sum(1) / total
        c_dst = (w.unsqueeze(-1) * template_markers.expand(N, -1, -1)).sum(1) / total
        R = torch.eye(3, dtype=markers.dtype).expand(N, 3, 3).clone()
    canonical = torch.einsum("nij,nmj->nmi", R, markers - c_src.unsqueeze(1)) + c_dst.unsqueeze(1)
    canonical = canonical * mask.unsqueeze(-1)
    offset = c_src - torch.einsum("nji,nj->ni", R, c_dst)
    return canonical, R, offset


def to_world(points: torch.Tensor, rotation: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Canonical points (N, P, 3) -> world points (N, P, 3) with `R^T x + offset`."""
    return torch.einsum("nji,npj->npi", rotation, points) + offset.unsqueeze(1)


def rotation_to_world(rotmats: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """A canonical-frame world rotation (N, 3, 3) -> the world rotation `R^T @ rotmats`."""
    return rotation.transpose(-1, -2) @ rotmats
