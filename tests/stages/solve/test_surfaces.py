"""Single-frame fits: closest points on triangles, markers on their patch surfaces, joints no
marker shows."""

from __future__ import annotations

import numpy as np
import torch

from stages.solve.attachments import KEEP_TOLERANCE, PatchSurfaces, RegionFaces, closest_on_triangles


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


def _groove() -> RegionFaces:
    """A V-shaped groove (two 10 cm planes meeting along x = 0 at 20 degrees up each side): a
    point above its bottom is about as near one side as the other (3 cm up: feet 19 mm apart)."""
    slope = np.tan(np.radians(20.0))
    x = np.array([-0.1, 0.0, 0.1])
    vertices = np.array([[xi, abs(xi) * slope, z] for xi in x for z in (-0.1, 0.1)])  # (6, 3)
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]])
    return RegionFaces.build(vertices, faces, [np.arange(4)])


def test_a_spot_keeps_its_side_of_a_groove_until_the_other_is_clearly_closer():
    """Above a groove's bottom, a hair to the right: the closest point is on the right side; with a
    previous spot on the left side it stays there (the two sides are equally close to within
    `KEEP_TOLERANCE`), and goes right once the right side is clearly closer."""
    groove = _groove()
    side = lambda k: np.sign(groove.centroid[k, 0])
    above = np.array([[1e-7, 0.03, 0.0]])
    left_spot = np.array([[-0.01, 0.01 * np.tan(np.radians(20.0)), 0.0]])
    assert side(groove.closest(above)[0][0]) > 0
    assert side(groove.closest(above, left_spot)[0][0]) < 0
    # a point whose right foot is 5 KEEP_TOLERANCE closer than its left: x offset d moves the
    # two distances apart by 2 d sin(20 deg)
    right = np.array([[5 * KEEP_TOLERANCE / (2 * np.sin(np.radians(20.0))), 0.03, 0.0]])
    assert side(groove.closest(right, left_spot)[0][0]) > 0
    # no previous spot (NaN): the closest, as without
    assert side(groove.closest(above, np.full((1, 3), np.nan))[0][0]) > 0
    k, bary = groove.closest(above)
    foot = np.einsum("k,kc->c", bary[0], np.stack([groove.a[k[0]], groove.b[k[0]], groove.c[k[0]]]))
    assert foot[0] > 0.009 and abs(np.linalg.norm(above[0] - foot) - 0.03 * np.cos(np.radians(20.0))) < 1e-6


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
