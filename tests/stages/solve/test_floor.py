"""Toes on the floor: the floor is recognised from the foot markers; toes through it bend up onto
it; the refinement keeps the soles out of it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stages.solve.floor import FLOOR_TOLERANCE, MARKER_RADIUS, floor_height, lift_toes, sole_heights, sole_points
from warp_kernels.rotations import rotvec_to_unitquat


def test_floor_height_from_foot_markers():
    """Take y = 0 as the floor when the foot markers stand on it; refuse a take lifted off it."""
    labels = ("LHEE", "RHEE", "LTOE", "RTOE", "C7")
    rng = np.random.default_rng(0)
    positions = np.zeros((50, 5, 3))
    positions[:, :4, 1] = rng.uniform(0.02, 0.12, (50, 4))
    positions[:, 4, 1] = 1.4
    valid = np.ones((50, 5), bool)
    assert floor_height(labels, positions, valid) == 0.0
    assert floor_height(labels, positions + [0.0, 0.5, 0.0], valid) is None
    assert floor_height(labels, positions - [0.0, 0.2, 0.0], valid) is None
    assert floor_height(("C7",), positions[:, 4:], valid[:, 4:]) is None


def test_floor_lower_than_y0_where_foot_markers_go_below_it():
    """Foot markers reaching 20 mm below y = 0 put the floor a marker radius under them."""
    labels = ("LHEE", "RHEE", "LTOE", "RTOE")
    positions = np.zeros((50, 4, 3))
    positions[:, :, 1] = np.random.default_rng(1).uniform(-0.02, 0.1, (50, 4))
    positions[:, 0, 1].flat[0] = -0.02
    floor = floor_height(labels, positions, np.ones((50, 4), bool))
    low = np.percentile(positions[:, :, 1].min(1), 2)
    assert floor == pytest.approx(low - MARKER_RADIUS) and floor < -0.02


def _standing(body, depth: float, frames: int = 3):
    """Rest poses whose lowest sole point lies `depth` [m] below y = 0: quats, trans, betas."""
    from warp_kernels.rotations import rotvec_to_unitquat as q

    quats = q(torch.zeros(frames, body.joint_count, 3))
    sole_low = float(body.v_template[sole_points(body).vertex_ids, 1].min())
    root = float(body.rest_joints(torch.zeros(1, body.shape_count))[0, 0, 1])
    trans = torch.tensor([[0.0, -sole_low - depth, 0.0]]).repeat(frames, 1)
    return quats, trans, torch.zeros(body.shape_count), root


def test_sole_heights_follow_the_skinned_soles(solve_body):
    """The soles moved rigidly with their ankles are where skinning puts them (the ankle turned
    0.4 rad, a shape away from the mean) within a few millimetres."""
    body = solve_body
    soles = sole_points(body)
    names = list(body.model.joint_names)
    rotvecs = torch.zeros(2, body.joint_count, 3)
    rotvecs[1, names.index("left_ankle")] = torch.tensor([0.4, 0.0, 0.1])
    rotvecs[1, names.index("right_ankle")] = torch.tensor([-0.3, 0.2, 0.0])
    betas = torch.linspace(-1.0, 1.0, body.shape_count)
    posed = body.pose(rotvec_to_unitquat(rotvecs), betas.expand(2, -1), torch.tensor([[0.0, 0.9, 0.0], [0.1, 1.0, 0.0]]))
    skinned = body.vertices(betas.expand(2, -1), posed, soles.vertex_ids)[..., 1]
    rigid = sole_heights(body, betas, posed, soles)
    assert float((rigid - skinned).abs().max()) < 0.004


def test_refinement_lifts_soles_out_of_the_floor(solve_body, small_model):
    """Markers that hold a standing body 40 mm in the floor: the floor term lifts the soles to
    within a few mm of its tolerance (the markers' pull traded for the floor's); soles less deep
    than the tolerance, and a zero weight, leave the body with its markers."""
    from stages.solve.attachments import calibrate_attachments, fitted_markers, patch_regions
    from stages.solve.inference import refine

    model = small_model(cascade_count=1)
    body = solve_body
    soles = sole_points(body)
    assert 40 <= soles.vertex_ids.shape[0] <= 200  # both soles, sampled
    regions = patch_regions(body.model, body.layout)
    for depth, weight, lifted in ((0.04, 3.0, True), (0.04, 0.0, False), (FLOOR_TOLERANCE / 2, 3.0, False)):
        quats, trans, betas, _ = _standing(body, depth)
        posed = body.pose(quats, betas.expand(3, -1), trans)
        unseen = torch.zeros(trans.shape[0], body.marker_count, dtype=torch.bool)
        attachments = calibrate_attachments(body, betas, posed, torch.zeros(trans.shape[0], body.marker_count, 3), unseen, regions)
        markers = fitted_markers(body, betas, posed, attachments).detach()
        valid = torch.ones_like(unseen)
        out_q, out_t, out_b = refine(model, quats, trans, betas, markers, valid, attachments, 100, floor=0.0, prior_floor=weight)
        after = body.pose(out_q, out_b.expand(3, -1), out_t)
        low = float(sole_heights(body, out_b, after, soles).amin(-1).mean())
        if lifted:
            assert -FLOOR_TOLERANCE - 0.006 < low < -0.5 * FLOOR_TOLERANCE, low
        else:
            assert abs(low + depth) < 0.001, (depth, weight, low)


def _lowest(body, quats, trans, betas, joint):
    """Lowest height of the vertices that `joint` moves (N,)."""
    ids = torch.as_tensor(np.flatnonzero(body.model.weights[:, joint] > 0.1))
    posed = body.pose(quats, betas.expand(quats.shape[0], -1), trans)
    return body.vertices(betas.expand(quats.shape[0], -1), posed, ids)[..., 1].amin(-1)


def _pointed_foot(body, frames: int, down: int, *, sink: float = 0.0, ball_at_rest: bool = True):
    """`frames` rest poses, frame `down`'s left foot pointed down 0.6 rad (heel up), the rest
    soles `sink` [m] below y = 0; with `ball_at_rest` the pointed frame's ball of the foot (the
    toe joint) where it is in the rest pose. Returns quats, trans, betas, (ankle, toe) ids."""
    names = list(body.model.joint_names)
    ankle, toe = names.index("left_ankle"), names.index("left_foot")
    betas = torch.zeros(body.shape_count)
    quats = torch.zeros(frames, len(names), 4)
    quats[..., 3] = 1.0
    quats[down, ankle] = rotvec_to_unitquat(torch.tensor([[0.6, 0.0, 0.0]]))[0]
    rest_low = float(body.v_template[:, 1].min())
    trans = torch.tensor([[0.0, -rest_low - sink, 0.0]]).expand(frames, 3).clone()
    if ball_at_rest:
        joints = body.pose(quats, betas.expand(frames, -1), trans).joints
        trans[down, 1] += joints[0, toe, 1] - joints[down, toe, 1]
    return quats, trans, betas, (ankle, toe)


def test_toes_through_the_floor_bend_up_onto_it(solve_body):
    """Lift the toes of a foot pointed into the floor to it; leave a flat foot's toes at rest."""
    body = solve_body
    right_toe = list(body.model.joint_names).index("right_foot")
    quats, trans, betas, (ankle, toe) = _pointed_foot(body, 2, 1)  # frame 1: heel up, the rest soles on y = 0
    before = _lowest(body, quats, trans, betas, toe)
    assert before[1] < -0.02 and abs(float(before[0])) < 0.003
    lifted = lift_toes(body, quats, trans, betas, 0.0, joints=("left_foot", "right_foot"))
    after = _lowest(body, lifted, trans, betas, toe)
    assert after[1] > -0.0005  # on the floor (the angle interpolated between the tried ones)
    angle = 2 * torch.atan2(lifted[1, toe, :3].norm(), lifted[1, toe, 3])
    assert 0.1 < float(angle) < 1.0 and float(lifted[1, toe, 0]) < 0  # about -x: the tip goes up
    torch.testing.assert_close(lifted[0], quats[0])  # flat foot: toes stay at rest
    torch.testing.assert_close(lifted[:, right_toe], quats[:, right_toe])
    torch.testing.assert_close(lifted[:, ankle], quats[:, ankle])


