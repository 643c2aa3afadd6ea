"""Left-right mirror averaging of the network (a test-time ensemble of the take and its mirror).

A network trained on poses mirrored half the time (`pipeline train --augment-poses`) solves the
mirror image of a frame as well as the frame itself; its two answers err differently, so their
mean is closer to the truth than either (held-out synthetic frames, 67 markers, the shipped mosh
model: T_out 20.2 -> 19.4 mm, J_out 14.3 -> 13.7 mm). The mirror is the reflection x -> -x of the canonical
frame (the rest body is symmetric about its sagittal plane there), with every left label and
joint swapped for its right partner. A network trained without mirrored poses is not symmetric
and its mirrored answers are worse (21.0 -> 30.4 mm): `DeepMurf` only averages for weights
trained with `augment_poses`.

Rotations reflect as R -> S R S with S = diag(-1, 1, 1): the xyzw quaternion (x, y, z, w) becomes
(x, -y, -z, w). Shape coefficients reflect through the matrix that maps a coefficient vector to
the coefficients of the reflected shape (least squares over the blend shapes; the identity for a
symmetric shape space such as the default body's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .body import SolveBody
from .network import NetOutput

__all__ = ["Mirror", "average_outputs"]

SYMMETRY_TOLERANCE = 0.002
"""[m] the largest distance from a reflected rest vertex to its nearest rest vertex for the body to
count as symmetric (the default body: 0)."""

_QUAT_SIGN = torch.tensor([1.0, -1.0, -1.0, 1.0])


def _reflect(points: torch.Tensor) -> torch.Tensor:
    """Points (..., 3) reflected in the canonical sagittal plane (x -> -x)."""
    return points * points.new_tensor([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class Mirror:
    """The reflection of one SolveBody's markers, joints and shape coefficients.

    Attributes:
        marker_swap: (M,) int64: marker m's mirror partner.
        joint_swap: (J,) int64: joint j's mirror partner.
        beta_matrix: (B, B): betas of the mirrored shape = beta_matrix @ betas.
    """

    marker_swap: torch.Tensor
    joint_swap: torch.Tensor
    beta_matrix: torch.Tensor

    @classmethod
    def of(cls, body: SolveBody) -> Mirror:
        """The body's mirror; ValueError if the body or its layout is not left-right symmetric."""
        from scipy.spatial import cKDTree

        from pipeline.core.body import mirror_joint_name
        from pipeline.core.markers.vocabulary import mirror_label

        labels, joints = list(body.layout.labels), list(body.model.joint_names)
        missing = [label for label in labels if mirror_label(label) not in labels]
        if missing:
            raise ValueError(f"layout {body.layout.name!r} has no mirror partner for {missing[0]}")
        reflect = np.diag([-1.0, 1.0, 1.0])
        rest = body.model.v_template
        distance, partner = cKDTree(rest).query(rest @ reflect)
        if distance.max() > SYMMETRY_TOLERANCE:
            raise ValueError(f"body {body.model.name!r} is not left-right symmetric ({distance.max() * 1000:.1f} mm)")
        D = body.model.shapedirs[:, :, : body.shape_count]  # (V, 3, B)
        reflected = np.einsum("ij,vjb->vib", reflect, D[partner])
        beta_matrix = np.linalg.lstsq(D.reshape(-1, D.shape[2]), reflected.reshape(-1, D.shape[2]), rcond=None)[0].T
        return cls(
            marker_swap=torch.as_tensor([labels.index(mirror_label(label)) for label in labels]),
            joint_swap=torch.as_tensor([joints.index(mirror_joint_name(name)) for name in joints]),
            beta_matrix=torch.as_tensor(beta_matrix, dtype=body.dtype),
        )

    def markers(self, points: torch.Tensor) -> torch.Tensor:
        """Mirror (N, M, 3) marker positions (or any (N, M) per-marker array without the last axis)."""
        return (_reflect(points) if points.dim() == 3 else points)[:, self.marker_swap]

    def joints(self, points: torch.Tensor) -> torch.Tensor:
        """Mirror (N, J, 3) joint positions."""
        return _reflect(points)[:, self.joint_swap]

    def quats(self, quats: torch.Tensor) -> torch.Tensor:
        """Mirror (N, J, 4) xyzw local rotations."""
        return quats[:, self.joint_swap] * _QUAT_SIGN.to(quats)

    def betas(self, betas: torch.Tensor) -> torch.Tensor:
        """Shape coefficients (N, B) of the mirrored bodies."""
        return betas @ self.beta_matrix.T.to(betas)

    def output(self, out: NetOutput) -> NetOutput:
        """A network output for mirrored markers, reflected back (the mirror is its own inverse)."""
        return NetOutput(
            recovered=self.markers(out.recovered),
            merged=self.markers(out.merged),
            joints_in=None if out.joints_in is None else self.joints(out.joints_in),
            attention=None if out.attention is None else out.attention[:, self.joint_swap][:, :, self.marker_swap],
            root=_reflect(out.root),
            quats=[self.quats(q) for q in out.quats],
            betas=[self.betas(b) for b in out.betas],
        )


def average_outputs(a: NetOutput, b: NetOutput) -> NetOutput:
    """The mean of two network outputs of the same frames (quaternions: sign-aligned, renormalised)."""
    mean = lambda x, y: None if x is None else 0.5 * (x + y)

    def quat_mean(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        q = torch.where((p * q).sum(-1, keepdim=True) < 0, -q, q)
        s = p + q
        return s / s.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    return NetOutput(
        recovered=mean(a.recovered, b.recovered),
        merged=mean(a.merged, b.merged),
        joints_in=mean(a.joints_in, b.joints_in),
        attention=mean(a.attention, b.attention),
        root=mean(a.root, b.root),
        quats=[quat_mean(p, q) for p, q in zip(a.quats, b.quats)],
        betas=[mean(x, y) for x, y in zip(a.betas, b.betas)],
    )
