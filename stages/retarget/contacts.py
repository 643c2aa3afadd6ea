"""Foot contacts: detection on the source, two-bone IK pinning on the target, a skating metric.

A foot is planted while its ankle is near its lowest level of the take and nearly still (both on
the source motion, whose feet touched a real floor). On the target, each planted stretch pins the
ankle to the mean of its horizontal positions over the stretch (height kept per frame); hip and
knee are rotated analytically (two-bone IK in the leg's current bending plane) and the ankle keeps
its world orientation, so the toes stay as they were. Pins blend in and out over a few frames.
Skating = mean horizontal ankle displacement per frame [mm] over frames planted on the source.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.config import RetargetConfig
from pipeline.core.rig.mapping import JointMapping
from pipeline.core.rig.motion import SkeletalMotion, world_to_local_rotations
from pipeline.core.rig.quat import unitquat_from_two_vectors, unitquat_multiply, unitquat_conjugate, unitquat_rotate

__all__ = ["ContactOptions", "detect_contacts", "foot_skating", "pin_feet", "SIDES"]

SIDES = ("left", "right")


@dataclass(frozen=True, kw_only=True)
class ContactOptions:
    """Contact detection and pinning settings.

    Attributes:
        height: an ankle within this height [m] of its lowest level (2nd percentile) can be planted.
        speed: ... and moving slower than this [m/s].
        min_duration: shorter planted stretches [s] are ignored.
        blend: pins fade in and out over this long [s] outside each stretch.
    """

    height: float = RetargetConfig().contact_height
    speed: float = RetargetConfig().contact_speed
    min_duration: float = 0.05
    blend: float = 0.05


def _ankle(mapping: JointMapping, side: str) -> int | None:
    return mapping.joint(f"{side}_ankle")


def detect_contacts(motion: SkeletalMotion, mapping: JointMapping, options: ContactOptions = ContactOptions()) -> dict[str, np.ndarray]:
    """Planted frames per side: {"left": (F,) bool, "right": (F,) bool} (sides without an ankle omitted)."""
    positions = motion.world_positions()
    F = motion.frame_count
    out: dict[str, np.ndarray] = {}
    min_frames = max(1, int(round(options.min_duration * motion.fps)))
    for side in SIDES:
        j = _ankle(mapping, side)
        if j is None or F < 2:
            continue
        p = positions[:, j]
        height = p[:, 1] - np.percentile(p[:, 1], 2.0)
        velocity = np.gradient(p, axis=0) * motion.fps
        speed = np.linalg.norm(velocity, axis=1)
        planted = (height < options.height) & (speed < options.speed)
        out[side] = _drop_short(planted, min_frames)
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    padded = np.concatenate(([False], mask, [False]))
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2], edges[1::2]))


def _drop_short(mask: np.ndarray, min_frames: int) -> np.ndarray:
    out = np.zeros_like(mask)
    for a, b in _runs(mask):
        if b - a >= min_frames:
            out[a:b] = True
    return out


def foot_skating(motion: SkeletalMotion, mapping: JointMapping, contacts: dict[str, np.ndarray]) -> float:
    """Mean horizontal ankle displacement [mm per frame] over consecutive planted frames (nan if none)."""
    positions = motion.world_positions()
    steps = []
    for side, planted in contacts.items():
        j = _ankle(mapping, side)
        if j is None:
            continue
        both = planted[1:] & planted[:-1]
        d = positions[1:, j] - positions[:-1, j]
        steps.append(np.hypot(d[:, 0], d[:, 2])[both])
    steps = np.concatenate(steps) if steps else np.zeros(0)
    return float(steps.mean() * 1000.0) if steps.size else float("nan")


def _goals(ankle: np.ndarray, planted: np.ndarray, blend_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Pinned ankle goals (F, 3) and their weights (F,) in [0, 1]."""
    F = len(ankle)
    goal = ankle.copy()
    weight = np.zeros(F)
    for a, b in _runs(planted):
        pin = ankle[a:b].mean(axis=0)
        lo, hi = max(0, a - blend_frames), min(F, b + blend_frames)
        for f in range(lo, hi):
            if a <= f < b:
                w = 1.0
            else:
                distance = a - f if f < a else f - b + 1
                w = 0.5 * (1.0 + np.cos(np.pi * distance / (blend_frames + 1)))
            if w > weight[f]:
                weight[f] = w
                goal[f, 0], goal[f, 2] = pin[0], pin[2]
    return goal, weight


