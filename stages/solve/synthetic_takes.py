"""The synthetic protocol as takes: what `pipeline run` gives on a capture of a held-out subject.

The paper's protocol (`evaluation.evaluate_synthetic`) scores the network on single frames, each
with its own body and a fresh random spot per marker: it measures the network, not the solve a
user runs. Here every held-out motion becomes a take: one random body (betas ~ N(0, 1) clipped
to +-3) performs the motion (its BVH rotations and root path at `fps`), every marker sits at one
random spot of its patch, 8-10 mm off the skin, for the whole take (as a subject wears them);
markers are dropped at rate tau per sample (gaps). The take goes through the default solve
(`inference.solve_markers`: network, one shape, calibrated attachments, alignment, shape fit,
optional refinement) and is scored against the truth:

- `t_out`: mean per-vertex distance [mm] of the solved body from the true one (every frame);
- `j_out`: mean per-joint distance [mm];
- `recovered`: where the solve puts a dropped marker (its fitted position on the solved body)
  against where the marker truly was, mean [mm]: the pipeline's missing-marker recovery.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pipeline.core.markers.data import MarkerData

from .synthetic import SyntheticBatch, SyntheticGenerator

__all__ = ["TakeScore", "synthetic_take", "score_take"]


@dataclass(frozen=True)
class TakeScore:
    """Errors [mm] of one solved synthetic take (see the module docstring)."""

    motion: str
    frames: int
    tau: float
    refine_steps: int
    t_out: float
    j_out: float
    recovered: float | None


def synthetic_take(generator: SyntheticGenerator, path: str | Path, labels: tuple[str, ...], marker_set: str,
                   rng: np.random.Generator, *, fps: float = 60.0, frames: int = 300) -> tuple[MarkerData, SyntheticBatch]:
    """A take of the motion at `path` (BVH) worn by a random body: its markers (the `labels` of
    `marker_set`, all observed) and the truth (F = at most `frames` frames at `fps`)."""
    from pipeline.core.markers.layout import set_labels_to_superset
    from pipeline.core.rig.smpl_from_bvh import bvh_to_body_motion
    from warp_kernels.rotations import unitquat_to_rotmat

    body = generator.body
    motion = bvh_to_body_motion(path, body.model, fps=fps, drop_rest_frames=True)
    F = min(int(frames), motion.frame_count)
    betas = np.clip(rng.normal(0.0, generator.shape_std, body.shape_count), -generator.shape_clip, generator.shape_clip)
    rotmats = unitquat_to_rotmat(torch.as_tensor(motion.local_rotations[:F], dtype=torch.float32)).numpy()
    rest_root = body.rest_joints(torch.as_tensor(betas[None], dtype=torch.float32))[0, 0].numpy()
    trans = np.asarray(motion.root_translation[:F], np.float64) - rest_root
    truth = generator.take(rotmats, trans, betas, rng)
    to_super = set_labels_to_superset(marker_set)
    columns = [body.layout.labels.index(to_super[label]) for label in labels]
    positions = truth.markers[:, columns].numpy().astype(np.float32)
    markers = MarkerData(labels=tuple(labels), raw_labels=tuple(labels), positions=positions,
                         valid=np.ones(positions.shape[:2], dtype=bool), frame_numbers=np.arange(F, dtype=np.int64),
                         fps=float(fps), marker_set=marker_set, source=Path(path))  # fmt: skip
    return markers, truth


def score_take(markers: MarkerData, truth: SyntheticBatch, generator: SyntheticGenerator, config, *, tau: float,
               refine_steps: int, rng: np.random.Generator) -> TakeScore:
    """Drop the take's markers at rate `tau`, solve it with `config`, score it against `truth`."""
    from .inference import solve_markers

    keep = rng.random(markers.valid.shape) >= tau
    dropped_take = dataclasses.replace(markers, valid=markers.valid & keep,
                                       positions=np.where(keep[..., None], markers.positions, np.nan).astype(np.float32))
    result = solve_markers(dropped_take, config, refine_steps=refine_steps)
    body = generator.body
    quats = torch.as_tensor(result.local_rotations, dtype=torch.float32)
    trans = torch.as_tensor(result.translation, dtype=torch.float32)
    betas = torch.as_tensor(result.betas, dtype=torch.float32)
    F = quats.shape[0]
    t_out = j_out = 0.0
    truth_vertices = generator.vertices(truth)
    with torch.no_grad():
        for s in range(0, F, 128):
            sl = slice(s, min(F, s + 128))
            posed = body.pose(quats[sl], betas.expand(sl.stop - sl.start, -1), trans[sl])
            t_out += float((body.vertices(betas.expand(sl.stop - sl.start, -1), posed) - truth_vertices[sl]).norm(dim=-1).mean(1).sum())
            j_out += float((posed.joints - truth.joints[sl]).norm(dim=-1).mean(1).sum())
    order = [markers.labels.index(label) for label in result.marker_labels]
    gone = ~keep[:, order]
    recovered = None
    if gone.any():
        true_positions = markers.positions[:, order]
        recovered = float(np.linalg.norm(result.fitted_markers - true_positions, axis=-1)[gone].mean()) * 1000.0
    return TakeScore(motion=Path(markers.source).stem if markers.source else "", frames=F, tau=float(tau),
                     refine_steps=int(refine_steps), t_out=1000.0 * t_out / F, j_out=1000.0 * j_out / F, recovered=recovered)
