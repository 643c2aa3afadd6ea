"""Procrustes pre-processing: canonical frame and the way back."""

from __future__ import annotations

import torch

from stages.solve.procrustes import kabsch, normalise_frames, to_world
from warp_kernels.rotations import random_unitquat, unitquat_to_rotmat


def test_round_trip_rigid_motion(solve_body):
    """Map rigidly moved template markers onto the template, and back to where they were."""
    torch.manual_seed(0)
    N, template = 8, solve_body.template_markers
    R = unitquat_to_rotmat(random_unitquat((N,)))
    t = torch.randn(N, 3)
    world = torch.einsum("nij,mj->nmi", R, template) + t[:, None]
    valid = torch.rand(N, template.shape[0]) > 0.3
    canonical, rotation, offset = normalise_frames(world, valid, template)
    err = (canonical - template)[valid].norm(dim=-1).max()
    assert err < 1e-4
    back = to_world(canonical, rotation, offset)
    assert (back - world)[valid].norm(dim=-1).max() < 1e-4
    torch.testing.assert_close(rotation, R.transpose(-1, -2), atol=1e-4, rtol=0)


def test_translation_only_and_degenerate(solve_body):
    """Translate only without rotation; give the identity for frames with under 3 markers."""
    template = solve_body.template_markers
    world = template[None] + torch.tensor([1.0, 2.0, 3.0])
    valid = torch.ones(1, template.shape[0], dtype=torch.bool)
    canonical, rotation, _ = normalise_frames(world, valid, template, rotate=False)
    torch.testing.assert_close(canonical[0], template, atol=1e-5, rtol=0)
    assert torch.equal(rotation[0], torch.eye(3))
    few = torch.zeros_like(valid)
    few[0, :2] = True
    R, _, _ = kabsch(world, template, few.float())
    assert torch.equal(R[0], torch.eye(3))
