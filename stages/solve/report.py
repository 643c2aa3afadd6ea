"""The rows `pipeline eval` prints: synthetic protocol (with ablations) and real-take residuals."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .evaluation import PAPER_TABLE1, PAPER_TABLE2, evaluate_synthetic, evaluate_take
from pipeline.core.paths import SHARED_DATA_DIR

__all__ = ["ABLATIONS", "real_take_rows", "synthetic_rows"]

_BEST = "preprocessing + DAE + DeepMurf + Psi_1"

# name -> (paper Table 1 key, NetworkSpec changes, TrainConfig/loss changes, synthetic frames)
ABLATIONS: dict[str, tuple[str, dict, dict, int]] = {
    "DeepMurf + Psi_1 (no preprocessing)": ("DeepMurf + Psi_1", {"procrustes": False}, {}, 20000),
    "DeepMurf + Psi_1 - L_unpose": ("DeepMurf + Psi_1 - L_unpose", {"procrustes": False}, {"use_unpose": False}, 20000),
    "DeepMurf (ATN + Psi_0)": ("DeepMurf", {"procrustes": False, "cascade_count": 1}, {}, 20000),
    "DeepMurf, L_T hard assignment": ("DeepMurf, L_T hard assignment", {"procrustes": False, "cascade_count": 1}, {"assignment": "hard"}, 20000),
    "DeepMurf - L_J": ("DeepMurf - L_J", {"procrustes": False, "cascade_count": 1}, {"use_joints": False}, 20000),
    "DeepMurf - L_phi": ("DeepMurf - L_phi", {"procrustes": False, "cascade_count": 1}, {"phi": 0.0}, 20000),
    "DeepMurf - L_beta": ("DeepMurf - L_beta", {"procrustes": False, "cascade_count": 1}, {"beta": 0.0}, 20000),
    "Psi_0 without attention": ("Psi_0 without attention", {"procrustes": False, "cascade_count": 1, "use_attention": False}, {}, 20000),
    "DeepMurf (256 samples)": ("DeepMurf (256 samples)", {"procrustes": False, "cascade_count": 1}, {}, 256),
    "DeepMurf - L_unpose (256 samples)": ("DeepMurf - L_unpose (256 samples)", {"procrustes": False, "cascade_count": 1}, {"use_unpose": False}, 256),
}


def _row(setting: str, tau: float, scores, paper, weights: str = "") -> dict[str, Any]:
    return {"setting": setting, "tau": tau, "weights": weights, "dae": scores.dae, "j_in": scores.j_in, "j_out": scores.j_out, "t_out": scores.t_out,
            "frames": scores.frames, "paper": paper}  # fmt: skip


def _eval_set(labels: Sequence[str]) -> tuple[str, np.ndarray]:
    """The paper's 67 MoSh-vocabulary markers when the network reads them all, else all its labels."""
    from pipeline.core.markers.layout import set_labels_to_superset

    from .layouts import EVAL_LABELS_MOSH67, set_mask

    to_super = set_labels_to_superset("mosh")
    if all(to_super[l] in labels for l in EVAL_LABELS_MOSH67):
        return "mosh67", set_mask(labels, "mosh", EVAL_LABELS_MOSH67)
    return "all", np.ones(len(labels), dtype=bool)


