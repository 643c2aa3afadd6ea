"""Solving a take: network per frame, one shape for the take, temporal clean-up, optional refinement.

1. The network solves every frame (batches of `batch_size`), in the Procrustes frame, turned back.
2. Shape: the take's betas are the mean over its frames (the paper's sequence-mean shape); the
   per-frame poses are kept, the root joint stays where the network put it.
3. Frames with fewer than `min_valid_markers` valid markers are flagged and their pose and
   translation are interpolated from the nearest good frames (slerp / linear).
4. Jitter removal (Sec. 4.3.2): a joint rotation further than `jitter_threshold` [rad] from both
   neighbours while the neighbours agree with each other is replaced by their mean.
5. Feed-forward alignment (`align_passes` > 0 and no refinement, `alignment`): marker
   attachments are calibrated on the network's poses, then each pass fits every frame's joints
   to them in closed form (Kabsch down the kinematic tree, `align_sweeps` times, each marker
   weighed by Cauchy weights of its distance: its usual one over the take at `robust_scale`,
   its excess in the frame at a wider scale: `alignment.robust_weights`), smooths the poses over time
   (`align_smoothing` [s]) and re-calibrates; the take's shape is then refitted to the attached
   markers (`shape_fit`, poses held) and one more pass aligns to it; gaps and jitter are cleaned
   up again after it. With `skin_sliding`, every pass after the first aligns to the markers less
   their slides over the skin (`skin_sliding`: fitted per take on the poses so far).
   Bad markers (`outliers`): after the alignment every marker is attached anew; one whose median
   distance to its spot stays above `bad_marker_distance` is left out of the network's input and
   of every fit, and the take is solved again without it (`bad_marker_rounds` times at most; a
   marker excluded with a bad one comes back when the fit without it explains it; an excluded
   left/right pair whose observations fit each other's spots is a swap, undone).
6. Or the optional refinement (`refine_steps` > 0): Adam on per-frame rotation offsets and
   translations and the take's shared betas, minimising the distance of the observed markers to
   their attached positions on the body (`attachments`, calibrated on the aligned result of 5)
   plus joint-limit, shape and smoothness priors; all frames of a window are one batch. The steps
   are split into rounds of `refine_round_steps` (or `refine_rounds` rounds); after each the poses
   are low-passed over time (`refine_smoothing` [s]: per-frame offsets fit each frame's noise, so
   without it the fitted markers shake 3-13x more than the observed ones) and the attachments
   re-calibrated: on cmu_85_02, 300 steps as three rounds reach a median residual of 4.7 mm, as
   one round 5.3 mm; rounds much shorter than 100 steps do not converge (four of 50: 6.9 mm).
   Joints no valid marker shows (`DeepMurf.observed_joints`: the hands) keep their rotation.
   Every calibration of the refinement hands the head's turn that its markers' spots took over
   back to the poses (`spot_gauge`, where its markers still fit: `GAUGE_TOLERANCE`).
   On a take whose feet stand on the floor (`floor.floor_height`) the soles' depth below it, past
   `floor.FLOOR_TOLERANCE`, is penalised (`refine_floor_weight`). With `skin_sliding` each round
   fits to the markers less their slides, fitted anew on the poses before it.
7. Toes that no marker shows bend up onto the floor where they would go through it (`floor`).
8. The residuals of the markers are computed on the result: the attached markers plus their
   slides (`skin_sliding`, fitted on the final poses), NaN for the excluded ones, which
   `info["excluded_markers"]` reports with their distance.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.core.config import SolveConfig
from pipeline.core.errors import InputError
from pipeline.core.markers.data import MarkerData
from pipeline.core.markers.vocabulary import mirror_label
from warp_kernels.rotations import canonical_unitquat, rotvec_to_unitquat, unitquat_angle, unitquat_multiply, unitquat_slerp, unitquat_to_rotmat

from .alignment import align_to_markers, smooth_poses
from .attachments import (
    Attachments,
    PatchSurfaces,
    calibrate_attachments,
    fitted_markers,
    patch_regions,
    residuals,
)
from .data import MappedTake
from .floor import FLOOR_TOLERANCE, TOE_JOINTS, floor_height, floor_penetration, lift_toes, sole_heights, sole_points
from .losses import phi_loss
from .model import DeepMurf
from .outliers import ExcludedMarker, find_bad_markers, marker_medians, marker_neighbours
from .result import FLAG_FEW_MARKERS, FLAG_INTERPOLATED, FLAG_JITTER, SolvedTake
from .shape_fit import fit_shape
from .skin_sliding import RIDGE, dominant_joints, fit_marker_slides, slide_depths, sliding_markers
from .spot_gauge import hand_back, spot_rotations

__all__ = ["SolveOptions", "network_solve", "refine", "remove_jitter", "smoothing_frames", "solve_markers", "solve_take"]


_SOLVE = SolveConfig()
"""The `[solve]` defaults: the one source of the options' defaults below."""


