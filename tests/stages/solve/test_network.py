"""Network shapes, dtypes, unit quaternions and the cascade's residual start."""

from __future__ import annotations

import torch


def test_output_shapes_and_unit_quaternions(solve_body, generator, small_model):
    """Return (N, M, 3) markers, (N, 24, 3) joints, (N, 24, 4) unit quaternions with w >= 0, (N, 10) betas."""
    import numpy as np

    model = small_model(cascade_count=2)
    model.eval()
    batch = generator.sample(5, np.random.default_rng(0), tau=0.2)
    with torch.no_grad():
        p = model.predict(batch.markers, batch.valid)
    N, M = 5, solve_body.marker_count
    out = p.net
    assert out.recovered.shape == (N, M, 3) and out.merged.shape == (N, M, 3)
    assert out.joints_in.shape == (N, 24, 3) and out.attention.shape == (N, 24, M)
    assert len(out.quats) == 2 and out.quats[-1].shape == (N, 24, 4) and out.betas[-1].shape == (N, 10)
    assert all(t.dtype == torch.float32 for t in (out.recovered, out.joints_in, out.quats[-1], out.betas[-1]))
    torch.testing.assert_close(out.quats[-1].norm(dim=-1), torch.ones(N, 24))
    assert (out.quats[-1][..., 3] >= 0).all()
    torch.testing.assert_close(out.attention.sum(-1), torch.ones(N, 24))
    # observed markers pass through the DAE unchanged (L' = M L + (1 - M) L_hat)
    assert torch.equal(out.merged[batch.valid], p.canonical[batch.valid])
    # Psi_1 starts as the identity residual
    torch.testing.assert_close(out.quats[0], out.quats[1])
    assert p.posed.joints.shape == (N, 24, 3)


def test_no_nan_for_empty_or_degenerate_frames(solve_body, small_model):
    """Stay finite for frames with no valid marker or all markers at one point."""
    model = small_model()
    model.eval()
    M = solve_body.marker_count
    markers = torch.zeros(3, M, 3)
    valid = torch.zeros(3, M, dtype=torch.bool)
    valid[1] = True  # every marker at the origin
    valid[2, :2] = True
    with torch.no_grad():
        p = model.predict(markers, valid)
    for t in (p.quats, p.betas, p.posed.joints, p.net.recovered, p.rotation, p.offset):
        assert torch.isfinite(t).all()


def test_ablation_variants_build(solve_body, small_model):
    """Build without attention, DAE or preprocessing, with one cascade stage or a root offset."""
    for spec in ({"use_attention": False}, {"use_dae": False}, {"procrustes": False, "cascade_count": 1}, {"root_offset": True}):
        model = small_model(**spec)
        model.eval()
        with torch.no_grad():
            p = model.predict(solve_body.template_markers[None], torch.ones(1, solve_body.marker_count, dtype=torch.bool))
        assert torch.isfinite(p.posed.joints).all()
