"""Marker-to-patch distances (Eq. 6): patches, kernel vs reference, gradient to the chosen vertex."""

import pytest
import torch

from warp_kernels import Patches, nearest_patch_distance, nearest_patch_distance_reference
from warp_kernels.patch_distance import launch_patch_nearest
from wk_testing import BATCH_SIZES, DTYPES, assert_close


def _patches(marker_count=20, vertex_count=400, seed=0) -> Patches:
    g = torch.Generator().manual_seed(seed)
    sizes = torch.randint(1, 35, (marker_count,), generator=g).tolist()
    return Patches.from_lists([torch.randperm(vertex_count, generator=g)[:s].tolist() for s in sizes])


def test_patches_from_lists_and_csr():
    """Build the same padded table from lists and from CSR, and give the CSR back."""
    lists = [[4, 2, 9], [7], [1, 3]]
    patches = Patches.from_lists(lists)
    assert patches.ids.tolist() == [[4, 2, 9], [7, 7, 7], [1, 3, 1]]
    assert patches.counts.tolist() == [3, 1, 2]
    offsets, ids = patches.to_csr()
    assert offsets.tolist() == [0, 3, 4, 6] and ids.tolist() == [4, 2, 9, 7, 1, 3]
    again = Patches.from_csr(offsets, ids)
    assert torch.equal(again.ids, patches.ids) and torch.equal(again.counts, patches.counts)
    with pytest.raises(ValueError, match="at least one"):
        Patches.from_lists([[1], []])


def test_localized_patches_measure_the_same():
    """Give the same distances on the patch-vertex subset as on all vertices."""
    patches = _patches()
    union, local = patches.localized()
    markers, vertices = torch.randn(3, 20, 3, dtype=torch.float64), torch.randn(3, 400, 3, dtype=torch.float64)
    full, chosen = nearest_patch_distance(markers, vertices, patches)
    sub, sub_chosen = nearest_patch_distance(markers, vertices[:, union.long()], local)
    assert_close(sub, full)
    assert torch.equal(union[sub_chosen.long()], chosen)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("N", BATCH_SIZES)
@pytest.mark.parametrize("per_axis", [True, False])
def test_patch_distance_matches_reference(dtype, N, per_axis):
    """Equal the reference's distances and chosen vertices."""
    patches = _patches(seed=N)
    g = torch.Generator().manual_seed(1)
    markers = torch.randn(N, 20, 3, generator=g, dtype=torch.float64).to(dtype)
    vertices = torch.randn(N, 400, 3, generator=g, dtype=torch.float64).to(dtype)
    distances, chosen = nearest_patch_distance(markers, vertices, patches, per_axis=per_axis)
    ref_distances, ref_chosen = nearest_patch_distance_reference(markers, vertices, patches, per_axis=per_axis)
    assert_close(distances, ref_distances, dtype)
    assert torch.equal(chosen, ref_chosen)
    assert chosen.dtype == torch.int32


def test_patch_launcher_writes_every_entry():
    """Overwrite every entry of inf / -1 filled outputs."""
    patches = _patches()
    markers, vertices = torch.randn(4, 20, 3), torch.randn(4, 400, 3)
    chosen = torch.full((4, 20, 3), -1, dtype=torch.int32)
    distances = torch.full((4, 20, 3), float("inf"))
    launch_patch_nearest(patches.ids, patches.counts, markers, vertices, chosen, distances)
    assert torch.isfinite(distances).all() and (chosen >= 0).all()


def test_per_axis_distance_is_eq6():
    """Take each axis' minimum separately (Eq. 6), never above the single-vertex distance."""
    patches = _patches()
    markers, vertices = torch.randn(2, 20, 3, dtype=torch.float64), torch.randn(2, 400, 3, dtype=torch.float64)
    per_axis, _ = nearest_patch_distance(markers, vertices, patches, per_axis=True)
    single, chosen = nearest_patch_distance(markers, vertices, patches, per_axis=False)
    assert (per_axis <= single + 1e-15).all()
    assert (chosen[..., 0] == chosen[..., 1]).all() and (chosen[..., 1] == chosen[..., 2]).all()
    # brute force for one marker
    ids = patches.ids[5, : patches.counts[5]].long()
    expected = (markers[1, 5] - vertices[1, ids]).abs().min(dim=0).values
    assert_close(per_axis[1, 5], expected)


@pytest.mark.parametrize("per_axis", [True, False])
def test_gradient_flows_only_to_chosen_vertices(per_axis):
    """Send the vertex gradient to the chosen vertex of each axis only, with the reference's values."""
    patches = _patches(5, 30, seed=2)
    markers = torch.randn(2, 5, 3, dtype=torch.float64, requires_grad=True)
    vertices = torch.randn(2, 30, 3, dtype=torch.float64, requires_grad=True)
    upstream = torch.rand(2, 5, 3, dtype=torch.float64) + 0.1
    distances, chosen = nearest_patch_distance(markers, vertices, patches, per_axis=per_axis)
    grad_markers, grad_vertices = torch.autograd.grad((distances * upstream).sum(), (markers, vertices))
    ref, _ = nearest_patch_distance_reference(markers, vertices, patches, per_axis=per_axis)
    ref_markers, ref_vertices = torch.autograd.grad((ref * upstream).sum(), (markers, vertices))
    assert_close(grad_markers, ref_markers)
    assert_close(grad_vertices, ref_vertices)
    touched = torch.zeros(2, 30, 3, dtype=torch.bool)
    for axis in range(3):
        touched[torch.arange(2)[:, None], chosen[..., axis].long(), axis] = True
    assert (grad_vertices[~touched] == 0).all()
    assert (grad_vertices[touched] != 0).all()


@pytest.mark.parametrize("per_axis", [True, False])
def test_patch_distance_gradcheck(per_axis):
    """Pass gradcheck for markers and vertices (float64, no ties)."""
    patches = _patches(5, 30, seed=3)
    g = torch.Generator().manual_seed(3)
    markers = torch.randn(2, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    vertices = torch.randn(2, 30, 3, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda m, v: nearest_patch_distance(m, v, patches, per_axis=per_axis)[0], (markers, vertices))


def test_zero_distance_has_zero_gradient():
    """Give a zero gradient where a marker coordinate equals its vertex's (like torch's abs)."""
    patches = Patches.from_lists([[0, 1]])
    vertices = torch.tensor([[[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]]], dtype=torch.float64, requires_grad=True)
    markers = torch.tensor([[[0.0, 0.5, -0.5]]], dtype=torch.float64, requires_grad=True)
    distances, _ = nearest_patch_distance(markers, vertices, patches)
    distances.sum().backward()
    assert markers.grad.tolist() == [[[0.0, 1.0, -1.0]]]
    assert vertices.grad[0, 0].tolist() == [0.0, -1.0, 1.0]
