"""Synthetic markers: on their patches, 8-10 mm off the skin, sets, drops, held-out motions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stages.solve.layouts import EVAL_LABELS_MOSH67, standard_set_masks
from stages.solve.synthetic import PosePool, SyntheticGenerator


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


def test_a_placement_radius_spreads_markers_around_their_spot(solve_body, limits, body_model):
    """With a 40 mm placement radius, rest-pose markers spread up to ~40 mm from their patch's
    centre (on the patch: about 22 mm), never farther; hand markers stay on their patches."""
    def spread(radius):
        gen = SyntheticGenerator(solve_body, limits, placement_radius=radius)
        M = solve_body.marker_count
        tri, bary, _ = gen._placements(400, np.random.default_rng(0))
        corners = body_model.v_template[gen._tris[np.arange(M)[None], tri]]  # (N, M, 3, 3)
        points = np.einsum("nmk,nmkc->nmc", bary, corners)
        centres = np.stack([body_model.v_template[np.asarray(p)].mean(0) for p in solve_body.layout.patches])
        return np.linalg.norm(points - centres, axis=-1).max(0)  # (M,) farthest sample per marker

    on_patch, spread_40 = spread(None), spread(0.04)
    body = [i for i, l in enumerate(solve_body.layout.labels) if not l[1:].startswith(("FIN", "THMB", "WR", "HAND"))]
    assert np.median(spread_40[body]) > np.median(on_patch[body]) + 0.01
    grown = spread_40 > on_patch + 1e-9
    assert np.all(spread_40[grown] < 0.0405)
    hands = [i for i, l in enumerate(solve_body.layout.labels) if l[1:] in ("FIN", "THMB")]
    assert hands and np.allclose(spread_40[hands], on_patch[hands])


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


def test_mirrored_poses_are_the_mirror_image(solve_body, limits):
    """A mirrored pose puts every joint at the x-reflection of its left/right partner's place;
    mirroring twice gives the pose back."""
    from stages.solve.body import forward_kinematics
    from stages.solve.limits import sample_limited_rotmats
    from stages.solve.synthetic import mirrored_poses

    names = list(solve_body.model.joint_names)
    R = sample_limited_rotmats(limits, 8, np.random.default_rng(1))
    M = mirrored_poses(R, names)
    np.testing.assert_allclose(mirrored_poses(M, names), R, atol=1e-12)
    rest = solve_body.rest_joints(torch.zeros(8, solve_body.shape_count))
    joints = lambda rot: forward_kinematics(solve_body.parents, rest, torch.as_tensor(rot, dtype=torch.float32), torch.zeros(8, 3))[..., :3, 3].numpy()
    partner = [names.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")) for n in names]
    np.testing.assert_allclose(joints(M)[:, partner] * [-1.0, 1.0, 1.0], joints(R), atol=1e-4)
    assert np.abs(M - R).max() > 0.1  # not the same poses


def test_augmented_bvh_poses_differ_from_the_pool(solve_body, limits):
    """With augment_poses every pooled pose is turned (and half of them mirrored); without, the
    pool's poses come out as they are (up to the heading)."""
    rng = np.random.default_rng(0)
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (4, 24, 1))
    pool = PosePool(quats=quats, names=("test",))
    plain = SyntheticGenerator(solve_body, limits, pose_pool=pool, bvh_share=1.0).sample_poses(16, rng)
    np.testing.assert_allclose(plain[:, 1:], np.broadcast_to(np.eye(3), plain[:, 1:].shape), atol=1e-6)
    augmented = SyntheticGenerator(solve_body, limits, pose_pool=pool, bvh_share=1.0, augment_poses=True).sample_poses(16, rng)
    angle = np.degrees(np.arccos(np.clip((np.trace(augmented[:, 1:], axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert 5 < np.median(angle) < 25 and np.allclose(np.linalg.det(augmented), 1.0, atol=1e-6)
    # without noise only the mirror is left: the mirror of the rest pose is the rest pose
    mirrored_only = SyntheticGenerator(solve_body, limits, pose_pool=pool, bvh_share=1.0, augment_poses=True, pose_noise=0.0).sample_poses(16, rng)
    np.testing.assert_allclose(mirrored_only[:, 1:], np.broadcast_to(np.eye(3), plain[:, 1:].shape), atol=1e-6)


def test_pose_pool_from_solved_takes(limits, solve_body):
    """A solved take gives its poses at 30 fps (flagged frames left out), upright in the body's
    Y-up frame, and they feed the generator like BVH poses."""
    from testdata import shared_file

    from pipeline.core.rig.quat import unitquat_to_rotmat

    path = shared_file("c3d/pig_tennis_serve.c3d")  # 1092 frames at 50 Hz
    pool = PosePool.from_takes([path])
    assert pool.names == ("pig_tennis_serve",)
    assert 600 < pool.pose_count <= 1092 * 30 // 50 + 1
    np.testing.assert_allclose(np.linalg.norm(pool.quats, axis=-1), 1.0, atol=1e-5)
    up = unitquat_to_rotmat(pool.quats[:, 0])[:, :, 1]  # where the pelvis' y axis points
    assert np.median(up[:, 1]) > 0.8
    step = np.degrees(2 * np.arccos(np.clip(np.abs((pool.quats[1:] * pool.quats[:-1]).sum(-1)), 0, 1)))
    assert 0.5 < np.median(step) < 20  # a motion at 30 fps: neighbours differ, a little
    both = pool + PosePool(quats=np.tile([0.0, 0.0, 0.0, 1.0], (3, 24, 1)), names=("rest",))
    assert both.pose_count == pool.pose_count + 3 and both.names == ("pig_tennis_serve", "rest")
    poses = SyntheticGenerator(solve_body, limits, pose_pool=pool, bvh_share=1.0).sample_poses(8, np.random.default_rng(0))
    assert poses.shape == (8, 24, 3, 3)