def test_toes_of_a_foot_sunk_in_the_floor_stay_level_with_its_heel(solve_body):
    """The whole flat foot 4 cm below the floor: the toes are not curled up to the floor (the heel
    is as low); with the heel lifted, they come up no higher than the floor."""
    body = solve_body
    quats, trans, betas, (ankle, toe) = _pointed_foot(body, 2, 1, sink=0.04, ball_at_rest=False)  # soles 4 cm in the floor
    lifted = lift_toes(body, quats, trans, betas, 0.0, joints=("left_foot",))
    torch.testing.assert_close(lifted[0], quats[0])  # flat and sunk: the heel is as low, nothing to lift
    angle = 2 * torch.atan2(lifted[1, toe, :3].norm(), lifted[1, toe, 3])
    assert float(angle) > 0.1  # heel up, toes through the floor: lifted
    assert float(_lowest(body, lifted, trans, betas, toe)[1]) < 0.004  # to the floor at most


def test_a_toe_lift_is_low_passed_over_the_frames(solve_body):
    """One frame of nine points the foot into the floor: without smoothing only that frame's toes
    lift; with `smoothing` (frames) its neighbours take part of the lift and it takes less, so
    the toes do not snap up and down within a frame."""
    body = solve_body
    quats, trans, betas, (ankle, toe) = _pointed_foot(body, 9, 4)
    angle = lambda q: 2 * torch.atan2(q[:, toe, :3].norm(dim=-1), q[:, toe, 3].abs())
    sharp = angle(lift_toes(body, quats, trans, betas, 0.0, joints=("left_foot",)))
    smooth = angle(lift_toes(body, quats, trans, betas, 0.0, joints=("left_foot",), smoothing=1.0))
    assert float(sharp[4]) > 0.1 and torch.all(sharp[[0, 1, 2, 3, 5, 6, 7, 8]] < 1e-6)
    assert 0.3 * float(sharp[4]) < float(smooth[4]) < 0.6 * float(sharp[4])  # a Gaussian of 1 frame keeps 40 %
    assert float(smooth[3]) > 0.1 * float(sharp[4]) and float(smooth[5]) > 0.1 * float(sharp[4])
    assert float(smooth[3].sub(smooth[5]).abs()) < 1e-5 and float(smooth[0]) < 1e-6