@dataclass(frozen=True, kw_only=True)
class SolveOptions:
    """Inference settings: the `[solve]` config section without the weights, in SI units (the
    config's millimetres as metres), plus two settings the config does not expose."""

    batch_size: int = _SOLVE.batch_size
    refine_steps: int = _SOLVE.refine_steps
    jitter_threshold: float = _SOLVE.jitter_threshold
    min_valid_markers: int = _SOLVE.min_valid_markers
    refine_learning_rate: float = _SOLVE.refine_learning_rate
    refine_rounds: int = 1  # rounds of refine_round_steps each (the take-level refine uses one)
    refine_round_steps: int = _SOLVE.refine_round_steps
    refine_window: int = 2048  # frames per refinement window: bounds memory on long takes
    refine_smoothing: float = _SOLVE.refine_smoothing
    align_passes: int = _SOLVE.align_passes
    align_sweeps: int = _SOLVE.align_sweeps
    align_smoothing: float = _SOLVE.align_smoothing
    robust_scale: float = _SOLVE.robust_scale_mm / 1000.0
    refine_robust_scale: float = _SOLVE.refine_robust_scale_mm / 1000.0
    bad_marker_distance: float = _SOLVE.bad_marker_mm / 1000.0
    bad_marker_rounds: int = _SOLVE.bad_marker_rounds
    floor_contact: bool = _SOLVE.floor_contact
    refine_floor_weight: float = _SOLVE.refine_floor_weight
    shape_fit_steps: int = _SOLVE.shape_fit_steps
    skin_sliding: bool = _SOLVE.skin_sliding
    slide_ridge: float = RIDGE  # `skin_sliding.fit_marker_slides`' ridge
    spot_gauge: bool = _SOLVE.spot_gauge

    @classmethod
    def from_config(cls, solve_config: SolveConfig) -> SolveOptions:
        return cls(
            batch_size=solve_config.batch_size,
            refine_steps=solve_config.refine_steps,
            jitter_threshold=solve_config.jitter_threshold,
            min_valid_markers=solve_config.min_valid_markers,
            refine_learning_rate=solve_config.refine_learning_rate,
            refine_round_steps=solve_config.refine_round_steps,
            refine_smoothing=solve_config.refine_smoothing,
            align_passes=solve_config.align_passes,
            align_sweeps=solve_config.align_sweeps,
            align_smoothing=solve_config.align_smoothing,
            robust_scale=solve_config.robust_scale_mm / 1000.0,
            refine_robust_scale=solve_config.refine_robust_scale_mm / 1000.0,
            bad_marker_distance=solve_config.bad_marker_mm / 1000.0,
            bad_marker_rounds=solve_config.bad_marker_rounds,
            floor_contact=solve_config.floor_contact,
            refine_floor_weight=solve_config.refine_floor_weight,
            shape_fit_steps=solve_config.shape_fit_steps,
            skin_sliding=solve_config.skin_sliding,
            spot_gauge=solve_config.spot_gauge,
        )


# -- steps -------------------------------------------------------------------------------------


