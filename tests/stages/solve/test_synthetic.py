"""Synthetic markers: on their patches, 8-10 mm off the skin, sets, drops, held-out motions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stages.solve.synthetic import (
    EVAL_LABELS_MOSH67,
    PosePool,
    SyntheticGenerator,
    standard_set_masks,
)


def test_markers_sit_8_to_10_mm_off_their_patch(generator, solve_body, body_model):
    """Place each marker at most 10 mm from its patch's surface (8-10 mm along a triangle normal)."""
    from stages.solve.attachments import _closest_on_triangles, patch_regions

    regions = patch_regions(body_model, solve_body.layout, rings=1)
    batch = generator.sample(4, np.random.default_rng(3))
    vertices = generator.vertices(batch).double().numpy()
    faces = body_model.faces
    distances = []
    for n in range(len(batch)):
        for m in torch.nonzero(batch.valid[n]).flatten().tolist():
            tris = faces[regions[m]]
            v = vertices[n]
            _, d2 = _closest_on_triangles(batch.markers[n, m].double().numpy(), v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]])
            distances.append(np.sqrt(d2.min()))
    distances = np.array(distances)
    assert distances.max() < 0.0101
    assert 0.0075 < np.median(distances) < 0.0101
    # deterministic for a seed
    a, b = generator.sample(16, np.random.default_rng(4)), generator.sample(16, np.random.default_rng(4))
    assert torch.equal(a.markers, b.markers) and torch.equal(a.valid, b.valid)


def test_sets_and_drops(generator):
    """Carry only the chosen set's labels, and drop about tau of them."""
    masks = standard_set_masks(generator.body.layout.labels)
    assert len(EVAL_LABELS_MOSH67) == 67 and masks["mosh67"].sum() == 67
    assert masks["cmu41"].sum() == 41 and masks["pig39"].sum() == 39
    b = generator.sample(200, np.random.default_rng(0), set_name="mosh67", tau=0.3)
    assert not b.valid[:, ~torch.as_tensor(masks["mosh67"])].any()
    share = b.valid[:, torch.as_tensor(masks["mosh67"])].float().mean()
    assert 0.65 < share < 0.75
    assert (b.markers[~b.valid] == 0).all()


def test_held_out_motion_refused(solve_body, limits):
    """Refuse a training pool that holds a held-out motion."""
    pool = PosePool(quats=np.tile([0.0, 0.0, 0.0, 1.0], (3, 24, 1)), names=("cmu_131_03",))
    with pytest.raises(ValueError, match="held-out"):
        SyntheticGenerator(solve_body, limits, pose_pool=pool, held_out=("cmu_131_03",))
