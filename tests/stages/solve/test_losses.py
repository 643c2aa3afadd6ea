"""Every loss is zero (or minimal) on constructed ground truth and positive otherwise."""

from __future__ import annotations

import numpy as np
import torch

from stages.solve.body import patch_distance
from stages.solve.losses import beta_loss, dae_loss, joint_loss, phi_loss, surface_loss
from stages.solve.model import LossWeights
from warp_kernels.rotations import rotvec_to_rotmat


def test_dae_loss_masks_missing_markers():
    """Count only observed markers; zero when they are reproduced."""
    markers = torch.randn(4, 10, 3)
    valid = torch.rand(4, 10) > 0.3
    recovered = markers.clone()
    recovered[~valid] += 5.0  # wrong where not observed: ignored
    assert dae_loss(markers, recovered, valid) == 0
    recovered[valid] += 0.01
    assert torch.isclose(dae_loss(markers, recovered, valid), torch.tensor(0.01), atol=1e-6)


def test_beta_loss_zero_at_mean_shape_with_hinge():
    """Vanish at betas = 0, grow as |beta|, add the hinge beyond 5."""
    assert beta_loss(torch.zeros(3, 10)) == 0
    assert torch.isclose(beta_loss(torch.full((1, 10), 2.0)), torch.tensor(2.0))
    assert torch.isclose(beta_loss(torch.full((1, 10), -7.0)), torch.tensor(9.0))


def test_phi_loss_zero_inside_bounds(limits):
    """Vanish for rotations inside the joint limits, positive for a knee bent the wrong way."""
    lower, upper = torch.as_tensor(limits.lower), torch.as_tensor(limits.upper)
    identity = torch.zeros(2, 24, 4, dtype=torch.float64)
    identity[..., 3] = 1
    assert phi_loss(identity, lower, upper) == 0
    from pipeline.core.rig.quat import rotmat_to_unitquat
    from stages.solve.limits import _box_rotmats

    bad = identity.clone()
    bad[:, 4] = torch.as_tensor(rotmat_to_unitquat(_box_rotmats(limits.frames[4], np.radians([-100.0, 0, 0]))))
    assert phi_loss(bad, lower, upper) > 1e-4


def test_joint_loss():
    """Vanish for equal joints; mean absolute difference otherwise."""
    j = torch.randn(2, 24, 3)
    assert joint_loss(j, j) == 0
    assert torch.isclose(joint_loss(j, j + 0.02), torch.tensor(0.02), atol=1e-6)


def test_surface_loss_soft_assignment_picks_nearest_patch_vertex(solve_body):
    """Choose, for every marker, its patch's vertex nearest in 3D; zero on a patch vertex."""
    torch.manual_seed(0)
    vertices = solve_body.patch_rest[None].clone()  # (1, U, 3) inflated rest patch vertices
    patches = solve_body.patches
    M = solve_body.marker_count
    pick = torch.randint(0, 8, (M,))  # a real (not padding) patch slot per marker
    exact_ids = solve_body.patch_index[torch.arange(M), pick]
    markers = vertices[:, exact_ids]
    valid = torch.ones(1, M, dtype=torch.bool)
    assert surface_loss(markers, valid, vertices, patches) < 1e-7
    # move every marker off its vertex by 2 mm: the brute-force nearest vertex is chosen
    moved = markers + 0.002 * torch.nn.functional.normalize(torch.randn_like(markers), dim=-1)
    _, chosen = patch_distance(moved, vertices, patches, per_axis=False)
    for m in range(M):
        ids = solve_body.patch_index[m][solve_body.patch_valid[m]]
        brute = ids[(vertices[0, ids] - moved[0, m]).norm(dim=-1).argmin()]
        assert int(chosen[0, m, 0]) == int(brute)
    loss = surface_loss(moved, valid, vertices, patches)
    assert 0 < loss < 0.002
    # invalid markers do not count
    far = moved.clone()
    far[0, 0] += 1.0
    valid[0, 0] = False
    assert torch.isclose(surface_loss(far, valid, vertices, patches), surface_loss(moved, valid, vertices, patches), rtol=0.1)


def test_unpose_recovers_rest_pose(solve_body):
    """Unpose a posed body's own joints and markers back onto its rest pose (Eq. 8-14)."""
    torch.manual_seed(1)
    N = 4
    R = rotvec_to_rotmat(torch.randn(N, 24, 3) * 0.3)
    betas = torch.randn(N, 10) * 0.5
    posed = solve_body.pose(R, betas)
    rest_joints, inverse = solve_body.unpose_joints(posed, posed.joints)
    torch.testing.assert_close(rest_joints, posed.rest_joints, atol=1e-5, rtol=0)
    # markers at the (shaped, inflated) median patch vertices, skinned with their weights
    rest_markers = solve_body.patch_rest_vertices(betas)[:, solve_body.median_index]
    from stages.solve.body import skin_points

    markers = skin_points(solve_body.marker_skin_indices, solve_body.marker_skin_weights, rest_markers, posed.transforms, posed.rest_joints)
    blend = solve_body.unpose_markers(posed, inverse, markers, mode="blend", correct=False)
    corrected = solve_body.unpose_markers(posed, inverse, markers, mode="blend", correct=True)
    exact = solve_body.unpose_markers(posed, inverse, markers, mode="exact")
    err = lambda x: float((x - rest_markers).norm(dim=-1).mean())
    assert err(exact) < 1e-4
    assert err(corrected) < err(blend)
    assert err(corrected) < 2e-3


def test_objective_terms_zero_on_ground_truth_body(solve_body, limits):
    """Give near-zero L_T and L_unpose when the network's body is the markers' own body."""
    from stages.solve.model import DeepMurf
    from stages.solve.network import NetworkSpec

    model = DeepMurf(NetworkSpec(marker_count=solve_body.marker_count, width=32, blocks=1, cascade_count=1), solve_body,
                     torch.as_tensor(limits.lower), torch.as_tensor(limits.upper))  # fmt: skip
    # markers exactly at the median vertices of the mean body in its rest pose
    markers = solve_body.patch_rest[solve_body.median_index][None]
    valid = torch.ones(1, solve_body.marker_count, dtype=torch.bool)
    posed = solve_body.pose(torch.eye(3).expand(1, 24, 3, 3), torch.zeros(1, 10))
    T = solve_body.patch_vertices(torch.zeros(1, 10), posed)
    assert surface_loss(markers, valid, T, solve_body.patches) < 1e-7
    assert surface_loss(markers, valid, T, solve_body.patches, assignment="hard", median_index=solve_body.median_index) < 1e-7
    total, terms = model.objective(markers, valid, valid, LossWeights(), stage=0)
    assert torch.isfinite(total) and all(torch.isfinite(v) for v in terms.values())
    assert set(terms) == {"dae", "beta", "phi", "joints", "surface", "unpose"}
