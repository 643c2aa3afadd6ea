"""How each marker slides over the body as the joints around it bend, fitted per take.

A marker stuck on the skin does not move rigidly with the bone under it: the skin over the
acromion slides when the arm rises, the sternum and back markers fold when the trunk curls or
arches. The body model has no pose-dependent correctives (plain linear blend skinning), and one
attachment spot per marker and take (`attachments`) cannot follow either, so what the refinement
leaves is largely systematic with the pose. Linear offsets learnt on the first half of a refined
take (every marker, on the rotations of its bone's joint, the parent and the children) take the
second half's residual p95 from 18.1 to 10.0 mm on pig_tennis_serve, 10.3 -> 6.6 on qualisys,
12.1 -> 10.4 on cmu_02_05.

The model (our own; the idea is that of the pose-dependent soft-tissue terms of body models): a
marker's slide from its attached point, in the frame of its dominant joint (the joint its layout
patch is mostly skinned to), is a linear function of the local rotations (R - I and R R - I,
9 numbers each: `HARMONICS`) of that joint's children and grandchildren: the bends at the far end of its bone and the next
ones (the trunk's skin moves with the arms as well as with the collars: with the grandchildren,
refine 400, pig_tennis_serve's p95 went from 13.0 to 11.1 mm). A pelvis marker slides with the
hips' and the lower spine's bends alone, a thigh marker with the knee's
(`CHILDREN_ONLY_JOINTS`). The bone's own rotation is not a feature: the fit would trade the
bone's turn against the slide (with it and the parent's, the refined knees turned 29-89 mm from
the body's knee joints, 5-27 without). Fitted per take by ridge
regression on the residual vectors, with the features centred over the take so that the slides
average to zero (the constant part stays the attachment's: the calibrated spot), each clamped to
`MAX_SLIDE`. Markers on the shanks and feet do not slide (`FIXED_JOINTS`). The solve
(`inference.solve_take`, `[solve] skin_sliding`) fits the slides on its poses so far and takes
them off the markers before the later alignment passes and every refinement round, so the poses
are not dragged by them, and the fitted markers it returns carry them.

Shapes: F frames, M markers, J joints, K = `MAX_FEATURE_JOINTS`, P = 9 `HARMONICS` K features.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CHILDREN_ONLY_JOINTS",
    "FIXED_JOINTS",
    "HARMONICS",
    "MAX_FEATURE_JOINTS",
    "MAX_SLIDE",
    "RIDGE",
    "MarkerSlides",
    "dominant_joints",
    "feature_joints",
    "fit_marker_slides",
    "slide_depths",
    "sliding_markers",
]

MAX_FEATURE_JOINTS = 6
"""Joints whose rotations explain a marker's slide: the children and grandchildren of its dominant
joint (the upper spine joint has six: the neck, the collars, the head and the shoulders; an
SMPL-H wrist keeps its first six finger joints)."""

FIXED_JOINTS = ("left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot")
"""Markers whose dominant joint is one of these do not slide: the shank and foot markers hold the
shank's frame, and so where the knee is. With the shank markers sliding too, the solved thigh
turned with the knee (the functional knee check, refine 400: cmu_85_02 9.0 -> 18.1 mm)."""

CHILDREN_ONLY_JOINTS = ("pelvis", "left_hip", "right_hip")
"""Markers whose dominant joint is one of these (the pelvis markers; the thigh and knee markers)
slide with the bends of its children only: the hips' and the lower spine's, the knee's. The skin
over the thigh and the knee moves as the knee bends, the skin over the iliac spines as the hips
do, most in a deep bend (cmu_85_02's flip: its thigh and knee markers made 60 % of the refined
residuals above the p95). With the grandchildren's bends as well, the solved thighs turned with
the feet (knee check, refine 400: cmu_basketball_dribble_shoot 6.3 -> 20.5 mm, qualisys 26.9 ->
36.9; children only: 5.0, 28.4)."""

MAX_SLIDE = 0.03
"""The largest slide of a marker from its attached point [m]: skin over muscle moves up to 2-3 cm
against the bone in fast motion; a larger residual is a pose error, not a slide."""


HARMONICS = 2
"""Features per feature joint: R - I and R R - I (9 numbers each). For a turn by an angle t about
an axis n, R - I = sin t [n] + (1 - cos t) [n]^2 and R R - I the same of 2 t: a slide may follow
the bend's angle along two terms of a Fourier series, not one, so that it can rise and fall
again over a deep bend (the knee in cmu_85_02's flip). With the second term, refine 400 median /
p95 mm: cmu_85_02 4.10 / 14.7 -> 3.93 / 13.5, qualisys 1.96 / 7.4 -> 1.87 / 7.5 (knee check
28.9 -> 18.3 mm), cmu_02_05 2.21 / 7.1 -> 2.14 / 6.9; on synthetic takes (markers that do not
slide) the refined vertex error moves 16.47 -> 16.49 mm."""

RIDGE = 0.1
"""The solve's ridge. On synthetic takes of held-out subjects (markers that do not slide, five
motions of CMU subjects 2 and 131, 67 markers) the slides can only fit pose errors, and the solved
body's mean vertex error (feed-forward / refine 400, tau 0) goes from 17.32 / 16.41 mm without
slides to 17.71 / 16.51 with ridge 0.01, 17.49 / 16.55 with 0.1, 17.44 / 16.47 with 1.0; the real
takes' gains at 0.1 are those of 0.01 (pig_tennis_serve refine 400 p95 13.0 against 12.7 mm), at
1.0 smaller (13.6)."""


def dominant_joints(skin_indices: np.ndarray, skin_weights: np.ndarray) -> np.ndarray:
    """(M,) the joint with the largest skin weight of each marker's spot ((M, K) indices and weights)."""
    return np.take_along_axis(np.asarray(skin_indices), np.argmax(np.asarray(skin_weights), axis=1)[:, None], axis=1)[:, 0].astype(np.int64)


