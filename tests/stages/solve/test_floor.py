"""Toes on the floor: the floor is recognised from the foot markers; toes through it bend up onto it."""

from __future__ import annotations

import numpy as np
import torch

from stages.solve.floor import floor_height, lift_toes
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


def _lowest(body, quats, trans, betas, joint):
    """Lowest height of the vertices that `joint` moves (N,)."""
    ids = torch.as_tensor(np.flatnonzero(body.model.weights[:, joint] > 0.1))
    posed = body.pose(quats, betas.expand(quats.shape[0], -1), trans)
    return body.vertices(betas.expand(quats.shape[0], -1), posed, ids)[..., 1].amin(-1)


def test_toes_through_the_floor_bend_up_onto_it(solve_body):
    """Lift the toes of a foot pointed into the floor to it; leave a flat foot's toes at rest."""
    body = solve_body
    names = list(body.model.joint_names)
    ankle, toe, right_toe = names.index("left_ankle"), names.index("left_foot"), names.index("right_foot")
    betas = torch.zeros(body.shape_count)
    quats = torch.zeros(2, len(names), 4)
    quats[..., 3] = 1.0
    quats[1, ankle] = rotvec_to_unitquat(torch.tensor([[0.6, 0.0, 0.0]]))[0]  # frame 1: the foot points down
    rest_low = float(body.v_template[:, 1].min())
    trans = torch.tensor([[0.0, -rest_low, 0.0]]).expand(2, 3).clone()  # the rest soles on y = 0
    # frame 1: heel up, the ball of the foot (the toe joint) where it is in the rest pose
    joints = body.pose(quats, betas.expand(2, -1), trans).joints
    trans[1, 1] += joints[0, toe, 1] - joints[1, toe, 1]
    before = _lowest(body, quats, trans, betas, toe)
    assert before[1] < -0.02 and abs(float(before[0])) < 0.003
    lifted = lift_toes(body, quats, trans, betas, 0.0, joints=("left_foot", "right_foot"))
    after = _lowest(body, lifted, trans, betas, toe)
    assert after[1] > -0.004  # on the floor (to the angle grid)
    angle = 2 * torch.atan2(lifted[1, toe, :3].norm(), lifted[1, toe, 3])
    assert 0.1 < float(angle) < 1.0 and float(lifted[1, toe, 0]) < 0  # about -x: the tip goes up
    torch.testing.assert_close(lifted[0], quats[0])  # flat foot: toes stay at rest
    torch.testing.assert_close(lifted[:, right_toe], quats[:, right_toe])
    torch.testing.assert_close(lifted[:, ankle], quats[:, ankle])


def test_toes_of_a_foot_sunk_in_the_floor_stay_level_with_its_heel(solve_body):
    """The whole flat foot 4 cm below the floor: the toes are not curled up to the floor (the heel
    is as low); with the heel lifted, they come up no higher than the floor."""
    body = solve_body
    names = list(body.model.joint_names)
    ankle, toe = names.index("left_ankle"), names.index("left_foot")
    betas = torch.zeros(body.shape_count)
    quats = torch.zeros(2, len(names), 4)
    quats[..., 3] = 1.0
    quats[1, ankle] = rotvec_to_unitquat(torch.tensor([[0.6, 0.0, 0.0]]))[0]  # frame 1: heel up
    rest_low = float(body.v_template[:, 1].min())
    trans = torch.tensor([[0.0, -rest_low - 0.04, 0.0]]).expand(2, 3).clone()  # soles 4 cm in the floor
    lifted = lift_toes(body, quats, trans, betas, 0.0, joints=("left_foot",))
    torch.testing.assert_close(lifted[0], quats[0])  # flat and sunk: the heel is as low, nothing to lift
    angle = 2 * torch.atan2(lifted[1, toe, :3].norm(), lifted[1, toe, 3])
    assert float(angle) > 0.1  # heel up, toes through the floor: lifted
    assert float(_lowest(body, lifted, trans, betas, toe)[1]) < 0.004  # to the floor at most
