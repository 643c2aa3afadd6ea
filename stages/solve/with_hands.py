"""A take's hands on top of its body: the 24-joint solve extended to SMPL-H's 52 joints.

`add_hands` takes a take's markers (body set + hand labels, `pipeline.core.markers.hands`) and
its solved 24-joint body (or none: a take of a hand alone) and solves each hand that has markers
(`hands.solve_hand`): on a body, the wrist stays where the body solve puts it and its rotation is
refined by the back-of-hand markers; alone, the wrist frame comes from the back-of-hand markers
and the whole body hangs, in its rest pose, rigidly from that wrist (from the first hand's, when
two hands are alone: the second one's fingers and wrist rotation are its own, its wrist's position
the body's). The result is a `SolvedTake`
on the 52-joint body: joints 0-21 as the body solve has them (SMPL's and SMPL-H's body joints are
the same), the fingers as the hands' solves have them, the hand markers appended to the fitted
markers and residuals. The body set's thumb marker (THMB) joins its hand's fit on the thumb's last
bone (`hands.BODY_HAND_SITES`) unless the take has that site's own hand marker; its fit and
residual are then the hand's.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.body.forward import global_transforms
from pipeline.core.errors import InputError
from pipeline.core.markers.data import MarkerData
from pipeline.core.markers.hands import BODY_HAND_SITES, HANDS_ONLY, hand_labels_of, load_hand_layout
from pipeline.core.rig.quat import rotmat_to_unitquat, rotvec_to_unitquat, unitquat_identity, unitquat_to_rotmat

from .hands import HandChain, solve_hand
from .result import SolvedTake

__all__ = ["MIN_HAND_MARKERS", "add_hands", "body_hand_markers", "hand_sides"]

MIN_HAND_MARKERS = 4
"""A hand is solved when the take has at least this many of its markers."""


def hand_sides(markers: MarkerData) -> list[str]:
    """The sides ("L", "R") with at least `MIN_HAND_MARKERS` hand labels in the take (`markers`:
    anything with the take's `labels`, e.g. the report's marker track)."""
    return [side for side in "LR" if len(hand_labels_of(markers.labels, side)) >= MIN_HAND_MARKERS]


def body_hand_markers(labels, side: str) -> dict[str, str]:
    """The body-set markers of one hand (`BODY_HAND_SITES`) that a hand solve fits at their hand
    sites: hand label -> the take's body label (`LTHBT` -> `LTHMB`), for those of the take's
    `labels` whose site's own hand marker the take does not have."""
    labels = set(labels)
    return {f"{side}{site}": f"{side}{body}" for body, site in BODY_HAND_SITES.items()
            if f"{side}{body}" in labels and f"{side}{site}" not in labels}


