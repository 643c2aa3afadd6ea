"""Marker-to-patch distances for DeepMurf's surface loss L_T (Eq. 6).

Each marker i has a patch rho_i of candidate vertex ids. Eq. 6 sums over the three axes the
smallest per-axis distance min_k |L_ij - T_kj|, so each axis may pick its own vertex
(``per_axis=True``, the paper's formula). With ``per_axis=False`` one vertex, the nearest in
Euclidean distance, is chosen for all three axes. Either way the output is the per-axis absolute
distance (N, M, 3) [m] and the chosen vertex ids (N, M, 3); the gradient flows to the markers and
to the chosen vertices only. Masking invalid markers and averaging is the caller's (the loss's).

Patches are a padded (M, K) id table plus per-marker counts (`Patches`), built from lists or CSR.
"""

from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace
from typing import Any, Sequence

import numpy as np
import torch
import warp as wp

from . import _common
from ._common import scalar_types

__all__ = [
    "Patches",
    "launch_patch_nearest",
    "nearest_patch_distance",
    "nearest_patch_distance_reference",
]


@dataclass(frozen=True, eq=False)
class Patches:
    """Candidate vertices of every marker.

    Attributes:
        ids: (M, K) int32 vertex ids; row i holds `counts[i]` ids, padded with its first id.
        counts: (M,) int32 number of ids per marker (>= 1).
    """

    ids: torch.Tensor
    counts: torch.Tensor

    @property
    def marker_count(self) -> int:
        return int(self.ids.shape[0])

    @classmethod
    def from_lists(cls, patches: Sequence[Sequence[int]]) -> "Patches":
        """From one list of vertex ids per marker (none empty)."""
        lengths = [len(p) for p in patches]
        if not lengths or min(lengths) < 1:
            raise ValueError("every marker needs at least one candidate vertex")
        ids = np.zeros((len(patches), max(lengths)), dtype=np.int32)
        for i, patch in enumerate(patches):
            ids[i, :] = patch[0]
            ids[i, : len(patch)] = patch
        return cls(torch.from_numpy(ids), torch.tensor(lengths, dtype=torch.int32))

    @classmethod
    def from_csr(cls, offsets: Sequence[int] | torch.Tensor, ids: Sequence[int] | torch.Tensor) -> "Patches":
        """From CSR: marker i's ids are `ids[offsets[i]:offsets[i + 1]]`."""
        offsets = [int(o) for o in torch.as_tensor(offsets).tolist()]
        flat = torch.as_tensor(ids).tolist()
        return cls.from_lists([flat[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)])

    def to_csr(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(M + 1,) int64 offsets and (nnz,) int32 ids."""
        counts = self.counts.long()
        offsets = torch.zeros(self.marker_count + 1, dtype=torch.int64)
        offsets[1:] = torch.cumsum(counts, 0)
        mask = torch.arange(self.ids.shape[1]) < counts.unsqueeze(1)
        return offsets, self.ids[mask]

    def localized(self) -> tuple[torch.Tensor, "Patches"]:
        """The union of all patch vertices (S,) int32 (sorted) and the patches indexing into it.

        For training on patch vertices only: skin `vertex_ids = union`, then measure with the
        returned patches.
        """
        union, inverse = torch.unique(self.ids.long(), sorted=True, return_inverse=True)
        return union.to(torch.int32), Patches(inverse.to(torch.int32).reshape(self.ids.shape), self.counts)


# ----------------------------------------------------------------------------------------------
# kernels


@wp.func
def wp_abs_smooth_zero(x: Any):
    """|x| whose derivative at 0 is 0 (torch's choice; Warp's abs gives +1 there)."""
    return wp.sign(x) * wp.nonzero(x) * x


@lru_cache(maxsize=None)
def _kernels(scalar) -> SimpleNamespace:
    t = scalar_types(scalar)
    vec3 = t.vec3
    name = _common.module_name("patch", scalar)

    @wp.kernel(module=name, enable_backward=False)
    def nearest_per_axis(
        patch_ids: wp.array2d(dtype=wp.int32),
        patch_counts: wp.array(dtype=wp.int32),
        markers_in: wp.array2d(dtype=vec3),
        vertices_in: wp.array2d(dtype=vec3),
        chosen_out: wp.array3d(dtype=wp.int32),
        distances_out: wp.array2d(dtype=vec3),
    ):
        n, m = wp.tid()
        x = markers_in[n, m]
        first = patch_ids[m, 0]
        d = wp.abs(x - vertices_in[n, first])
        bx = d[0]
        by = d[1]
        bz = d[2]
        ix = first
        iy = first
        iz = first
        for k in range(1, patch_counts[m]):
            vid = patch_ids[m, k]
            d = wp.abs(x - vertices_in[n, vid])
            if d[0] < bx:
                bx = d[0]
                ix = vid
            if d[1] < by:
                by = d[1]
                iy = vid
            if d[2] < bz:
                bz = d[2]
                iz = vid
        chosen_out[n, m, 0] = ix
        chosen_out[n, m, 1] = iy
        chosen_out[n, m, 2] = iz
        distances_out[n, m] = vec3(bx, by, bz)

    @wp.kernel(module=name, enable_backward=False)
    def nearest_euclidean(
        patch_ids: wp.array2d(dtype=wp.int32),
        patch_counts: wp.array(dtype=wp.int32),
        markers_in: wp.array2d(dtype=vec3),
        vertices_in: wp.array2d(dtype=vec3),
        chosen_out: wp.array3d(dtype=wp.int32),
        distances_out: wp.array2d(dtype=vec3),
    ):
        n, m = wp.tid()
        x = markers_in[n, m]
        best = patch_ids[m, 0]
        best_sq = wp.length_sq(x - vertices_in[n, best])
        for k in range(1, patch_counts[m]):
            vid = patch_ids[m, k]
            sq = wp.length_sq(x - vertices_in[n, vid])
            if sq < best_sq:
                best_sq = sq
                best = vid
        chosen_out[n, m, 0] = best
        chosen_out[n, m, 1] = best
        chosen_out[n, m, 2] = best
        distances_out[n, m] = wp.abs(x - vertices_in[n, best])

    @wp.kernel(module=name)
    def gather_distance(
        chosen_in: wp.array3d(dtype=wp.int32),
        markers_in: wp.array2d(dtype=vec3),
        vertices_in: wp.array2d(dtype=vec3),
        distances_out: wp.array2d(dtype=vec3),
    ):
        n, m = wp.tid()
        x = markers_in[n, m]
        dx = wp_abs_smooth_zero(x[0] - vertices_in[n, chosen_in[n, m, 0]][0])
        dy = wp_abs_smooth_zero(x[1] - vertices_in[n, chosen_in[n, m, 1]][1])
        dz = wp_abs_smooth_zero(x[2] - vertices_in[n, chosen_in[n, m, 2]][2])
        distances_out[n, m] = vec3(dx, dy, dz)

    return SimpleNamespace(name=name, per_axis=nearest_per_axis, euclidean=nearest_euclidean, gather=gather_distance)


# ----------------------------------------------------------------------------------------------
# launchers


def launch_patch_nearest(patch_ids, patch_counts, markers, vertices, chosen_out, distances_out, per_axis: bool = True) -> None:
    """Find every marker's nearest patch vertex and the per-axis distance to it.

    Args:
        patch_ids: (M, K) int32 candidate vertex ids (padded); patch_counts: (M,) int32 (>= 1).
        markers: (N, M, 3) marker positions [m].
        vertices: (N, V, 3) vertex positions [m] (the ids index V).
        chosen_out: (N, M, 3) int32 chosen vertex id per axis (written).
        distances_out: (N, M, 3) per-axis absolute distances [m] (written).
        per_axis: nearest per axis (Eq. 6) or one Euclidean-nearest vertex.
    """
    N, M = markers.shape[:2]
    if N == 0 or M == 0:
        return
    t = _common.types_for(markers.dtype)
    k = _kernels(t.scalar)
    _common.load(k.name)
    v = _common.view
    _common.launch(
        k.per_axis if per_axis else k.euclidean,
        (N, M),
        inputs=[v(patch_ids), v(patch_counts), v(markers, t.vec3), v(vertices, t.vec3)],
        outputs=[v(chosen_out), v(distances_out, t.vec3)],
    )


# ----------------------------------------------------------------------------------------------
# torch bridge


class PatchDistanceFunction(torch.autograd.Function):
    """Per-axis distance to the nearest patch vertex (gradients to markers and chosen vertices)."""

    @staticmethod
    def forward(ctx, patch_ids, patch_counts, markers, vertices, per_axis):
        N, M = markers.shape[:2]
        chosen = torch.full((N, M, 3), -1, dtype=torch.int32)
        distances = _common.empty((N, M, 3), markers)
        launch_patch_nearest(patch_ids, patch_counts, markers, vertices, chosen, distances, per_axis)
        ctx.mark_non_differentiable(chosen)
        ctx.save_for_backward(chosen, markers, vertices, distances)
        return distances, chosen

    @staticmethod
    def backward(ctx, grad_distances, _grad_chosen):
        chosen, markers, vertices, distances = ctx.saved_tensors
        need = ctx.needs_input_grad
        adj_markers = _common.zeros_or_none(need[2], markers)
        adj_vertices = _common.zeros_or_none(need[3], vertices)
        if (need[2] or need[3]) and distances.numel():
            t = _common.types_for(markers.dtype)
            k = _kernels(t.scalar)
            v = _common.view
            # one launch: several markers may choose the same vertex, so chunks would race
            _common.launch_adjoint(
                k.gather,
                distances.shape[:2],
                inputs=[v(chosen), v(markers, t.vec3), v(vertices, t.vec3)],
                outputs=[v(distances, t.vec3)],
                adj_inputs=[None, v(adj_markers, t.vec3), v(adj_vertices, t.vec3)],
                adj_outputs=[v(grad_distances.contiguous(), t.vec3)],
            )
        return None, None, adj_markers, adj_vertices, None


def nearest_patch_distance(
    markers: torch.Tensor, vertices: torch.Tensor, patches: Patches, *, per_axis: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-axis distances (N, M, 3) [m] to the nearest patch vertex and the chosen ids (N, M, 3) int32.

    Args:
        markers: (N, M, 3) marker positions [m] (L' of the paper).
        vertices: (N, V, 3) body vertices [m] (all, or the subset `Patches.localized` indexes).
        patches: the markers' candidate vertices.
        per_axis: True: Eq. 6 (each axis its own nearest vertex); False: one Euclidean-nearest vertex.
    """
    return PatchDistanceFunction.apply(
        patches.ids.to(torch.int32).contiguous(), patches.counts.to(torch.int32).contiguous(), markers.contiguous(), vertices.contiguous(), per_axis
    )


# ----------------------------------------------------------------------------------------------
# pure-torch reference


def nearest_patch_distance_reference(
    markers: torch.Tensor, vertices: torch.Tensor, patches: Patches, *, per_axis: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pure-torch twin of `patch_distance`."""
    ids = patches.ids.long()
    M, K = ids.shape
    valid = torch.arange(K) < patches.counts.long().unsqueeze(1)  # (M, K)
    candidates = vertices[:, ids]  # (N, M, K, 3)
    diff = markers.unsqueeze(2) - candidates
    if per_axis:
        masked = diff.abs().masked_fill(~valid[None, :, :, None], float("inf"))
        arg = masked.argmin(dim=2, keepdim=True)  # (N, M, 1, 3): the first of tied minima, as the kernel
        distances = torch.gather(masked, 2, arg).squeeze(2)
        chosen = torch.gather(ids.expand(markers.shape[0], M, K), 2, arg.squeeze(2))
        return distances, chosen.to(torch.int32)
    sq = (diff * diff).sum(dim=-1).masked_fill(~valid.unsqueeze(0), float("inf"))
    arg = sq.argmin(dim=2)  # (N, M)
    picked = torch.gather(diff, 2, arg[..., None, None].expand(-1, -1, 1, 3)).squeeze(2)
    chosen = torch.gather(ids.expand(markers.shape[0], M, K), 2, arg.unsqueeze(-1)).expand(-1, -1, 3)
    return picked.abs(), chosen.to(torch.int32).contiguous()