@torch.no_grad()
def network_solve(
    model: DeepMurf, positions: torch.Tensor, valid: torch.Tensor, batch_size: int = 256, *, cascades: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """World-frame network solution per frame (the first `cascades` Psi stages; default all).

    Returns local quaternions (F, J, 4) (root = world orientation), betas (F, B) and the root
    joint's world position (F, 3) [m].
    """
    from warp_kernels.rotations import rotmat_to_unitquat

    model.eval()
    quats, betas, roots = [], [], []
    for s in range(0, positions.shape[0], max(1, batch_size)):
        p = model.predict(positions[s : s + batch_size], valid[s : s + batch_size], cascades=cascades)
        q = p.quats.clone()
        root_rot = p.rotation.transpose(-1, -2) @ unitquat_to_rotmat(q[:, 0])
        q[:, 0] = rotmat_to_unitquat(root_rot)
        quats.append(q)
        betas.append(p.betas)
        roots.append(torch.einsum("nji,nj->ni", p.rotation, p.net.root) + p.offset)
    return torch.cat(quats), torch.cat(betas), torch.cat(roots)


def _interpolate_frames(quats: torch.Tensor, trans: torch.Tensor, good: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Replace the frames where `good` is False by interpolating between the nearest good ones."""
    F = quats.shape[0]
    idx = np.arange(F)
    good_idx = idx[good]
    prev = np.maximum.accumulate(np.where(good, idx, -1))
    nxt = np.minimum.accumulate(np.where(good, idx, F)[::-1])[::-1]
    bad = ~good
    prev_b, next_b = prev[bad], nxt[bad]
    prev_b = np.where(prev_b < 0, next_b, prev_b)
    next_b = np.where(next_b >= F, prev_b, next_b)
    span = np.maximum(next_b - prev_b, 1)
    t = torch.as_tensor((idx[bad] - prev_b) / span, dtype=quats.dtype)
    if good_idx.size == 0:  # pragma: no cover - callers refuse such takes
        return quats, trans
    q = quats.clone()
    tr = trans.clone()
    q[bad] = unitquat_slerp(quats[prev_b], quats[next_b], t[:, None, None])
    tr[bad] = trans[prev_b] + (trans[next_b] - trans[prev_b]) * t[:, None]
    return q, tr


def remove_jitter(quats: torch.Tensor, threshold: float) -> tuple[torch.Tensor, np.ndarray]:
    """Replace isolated spikes of joint rotations (F, J, 4); return the new rotations and (F,) changed."""
    F = quats.shape[0]
    changed = np.zeros(F, dtype=bool)
    if F < 3 or threshold <= 0:
        return quats, changed
    prev, cur, nxt = quats[:-2], quats[1:-1], quats[2:]
    spike = (unitquat_angle(cur, prev) > threshold) & (unitquat_angle(cur, nxt) > threshold) & (unitquat_angle(prev, nxt) < threshold)
    out = quats.clone()
    mean = unitquat_slerp(prev, nxt, torch.full(prev.shape[:-1] + (1,), 0.5, dtype=quats.dtype))
    inner = out[1:-1]
    inner[spike] = mean[spike]
    changed[1:-1] = spike.any(-1).numpy()
    return out, changed


def refine(
    model: DeepMurf,
    quats: torch.Tensor,
    trans: torch.Tensor,
    betas: torch.Tensor,
    positions: torch.Tensor,
    valid: torch.Tensor,
    attachments: Attachments | None,
    steps: int,
    *,
    learning_rate: float = 0.1,
    prior_pose: float = 1e-3,
    prior_shape: float = 1e-4,
    prior_limits: float = 1.0,
    prior_smooth: float = 0.1,
    window: int = 2048,
    reassign_every: int = 10,
    observed: torch.Tensor | None = None,
    robust_scale: float = 0.0,
    floor: float | None = None,
    prior_floor: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`steps` Adam steps on rotation offsets (F, J, 3), translations (F, 3) and betas.

    Args:
        quats, trans: (F, J, 4) local rotations and (F, 3) SMPL trans from the network.
        betas: (B,) one shape for the take (optimised jointly over all frames), or (F, B) per frame.
        positions, valid: (F, M, 3) observed markers [m] and (F, M) validity.
        attachments: the markers' attachments (a take), or None: each marker fits the point of its
            patch surface that explains it best (`PatchSurfaces`; single frames, no calibration),
            the triangle re-chosen every `reassign_every` steps.
        observed: (F, J) bool, the joints the markers show (`DeepMurf.observed_joints`; default:
            from `valid`, which then must have the network's columns); the others keep their rotation.
        robust_scale: > 0: the data term of a marker at distance d is c log(1 + d / c) (c =
            `robust_scale` [m]): like d for d << c, flattening beyond, so a marker far from its
            spot pulls ever less; 0: d itself.
        floor: the floor's height [m] (`floor.floor_height`) or None; prior_floor: the weight of
            the soles' mean depth [m] more than `floor.FLOOR_TOLERANCE` below it (0 = none).
    Data term: Charbonnier distance d [m] of every observed marker to its fitted position. Priors:
    offsets from the network pose (`prior_pose`), betas (`prior_shape`), the joint-limit hinge
    L_phi (`prior_limits`) and, for a take, the second difference of the offsets over time
    (`prior_smooth`) and the soles under the floor (`prior_floor`). Windows of `window` frames
    are optimised one after the other.
    """
    body = model.body
    F = quats.shape[0]
    shared = betas.dim() == 1
    surfaces = _surfaces(model) if attachments is None else None
    soles = sole_points(body) if floor is not None and prior_floor > 0 else None
    distance = body.distance_from_skin
    delta_beta = torch.zeros_like(betas, requires_grad=True)
    out_q, out_t = quats.clone(), trans.clone()
    out_b = betas.clone()
    for start in range(0, F, window):
        sl = slice(start, min(F, start + window))
        q0, t0 = quats[sl], trans[sl]
        obs, val = positions[sl], valid[sl]
        rot = torch.zeros(q0.shape[:-1] + (3,), requires_grad=True)
        dt = torch.zeros_like(t0, requires_grad=True)
        if shared:
            b0, db = betas, delta_beta
            params = [rot, dt] + ([delta_beta] if start == 0 else [])
        else:
            b0 = betas[sl]
            db = torch.zeros_like(b0, requires_grad=True)
            params = [rot, dt, db]
        opt = torch.optim.Adam(params, lr=learning_rate)
        weight = val.to(obs.dtype)
        count = weight.sum().clamp_min(1.0)
        n = q0.shape[0]
        # joints no marker shows (the hands) keep their rotation: the data cannot move them right
        movable = (model.observed_joints(val) if observed is None else observed[sl]).unsqueeze(-1).to(rot.dtype)
        for step in range(steps):
            for g in opt.param_groups:
                g["lr"] = learning_rate * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * step / max(steps, 1))))
            q = unitquat_multiply(q0, rotvec_to_unitquat(rot * movable))
            b = b0 + db
            b_frames = b.expand(n, -1) if shared else b
            posed = body.pose(q, b_frames, t0 + dt)
            if attachments is not None:
                fitted = fitted_markers(body, b, posed, attachments)
            else:
                verts = surfaces.vertices(body, b_frames, posed)
                if step % reassign_every == 0:
                    choice = surfaces.assign(verts.detach(), obs, distance)
                fitted = surfaces.fit(verts, obs, distance, choice)
            d2 = (fitted - obs).square().sum(-1)
            d = torch.sqrt(d2 + 1e-6)
            if robust_scale > 0:
                d = robust_scale * torch.log1p(d / robust_scale)
            data = (d * weight).sum() / count
            loss = data + prior_pose * rot.square().mean() + prior_shape * b.square().mean()
            loss = loss + prior_limits * phi_loss(canonical_unitquat(q), model.quat_lower, model.quat_upper)
            if shared and n > 2:
                acc = rot[2:] - 2 * rot[1:-1] + rot[:-2]
                loss = loss + prior_smooth * acc.square().mean()
            if soles is not None:
                loss = loss + prior_floor * floor_penetration(sole_heights(body, b, posed, soles), floor - FLOOR_TOLERANCE)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        with torch.no_grad():
            out_q[sl] = canonical_unitquat(unitquat_multiply(q0, rotvec_to_unitquat(rot * movable)))
            out_t[sl] = t0 + dt
            if not shared:
                out_b[sl] = b0 + db
    if shared:
        out_b = (betas + delta_beta).detach()
    return out_q, out_t, out_b