def _body_pose(model: BodyModel, body: SolvedTake | None, frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 52-joint local rotations (F, 52, 4) xyzw with the body's joints 0-21, its betas and
    translation (identity, zeros without a body)."""
    rotations = unitquat_identity(frames, model.joint_count)
    if body is None:
        return rotations, np.zeros(model.shape_count), np.zeros((frames, 3))
    rotations[:, :22] = body.local_rotations[:, :22]
    return rotations, np.asarray(body.betas, np.float64)[: model.shape_count], np.asarray(body.translation, np.float64)


def add_hands(markers: MarkerData, model: BodyModel, body: SolvedTake | None, *, steps: int = 200,
              network: bool = True) -> SolvedTake:
    """The take on the 52-joint `model` with its hands solved (see the module docstring): the
    finger network's poses (`hand_network.predict_fingers`, in the wrist frame of the body or of
    the back of the hand), refined by `steps` steps of the hand fit (0: the network alone).

    Raises InputError when a take of a hand alone has no hand with enough markers.
    """
    from .hand_network import HAND_WEIGHTS_PATH, predict_fingers
    from .hands import hand_rig, wrist_start

    started = time.perf_counter()
    F = markers.frame_count
    sides = hand_sides(markers)
    if body is None and not sides:
        raise InputError(f"{markers.source}: a take of hands alone needs at least {MIN_HAND_MARKERS} markers of one hand")
    rotations, betas, translation = _body_pose(model, body, F)
    rest = model.rest_joints(betas)
    aliases = {side: body_hand_markers(markers.labels, side) for side in sides}
    # the body's fit of the markers the hands take over is left out (their hand fit replaces it)
    taken = {label for side in sides for label in aliases[side].values()}
    labels, fitted, residuals = [], [], []
    if body is not None:
        keep = [k for k, label in enumerate(body.marker_labels) if label not in taken]
        labels, fitted, residuals = [body.marker_labels[k] for k in keep], [body.fitted_markers[:, keep]], [body.residuals[:, keep]]
    info_hands = {}
    for index, side in enumerate(sides):
        hand = set(hand_labels_of(markers.labels, side)) | set(aliases[side])
        layout = load_hand_layout("full", side)
        layout = layout.subset([l for l in layout.labels if l in hand])
        columns = [markers.index(aliases[side].get(l, l)) for l in layout.labels]
        observed, valid = np.asarray(markers.positions[:, columns], np.float64), markers.valid[:, columns]
        chain = HandChain.of(model, side, betas)
        wrist_id = int(chain.joints[0])
        # the body's pose so far (a hand alone: after the first hand hung the body): the wrist's
        # parents, which this hand's solve leaves as they are
        G = global_transforms(model.parents, unitquat_to_rotmat(rotations), rest)
        if body is not None:  # the wrist where the body puts it
            wrist = (G[:, wrist_id, :3, :3], G[:, wrist_id, :3, 3] + translation)
        else:  # alone: the wrist frame from the markers that move with it
            spots, weights = hand_rig(model, layout, chain, betas)
            wrist = wrist_start(chain, spots, weights, observed, valid)
        fingers = None
        if network and HAND_WEIGHTS_PATH.exists():
            fingers = predict_fingers(observed, valid, layout.labels, side, wrist[0], wrist[1])
        fit = solve_hand(observed, valid, layout, model, side, steps=steps, wrist=wrist, fit_wrist_rotation=True,
                         fit_wrist_position=body is None, fit_scale=False, betas=betas, fingers=fingers)
        if body is None and index == 0:
            # a hand alone: the body in its rest pose hangs from the wrist (root turned with it)
            rotations[:, 0] = rotmat_to_unitquat(fit.wrist_rotation)
            translation = fit.wrist_position - rest[0] - np.einsum("fij,j->fi", fit.wrist_rotation, rest[wrist_id] - rest[0])
        else:  # the wrist's world rotation -> its rotation relative to the elbow's
            parent = int(model.parents[wrist_id])
            local = np.einsum("fji,fjk->fik", G[:, parent, :3, :3], fit.wrist_rotation)
            rotations[:, wrist_id] = rotmat_to_unitquat(local)
        rotations[:, chain.joints[1:]] = rotvec_to_unitquat(fit.finger_rotvec)
        labels += [aliases[side].get(l, l) for l in layout.labels]
        fitted.append(fit.fitted)
        residuals.append(np.where(valid, fit.residual_mm / 1000.0, np.nan))
        info_hands[side] = {"markers": len(layout.labels), "residual_median_mm": float(np.nanmedian(fit.residual_mm)),
                            "offset_max_mm": float(1000.0 * np.linalg.norm(fit.offsets, axis=1).max())}
    base = body if body is not None else SolvedTake(
        betas=betas, local_rotations=rotations, translation=translation, fps=markers.fps,
        frame_numbers=markers.frame_numbers, marker_labels=(), fitted_markers=np.zeros((F, 0, 3)),
        residuals=np.zeros((F, 0)), flags=np.zeros(F, np.int32), info={"marker_set": HANDS_ONLY})
    info = dict(base.info)
    info["hands"] = info_hands | {"seconds": round(time.perf_counter() - started, 3)}
    return dataclasses.replace(
        base, betas=betas, local_rotations=rotations, translation=translation, marker_labels=tuple(labels),
        fitted_markers=np.concatenate(fitted, axis=1), residuals=np.concatenate(residuals, axis=1), info=info)
