"""The closed-form alignment of solved poses to their attached markers, and the pose smoothing."""

from __future__ import annotations

import numpy as np
import torch

from stages.solve.alignment import align_to_markers, marker_joints, smooth_poses
from stages.solve.attachments import (
    calibrate_attachments,
    fitted_markers,
    patch_regions,
)
from warp_kernels.rotations import rotmat_to_unitquat, rotvec_to_unitquat

from .test_inference import solve_synthetic


def _qmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of xyzw quaternions (..., 4)."""
    av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return torch.cat([aw * bv + bw * av + torch.linalg.cross(av, bv), aw * bw - (av * bv).sum(-1, keepdim=True)], -1)


def _posed_case(solve_body, generator, frames=6, seed=0):
    """True poses of a synthetic body, the patch-centre attachments and their exact markers."""
    rng = np.random.default_rng(seed)
    rot = torch.as_tensor(generator.sample_poses(frames, rng), dtype=torch.float32)
    quats = rotmat_to_unitquat(rot)
    trans = torch.as_tensor(rng.uniform(-0.5, 0.5, (frames, 3)), dtype=torch.float32)
    betas = torch.zeros(solve_body.shape_count)
    posed = solve_body.pose(quats, betas.expand(frames, -1), trans)
    M = solve_body.marker_count
    # no marker observed: every attachment sits at its patch's centre
    attachments = calibrate_attachments(solve_body, betas, posed, torch.zeros(frames, M, 3), torch.zeros(frames, M, dtype=torch.bool),
                                        patch_regions(solve_body.model, solve_body.layout))  # fmt: skip
    markers = fitted_markers(solve_body, betas, posed, attachments)
    return quats, trans, betas, attachments, markers


def _median_residual(solve_body, quats, trans, betas, attachments, markers) -> float:
    posed = solve_body.pose(quats, betas.expand(quats.shape[0], -1), trans)
    return float((fitted_markers(solve_body, betas, posed, attachments) - markers).norm(dim=-1).median())


def test_alignment_recovers_a_perturbed_pose(solve_body, generator):
    """Every joint turned by ~8 degrees and the body moved 3 cm: a few sweeps put the markers back."""
    quats, trans, betas, attachments, markers = _posed_case(solve_body, generator)
    torch.manual_seed(0)
    noisy = _qmul(quats, rotvec_to_unitquat(torch.randn(quats.shape[:-1] + (3,)) * 0.14))
    noisy_trans = trans + torch.tensor([0.03, -0.02, 0.01])
    valid = torch.ones(markers.shape[:2], dtype=torch.bool)
    before = _median_residual(solve_body, noisy, noisy_trans, betas, attachments, markers)
    q, t = align_to_markers(solve_body, noisy, noisy_trans, betas, markers, valid, attachments, sweeps=3)
    after = _median_residual(solve_body, q, t, betas, attachments, markers)
    assert before > 0.02 and after < 0.2 * before
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0, atol=1e-5)
    # the joints end nearer the truth too (the markers pin the bones, not only the surface)
    joints = lambda qq, tt: solve_body.pose(qq, betas.expand(qq.shape[0], -1), tt).joints
    assert (joints(q, t) - joints(quats, trans)).norm(dim=-1).mean() < 0.5 * (joints(noisy, noisy_trans) - joints(quats, trans)).norm(dim=-1).mean()


def test_alignment_keeps_joints_without_enough_markers(solve_body, generator):
    """A frame with no observed marker, and a hand seen by one marker only, keep their rotations."""
    quats, trans, betas, attachments, markers = _posed_case(solve_body, generator, frames=3, seed=1)
    noisy = _qmul(quats, rotvec_to_unitquat(torch.full(quats.shape[:-1] + (3,), 0.05)))
    valid = torch.ones(markers.shape[:2], dtype=torch.bool)
    valid[1] = False
    owner = marker_joints(solve_body, attachments)
    hand = 20  # the left wrist joint turns the hand: keep one marker of its subtree only
    below = torch.nonzero(torch.isin(owner, torch.tensor([20, 22]))).flatten()
    valid[2, below[1:]] = False
    markers = torch.where(valid[..., None], markers, torch.full_like(markers, float("nan")))
    q, t = align_to_markers(solve_body, noisy, trans, betas, torch.nan_to_num(markers), valid, attachments, sweeps=2)
    assert torch.isfinite(q).all() and torch.isfinite(t).all()
    torch.testing.assert_close(q[1], noisy[1])
    torch.testing.assert_close(t[1], trans[1])
    assert len(below) >= 2
    torch.testing.assert_close(q[2, hand], noisy[2, hand])
    assert not torch.allclose(q[0, hand], noisy[0, hand])


def test_smoothing_removes_noise_and_keeps_a_constant_pose():
    """A constant pose passes unchanged (signs flipped or not); white noise on it is reduced."""
    torch.manual_seed(0)
    q0 = torch.nn.functional.normalize(torch.randn(1, 5, 4), dim=-1).expand(40, -1, -1).clone()
    q0[::3] = -q0[::3]  # the same rotations with the other sign
    t0 = torch.randn(1, 3).expand(40, -1)
    q, t = smooth_poses(q0, t0, sigma=1.5)
    torch.testing.assert_close(torch.abs((q * q0).sum(-1)), torch.ones(40, 5))
    torch.testing.assert_close(t, t0)
    noisy = torch.nn.functional.normalize(q0 + 0.02 * torch.randn_like(q0), dim=-1)
    q, _ = smooth_poses(noisy, t0, sigma=1.5)
    error = lambda x: (1 - torch.abs((x * q0).sum(-1))).mean()
    assert error(q) < 0.5 * error(noisy)
    same, _ = smooth_poses(noisy, t0, sigma=0.0)
    assert same is noisy


def test_solve_take_alignment_lowers_residuals(solve_body, generator, small_model):
    """The solve stage's alignment passes fit the markers better than the network alone."""
    from stages.solve.inference import SolveOptions

    network, aligned = solve_synthetic(solve_body, generator, small_model, SolveOptions(align_passes=0),
                                       SolveOptions(align_passes=2, align_sweeps=2, align_smoothing=0.01))  # fmt: skip
    assert np.nanmedian(aligned.residuals) < 0.7 * np.nanmedian(network.residuals)
    assert np.isfinite(aligned.local_rotations).all() and "align_s" in aligned.info["timings"]


