"""The training entry behind `pipeline train`: data, model and trainer from one set of options.

    weights = train_weights(TrainRequest(takes=[...], synthetic=20000, marker_set="superset",
                                         out="weights.pt", bvh=[...], seed=0))

The marker set decides what the network reads: "superset" (the shipped design: all 89 labels,
a take of any shipped set fills its columns and the rest count as missing) or one shipped set
(cmu41, pig39, mosh: that set's labels only). Synthetic frames of a superset model draw their
labels from the shipped sets (cmu41, pig39, mosh, mosh67) so the model sees every layout; those of
a mosh model from mosh and mosh67.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.core.errors import InputError

from .synthetic import POSE_NOISE, held_out_reason

__all__ = ["SOLVER_SETS", "TrainRequest", "network_layout", "train_weights", "training_motions"]

SOLVER_SETS = ("superset", "cmu41", "pig39", "mosh")


@dataclass(frozen=True, kw_only=True)
class TrainRequest:
    """Everything one training run needs (the `pipeline train` options)."""

    takes: Sequence[str | Path] = ()
    synthetic: int = 0
    marker_set: str = "superset"
    out: str | Path = "weights.pt"
    bvh: Sequence[str | Path] = ()
    seed: int = 0
    resume: bool = False
    stage_steps: tuple[int, ...] = (3000, 1500)
    batch_size: int = 256
    width: int = 256
    blocks: int = 2
    real_share: float = 0.5
    taus: tuple[float, ...] = (0.0, 0.1, 0.3)
    threads: int = 1
    procrustes: bool = True
    use_attention: bool = True
    root_offset: bool = False
    procrustes_weighting: str = "uniform"
    use_unpose: bool = True
    use_joints: bool = True
    assignment: str = "nearest"
    loss_overrides: dict[str, float] = field(default_factory=dict)
    checkpoint_every: int = 200
    augment_poses: bool = False
    pose_noise: float = POSE_NOISE
    placement_radius: float | None = None
    pose_takes: Sequence[str | Path] = ()


def training_motions(items: Sequence[str | Path], log: Callable[[str], None] = print) -> list[Path]:
    """The BVH files `--bvh` names (files, folders, globs: `corpus.expand_motion_paths`) that may be
    trained on: motions of held-out subjects found in a folder or glob are left out (and logged);
    one named explicitly is refused by `train_weights` before this."""
    from pipeline.core.rig.corpus import expand_motion_paths, motion_name

    kept = []
    for path in expand_motion_paths(items):
        reason = held_out_reason(path)
        if reason is None:
            kept.append(path)
        else:
            log(f"bvh {motion_name(path)}: left out ({reason} is held out for evaluation)")
    if items and not kept:
        raise InputError(f"--bvh {' '.join(map(str, items))}: every motion there is held out for evaluation")
    return kept


def network_layout(marker_set: str):
    """The MarkerLayout a network for `marker_set` reads (superset names, superset patches)."""
    from pipeline.core.markers.layout import load_layout, set_labels_to_superset

    if marker_set not in SOLVER_SETS:
        raise InputError(f"--marker-set {marker_set!r}: expected one of {', '.join(SOLVER_SETS)}")
    superset = load_layout("superset")
    if marker_set == "superset":
        return superset
    labels = list(dict.fromkeys(set_labels_to_superset(marker_set).values()))
    return superset.subset(labels, name=marker_set)


def train_weights(
    request: TrainRequest, *, on_step: Callable[[dict[str, float], Any], None] | None = None, log: Callable[[str], None] = print, config=None
) -> dict[str, Any]:
    """Run the training; write the weights to `request.out`; return a summary (JSON-ready).

    `config` (default: the default `Config`) gives the `[solve]` settings that solve `pose_takes`."""
    from pipeline.core.body import load_body_model
    from pipeline.core.rig.corpus import motion_name, motion_subject

    from .body import SolveBody
    from .data import load_take
    from .limits import joint_limits
    from .model import LossWeights
    from .network import NetworkSpec
    from .layouts import trained_layout_masks
    from .synthetic import HELD_OUT_MOTIONS, HELD_OUT_SUBJECTS, PosePool, SyntheticGenerator
    from .training import TrainConfig, TrainData, Trainer
    from .weights import save_weights

    if not request.takes and request.synthetic <= 0:
        raise InputError("nothing to train on: give takes and/or --synthetic N")
    if request.pose_takes and request.synthetic <= 0:
        raise InputError("--pose-takes: their poses are for synthetic frames; give --synthetic N too")
    for option, paths in (("--bvh", request.bvh), ("--pose-takes", request.pose_takes)):
        for path in paths:
            reason = held_out_reason(path)
            if reason is not None:
                raise InputError(f"{option} {path}: {reason} is held out for evaluation; never train on it")
    bvh_paths = training_motions(request.bvh, log=log)
    torch.set_num_threads(request.threads)
    started = time.perf_counter()
    model = load_body_model("default")
    layout = network_layout(request.marker_set)
    body = SolveBody(model, layout)
    limits = joint_limits(model)
    rng = np.random.default_rng(request.seed)
    takes = []
    for path in request.takes:
        _, mapped = load_take(path, layout.labels)
        takes.append(mapped)
        log(f"take {mapped.name}: {mapped.frame_count} frames, {int(mapped.valid.any(0).sum())} markers")
    generator = None
    if request.synthetic > 0:
        pool = PosePool.from_bvh(bvh_paths, model) if bvh_paths else None
        if request.pose_takes:
            solved = PosePool.from_takes(list(request.pose_takes), config, log=log)
            pool = solved if pool is None else pool + solved
        generator = SyntheticGenerator(body, limits, pose_pool=pool, held_out=HELD_OUT_MOTIONS + HELD_OUT_SUBJECTS, set_masks=trained_layout_masks(layout.labels, request.marker_set),
                                       augment_poses=request.augment_poses, pose_noise=request.pose_noise,
                                       placement_radius=request.placement_radius)
    data = TrainData.build(generator, request.synthetic, takes, rng)
    log(f"data: {data.synthetic_count} synthetic frames, {data.real_frames} real frames")
    spec = NetworkSpec(
        marker_count=layout.marker_count, width=request.width, blocks=request.blocks,
        cascade_count=len(request.stage_steps), procrustes=request.procrustes, use_attention=request.use_attention,
        root_offset=request.root_offset, procrustes_weighting=request.procrustes_weighting,
    )  # fmt: skip
    weights = LossWeights(assignment=request.assignment, **request.loss_overrides)
    config = TrainConfig(
        stage_steps=tuple(request.stage_steps), batch_size=request.batch_size, taus=tuple(request.taus),
        real_share=request.real_share, seed=request.seed, threads=request.threads, weights=weights,
        use_unpose=request.use_unpose, use_joints=request.use_joints, checkpoint_every=request.checkpoint_every,
    )  # fmt: skip
    trainer = Trainer.create(spec, body, data, config, rng)
    out = Path(request.out)
    checkpoint = out.with_name(out.name + ".ckpt")
    if request.resume and checkpoint.exists():
        try:
            trainer.load_checkpoint(checkpoint)
        except (pickle.UnpicklingError, RuntimeError, EOFError, KeyError) as err:
            raise InputError(f"{checkpoint}: cannot resume from this checkpoint ({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None
        log(f"resumed {checkpoint}: stage {trainer.progress.stage}, step {trainer.progress.step}")
    trainer.run(checkpoint=checkpoint, on_step=on_step)
    elapsed = time.perf_counter() - started
    summary = {
        "marker_set": request.marker_set,
        "seed": request.seed,
        "data": data.describe(),
        "bvh": [motion_name(p) for p in bvh_paths],
        "bvh_subjects": sorted({motion_subject(p) or "?" for p in bvh_paths}),
        "augment_poses": request.augment_poses,
        "pose_noise": request.pose_noise if request.augment_poses else 0.0,
        "pose_takes": [Path(p).stem for p in request.pose_takes],
        "placement_radius_mm": None if request.placement_radius is None else round(request.placement_radius * 1000.0, 1),
        "pose_count": 0 if generator is None or generator.pose_pool is None else generator.pose_pool.pose_count,
        "config": config.to_dict(),
        "spec": spec.to_dict(),
        "final_losses": trainer.summary(),
        "seconds": round(elapsed, 1),
        "threads": request.threads,
    }
    save_weights(out, trainer.model, train=summary)
    return summary | {"out": str(out)}