def _surfaces(model: DeepMurf) -> PatchSurfaces:
    """The markers' patch surfaces (cached on the model)."""
    if not hasattr(model, "_patch_surfaces"):
        model._patch_surfaces = PatchSurfaces.build(model.body.model, model.body.layout)
    return model._patch_surfaces


def _regions(model: DeepMurf) -> list[np.ndarray]:
    """Candidate faces of every marker (cached on the model: they only depend on body and layout)."""
    if not hasattr(model, "_patch_regions"):
        model._patch_regions = patch_regions(model.body.model, model.body.layout)
    return model._patch_regions


MIN_SMOOTHING_FRAMES = 0.75
"""The refinement's low-pass is at least this wide [frames]. A Gaussian of sigma frames weighs each
neighbour exp(-1 / (2 sigma^2)) of the centre: 0.14 at 0.5 frames (`refine_smoothing` 0.01 s at
50 Hz), which barely filters, and the refined pig_tennis_serve (50 Hz) shook 1.16x its markers;
0.41 at 0.75 frames: 0.96x, median residual 3.58 -> 3.72 mm. Takes at 100 Hz and more are
unchanged (1 frame and more)."""


def smoothing_frames(seconds: float, fps: float) -> float:
    """The refinement's low-pass width [frames] for `refine_smoothing` seconds at `fps` (0: none)."""
    return max(seconds * fps, MIN_SMOOTHING_FRAMES) if seconds > 0 else 0.0


def _posed(model: DeepMurf, quats: torch.Tensor, trans: torch.Tensor, betas: torch.Tensor):
    return model.body.pose(quats, betas.expand(quats.shape[0], -1), trans)


def _clean_up(quats: torch.Tensor, trans: torch.Tensor, good: np.ndarray, flags: np.ndarray, threshold: float):
    """Frames with too few markers interpolated from their neighbours, then jitter removed (flags
    (N,) int32 updated in place): after the network, the alignment and the refinement alike."""
    if not good.all():
        quats, trans = _interpolate_frames(quats, trans, good)
    quats, jittered = remove_jitter(quats, threshold)
    flags[jittered] |= FLAG_JITTER
    return quats, trans


def _network_pass(model: DeepMurf, positions: torch.Tensor, valid: torch.Tensor, good: np.ndarray, options: SolveOptions):
    """The network on every frame, the take's shape (mean over the good frames), gaps and jitter
    cleaned up: local quaternions (N, J, 4), trans (N, 3), betas (B,) and frame flags (N,)."""
    quats, betas_f, roots = network_solve(model, positions, valid, options.batch_size)
    good_t = torch.as_tensor(good)
    betas = betas_f[good_t].mean(0)
    rest_root = model.body.rest_joints(betas[None])[0, 0]
    trans = roots - rest_root
    flags = np.zeros(quats.shape[0], dtype=np.int32)
    flags[~good] |= FLAG_FEW_MARKERS | FLAG_INTERPOLATED
    quats, trans = _clean_up(quats, trans, good, flags, options.jitter_threshold)
    return quats, trans, betas, flags


