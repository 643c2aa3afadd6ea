"""Benchmark: the DeepMurf solver's speed and accuracy, against a MoSh-like optimisation baseline.

    python3 bench/solve.py [--take PATH] [--frames N] [--refine N] [--baseline-frames N]
                           [--baseline-steps N] [--weights PATH] [--threads N] [--json]

On one real take (default ../shared/data/c3d/cmu_85_02.c3d, else the built-in demo walk), its
first N frames, with the configured weights, in the same run:
1. feed-forward throughput at batch 256 (network + body joints: `DeepMurf.predict`) in frames/s,
   and latency at batch 1 in ms per frame (best of 3 after a warm-up);
2. the solve stage's `solve_markers`: the network alone (`align_passes = 0`), feed-forward (the
   network and the closed-form alignment passes, no optimiser) and with `--refine N` steps: ms
   per frame and the median / p95 marker residual (mm); the feed-forward solve once more with
   `[solve] skin_sliding` the other way (its cost and gain, as a time ratio);
3. the baseline: a plain per-frame optimisation (Adam on pose, translation and shape, one frame
   at a time, MoSh-style rigid initialisation of a rest-pose body, no network) on the first
   `--baseline-frames` frames, its ms per frame and median residual on those frames, and the
   ratios baseline / ours (speed: time per frame; accuracy: median residual, both measured alike:
   spots calibrated on those frames alone, no slides; also against ours as the solve reports it,
   with the whole take's spots and slides); and the same fit with one shape for all those frames
   (MoSh's own: one subject, one shape), fitted at once.
Residuals everywhere are the solve stage's: every marker attached to one point of its patch for
the take (calibrated on the solution being measured) plus the skin offset and, with skin sliding,
its slide.

Refused (exit 1, no numbers) when a result is implausible: a non-finite output, or a median
residual above 60 mm.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED_TAKE = REPO.parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"
IMPLAUSIBLE_MEDIAN_MM = 60.0


def _load_take(path: Path | None, frames: int, config):
    import dataclasses

    from stages.ingest import ingest_file

    if path is None:
        if SHARED_TAKE.exists():
            path = SHARED_TAKE
        else:
            import tempfile

            from pipeline.app.demo import write_demo_take

            path = write_demo_take(Path(tempfile.mkdtemp()) / "demo", fps=120.0, seconds=2.0)
    markers = ingest_file(path, config).markers
    n = min(frames, markers.frame_count)
    return path, dataclasses.replace(
        markers, positions=markers.positions[:n], valid=markers.valid[:n], frame_numbers=markers.frame_numbers[:n]
    )


def _best_of(fn, repeats: int = 3) -> float:
    fn()  # warm-up (kernel loads, allocator)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def baseline_fit(model, positions, valid, steps: int, *, one_shape: bool = False):
    """MoSh-like fit from the rest pose: rigid init, then Adam on pose, trans, shape.

    Per frame (default): one frame at a time, each with its own shape. `one_shape`: all frames at
    once with one shape for them (MoSh's first stage, which calibrates the subject's shape on a
    few frames jointly), no temporal prior.
    Returns quats (F, J, 4), trans (F, 3), betas (F, B) or (B,) and the seconds per frame.
    """
    import torch

    from stages.solve.inference import refine
    from stages.solve.procrustes import normalise_frames
    from warp_kernels.rotations import rotmat_to_unitquat

    body = model.body
    F = positions.shape[0]
    quats = torch.zeros(F, body.joint_count, 4)
    quats[..., 3] = 1.0
    _, R, offset = normalise_frames(positions, valid, body.template_markers)
    quats[:, 0] = rotmat_to_unitquat(R.transpose(-1, -2))
    betas = torch.zeros(F, body.shape_count)
    # rest root placed so that the template's markers land on the observed ones
    rest_root = body.rest_joints(betas)[:, 0]
    trans = torch.einsum("nji,nj->ni", R, rest_root) + offset - rest_root
    started = time.perf_counter()
    if one_shape:
        q, t, b = refine(model, quats, trans, betas[0], positions, valid, None, steps, learning_rate=0.03, prior_pose=0.0, prior_smooth=0.0)
        return q, t, b, (time.perf_counter() - started) / max(F, 1)
    out_q, out_t, out_b = [], [], []
    for f in range(F):  # one frame at a time, as MoSh's per-frame stage
        q, t, b = refine(model, quats[f : f + 1], trans[f : f + 1], betas[f : f + 1], positions[f : f + 1], valid[f : f + 1],
                         None, steps, learning_rate=0.03, prior_pose=0.0)  # fmt: skip
        out_q.append(q)
        out_t.append(t)
        out_b.append(b)
    seconds = (time.perf_counter() - started) / max(F, 1)
    return torch.cat(out_q), torch.cat(out_t), torch.cat(out_b), seconds


def take_residuals(model, quats, trans, betas, positions, valid):
    """Residuals (F, M) [m] of a solution with attachments calibrated on it (shape: mean betas)."""
    import torch

    from stages.solve.attachments import (
        calibrate_attachments,
        fitted_markers,
        patch_regions,
        residuals,
    )

    body = model.body
    b = betas.mean(0) if betas.dim() == 2 else betas
    with torch.no_grad():
        posed = body.pose(quats, betas if betas.dim() == 2 else b.expand(quats.shape[0], -1), trans)
        att = calibrate_attachments(body, b, posed, positions, valid, patch_regions(body.model, body.layout))
        return residuals(positions, valid, fitted_markers(body, betas if betas.dim() == 2 else b, posed, att)).numpy()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--take", type=Path, help="a C3D/TRC/TSV take (default: ../shared/data/c3d/cmu_85_02.c3d)")
    parser.add_argument("--frames", type=int, default=512, help="frames of the take to use (default 512)")
    parser.add_argument("--refine", type=int, default=300, help="refinement steps (default 300)")
    parser.add_argument("--baseline-frames", type=int, default=20, help="frames the baseline fits (default 20)")
    parser.add_argument("--baseline-steps", type=int, default=200, help="Adam steps per frame of the baseline (default 200)")
    parser.add_argument("--weights", default=None, help="solver weights (default: [solve] weights)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args(argv)

    import torch

    from pipeline.core.config import load_config
    from stages.solve.data import map_take
    from stages.solve.inference import solve_markers
    from stages.solve.weights import load_weights_cached

    torch.set_num_threads(args.threads)
    config = load_config()
    if args.weights:
        config = config.replace("solve", weights=args.weights)
    path, markers = _load_take(args.take, args.frames, config)
    model, info = load_weights_cached(config.solve.weights, config.body.model)
    mapped = map_take(markers, info.labels)
    positions, valid = torch.as_tensor(mapped.positions), torch.as_tensor(mapped.valid)
    F = positions.shape[0]

    # 1. network throughput and latency
    batch = 256
    reps = max(1, -(-batch // F))
    big_p = positions.repeat(reps, 1, 1)[:batch]
    big_v = valid.repeat(reps, 1)[:batch]
    with torch.no_grad():
        t_batch = _best_of(lambda: model.predict(big_p, big_v))
        single = min(F, 16)

        def one_by_one():
            for f in range(single):
                model.predict(positions[f : f + 1], valid[f : f + 1])

        t_single = _best_of(one_by_one) / single
    fps_batch = batch / t_batch

    # 2. the stage: feed-forward and refined (after a short untimed warm-up: kernel loads)
    import dataclasses

    warm = dataclasses.replace(markers, positions=markers.positions[:4], valid=markers.valid[:4], frame_numbers=markers.frame_numbers[:4])
    solve_markers(warm, config, refine_steps=2)
    network_only = config.replace("solve", align_passes=0)
    t = time.perf_counter()
    nw = solve_markers(markers, network_only, refine_steps=0)
    t_nw = (time.perf_counter() - t) / F
    t = time.perf_counter()
    ff = solve_markers(markers, config, refine_steps=0)
    t_ff = (time.perf_counter() - t) / F
    # the same feed-forward solve with skin sliding switched the other way: its cost and gain
    sliding = config.solve.skin_sliding
    t = time.perf_counter()
    ff_other = solve_markers(markers, config.replace("solve", skin_sliding=not sliding), refine_steps=0)
    t_ff_other = (time.perf_counter() - t) / F
    t = time.perf_counter()
    rf = solve_markers(markers, config, refine_steps=args.refine) if args.refine > 0 else ff
    t_rf = (time.perf_counter() - t) / F
    # everything the refined solve adds to the network's: its alignment pass and bad-marker rounds, the refinement
    t_refine_only = max(t_rf - t_nw, 0.0)

    # 3. baseline on the first frames
    nb = min(args.baseline_frames, F)
    bq, bt, bb, t_base = baseline_fit(model, positions[:nb], valid[:nb], args.baseline_steps)
    base_res = take_residuals(model, bq, bt, bb, positions[:nb], valid[:nb])
    ours_res = rf.residuals[:nb]
    # measured the baseline's way too: attachments calibrated on these frames alone, no slides
    ours_same = take_residuals(model, torch.as_tensor(rf.local_rotations[:nb], dtype=torch.float32), torch.as_tensor(rf.translation[:nb], dtype=torch.float32),
                               torch.as_tensor(rf.betas, dtype=torch.float32), positions[:nb], valid[:nb])  # fmt: skip
    sq, st, sb, t_shape = baseline_fit(model, positions[:nb], valid[:nb], args.baseline_steps, one_shape=True)
    shape_res = take_residuals(model, sq, st, sb, positions[:nb], valid[:nb])

    med = lambda r: float(np.nanmedian(r)) * 1000 if np.isfinite(r).any() else float("nan")
    p95 = lambda r: float(np.nanpercentile(r, 95)) * 1000 if np.isfinite(r).any() else float("nan")
    result = {
        "take": path.stem,
        "frames": F,
        "markers": len(ff.marker_labels),
        "threads": args.threads,
        "weights": str(info.path.name),
        "feedforward_fps_batch256": fps_batch,
        "feedforward_ms_per_frame_batch1": t_single * 1000,
        "stage_network_only_ms_per_frame": t_nw * 1000,
        "residual_network_only_median_mm": med(nw.residuals),
        "residual_network_only_p95_mm": p95(nw.residuals),
        "alignment_passes": config.solve.align_passes,
        "alignment_ms_per_frame": max(t_ff - t_nw, 0.0) * 1000,
        "stage_feedforward_ms_per_frame": t_ff * 1000,
        "skin_sliding": sliding,
        "stage_feedforward_other_sliding_ms_per_frame": t_ff_other * 1000,
        "residual_feedforward_other_sliding_median_mm": med(ff_other.residuals),
        "residual_feedforward_other_sliding_p95_mm": p95(ff_other.residuals),
        "stage_refined_ms_per_frame": t_rf * 1000,
        "refinement_ms_per_frame": t_refine_only * 1000,
        "refine_steps": args.refine,
        "residual_feedforward_median_mm": med(ff.residuals),
        "residual_feedforward_p95_mm": p95(ff.residuals),
        "residual_refined_median_mm": med(rf.residuals),
        "residual_refined_p95_mm": p95(rf.residuals),
        "baseline_frames": nb,
        "baseline_steps": args.baseline_steps,
        "baseline_ms_per_frame": t_base * 1000,
        "baseline_residual_median_mm": med(base_res),
        "ours_residual_median_mm_on_baseline_frames": med(ours_res),
        "ours_residual_median_mm_on_baseline_frames_measured_alike": med(ours_same),
        "one_shape_baseline_ms_per_frame": t_shape * 1000,
        "one_shape_baseline_residual_median_mm": med(shape_res),
        "speed_ratio_baseline_over_ours": t_base / max(t_rf, 1e-12),
        # like for like: both solutions' residuals by `take_residuals` on the same frames
        "accuracy_ratio_baseline_over_ours": med(base_res) / max(med(ours_same), 1e-12),
        "accuracy_ratio_baseline_over_ours_take_spots": med(base_res) / max(med(ours_res), 1e-12),
    }
    finite = all(np.isfinite(a).all() for a in (ff.local_rotations, rf.local_rotations, ff.translation, rf.translation))
    if not finite or not result["residual_feedforward_median_mm"] < IMPLAUSIBLE_MEDIAN_MM:
        print(f"bench/solve.py: implausible result (finite={finite}, feed-forward median "
              f"{result['residual_feedforward_median_mm']:.1f} mm): no numbers printed", file=sys.stderr)  # fmt: skip
        return 1
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"DeepMurf solve benchmark: {path.stem}, {F} frames, {result['markers']} markers, {args.threads} thread(s), weights {result['weights']}")
    print(f"  feed-forward, batch 256 (network + joints) : {fps_batch:9.0f} frames/s   (target >= 1000)")
    print(f"  feed-forward, batch 1                      : {t_single * 1000:9.2f} ms/frame   (target <= 5)")
    print(f"  solve stage, network only (align_passes 0) : {t_nw * 1000:9.2f} ms/frame   residual median {result['residual_network_only_median_mm']:.2f} mm, p95 {result['residual_network_only_p95_mm']:.2f} mm")
    print(f"  solve stage feed-forward (+ {config.solve.align_passes} alignment passes): {t_ff * 1000:9.2f} ms/frame   residual median {result['residual_feedforward_median_mm']:.2f} mm, p95 {result['residual_feedforward_p95_mm']:.2f} mm")
    other = "off" if sliding else "on"
    print(f"  same, skin sliding {other:3s}                   : {t_ff_other * 1000:9.2f} ms/frame   residual median {result['residual_feedforward_other_sliding_median_mm']:.2f} mm, "
          f"p95 {result['residual_feedforward_other_sliding_p95_mm']:.2f} mm (time x{t_ff / max(t_ff_other, 1e-12):.2f} with it {'on' if sliding else 'off'})")  # fmt: skip
    print(f"  solve stage + refine {args.refine:3d}                 : {t_rf * 1000:9.2f} ms/frame   residual median {result['residual_refined_median_mm']:.2f} mm, p95 {result['residual_refined_p95_mm']:.2f} mm")
    print(f"  refinement alone                           : {t_refine_only * 1000:9.2f} ms/frame   (target <= 20)")
    print(f"  baseline: per-frame fit from rest pose, {args.baseline_steps} Adam steps, {nb} frames:")
    print(f"    {t_base * 1000:9.1f} ms/frame, residual median {result['baseline_residual_median_mm']:.2f} mm "
          f"(ours on the same frames {result['ours_residual_median_mm_on_baseline_frames']:.2f} mm)")  # fmt: skip
    print(f"    ours measured the baseline's way (spots calibrated on these {nb} frames alone, no slides): "
          f"{result['ours_residual_median_mm_on_baseline_frames_measured_alike']:.2f} mm")  # fmt: skip
    print(f"  baseline with one shape for the {nb} frames (fitted at once): {result['one_shape_baseline_ms_per_frame']:.1f} ms/frame, "
          f"residual median {result['one_shape_baseline_residual_median_mm']:.2f} mm")  # fmt: skip
    print(f"  ratios baseline / ours: time per frame x{result['speed_ratio_baseline_over_ours']:.1f}, "
          f"median residual x{result['accuracy_ratio_baseline_over_ours']:.2f} measured alike "
          f"(x{result['accuracy_ratio_baseline_over_ours_take_spots']:.2f} against ours with the whole take's spots and slides)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
