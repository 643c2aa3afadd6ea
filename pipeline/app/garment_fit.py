"""`pipeline garment fit`: fit a take's garment material and size to a target drape, then
re-simulate the take with the fitted values.

`fit_take_garment` reads the take's body layer, builds the configured garment, reads the target
(`stages.simulate.fit_target`), fits the chosen parameters with gradients through the cloth
simulation (`stages.simulate.fit`), writes `TAKE_DIR/garment_fit.json` (parameters, loss curve,
timings, distances to the target before and after), re-runs the simulate stage with the fitted
values (`garment.usdc`, the root layer recomposed) and the report (its "Garment fit" section).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.core.atomic import atomic_write_text
from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.take import Take

__all__ = ["FIT_FILE", "parse_frames", "fit_take_garment"]

FIT_FILE = "garment_fit.json"
METRICS_SECTION = "garment_fit"


def parse_frames(text: str | None) -> tuple[int, int] | None:
    """`--frames A:B` (output frames, B inclusive; either side may be empty) -> (A, B)."""
    if text is None or not str(text).strip():
        return None
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        low = int(parts[0]) if parts[0].strip() else 0
        high = int(parts[1]) if parts[1].strip() else 10**9
    except ValueError:
        raise InputError(f"--frames {text!r}: expected A:B (output frames, B inclusive)") from None
    if low < 0 or high < low:
        raise InputError(f"--frames {text!r}: expected 0 <= A <= B")
    return low, high


def fit_take_garment(take_dir: str | Path, config: Config, target_path: str | Path, params: list[str], *,
                     frames: tuple[int, int] | None = None, iterations: int = 30, target_frame: int | None = None,
                     step: float = 0.3, progress: Callable[[int, int, float], None] | None = None,
                     resimulate: Callable[[Config], Any] | None = None) -> dict[str, Any]:
    """Fit `params` of the take's garment to the target and re-simulate; returns the summary
    that `garment_fit.json` holds. resimulate(config): runs the simulate stage on the take with the
    fitted config (the CLI passes the runner, so lock, layers and root layer are as for
    `pipeline simulate`); None = not re-simulated."""
    from stages.simulate.differentiable import DifferentiableSimulation
    from stages.simulate.driver import output_times
    from stages.simulate.fit import chamfer_loss, fit_parameters, rms_mm, vertex_loss
    from stages.simulate.fit_target import load_target
    from stages.simulate.motion import motion_from_body_layer
    from stages.simulate.stage import base_garment
    from usd_out.body import read_body_layer

    take = Take.from_directory(take_dir)
    body_path = take.layer("body")
    if not body_path.is_file():
        raise InputError(f"{body_path}: no body layer (run the solve stage first)")
    spec = str(config.simulate.garment).strip()
    if spec in ("", "none"):
        raise InputError("simulate.garment is 'none': name the take's garment with --garment")
    if iterations < 1:
        raise InputError(f"--iterations {iterations}: must be at least 1")
    sim_config = config.simulate
    layer = read_body_layer(body_path, markers=False)
    model = layer.load_model()
    motion = motion_from_body_layer(layer)
    garment = base_garment(spec, model, motion.betas, sim_config)
    times = output_times(motion, sim_config)
    extent = float(np.linalg.norm(np.ptp(garment.vertices, axis=0)))  # a size check: the offset is mm
    target = load_target(target_path, vertex_count=garment.vertex_count, output_times=times,
                         start_time=motion.start_time, target_frame=target_frame, garment_extent=extent)
    fit_frames = [f for f in target.frame_ids if frames is None or frames[0] <= f <= frames[1]]
    if not fit_frames:
        raise InputError(f"{target.source}: no target frame in --frames {frames[0]}:{frames[1]}"
                         f" (the target has frames {target.frame_ids[0]}-{target.frame_ids[-1]})")
    goal = {f: target.frames[f] for f in fit_frames}
    chamfer = not target.same_topology
    loss = chamfer_loss(fit_frames[0], goal[fit_frames[0]]) if chamfer else vertex_loss(goal)

    started = time.perf_counter()
    sim = DifferentiableSimulation(garment, model, motion, sim_config, last_frame=max(fit_frames))
    result = fit_parameters(sim, loss, fit_frames, params, iterations=iterations, step=step,
                            progress=progress)
    first, best = result.evaluations[0], min(result.evaluations, key=lambda e: e["loss"])
    fit_seconds = time.perf_counter() - started

    # the [simulate] keys that reproduce the fit (`--set simulate.KEY=VALUE`)
    settings = {name: value for name, value in result.params.items() if name != "garment_ease"}
    if "garment_ease" in result.params:
        settings["garment_offset"] = sim.offset_for(result.params["garment_ease"])
    previous = take.read_metrics().get("simulate", {})
    summary: dict[str, Any] = {
        "params": result.params,
        "initial": result.initial,
        "settings": {"simulate": settings},
        "loss": result.loss,
        "loss_unit": "mm^2",
        "loss_kind": "chamfer" if chamfer else "vertex",
        "target": target.source,
        "frames": fit_frames,
        "iterations": iterations,
        "evaluations": len(result.evaluations),
        "seconds": round(fit_seconds, 3),
        "seconds_per_iteration": round(result.seconds_per_evaluation, 3),
        "best_iteration": result.evaluations.index(best),
        "distance_rms_mm": {"before": rms_mm(first["loss"], chamfer), "after": rms_mm(best["loss"], chamfer)},
        "loss_before": first["loss"],
        "loss_after": best["loss"],
        "penetration_share_peak": {"before": previous.get("penetration_share_peak") if isinstance(previous, dict) else None,
                                   "after": None},
        "vertices": garment.vertex_count,
    }
    if resimulate is not None:
        fitted = config.replace("simulate", **settings)
        resimulate(fitted)
        metrics = take.read_metrics().get("simulate", {})
        summary["penetration_share_peak"]["after"] = metrics.get("penetration_share_peak")
        summary["garment_layer"] = str(take.layer("garment"))
        from usd_out.garment import read_garment_points

        points, _faces, _fps = read_garment_points(take.layer("garment"))
        layer_points = {f: points[f].astype(np.float64) for f in fit_frames if f < len(points)}
        if len(layer_points) == len(fit_frames):
            summary["distance_rms_mm"]["after_resimulated"] = rms_mm(loss(layer_points)[0], chamfer)
    path = atomic_write_text(take.directory / FIT_FILE, json.dumps(summary, indent=1, sort_keys=True))
    summary["fit_file"] = str(path)
    take.write_metrics(METRICS_SECTION, {k: v for k, v in summary.items() if k != "fit_file"})
    return summary
