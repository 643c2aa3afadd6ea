"""Synthetic markers in the paper's SURREAL protocol (Sec. 4.2), on our body model.

A sample is a random body: shape coefficients from the model's unit-variance distribution
(clipped), a pose from BVH motions mapped onto the 24 SMPL joints (`pipeline.core.rig`) or drawn inside
the anatomical joint limits (`limits.sample_limited_rotmats`), a random heading (and for sampled
poses a small tilt) and position. For every marker of the sample's marker set a random point is
drawn on its patch (uniform over the area of the patch's triangles) on the posed mesh and pushed
along that triangle's normal by a random 8-10 mm. Markers can then be dropped at rate tau.

Marker sets are masks over the layout the network reads (the 89-label superset): a sample carries
only its set's labels (e.g. the 41 CMU labels), the rest is invalid like a missing marker.
The masks themselves (`standard_set_masks`, the 67-label `EVAL_LABELS_MOSH67`) are in `layouts.py`.

The poses of held-out motions must never reach training: `PosePool` keeps the name of every
motion it holds and `SyntheticGenerator` refuses pools that overlap the held-out list it is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.core.body.forward import rotvec_to_rotmat

from .attachments import placement_triangles
from .body import SolveBody, forward_kinematics, skin_points
from .limits import JointLimits, sample_limited_rotmats

__all__ = [
    "HELD_OUT_MOTIONS",
    "HELD_OUT_SUBJECTS",
    "held_out_reason",
    "PosePool",
    "SyntheticBatch",
    "SyntheticGenerator",
]

HELD_OUT_SUBJECTS: tuple[str, ...] = ("2", "131")
"""CMU subjects whose motions are kept for evaluation (never trained on): subject 2's walk, run,
jump, combat and everyday motions in the corpus (and the real take cmu_02_05) and subject 131's
three BVH motions. Whole subjects, not trials: another trial of the same person is no test."""

HELD_OUT_MOTIONS: tuple[str, ...] = ("cmu_131_03",)
"""Motions kept for evaluation by name (the synthetic tables' historical motion; its subject is
held out too)."""


def held_out_reason(path: str | Path) -> str | None:
    """Why a motion or take file is kept for evaluation ("motion X", "subject S"), or None."""
    from pipeline.core.rig.corpus import motion_name, motion_subject

    name = motion_name(path)  # a take's file stem too
    if name in HELD_OUT_MOTIONS:
        return f"motion {name}"
    subject = motion_subject(path)
    return f"subject {subject}" if subject in HELD_OUT_SUBJECTS else None


@dataclass(frozen=True)
class PosePool:
    """Local joint rotations of BVH motions or solved takes on the body.

    Attributes:
        quats: (P, J, 4) xyzw local rotations (root = the motion's world orientation).
        names: the motions they came from.
        subjects: the subject of each motion ("" where unknown), as long as `names` or empty.
    """

    quats: np.ndarray
    names: tuple[str, ...]
    subjects: tuple[str, ...] = ()

    @classmethod
    def from_bvh(cls, paths: Sequence[str | Path], model, *, fps: float = 30.0, log=None) -> PosePool:
        """Read BVH files (`.bvh` / `.bvh.gz`), map them onto the body's joints, resample to `fps`;
        the synthetic rest frames some corpora start with are left out (`corpus.leading_rest_frames`)."""
        from pipeline.core.rig.corpus import motion_name, motion_subject
        from pipeline.core.rig.smpl_from_bvh import bvh_to_body_motion

        quats, names, subjects = [], [], []
        for path in paths:
            motion = bvh_to_body_motion(path, model, fps=fps, drop_rest_frames=True)
            quats.append(motion.local_rotations)
            names.append(motion_name(path))
            subjects.append(motion_subject(path) or "")
            if log is not None:
                log(f"bvh {names[-1]} (subject {subjects[-1] or '?'}): {motion.frame_count} poses")
        return cls(np.concatenate(quats).astype(np.float64), tuple(names), tuple(subjects))

    @classmethod
    def from_takes(cls, paths: Sequence[str | Path], config=None, *, fps: float = 30.0, log=None) -> PosePool:
        """Solve real takes (the `[solve]` settings: the shipped network and its closed-form
        alignment) and keep their poses at `fps`; frames the solver flags are left out.

        For users who train on the poses of their own captures (the two shared training BVHs give
        561 poses at 30 fps, three shared C3D takes 3,081 more; on the synthetic protocol's
        held-out motion, a third trial of the BVHs' subject, those other motions did not help:
        stages/solve/RECIPE.md).
        """
        from pipeline.core.config import load_config

        from .data import load_take
        from .inference import solve_markers
        from .weights import load_weights_cached

        config = config or load_config()
        _, info = load_weights_cached(config.solve.weights, config.body.model)
        quats, names = [], []
        for path in paths:
            markers, mapped = load_take(path, info.labels, config)
            result = solve_markers(markers, config)
            times = np.arange(int(np.floor(result.frame_count / result.fps * fps)) + 1) / fps
            picks = np.unique(np.minimum(np.round(times * result.fps).astype(int), result.frame_count - 1))
            picks = picks[result.flags[picks] == 0]
            quats.append(result.local_rotations[picks])
            names.append(mapped.name)
            if log is not None:
                log(f"pose take {names[-1]}: {len(picks)} poses ({result.info.get('weights', '')})")
        return cls(np.concatenate(quats).astype(np.float64), tuple(names))

    def __add__(self, other: PosePool) -> PosePool:
        subjects = (self.subjects or ("",) * len(self.names)) + (other.subjects or ("",) * len(other.names))
        return PosePool(np.concatenate([self.quats, other.quats]), self.names + other.names, subjects)

    @property
    def pose_count(self) -> int:
        return int(self.quats.shape[0])


@dataclass
class SyntheticBatch:
    """N synthetic frames with their ground truth.

    Attributes:
        markers: (N, M, 3) marker positions [m] (0 where not valid).
        valid: (N, M) bool: the sample's marker set after drops.
        betas: (N, B); rotmats: (N, J, 3, 3) local rotations; trans: (N, 3) SMPL trans [m].
        joints: (N, J, 3) posed joints [m].
    """

    markers: torch.Tensor
    valid: torch.Tensor
    betas: torch.Tensor
    rotmats: torch.Tensor
    trans: torch.Tensor
    joints: torch.Tensor

    def __len__(self) -> int:
        return int(self.markers.shape[0])

    def subset(self, index) -> SyntheticBatch:
        return SyntheticBatch(*(getattr(self, f)[index] for f in ("markers", "valid", "betas", "rotmats", "trans", "joints")))


POSE_NOISE = 0.15
"""Default standard deviation [rad] per axis of the rotation noise `augment_poses` gives every non-root
joint of a BVH pose (about 8.6 degrees)."""


def mirrored_poses(rotmats: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
    """(N, J, 3, 3) local rotations of the left-right mirror image of each pose (N, J, 3, 3): left
    and right joints swapped, each rotation reflected in the body's sagittal plane (x -> -x, the
    rest pose is symmetric about it)."""
    from pipeline.core.body import mirror_joint_name

    names = list(joint_names)
    swap = [names.index(mirror_joint_name(n)) for n in names]
    S = np.diag([-1.0, 1.0, 1.0])
    return S @ rotmats[:, swap] @ S


class SyntheticGenerator:
    """Random bodies with markers on their patches (see the module docstring).

    Args:
        body: the SolveBody of the layout the network reads.
        limits: joint limits of the body (for limit-sampled poses).
        pose_pool: BVH poses, or None (limit-sampled poses only).
        held_out: motion names or subjects that must not be in `pose_pool` (training generators).
        bvh_share: share of samples whose pose comes from the pool.
        set_masks: marker sets to draw from (name -> (M,) bool); one is picked per sample.
        shape_std, shape_clip: betas ~ N(0, shape_std) clipped to +-shape_clip.
        offset_range: marker distance from the skin [m] (the paper's 8-10 mm).
        augment_poses: every BVH pose is mirrored left-right half the time and each of its joints
            turned by `pose_noise` noise (a few motions cover more of the poses users record).
        pose_noise: standard deviation [rad] per axis of that noise (default `POSE_NOISE`).
        placement_radius: markers are drawn anywhere on the skin within this distance [m] of
            their patch's centre (`attachments.placement_triangles`: real subjects wear them a few
            cm off the layout's spot), or on the patch itself (None).
    """

    def __init__(
        self,
        body: SolveBody,
        limits: JointLimits,
        *,
        pose_pool: PosePool | None = None,
        held_out: Sequence[str] = (),
        bvh_share: float = 0.5,
        set_masks: dict[str, np.ndarray] | None = None,
        shape_std: float = 1.0,
        shape_clip: float = 3.0,
        offset_range: tuple[float, float] = (0.008, 0.010),
        augment_poses: bool = False,
        pose_noise: float = POSE_NOISE,
        placement_radius: float | None = None,
    ):
        if pose_pool is not None:
            overlap = (set(pose_pool.names) | set(pose_pool.subjects)) & set(held_out)
            if overlap:
                raise ValueError(f"held-out motions or subjects {sorted(overlap)} are in the training pose pool")
        self.body = body
        self.limits = limits
        self.pose_pool = pose_pool
        self.bvh_share = bvh_share if pose_pool is not None else 0.0
        masks = set_masks or {"all": np.ones(body.marker_count, dtype=bool)}
        self.set_names = tuple(masks)
        self.set_masks = torch.as_tensor(np.stack([masks[n] for n in self.set_names]))
        self.shape_std = shape_std
        self.shape_clip = shape_clip
        self.offset_range = offset_range
        self.augment_poses = augment_poses
        self.pose_noise = float(pose_noise)
        self.placement_radius = placement_radius
        self._build_triangles()

    def _build_triangles(self) -> None:
        """Per marker: the triangles it may sit on and their area-proportional probabilities."""
        model = self.body.model
        tri_lists, prob_lists = [], []
        for tris in placement_triangles(model, self.body.layout, self.placement_radius):
            v = model.v_template[tris]
            area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
            tri_lists.append(tris)
            prob_lists.append(area / area.sum())
        width = max(t.shape[0] for t in tri_lists)
        M = len(tri_lists)
        self._tris = np.zeros((M, width, 3), dtype=np.int64)
        self._cdf = np.ones((M, width))
        for m, (tris, prob) in enumerate(zip(tri_lists, prob_lists)):
            self._tris[m, : len(tris)] = tris
            self._cdf[m, : len(tris)] = np.cumsum(prob)
        self._cdf[:, -1] = 1.0
        tri_vertices = np.unique(self._tris)
        self._tri_vertex_ids = torch.as_tensor(tri_vertices)
        self._tri_local = torch.as_tensor(np.searchsorted(tri_vertices, self._tris))  # (M, W, 3)
        skin_idx, skin_w = model.skin_top_k(8)
        self._tri_skin_idx = torch.as_tensor(skin_idx[tri_vertices], dtype=torch.int32)
        self._tri_skin_w = torch.as_tensor(skin_w[tri_vertices], dtype=torch.float32)
        self._tri_rest = torch.as_tensor(model.v_template[tri_vertices], dtype=torch.float32)
        self._tri_dirs = torch.as_tensor(model.shapedirs[tri_vertices].transpose(0, 2, 1), dtype=torch.float32)

    # -- sampling ------------------------------------------------------------------------------

    def sample_poses(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, J, 3, 3) local rotations: BVH poses with a random heading, or limit-sampled."""
        from pipeline.core.rig.quat import unitquat_to_rotmat

        from_pool = rng.random(count) < self.bvh_share
        R = sample_limited_rotmats(self.limits, count, rng)
        # Sampled poses: a random heading and a tilt of up to ~15 degrees.
        tilt_axis = np.concatenate([rng.normal(size=(count, 1)), np.zeros((count, 1)), rng.normal(size=(count, 1))], 1)
        tilt_axis /= np.linalg.norm(tilt_axis, axis=1, keepdims=True) + 1e-12
        tilt = rotvec_to_rotmat(tilt_axis * rng.normal(0.0, 0.12, count).clip(-0.26, 0.26)[:, None])
        heading = rotvec_to_rotmat(np.tile([0.0, 1.0, 0.0], (count, 1)) * rng.uniform(-np.pi, np.pi, count)[:, None])
        R[:, 0] = heading @ tilt
        if from_pool.any():
            picks = rng.integers(0, self.pose_pool.pose_count, int(from_pool.sum()))
            pooled = unitquat_to_rotmat(self.pose_pool.quats[picks])
            if self.augment_poses:
                pooled = self._augmented(pooled, rng)
            pooled[:, 0] = heading[from_pool] @ pooled[:, 0]
            R[from_pool] = pooled
        return R

    def _augmented(self, rotmats: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """BVH poses (N, J, 3, 3) mirrored half the time, every non-root joint turned by noise."""
        N, J = rotmats.shape[:2]
        flip = rng.random(N) < 0.5
        out = rotmats.copy()
        out[flip] = mirrored_poses(rotmats[flip], self.body.model.joint_names)
        noise = rng.normal(0.0, self.pose_noise, (N * (J - 1), 3))
        turn = rotvec_to_rotmat(noise).reshape(N, J - 1, 3, 3)
        out[:, 1:] = turn @ out[:, 1:]
        return out

    def sample(self, count: int, rng: np.random.Generator, *, tau: float = 0.0, set_name: str | None = None) -> SyntheticBatch:
        """`count` random frames; markers dropped at rate `tau`; marker set random or `set_name`."""
        body = self.body
        betas = np.clip(rng.normal(0.0, self.shape_std, (count, body.shape_count)), -self.shape_clip, self.shape_clip)
        rotmats = self.sample_poses(count, rng)
        trans = np.concatenate([rng.uniform(-1.0, 1.0, (count, 1)), rng.uniform(0.0, 0.3, (count, 1)), rng.uniform(-1.0, 1.0, (count, 1))], 1)
        M = self._cdf.shape[0]
        tri, bary, offset = self._placements(count, rng)
        if set_name is None:
            which = rng.integers(0, len(self.set_names), count)
        else:
            which = np.full(count, self.set_names.index(set_name))
        keep = rng.random((count, M)) >= tau
        return self._batch(betas, rotmats, trans, tri, bary, offset, self.set_masks[torch.as_tensor(which)] & torch.as_tensor(keep))

    def take(self, rotmats: np.ndarray, trans: np.ndarray, betas: np.ndarray, rng: np.random.Generator, *,
             set_name: str | None = None) -> SyntheticBatch:
        """A synthetic take: one body (`betas` (B,)) through the frames of a motion (`rotmats`
        (F, J, 3, 3) local rotations, `trans` (F, 3) [m]), every marker at one random spot of its
        patch for the whole take (8-10 mm off the skin), as a real subject wears them."""
        F = rotmats.shape[0]
        tri, bary, offset = (np.repeat(a, F, axis=0) for a in self._placements(1, rng))
        mask = self.set_masks[self.set_names.index(set_name) if set_name else 0]
        return self._batch(np.repeat(np.asarray(betas)[None], F, axis=0), rotmats, trans, tri, bary, offset,
                           mask.expand(F, -1).clone())  # fmt: skip

    def _placements(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per (sample, marker): a patch triangle (inverse CDF of the areas), barycentric
        coordinates of a uniform point on it (count, M, 3) and a distance from the skin [m]."""
        M, W = self._cdf.shape
        u = rng.random((count, M, 1))
        tri = (u > self._cdf[None]).sum(-1).clip(0, W - 1)  # (N, M)
        r1, r2 = np.sqrt(rng.random((count, M))), rng.random((count, M))
        bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], -1)
        return tri, bary, rng.uniform(*self.offset_range, (count, M))

    def _batch(self, betas, rotmats, trans, tri, bary, offset, valid: torch.Tensor) -> SyntheticBatch:
        """The markers of the placements (`_placements`) on the posed bodies, zero where not valid."""
        body = self.body
        count, M = tri.shape
        t = lambda a: torch.as_tensor(a, dtype=torch.float32)
        betas_t, rot_t, trans_t = t(betas), t(rotmats), t(trans)
        with torch.no_grad():
            rest_joints = body.rest_joints(betas_t)
            G = forward_kinematics(body.parents, rest_joints, rot_t, trans_t)
            rest = self._tri_rest + torch.einsum("nb,vbc->nvc", betas_t, self._tri_dirs)
            posed = skin_points(self._tri_skin_idx, self._tri_skin_w, rest, G, rest_joints)  # (N, S, 3)
            local = self._tri_local[torch.arange(M)[None], torch.as_tensor(tri)]  # (N, M, 3)
            corners = torch.gather(posed, 1, local.reshape(count, -1, 1).expand(-1, -1, 3)).reshape(count, M, 3, 3)
            point = (t(bary).unsqueeze(-1) * corners).sum(2)
            normal = torch.linalg.cross(corners[:, :, 1] - corners[:, :, 0], corners[:, :, 2] - corners[:, :, 0])
            normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            markers = point + t(offset).unsqueeze(-1) * normal
        markers = markers * valid.unsqueeze(-1)
        return SyntheticBatch(markers=markers, valid=valid, betas=betas_t, rotmats=rot_t, trans=trans_t, joints=G[..., :3, 3])

    def vertices(self, batch: SyntheticBatch, chunk: int = 128) -> torch.Tensor:
        """(N, V, 3) ground-truth posed mesh (not inflated) [m] of a batch."""
        out = []
        with torch.no_grad():
            for s in range(0, len(batch), chunk):
                part = batch.subset(slice(s, s + chunk))
                posed = self.body.pose(part.rotmats, part.betas, part.trans)
                out.append(self.body.vertices(part.betas, posed))
        return torch.cat(out)