def test_tree_depths_count_bones_down_to_each_descendant():
    from stages.solve.alignment import _depths

    parents = np.array([-1, 0, 1, 1, 0])  # root - 1 - (2, 3); root - 4
    depth = _depths(parents)
    assert depth[0].tolist() == [0, 1, 2, 2, 1]
    assert depth[1, 2] == 1 and depth[1, 3] == 1 and depth[2, 2] == 0
    assert depth[2, 3] > 10 and depth[4, 1] > 10  # not in the subtree


def test_a_wrong_arm_does_not_turn_the_spine(solve_body, generator, monkeypatch):
    """The arm's markers observed with the elbow and wrist bent 50 degrees off, the rest exact: the
    torso's own markers stay nearer their true place when deeper markers weigh less in a joint's fit."""
    from stages.solve import alignment

    quats, trans, betas, attachments, markers = _posed_case(solve_body, generator, frames=4, seed=2)
    names = solve_body.model.joint_names
    bent = quats.clone()
    for joint in ("left_elbow", "left_wrist"):
        j = names.index(joint)
        bent[:, j] = _qmul(quats[:, j], rotvec_to_unitquat(torch.tensor([0.0, 0.0, 0.87]).expand(quats.shape[0], 3)))
    observed = fitted_markers(solve_body, betas, solve_body.pose(bent, betas.expand(bent.shape[0], -1), trans), attachments)
    owner = marker_joints(solve_body, attachments)
    torso = torch.isin(owner, torch.tensor([names.index(n) for n in ("spine1", "spine2", "spine3")]))
    valid = torch.ones(markers.shape[:2], dtype=torch.bool)
    errors = {}
    for weight in (1.0, alignment.DESCENDANT_WEIGHT):
        monkeypatch.setattr(alignment, "DESCENDANT_WEIGHT", weight)
        q, t = align_to_markers(solve_body, quats, trans, betas, observed, valid, attachments, sweeps=1)
        fit = fitted_markers(solve_body, betas, solve_body.pose(q, betas.expand(q.shape[0], -1), t), attachments)
        errors[weight] = float((fit - markers)[:, torso].norm(dim=-1).mean())
    assert errors[alignment.DESCENDANT_WEIGHT] < 0.7 * errors[1.0]