def _rotate_subtree(mask: np.ndarray, frames: np.ndarray, pivot: np.ndarray, delta: np.ndarray, W: np.ndarray, P: np.ndarray) -> None:
    """Rotate joints in `mask` by `delta` (n, 4) about `pivot` (n, 3) at `frames`, in place."""
    idx = np.ix_(frames, mask)
    W[idx] = unitquat_multiply(delta[:, None], W[idx])
    P[idx] = pivot[:, None] + unitquat_rotate(delta[:, None], P[idx] - pivot[:, None])


def pin_feet(
    motion: SkeletalMotion,
    mapping: JointMapping,
    contacts: dict[str, np.ndarray],
    options: ContactOptions = ContactOptions(),
) -> SkeletalMotion:
    """`motion` (a target) with its ankles pinned where `contacts` (from the source) say planted."""
    skeleton = motion.skeleton
    W, P = motion.world()
    blend_frames = max(1, int(round(options.blend * motion.fps)))
    changed = False
    for side, planted in contacts.items():
        hip, knee, ankle = (mapping.joint(f"{side}_{n}") for n in ("hip", "knee", "ankle"))
        if None in (hip, knee, ankle) or not planted.any():
            continue
        goal, weight = _goals(P[:, ankle], planted, blend_frames)
        frames = np.flatnonzero(weight > 0)
        H, K, A = P[frames, hip], P[frames, knee], P[frames, ankle]
        T = A + weight[frames, None] * (goal[frames] - A)
        ankle_rot = W[frames, ankle].copy()
        a = np.linalg.norm(K - H, axis=1)
        b = np.linalg.norm(A - K, axis=1)
        HT = T - H
        d = np.linalg.norm(HT, axis=1)
        d_clamped = np.clip(d, np.abs(a - b) + 1e-6, a + b - 1e-6)
        u = HT / np.maximum(d, 1e-12)[:, None]
        T = H + u * d_clamped[:, None]
        # Bending plane: the knee's current offset from the hip-goal line (else the hip's forward axis).
        HK = K - H
        pole = HK - np.sum(HK * u, axis=1, keepdims=True) * u
        fallback = unitquat_rotate(W[frames, hip], np.array([0.0, 0.0, 1.0]))
        fallback -= np.sum(fallback * u, axis=1, keepdims=True) * u
        small = np.linalg.norm(pole, axis=1) < 1e-4
        pole[small] = fallback[small]
        pole /= np.maximum(np.linalg.norm(pole, axis=1, keepdims=True), 1e-12)
        x = (a**2 - b**2 + d_clamped**2) / (2.0 * d_clamped)
        y = np.sqrt(np.maximum(a**2 - x**2, 0.0))
        K_new = H + u * x[:, None] + pole * y[:, None]

        hip_mask = skeleton.descendants_mask(hip)
        knee_mask = skeleton.descendants_mask(knee)
        ankle_mask = skeleton.descendants_mask(ankle)
        _rotate_subtree(hip_mask, frames, H, unitquat_from_two_vectors(K - H, K_new - H), W, P)
        _rotate_subtree(knee_mask, frames, K_new, unitquat_from_two_vectors(P[frames, ankle] - K_new, T - K_new), W, P)
        restore = unitquat_multiply(ankle_rot, unitquat_conjugate(W[frames, ankle]))
        _rotate_subtree(ankle_mask, frames, P[frames, ankle], restore, W, P)
        changed = True
    if not changed:
        return motion
    return motion.replace(local_rotations=world_to_local_rotations(motion.parents, W))