def sliding_markers(joint_names, dominant: np.ndarray) -> np.ndarray:
    """(M,) bool: the markers that may slide (dominant joint (M,) not one of `FIXED_JOINTS`)."""
    return np.array([joint_names[j] not in FIXED_JOINTS for j in dominant], dtype=bool)


def slide_depths(joint_names, dominant: np.ndarray) -> np.ndarray:
    """(M,) how many generations below each marker's dominant joint (M,) its slide follows: 1 for
    the markers of `CHILDREN_ONLY_JOINTS`, 2 (children and grandchildren) for the others."""
    return np.array([1 if joint_names[j] in CHILDREN_ONLY_JOINTS else 2 for j in dominant], dtype=np.int64)


def feature_joints(parents: np.ndarray, dominant: np.ndarray, depths: np.ndarray | None = None) -> np.ndarray:
    """(M, MAX_FEATURE_JOINTS) the joints whose rotations slide each marker's skin, -1 padded: the
    children of its dominant joint (the bends at the far end of its bone) and, where its depth
    (M,) (`slide_depths`; default 2 for every marker) is 2, their children."""
    parents = np.asarray(parents)
    out = np.full((len(dominant), MAX_FEATURE_JOINTS), -1, dtype=np.int64)
    for m, j in enumerate(dominant):
        children = [int(c) for c in np.flatnonzero(parents == j)]
        grandchildren = [int(g) for c in children for g in np.flatnonzero(parents == c)] if depths is None or depths[m] > 1 else []
        near = (children + grandchildren)[:MAX_FEATURE_JOINTS]
        out[m, : len(near)] = near
    return out


def _bends(rotmats: np.ndarray) -> np.ndarray:
    """(F, J, 9 H) of every local rotation R (F, J, 3, 3): R - I, R R - I, ... (`HARMONICS` = H
    powers, 9 numbers each)."""
    F = rotmats.shape[0]
    powers = [rotmats]
    for _ in range(1, HARMONICS):
        powers.append(powers[-1] @ rotmats)
    return np.concatenate([(R - np.eye(3)).reshape(F, -1, 9) for R in powers], axis=-1)