def _align_passes(model: DeepMurf, quats, trans, betas, positions, fit_valid, attachments, passes: int, options: SolveOptions, fps: float,
                  *, slide_first: bool = False):  # fmt: skip
    """`passes` closed-form alignment passes (robust), each followed by a re-calibration. With
    `skin_sliding`, the passes after the first (every pass: `slide_first`) align to the markers
    less their slides fitted on the poses so far (the network's poses are too rough for it)."""
    regions = _regions(model)
    for k in range(passes):
        target = positions
        if options.skin_sliding and (k > 0 or slide_first):
            target = positions - _slide_offsets(model, quats, trans, betas, positions, fit_valid, attachments, options.slide_ridge)
        quats, trans = align_to_markers(model.body, quats, trans, betas, target, fit_valid, attachments,
                                        sweeps=options.align_sweeps, robust_scale=options.robust_scale)
        quats, trans = smooth_poses(quats, trans, options.align_smoothing * fps)
        attachments = calibrate_attachments(model.body, betas, _posed(model, quats, trans, betas), positions, fit_valid, regions,
                                            previous=attachments)
    return quats, trans, attachments


def _calibrate(model: DeepMurf, quats, trans, betas, positions, fit_valid, gauge: bool, previous: Attachments):
    """The attachments calibrated on the poses; with `gauge`, the head's turn that its spots took
    over is handed back to the poses (`spot_gauge`) and the spots calibrated again, unless a head
    marker then fits worse by more than `GAUGE_TOLERANCE`. Returns the poses (N, J, 4) and the
    attachments. Only the refinement's calibrations hand the turn back: in the alignment passes
    it changed which markers the bad-marker judgement left out (qualisys kept RFHD, and its
    refined p95 went from 10.1 to 14.5 mm)."""
    regions = _regions(model)
    attachments = calibrate_attachments(model.body, betas, _posed(model, quats, trans, betas), positions, fit_valid, regions, previous=previous)
    if gauge:
        dominant, _, _ = _slide_setup(model)
        turns = spot_rotations(model.body, betas, attachments, fit_valid.any(0).numpy(), dominant)
        if turns:
            turned = hand_back(quats, turns)
            again = calibrate_attachments(model.body, betas, _posed(model, turned, trans, betas), positions, fit_valid, regions, previous=attachments)
            # the turn is free only while the segment's markers still reach their spots
            cols = torch.as_tensor(np.flatnonzero(np.isin(dominant, list(turns))))
            before = _column_medians(model, quats, trans, betas, positions, fit_valid, attachments, cols)
            after = _column_medians(model, turned, trans, betas, positions, fit_valid, again, cols)
            seen = np.isfinite(before)
            if not seen.any() or np.max(after[seen] - before[seen]) <= GAUGE_TOLERANCE:
                quats, attachments = turned, again
    return quats, attachments


def _column_medians(model: DeepMurf, quats, trans, betas, positions, valid, attachments, cols: torch.Tensor) -> np.ndarray:
    """(K,) the median residual [m] of the markers `cols` (K,) on the poses (NaN: never seen)."""
    with torch.no_grad():
        fitted = fitted_markers(model.body, betas, _posed(model, quats, trans, betas), attachments.subset(cols))
        return marker_medians(residuals(positions[:, cols], valid[:, cols], fitted).numpy())[0]


GAUGE_TOLERANCE = 0.006
"""[m] `spot_gauge`'s turn is kept only if no marker of the segment fits worse by more than this
(median residual). On synthetic takes a marker whose random spot lies near its region's rim fits
up to 5 mm worse after the turn, and the head still comes out right; on cmu_02_05 the head markers
asked for 14.7 degrees, after which LBHD fitted 6.8 mm worse (and 12.2 mm after the refinement):
there the turn is the data's, not a free one."""


SWAP_RATIO = 0.3
"""A left/right pair is taken for swapped when each one's distance to the other's spot is below
this share of its distance to its own (and below `SWAP_THRESHOLDS` x the bad-marker distance)."""
SWAP_THRESHOLDS = 5.0


