"""Helpers of the Warp kernel tests: tolerances, comparisons, synthetic bodies, random poses."""

from __future__ import annotations

import math

import numpy as np
import torch

from pipeline.core.body import SMPL_JOINT_NAMES, SMPL_PARENTS, BodyModel

RELATIVE_TOLERANCE = {torch.float32: 1e-4, torch.float64: 1e-9}
"""Largest accepted max|warp - reference| / max|reference| (the issue asks <= 1e-4 / <= 1e-5; float64
is held tighter so that a silent float32 round trip would fail)."""

DTYPES = (torch.float32, torch.float64)
BATCH_SIZES = (1, 257)

# Largest rotation angle [deg] per joint for "poses within joint limits": about the size of the
# anatomical ranges (elbows and knees bend further than they twist, but a random axis is used).
POSE_LIMITS_DEG = {
    "pelvis": 180, "left_hip": 60, "right_hip": 60, "spine1": 30, "left_knee": 90, "right_knee": 90,
    "spine2": 30, "left_ankle": 30, "right_ankle": 30, "spine3": 30, "left_foot": 20, "right_foot": 20,
    "neck": 40, "left_collar": 20, "right_collar": 20, "head": 40, "left_shoulder": 90,
    "right_shoulder": 90, "left_elbow": 90, "right_elbow": 90, "left_wrist": 60, "right_wrist": 60,
    "left_hand": 30, "right_hand": 30,
}  # fmt: skip


def assert_close(actual: torch.Tensor, expected: torch.Tensor, dtype: torch.dtype | None = None, what: str = "") -> None:
    """Fail unless `actual` is finite and within the relative tolerance of its dtype of `expected`."""
    dtype = dtype or actual.dtype
    assert actual.shape == expected.shape, f"{what}: shape {tuple(actual.shape)} != {tuple(expected.shape)}"
    assert torch.isfinite(actual).all(), f"{what}: non-finite entries (unwritten outputs?)"
    scale = max(float(expected.abs().max()), 1e-12) if expected.numel() else 1.0
    error = float((actual.double() - expected.double()).abs().max()) if actual.numel() else 0.0
    assert error <= RELATIVE_TOLERANCE[dtype] * scale, f"{what}: relative error {error / scale:.3g} > {RELATIVE_TOLERANCE[dtype]:g}"


def make_synthetic_model(vertex_count: int = 300, *, pose_correctives: bool = False, seed: int = 0) -> BodyModel:
    """A random SMPL-layout body: joints on a tree, vertices near joints, sparse normalised weights."""
    rng = np.random.default_rng(seed)
    J = len(SMPL_PARENTS)
    joints = np.zeros((J, 3))
    for j in range(1, J):
        joints[j] = joints[SMPL_PARENTS[j]] + rng.normal(scale=0.15, size=3)
    owner = rng.integers(0, J, size=vertex_count)
    v_template = joints[owner] + rng.normal(scale=0.05, size=(vertex_count, 3))
    weights = np.zeros((vertex_count, J))
    for v in range(vertex_count):
        influences = {int(owner[v]), max(0, SMPL_PARENTS[owner[v]])} | set(rng.integers(0, J, size=rng.integers(0, 4)).tolist())
        for j in influences:
            weights[v, j] = rng.uniform(0.1, 1.0)
    weights /= weights.sum(axis=1, keepdims=True)
    J_regressor = np.zeros((J, vertex_count))
    for j in range(J):
        ids = rng.choice(vertex_count, size=8, replace=False)
        J_regressor[j, ids] = rng.uniform(0.5, 1.0, size=8)
    J_regressor /= J_regressor.sum(axis=1, keepdims=True)
    posedirs = rng.normal(scale=0.002, size=(vertex_count, 3, 9 * (J - 1))) if pose_correctives else np.zeros((vertex_count, 3, 0))
    faces = np.stack([rng.choice(vertex_count, size=3, replace=False) for _ in range(2 * vertex_count)])
    return BodyModel(
        v_template=v_template,
        shapedirs=rng.normal(scale=0.01, size=(vertex_count, 3, 10)),
        posedirs=posedirs,
        J_regressor=J_regressor,
        weights=weights,
        parents=np.asarray(SMPL_PARENTS, dtype=np.int64),
        faces=faces,
        joint_names=SMPL_JOINT_NAMES,
        name="synthetic",
        source="tests/warp_kernels/conftest.py",
    )


def random_pose(
    frame_count: int, *, kind: str = "random", dtype: torch.dtype = torch.float64, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Local unit quaternions (N, 24, 4) xyzw.

    kind: "random" (uniform axis, angle up to pi), "identity", "extreme" (every joint turned by
    pi about a random axis: w = 0) or "limits" (angles within `POSE_LIMITS_DEG`).
    """
    from warp_kernels import random_unitquat, rotvec_to_unitquat

    J = len(SMPL_PARENTS)
    if kind == "identity":
        q = torch.zeros(frame_count, J, 4, dtype=torch.float64)
        q[..., 3] = 1
        return q.to(dtype)
    if kind == "random":
        return random_unitquat((frame_count, J), dtype=dtype, generator=generator)
    axis = torch.randn(frame_count, J, 3, dtype=torch.float64, generator=generator)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    if kind == "extreme":
        return torch.cat([axis, torch.zeros(frame_count, J, 1, dtype=torch.float64)], dim=-1).to(dtype)
    assert kind == "limits", kind
    limits = torch.tensor([POSE_LIMITS_DEG[name] for name in SMPL_JOINT_NAMES], dtype=torch.float64) * math.pi / 180
    angle = torch.rand(frame_count, J, 1, dtype=torch.float64, generator=generator) * limits[:, None]
    return rotvec_to_unitquat(axis * angle).to(dtype)