def _features(rotmats: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(F, M, P) the bends (`_bends`) of each marker's feature joints (M, K), zero for the padding."""
    bend = _bends(rotmats)
    bend = np.concatenate([bend, np.zeros((bend.shape[0], 1, bend.shape[-1]))], axis=1)  # index -1: the zero padding
    return bend[:, joints].reshape(bend.shape[0], joints.shape[0], -1)


@dataclass(frozen=True)
class MarkerSlides:
    """A take's fitted slides: per marker its frame joint (M,), feature joints (M, K), the
    features' take mean (M, P) and the ridge weights (M, P, 3) into the joint frame [m]."""

    dominant: np.ndarray
    joints: np.ndarray
    mean: np.ndarray
    weights: np.ndarray

    def offsets(self, rotmats: np.ndarray, global_rotations: np.ndarray) -> np.ndarray:
        """(F, M, 3) each marker's slide in the world [m] for local rotations (F, J, 3, 3) and
        global joint rotations (F, J, 3, 3) of the same poses."""
        # joint by joint, not through the (F, M, P) features: a tenth of a long take's solve otherwise
        bend = _bends(rotmats)
        block = bend.shape[-1]  # one feature joint's share of the P features
        local = np.zeros((rotmats.shape[0], self.joints.shape[0], 3))
        for m, joints in enumerate(self.joints):
            for k, j in enumerate(joints):
                if j >= 0:  # the padding's features are zero
                    local[:, m] += bend[:, j] @ self.weights[m, k * block : (k + 1) * block]
        local -= np.einsum("mp,mpc->mc", self.mean, self.weights)[None]
        world = np.einsum("fmab,fmb->fma", global_rotations[:, self.dominant], local)
        size = np.linalg.norm(world, axis=-1, keepdims=True)
        return world * np.minimum(1.0, MAX_SLIDE / np.maximum(size, 1e-12))


def fit_marker_slides(
    parents: np.ndarray,
    dominant: np.ndarray,
    rotmats: np.ndarray,
    global_rotations: np.ndarray,
    residual_vectors: np.ndarray,
    valid: np.ndarray,
    *,
    ridge: float = RIDGE,
    min_frames: int = 30,
    max_frames: int = 2000,
    depths: np.ndarray | None = None,
) -> MarkerSlides:
    """Fit every marker's slide to a solved take.

    Args:
        parents: (J,) the skeleton; dominant: (M,) each marker's frame joint (`dominant_joints`).
        rotmats, global_rotations: (F, J, 3, 3) local and global joint rotations of the solve.
        residual_vectors: (F, M, 3) observed minus fitted marker [m]; valid: (F, M) where observed.
        ridge: the regularisation, per frame of a marker and relative to the features' mean
            variance (larger = smaller slides; the solve's choice is discussed at `RIDGE`).
        min_frames: markers seen in fewer frames get no slide (zero weights).
        max_frames: a longer take is fitted on every k-th frame, at most this many (108 weights a
            marker need no more; the fit was a sixth of a 5,000-frame feed-forward solve).
        depths: (M,) the generations each marker's slide follows (`slide_depths`; default 2).
    """
    joints = feature_joints(parents, dominant, depths)
    stride = max(1, -(-rotmats.shape[0] // max_frames))
    rotmats, global_rotations = rotmats[::stride], global_rotations[::stride]
    residual_vectors, valid = residual_vectors[::stride], valid[::stride]
    min_frames = -(-min_frames // stride)
    X = _features(rotmats, joints)  # (F, M, P)
    w = np.asarray(valid, dtype=np.float64)  # (F, M)
    n = w.sum(0)
    mean = np.einsum("fm,fmp->mp", w, X) / np.maximum(n, 1.0)[:, None]
    Xc = (X - mean) * w[..., None]
    local = np.einsum("fmba,fmb->fma", global_rotations[:, dominant], np.nan_to_num(residual_vectors)) * w[..., None]
    # per marker X^T X and X^T y as batched matrix products (BLAS: 10x an einsum's speed)
    XcT = Xc.transpose(1, 2, 0)  # (M, P, F)
    gram = XcT @ Xc.transpose(1, 0, 2)
    P = X.shape[-1]
    scale = np.trace(gram, axis1=1, axis2=2) / P  # the features' mean variance x frames
    gram = gram + (ridge * np.maximum(scale, 1e-9))[:, None, None] * np.eye(P)
    weights = np.linalg.solve(gram, XcT @ local.transpose(1, 0, 2))
    weights[n < min_frames] = 0.0
    return MarkerSlides(dominant=np.asarray(dominant, np.int64), joints=joints, mean=mean, weights=weights)