def synthetic_rows(config, motions: Sequence[Path], *, frames: int = 512, refine_steps: int = 300, ablation_steps: int = 0, seed: int = 12345,
                   log: Callable[[str], None] = print) -> list[dict[str, Any]]:  # fmt: skip
    """Table 1/2 rows for the configured weights (and trained ablations) on held-out motions (BVH paths)."""
    from .limits import joint_limits
    from .weights import load_weights_cached, weights_for
    from .layouts import EVAL_LABELS_MOSH67
    from .synthetic import PosePool, SyntheticGenerator

    # "default": the shipped model that solves a take of these 67 markers (the mosh model)
    model, info = load_weights_cached(weights_for(config.solve.weights, "mosh", EVAL_LABELS_MOSH67), config.body.model)
    body = model.body
    limits = joint_limits(body.model)
    set_name, mask = _eval_set(body.layout.labels)
    pool = PosePool.from_bvh(list(motions), body.model)
    generator = SyntheticGenerator(body, limits, pose_pool=pool, bvh_share=1.0, set_masks={set_name: mask})
    batch = generator.sample(frames, np.random.default_rng(seed), set_name=set_name)
    rows = []
    cascades = info.spec.cascade_count
    name = _BEST if cascades >= 2 else "preprocessing + DAE + DeepMurf (Psi_0)"
    if not info.spec.procrustes:
        name = name.replace("preprocessing + ", "")
    plain_name = name
    if model.mirror is not None:
        name += " + mirror avg."
    for tau in (0.0, 0.1, 0.3, 0.5):
        log(f"eval {name} tau={tau}")
        s = evaluate_synthetic(model, generator, tau=tau, seed=seed + 1, batch=batch)
        rows.append(_row(name, tau, s, PAPER_TABLE2.get((_BEST, tau)) if cascades >= 2 else None, info.path.name))
    if model.mirror is not None:  # weights trained on mirrored poses: show what the averaging adds
        log(f"eval {plain_name} (no mirror averaging)")
        mirror, model.mirror = model.mirror, None
        try:
            s = evaluate_synthetic(model, generator, tau=0.0, seed=seed + 1, batch=batch)
        finally:
            model.mirror = mirror
        rows.append(_row(plain_name, 0.0, s, PAPER_TABLE2.get((_BEST, 0.0)) if cascades >= 2 else None, info.path.name))
    if cascades >= 2:
        log("eval Psi_0 only")
        s = evaluate_synthetic(model, generator, tau=0.0, seed=seed + 1, batch=batch, cascades=1)
        rows.append(_row("preprocessing + DAE + DeepMurf (Psi_0 only)", 0.0, s, None, info.path.name))
    if refine_steps > 0:
        for tau in (0.0, 0.3):
            log(f"eval refine {refine_steps} tau={tau}")
            s = evaluate_synthetic(model, generator, tau=tau, seed=seed + 1, batch=batch, refine_steps=refine_steps)
            rows.append(_row(f"{name} + refine {refine_steps}", tau, s, None, info.path.name))
    if ablation_steps > 0:
        rows.extend(_ablation_rows(body, limits, generator, batch, ablation_steps, seed, log))
    return rows


def synthetic_take_rows(config, motions: Sequence[Path], *, refine_steps: int = 400, frames: int = 300, fps: float = 60.0,
                        seed: int = 12345, log: Callable[[str], None] = print) -> dict[str, Any]:
    """The synthetic protocol as takes (`synthetic_takes`): every held-out motion worn by a random
    body with fixed marker spots, solved by the default solve (feed-forward at tau 0, 0.1, 0.3,
    0.5; refined at tau 0 and 0.3). Rows average over the motions' frames; `takes` has each."""
    from .layouts import EVAL_LABELS_MOSH67
    from .limits import joint_limits
    from .synthetic import SyntheticGenerator
    from .synthetic_takes import score_take, synthetic_take
    from .weights import load_weights_cached, weights_for

    model, info = load_weights_cached(weights_for(config.solve.weights, "mosh", EVAL_LABELS_MOSH67), config.body.model)
    generator = SyntheticGenerator(model.body, joint_limits(model.body.model))
    settings = [(tau, 0) for tau in (0.0, 0.1, 0.3, 0.5)] + ([(tau, refine_steps) for tau in (0.0, 0.3)] if refine_steps > 0 else [])
    rng = np.random.default_rng(seed)
    scores = []
    for path in motions:
        markers, truth = synthetic_take(generator, path, EVAL_LABELS_MOSH67, "mosh", rng, fps=fps, frames=frames)
        for tau, steps in settings:
            log(f"synthetic take {Path(path).name}: tau {tau}, refine {steps}")
            scores.append(score_take(markers, truth, generator, config, tau=tau, refine_steps=steps, rng=rng))
    rows = []
    for tau, steps in settings:
        group = [s for s in scores if s.tau == tau and s.refine_steps == steps]
        weight = np.array([s.frames for s in group], np.float64)
        mean = lambda key: float(np.average([getattr(s, key) for s in group], weights=weight))
        recovered = [s for s in group if s.recovered is not None]
        rows.append({"setting": "default solve" + (f" + refine {steps}" if steps else " (feed-forward)"), "tau": tau,
                     "t_out": mean("t_out"), "j_out": mean("j_out"),
                     "recovered": float(np.average([s.recovered for s in recovered], weights=[s.frames for s in recovered])) if recovered else None,
                     "frames": int(weight.sum())})  # fmt: skip
    return {"rows": rows, "takes": [dataclasses.asdict(s) for s in scores], "weights": info.path.name, "fps": fps}