def _judge_markers(model: DeepMurf, quats, trans, betas, positions, valid, used: torch.Tensor, excluded: list[ExcludedMarker], threshold: float):
    """Which markers to leave out of the next solve: every marker of the take (excluded ones too)
    is attached anew to the current poses, those now far from their spot join the excluded ones
    (`outliers.find_bad_markers`), excluded ones now near it come back (a good marker dragged by a
    bad one is excluded with it at first), and an excluded left/right pair whose observations fit
    each other's spots is a swap (returned, to be undone). Returns (whether anything changed, the
    new excluded list, the swapped column pairs)."""
    posed = _posed(model, quats, trans, betas)

    def probe(pos: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            attached = calibrate_attachments(model.body, betas, posed, pos, valid, _regions(model))
            return residuals(pos, valid, fitted_markers(model.body, betas, posed, attached)).numpy()

    res = probe(positions)
    medians, counts = marker_medians(res)
    out = [e for e in excluded if not medians[e.column] <= threshold]
    returned = len(out) != len(excluded)
    out = [ExcludedMarker(e.column, float(medians[e.column]), int(counts[e.column])) for e in out]
    swaps = []
    labels = model.body.layout.labels
    for e in out:
        partner = labels.index(mirror_label(labels[e.column])) if mirror_label(labels[e.column]) in labels else e.column
        if partner <= e.column or partner not in {x.column for x in out}:
            continue
        swapped, _ = marker_medians(probe(_swap_columns(positions, e.column, partner)))
        # the hands are posed without the pair: the swapped fit is judged against the unswapped
        # one, the next solve (with the pair) then confirms it or excludes them again
        pair = [e.column, partner]
        if np.all(swapped[pair] < np.minimum(SWAP_RATIO * medians[pair], SWAP_THRESHOLDS * threshold)):
            swaps.append((e.column, partner))
    gone = {c for pair in swaps for c in pair}
    out = [e for e in out if e.column not in gone]
    excluded_now = {e.column for e in excluded}
    candidates = np.array([c for c in used.tolist() if c not in excluded_now], dtype=np.int64)
    dominant = _slide_setup(model)[0]
    found = [] if swaps else find_bad_markers(res, candidates, threshold, neighbours=marker_neighbours(dominant, model.body.model.parents))
    return bool(found) or returned or bool(swaps), out + found, swaps


def _swap_columns(x: torch.Tensor, a: int, b: int) -> torch.Tensor:
    """A copy of x (N, M, ...) with columns a and b exchanged."""
    out = x.clone()
    out[:, [a, b]] = x[:, [b, a]]
    return out


def _slide_setup(model: DeepMurf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each marker's dominant joint (M,), whether it may slide (M,) and the generations below it its
    slide follows (M,) (cached on the model: they only depend on body and layout)."""
    if not hasattr(model, "_slide_setup"):
        body = model.body
        names = list(body.model.joint_names)
        dominant = dominant_joints(body.marker_skin_indices.numpy(), body.marker_skin_weights.numpy())
        model._slide_setup = dominant, sliding_markers(names, dominant), slide_depths(names, dominant)
    return model._slide_setup


def _slide_offsets(model: DeepMurf, quats, trans, betas, positions, valid, attachments, ridge: float) -> torch.Tensor:
    """(N, M, 3) each marker's slide over the skin in every frame [m] (`skin_sliding`), fitted to
    what the current poses leave of the observed markers (N, M, 3) where `valid` (N, M); zero for
    the markers that do not slide or are never seen."""
    body = model.body
    dominant, may_slide, depths = _slide_setup(model)
    sliding = valid.numpy() & may_slide[None]
    cols = np.flatnonzero(sliding.any(0))
    out = torch.zeros_like(positions)
    if cols.size == 0:
        return out
    with torch.no_grad():
        posed = _posed(model, quats, trans, betas)
        vectors = (positions[:, cols] - fitted_markers(body, betas, posed, attachments.subset(torch.as_tensor(cols)))).numpy().astype(np.float64)
        rotmats = unitquat_to_rotmat(quats).numpy().astype(np.float64)
        global_rot = posed.transforms[..., :3, :3].numpy().astype(np.float64)
    slides = fit_marker_slides(np.asarray(body.parents), dominant[cols], rotmats, global_rot, vectors, sliding[:, cols], ridge=ridge,
                               depths=depths[cols])  # fmt: skip
    out[:, cols] = torch.as_tensor(slides.offsets(rotmats, global_rot), dtype=positions.dtype)
    return out


def _unobserved_toes(model: DeepMurf, valid: torch.Tensor) -> tuple[str, ...]:
    """The toe joints that no valid marker (N, M) shows in any frame (`DeepMurf.observed_joints`)."""
    names = list(model.body.model.joint_names)
    observed = model.observed_joints(valid).any(0)
    return tuple(n for n in TOE_JOINTS if n in names and not bool(observed[names.index(n)]))


def solve_take(model: DeepMurf, markers: MarkerData, mapped: MappedTake, options: SolveOptions) -> SolvedTake:
    """Solve a mapped take (see the module docstring)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    positions = torch.as_tensor(mapped.positions)
    valid = torch.as_tensor(mapped.valid)
    counts = valid.sum(1).numpy()
    good = counts >= options.min_valid_markers
    if not good.any():
        raise InputError(
            f"{mapped.name}: no frame has {options.min_valid_markers} valid markers the solver knows "
            f"(best frame: {int(counts.max()) if counts.size else 0}); see [solve] min_valid_markers"
        )
    good_t = torch.as_tensor(good)
    regions = _regions(model)
    # only the columns the take has: the others have no marker to fit
    used = torch.as_tensor(np.unique(mapped.columns[mapped.columns >= 0]))
    excluded: list[ExcludedMarker] = []
    swaps: list[tuple[int, int]] = []
    # bad markers are judged on aligned poses (the network alone leaves good markers at 30+ mm):
    # with refinement one alignment pass serves the judgement, the refinement starts from the
    # network; the network alone (align_passes = 0, no refinement) judges nothing
    align_passes = options.align_passes if options.refine_steps <= 0 else (1 if options.bad_marker_distance > 0 else 0)
    timings["network_s"] = timings["align_s"] = 0.0
    judged_betas = None
    floor = floor_height(model.body.layout.labels, mapped.positions, mapped.valid) if options.floor_contact else None
    rest_root = lambda b: model.body.rest_joints(b[None])[0, 0]  # (3,) the shape's root: trans is relative to it
    for attempt in range(options.bad_marker_rounds + 1):
        t1 = time.perf_counter()
        keep = torch.ones(valid.shape[1], dtype=torch.bool)
        keep[[e.column for e in excluded]] = False
        net_valid = valid & keep
        fit_valid = net_valid & good_t[:, None]
        # each round solves anew without the bad markers found so far (going on from the last
        # fit keeps what they dragged: on the demo take a shoulder marker stayed 33 mm off)
        quats, trans, betas, flags = _network_pass(model, positions, net_valid, good, options)
        network_betas = betas
        if judged_betas is not None:
            # a judging round keeps the first round's fitted shape (a shape fit per round was a
            # fifth of qualisys's refined solve, for the same verdicts); the shape is refitted
            # once, without the bad markers, when the verdicts are in
            trans = trans + rest_root(betas) - rest_root(judged_betas)
            betas = judged_betas
        attachments = calibrate_attachments(model.body, betas, _posed(model, quats, trans, betas), positions, fit_valid, regions)
        timings["network_s"] += time.perf_counter() - t1
        t1 = time.perf_counter()
        if align_passes > 0:
            quats, trans, attachments = _align_passes(model, quats, trans, betas, positions, fit_valid, attachments, align_passes, options, markers.fps)
            if options.shape_fit_steps > 0 and judged_betas is None:
                betas = fit_shape(model.body, quats, trans, betas, positions, fit_valid, attachments, steps=options.shape_fit_steps,
                                  robust_scale=max(options.robust_scale, 1e-3))
                attachments = calibrate_attachments(model.body, betas, _posed(model, quats, trans, betas), positions, fit_valid, regions,
                                                    previous=attachments)
                # feed-forward, this pass starts from aligned poses: the slides can be fitted on them
                # (before a refinement they are not: refine 400 on pig_tennis_serve 3.49 / 12.7 mm
                # median / p95 without, 3.59 / 12.9 with)
                quats, trans, attachments = _align_passes(model, quats, trans, betas, positions, fit_valid, attachments, 1, options, markers.fps,
                                                          slide_first=options.refine_steps <= 0)  # fmt: skip
                if options.refine_steps > 0:
                    judged_betas = betas
            quats, trans = _clean_up(quats, trans, good, flags, options.jitter_threshold)
        timings["align_s"] += time.perf_counter() - t1
        if options.bad_marker_distance <= 0 or align_passes == 0 or attempt == options.bad_marker_rounds:
            break
        changed, excluded, found_swaps = _judge_markers(model, quats, trans, betas, positions, valid & good_t[:, None], used, excluded, options.bad_marker_distance)
        for a, b in found_swaps:  # the take's labels of a left/right pair were exchanged: undo it
            positions, valid = _swap_columns(positions, a, b), _swap_columns(valid, a, b)
            swaps.append((a, b))
        if not changed:
            break
    if options.refine_steps > 0:
        if judged_betas is not None and attempt > 0:
            # bad markers were in the first round's shape fit: the shape is fitted anew from the
            # last round's network shape, without them (the root kept where it is)
            betas = fit_shape(model.body, quats, trans + rest_root(betas) - rest_root(network_betas), network_betas, positions, fit_valid,
                              attachments, steps=options.shape_fit_steps, robust_scale=max(options.robust_scale, 1e-3))
            trans = trans + rest_root(judged_betas) - rest_root(betas)
        # the refinement starts from the aligned poses (with the robust alignment and the shape fit
        # before it, this ends better than from the network's: refine 400 on cmu_85_02 4.95 vs 5.44
        # mm median, qualisys 3.20 vs 3.56) and low-passes its per-frame result after every round
        quats, attachments = _calibrate(model, quats, trans, betas, positions, fit_valid, options.spot_gauge, attachments)
        t1 = time.perf_counter()
        fit_cols = torch.as_tensor([c for c in used.tolist() if c not in {e.column for e in excluded}], dtype=torch.int64)
        observed = model.observed_joints(fit_valid)
        rounds = options.refine_rounds
        if options.refine_round_steps > 0:
            rounds = math.ceil(options.refine_steps / options.refine_round_steps)
        rounds = max(1, min(rounds, options.refine_steps))
        split = np.diff(np.linspace(0, options.refine_steps, rounds + 1).round().astype(int))
        for steps in split:
            if steps <= 0:
                continue
            target = positions
            if options.skin_sliding:
                # what the skin's slide explains is taken off the markers before the round
                target = positions - _slide_offsets(model, quats, trans, betas, positions, fit_valid, attachments, options.slide_ridge)
            quats, trans, betas = refine(
                model, quats, trans, betas, target[:, fit_cols], fit_valid[:, fit_cols], attachments.subset(fit_cols), steps,
                learning_rate=options.refine_learning_rate, window=options.refine_window, observed=observed,
                robust_scale=options.refine_robust_scale, floor=floor, prior_floor=options.refine_floor_weight,
            )
            quats, trans = smooth_poses(quats, trans, smoothing_frames(options.refine_smoothing, markers.fps))
            quats, attachments = _calibrate(model, quats, trans, betas, positions, fit_valid, options.spot_gauge, attachments)
        quats, trans = _clean_up(quats, trans, good, flags, options.jitter_threshold)
        timings["refine_s"] = time.perf_counter() - t1
    if floor is not None:
        # the toes' lift low-passed as the poses were (the refinement's or the alignment's smoothing)
        sigma = smoothing_frames(options.refine_smoothing, markers.fps) if options.refine_steps > 0 else options.align_smoothing * markers.fps
        quats = lift_toes(model.body, quats, trans, betas, floor, joints=_unobserved_toes(model, fit_valid), smoothing=sigma)
    slides = None
    if options.skin_sliding and (options.refine_steps > 0 or align_passes > 0):
        slides = _slide_offsets(model, quats, trans, betas, positions, fit_valid, attachments, options.slide_ridge)
    with torch.no_grad():
        posed = _posed(model, quats, trans, betas)
        fitted = fitted_markers(model.body, betas, posed, attachments)
        if slides is not None:
            fitted = fitted + slides
        res = residuals(positions, valid, fitted)
        for e in excluded:  # left out of the fit: no residual of the fit (reported apart)
            res[:, e.column] = float("nan")
    timings["total_s"] = time.perf_counter() - t0
    # back to the take's labels (those the network has a column for)
    network_labels = model.body.layout.labels
    keep = mapped.columns >= 0
    cols = mapped.columns[keep]
    labels = tuple(l for l, k in zip(markers.labels, keep) if k)
    result = SolvedTake(
        betas=betas.numpy().astype(np.float64),
        local_rotations=quats.numpy().astype(np.float64),
        translation=trans.numpy().astype(np.float64),
        fps=markers.fps,
        frame_numbers=markers.frame_numbers,
        marker_labels=labels,
        fitted_markers=fitted[:, cols].numpy().astype(np.float64),
        residuals=res[:, cols].numpy().astype(np.float64),
        flags=flags,
        info={"refine_steps": int(options.refine_steps), "timings": {k: round(v, 4) for k, v in timings.items()},
              "excluded_markers": [e.to_json(network_labels[e.column]) for e in excluded],
              "swapped_markers": [[network_labels[a], network_labels[b]] for a, b in swaps]},
    )
    if not (np.isfinite(result.local_rotations).all() and np.isfinite(result.translation).all() and np.isfinite(result.betas).all()):
        raise RuntimeError(f"{mapped.name}: the solve produced non-finite values")
    return result


def solve_markers(markers: MarkerData, config, *, refine_steps: int | None = None) -> SolvedTake:
    """Solve a take's `MarkerData` with the `[solve]` and `[body]` settings (no files written):
    the weights for its marker set, its labels mapped onto the network's columns, `solve_take`."""
    from .data import map_take
    from .weights import load_weights_cached, weights_for

    model, info = load_weights_cached(weights_for(config.solve.weights, markers.marker_set, markers.labels), config.body.model)
    mapped = map_take(markers, info.labels, name=markers.source.stem if markers.source else "take")
    options = SolveOptions.from_config(config.solve)
    if refine_steps is not None:
        options = dataclasses.replace(options, refine_steps=refine_steps)
    result = solve_take(model, markers, mapped, options)
    result.info["weights"] = str(info.path.name if config.solve.weights == "default" else info.path)
    result.info["network"] = {"cascades": info.spec.cascade_count, "procrustes": info.spec.procrustes}
    return result
