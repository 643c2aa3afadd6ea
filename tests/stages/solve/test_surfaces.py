"""Single-frame fits: closest points on triangles, markers on their patch surfaces, joints no
marker shows."""

from __future__ import annotations

import numpy as np
import torch

from stages.solve.attachments import PatchSurfaces, closest_on_triangles


def test_closest_on_triangles_matches_the_collision_kernel():
    """Torch's closest points (every Voronoi region of the triangle) = the Warp kernel helper's."""
    from warp_kernels.collision import closest_point_triangle

    rng = np.random.default_rng(3)
    tris = rng.normal(size=(4000, 3, 3))
    # points around the triangles, some far outside (vertex and edge regions), some over them
    points = tris.mean(1) + rng.normal(scale=1.5, size=(4000, 3))
    t = lambda x: torch.as_tensor(x)
    bary, d2 = closest_on_triangles(t(points), t(tris[:, 0]), t(tris[:, 1]), t(tris[:, 2]))
    reference = closest_point_triangle(tris.astype(np.float32), points.astype(np.float32))  # (u, v, d2)
    np.testing.assert_allclose(d2.numpy(), reference[:, 2], rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(bary[:, 0].numpy(), reference[:, 0], atol=2e-3)
    np.testing.assert_allclose(bary[:, 1].numpy(), reference[:, 1], atol=2e-3)
    assert (bary >= -1e-9).all() and torch.allclose(bary.sum(-1), torch.ones(4000, dtype=bary.dtype))


def test_markers_fit_their_patch_surfaces_on_the_true_body(solve_body, generator):
    """Markers sampled on their patches, 8-10 mm off the skin, are explained by the true body to
    about a millimetre (the nearest patch *vertex* misses them by centimetres), and worse by a
    body of another shape."""
    surfaces = PatchSurfaces.build(solve_body.model, solve_body.layout)
    batch = generator.sample(16, np.random.default_rng(0))
    distance = solve_body.distance_from_skin

    def error(betas):
        trans = batch.trans + solve_body.rest_joints(batch.betas)[:, 0] - solve_body.rest_joints(betas)[:, 0]
        posed = solve_body.pose(batch.rotmats, betas, trans)
        vertices = surfaces.vertices(solve_body, betas, posed)
        choice = surfaces.assign(vertices, batch.markers, distance)
        fitted = surfaces.fit(vertices, batch.markers, distance, choice)
        return (fitted - batch.markers).norm(dim=-1)[batch.valid]

    true = error(batch.betas)
    assert float(true.median()) < 1.5e-3 and float(true.max()) < 4e-3
    assert float(error(batch.betas + 1.5).median()) > 2 * float(true.median())


def test_unobserved_joints_keep_the_rest_rotation(solve_body, small_model):
    """No marker of any shipped layout sits mostly on the fingers (the SMPL layout's "hand"
    joints); only the MoSh forefoot marker RSTBEEF sits on the toes ("foot" joints; MT5 is half
    on each side): without it those are not observed either; a frame with only pelvis markers
    observes none of the limbs; `predict` outputs identity there."""
    model = small_model()
    names = solve_body.model.joint_names
    hands = [names.index(n) for n in ("left_hand", "right_hand", "left_foot", "right_foot")]
    every = torch.ones(1, solve_body.marker_count, dtype=torch.bool)
    observed = model.observed_joints(every)[0]
    assert not observed[hands[:2]].any() and observed[hands[2:]].all()
    no_forefoot = every & torch.tensor([not l.endswith("RSTBEEF") for l in solve_body.layout.labels])
    observed = model.observed_joints(no_forefoot)[0]
    assert not observed[hands].any()
    assert observed[[j for j in range(len(names)) if j not in hands]].all()
    pelvis_only = torch.tensor([[l in ("LASI", "RASI", "LPSI", "RPSI") for l in solve_body.layout.labels]])
    seen = model.observed_joints(pelvis_only)[0]
    assert seen[names.index("pelvis")] and not seen[names.index("left_knee")] and not seen[names.index("head")]

    markers = solve_body.template_markers.unsqueeze(0).repeat(2, 1, 1)
    valid = no_forefoot.repeat(2, 1)
    with torch.no_grad():
        p = model.predict(markers, valid)
    identity = torch.tensor([0.0, 0.0, 0.0, 1.0])
    assert torch.allclose(p.quats[:, hands], identity.expand(2, 4, 4))
    assert not torch.allclose(p.quats[:, names.index("left_knee")], identity.expand(2, 4))