def _ablation_rows(body, limits, eval_generator, batch, steps: int, seed: int, log) -> list[dict[str, Any]]:
    """Train each ablation variant for `steps` steps on synthetic training motions and evaluate it."""
    from .model import LossWeights
    from .network import NetworkSpec
    from .recipe import training_motions
    from .synthetic import (
        HELD_OUT_MOTIONS,
        HELD_OUT_SUBJECTS,
        PosePool,
        SyntheticGenerator,
    )
    from .training import TrainConfig, TrainData, Trainer

    shared = SHARED_DATA_DIR / "bvh"
    folders = [f for f in (shared, shared / "cmu") if f.is_dir()]
    train_bvh = training_motions(folders, log=lambda _m: None) if folders else []
    pool = PosePool.from_bvh(train_bvh, body.model) if train_bvh else None
    set_name = eval_generator.set_names[0]
    masks = {set_name: eval_generator.set_masks[0].numpy()}
    train_gen = SyntheticGenerator(body, limits, pose_pool=pool, held_out=HELD_OUT_MOTIONS + HELD_OUT_SUBJECTS, set_masks=masks)
    rows = []
    for name, (paper_key, spec_changes, train_changes, synthetic) in ABLATIONS.items():
        log(f"ablation {name}: training {steps} steps on {synthetic} synthetic frames")
        rng = np.random.default_rng(seed)
        data = TrainData.build(train_gen, synthetic, (), rng)
        spec = NetworkSpec(marker_count=body.marker_count, width=256, **spec_changes)
        loss_keys = {f.name for f in dataclasses.fields(LossWeights)}
        weights = LossWeights(**{k: v for k, v in train_changes.items() if k in loss_keys})
        flags = {k: v for k, v in train_changes.items() if k not in loss_keys}
        per_stage = max(1, steps // spec.cascade_count)
        config = TrainConfig(stage_steps=(per_stage,) * spec.cascade_count, taus=(0.0,), weights=weights, threads=torch.get_num_threads(), **flags)
        trainer = Trainer.create(spec, body, data, config, rng)
        trainer.run()
        s = evaluate_synthetic(trainer.model, eval_generator, tau=0.0, seed=seed + 1, batch=batch)
        rows.append(_row(name + f" [{steps} steps]", 0.0, s, (None,) + PAPER_TABLE1[paper_key]))
    return rows


def real_take_rows(config, takes: Sequence[Path], *, refine_steps: int = 300, log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Residual rows for real takes: the network alone, feed-forward (with the alignment passes)
    and refined."""
    from .weights import load_weights_cached

    _, info = load_weights_cached(config.solve.weights, config.body.model)
    trained = set(info.train.get("data", {}).get("takes", {}) or ())
    # a take named like a trained one plus a suffix (pig_tennis_serve_gaps) is the same recording
    trained |= {Path(p).stem for p in takes if any(Path(p).stem.startswith(t + "_") for t in trained)}
    network_only = config.replace("solve", align_passes=0)
    settings = [(network_only, 0)] if config.solve.align_passes > 0 else []
    settings += [(config, 0)] + ([(config, refine_steps)] if refine_steps > 0 else [])
    rows = []
    for path in takes:
        for cfg, steps in settings:
            log(f"take {Path(path).stem}: align {cfg.solve.align_passes}, refine {steps}")
            s = evaluate_take(path, cfg, refine_steps=steps, trained_on=trained)
            rows.append(dataclasses.asdict(s))
    return rows
