"""DeepMurf's unsupervised losses (paper Sec. 3.3, Eq. 1, 3-7, 15-16), per batch, as torch functions.

Every loss is a mean over the entries it covers, so its scale does not depend on the batch size or
on how many markers a frame has. Departures from the paper, each for a reason:

- L_DAE and L_T average over the *observed* markers only (the paper divides by all l x 3 entries):
  a take with 41 of the superset's 89 labels would otherwise weigh less than one with 67.
- L_T's soft assignment (Eq. 6) picks, for every marker, the patch vertex nearest in 3D and takes
  the per-axis L1 distance to it. Eq. 6 taken literally minimises each axis separately, which is
  zero for any marker inside the bounding box of its patch; the nearest vertex keeps the loss a
  distance. The literal form (`assignment="per_axis"`) and the hard assignment of Table 1 (the
  median patch vertex, `"hard"`) stay available for the ablations.
"""

from __future__ import annotations

import torch

__all__ = [
    "ASSIGNMENTS",
    "beta_loss",
    "dae_loss",
    "joint_loss",
    "phi_loss",
    "surface_loss",
]

ASSIGNMENTS = ("nearest", "per_axis", "hard")


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of `values` (N, M, C) over the entries where `mask` (N, M) is True."""
    weight = mask.to(values.dtype).unsqueeze(-1).expand_as(values)
    return (values * weight).sum() / weight.sum().clamp_min(1.0)


def dae_loss(markers: torch.Tensor, recovered: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Eq. 1: masked L1 between observed markers (N, M, 3) and the DAE's output (N, M, 3) [m]."""
    return _masked_mean((markers - recovered).abs(), valid)


def beta_loss(betas: torch.Tensor, bound: float = 5.0) -> torch.Tensor:
    """Eq. 4: mean of max(0, |beta| - bound) + |beta| over betas (N, B)."""
    a = betas.abs()
    return (torch.relu(a - bound) + a).mean()


def phi_loss(quats: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Eq. 3: mean hinge of unit quaternions (N, J, 4) outside the bounds lower/upper (J, 4)."""
    return (torch.relu(lower - quats) + torch.relu(quats - upper)).mean()


def joint_loss(joints_a: torch.Tensor, joints_b: torch.Tensor) -> torch.Tensor:
    """Eq. 5: mean absolute difference of joint sets (N, J, 3) [m]."""
    return (joints_a - joints_b).abs().mean()


def surface_loss(
    markers: torch.Tensor,
    valid: torch.Tensor,
    vertices: torch.Tensor,
    patches,
    *,
    assignment: str = "nearest",
    median_index: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 6: markers (N, M, 3) to their patches on the (inflated) surface vertices (N, U, 3).

    Args:
        valid: (N, M) the markers that count.
        patches: `warp_kernels.patch_distance.Patches` indexing `vertices`.
        assignment: "nearest" (one Euclidean-nearest patch vertex), "per_axis" (Eq. 6 literally)
            or "hard" (the median patch vertex, `median_index` (M,) into `vertices`).
    """
    from .body import patch_distance

    if assignment == "hard":
        if median_index is None:
            raise ValueError("hard assignment needs median_index")
        return _masked_mean((markers - vertices[:, median_index]).abs(), valid)
    if assignment not in ASSIGNMENTS:
        raise ValueError(f"assignment {assignment!r}; known: {', '.join(ASSIGNMENTS)}")
    distances, _ = patch_distance(markers, vertices, patches, per_axis=assignment == "per_axis")
    return _masked_mean(distances, valid)