def test_robust_weights_weigh_down_a_marker_off_in_every_frame_not_one_off_in_a_few():
    """Marker 0 sits 3 mm from its spot but 30 mm in frame 3 (the pose there); marker 1 is 60 mm
    off in every frame (another limb); marker 2 is 3 mm off and 200 mm in frame 3 (a swap). Marker 0
    keeps most of its weight in frame 3, marker 1 is weighed down in every frame, marker 2's
    frame-3 sample too; a bone whose markers are all far in a frame keeps their weights alike."""
    from stages.solve.alignment import TRANSIENT_SCALE, cauchy_weights, robust_weights

    distance = torch.full((5, 3), 0.003)
    distance[:, 1] = 0.06
    distance[3, 0], distance[3, 2] = 0.03, 0.2
    valid = torch.ones(5, 3, dtype=torch.bool)
    w = robust_weights(distance, valid, 0.02)
    assert float(w[3, 0]) > 0.6 and float(w[0, 0]) > 0.95
    assert torch.all(w[:, 1] < 0.11)
    assert float(w[3, 2]) < 0.07 and float(w[0, 2]) > 0.95
    torch.testing.assert_close(w[3, 0], cauchy_weights(torch.tensor(0.003), 0.02) * cauchy_weights(torch.tensor(0.027), TRANSIENT_SCALE))
    # every marker of the bone 40-50 mm further in one frame: their weights stay alike
    far = torch.full((4, 3), 0.004)
    far[2] = torch.tensor([0.044, 0.049, 0.054])
    w = robust_weights(far, torch.ones(4, 3, dtype=torch.bool), 0.02)
    assert float(w[2].max() / w[2].min()) < 1.35
    # frames where a marker is missing do not count towards its usual distance
    gaps = distance.clone()
    gaps[:, 0] = 0.1
    gaps[3, 0] = 0.003
    only = torch.zeros(5, 3, dtype=torch.bool)
    only[3] = True
    assert float(robust_weights(gaps, only, 0.02)[3, 0]) > 0.95



def test_robust_alignment_follows_a_far_arm_and_still_ignores_a_bad_marker(solve_body, generator):
    """Observed with the left arm raised 60 degrees from the start pose, the robust alignment brings
    the arm's markers back, while a marker of the other arm moved 15 cm does not drag its bone."""
    quats, trans, betas, attachments, _ = _posed_case(solve_body, generator, frames=4, seed=3)
    names = solve_body.model.joint_names
    raised = quats.clone()
    j = names.index("left_shoulder")
    raised[:, j] = _qmul(quats[:, j], rotvec_to_unitquat(torch.tensor([0.0, 0.0, 1.05]).expand(quats.shape[0], 3)))
    observed = fitted_markers(solve_body, betas, solve_body.pose(raised, betas.expand(4, -1), trans), attachments)
    owner = marker_joints(solve_body, attachments)
    left_arm = torch.isin(owner, torch.tensor([names.index(n) for n in ("left_shoulder", "left_elbow", "left_wrist", "left_hand")]))
    bad = int(torch.nonzero(owner == names.index("right_elbow")).flatten()[0])
    true_bad = observed[:, bad].clone()
    observed[:, bad] += torch.tensor([0.15, 0.0, 0.0])
    valid = torch.ones(observed.shape[:2], dtype=torch.bool)
    fit = lambda q, t: fitted_markers(solve_body, betas, solve_body.pose(q, betas.expand(4, -1), t), attachments)
    start = float((fit(quats, trans) - observed)[:, left_arm].norm(dim=-1).median())
    q, t = align_to_markers(solve_body, quats, trans, betas, observed, valid, attachments, sweeps=3, robust_scale=0.02)
    after = fit(q, t)
    assert start > 0.1 and float((after - observed)[:, left_arm].norm(dim=-1).median()) < 0.1 * start
    assert float((after[:, bad] - true_bad).norm(dim=-1).max()) < 0.03  # its spot stays where the marker really is
