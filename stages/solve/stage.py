"""The solve stage: `markers.usdc` -> `body.usdc` + the `solve` section of metrics.json.

`run(take, config)` reads the markers layer, maps its labels onto the solver's columns, solves
(`inference.solve_take`), writes the UsdSkel body layer through `usd_out.body.write_body_layer`
(validated with `pxr.UsdValidation` before it is saved) and the metrics (residual statistics, and
per frame every marker's residual).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.take import Take

from .result import SolveResult

__all__ = ["STAGE_NAME", "load_weights_cached", "provenance_for", "run", "solve_markers", "weights_for", "weights_path"]

STAGE_NAME = "solve"


def weights_path(spec: str) -> Path:
    from .weights import DEFAULT_WEIGHTS_PATH

    return DEFAULT_WEIGHTS_PATH if spec == "default" else Path(spec)


def weights_for(spec: str, marker_set: str, labels) -> str:
    """The weights spec a take of `marker_set` with `labels` is solved with: `spec` itself, or for
    "default" the shipped file for the take (`weights.shipped_weights_for`: a set's own model)."""
    from .weights import DEFAULT_WEIGHTS_PATH, shipped_weights_for

    if spec != "default":
        return spec
    path = shipped_weights_for(marker_set, labels)
    return "default" if path == DEFAULT_WEIGHTS_PATH else str(path)


@lru_cache(maxsize=4)
def _load(spec: str, body_spec: str, mtime: float):
    from pipeline.core.body import load_body_model

    from .weights import load_solver

    return load_solver(spec, load_body_model(body_spec))


def load_weights_cached(spec: str, body_spec: str = "default"):
    """(DeepMurf model, SolverInfo) for a weights spec, cached per file version."""
    path = weights_path(spec)
    mtime = path.stat().st_mtime if path.exists() else 0.0
    return _load(spec, body_spec, mtime)


def solve_markers(markers, config: Config, *, refine_steps: int | None = None) -> SolveResult:
    """Solve a take's MarkerData with the `[solve]` settings (no files written)."""
    import dataclasses

    from .data import map_take
    from .inference import SolveOptions, solve_take

    model, info = load_weights_cached(weights_for(config.solve.weights, markers.marker_set, markers.labels), config.body.model)
    mapped = map_take(markers, info.labels, name=markers.source.stem if markers.source else "take")
    options = SolveOptions.from_config(config.solve)
    if refine_steps is not None:
        options = dataclasses.replace(options, refine_steps=refine_steps)
    result = solve_take(model, markers, mapped, options)
    result.info["weights"] = str(info.path.name if config.solve.weights == "default" else info.path)
    result.info["network"] = {"cascades": info.spec.cascade_count, "procrustes": info.spec.procrustes}
    return result


def provenance_for(take: Take, config: Config):
    """What the body layer records: version, the solve and body config, hash of markers + weights."""
    from usd_out.stage import Provenance, file_hash

    from .weights import DEDICATED_WEIGHTS_PATHS

    inputs = [take.layer("markers")]
    weights = [weights_path(config.solve.weights)]
    if config.solve.weights == "default":  # which shipped file solves the take depends on its markers
        weights += list(DEDICATED_WEIGHTS_PATHS.values())
    inputs += [w for w in weights if w.exists()]
    return Provenance.for_config(STAGE_NAME, {"solve": config.solve, "body": config.body}, file_hash(*inputs))


def _check_layer(stage) -> None:
    from usd_out.validate import validate_stage

    problems = validate_stage(stage)
    if problems:
        raise RuntimeError(f"body layer fails USD validation: {problems[0]}")


def run(take: Take, config: Config) -> Path:
    """Stage entry: solve `take.layer("markers")` into `take.layer("body")`; return its path."""
    from usd_out.body import write_body_layer
    from usd_out.markers import read_markers_layer

    markers_path = take.layer("markers")
    if not markers_path.exists():
        raise InputError(f"{take.directory}: no markers layer (run the ingest stage first)")
    markers = read_markers_layer(markers_path)
    result = solve_markers(markers, config)
    model, _ = load_weights_cached(weights_for(config.solve.weights, markers.marker_set, markers.labels), config.body.model)
    stats = result.residual_stats()
    path = write_body_layer(
        take.layer("body"),
        result.to_body_result(),
        provenance_for(take, config),
        model=model.body.model,
        model_spec=config.body.model,
        gender=config.body.gender,
        joint_influences=config.output.joint_influences,
        custom_data={"solve": {"weights": result.info.get("weights", ""), "refineSteps": int(config.solve.refine_steps),
                               "residualMedian": stats.get("median", float("nan")),
                               # left out of the fit as bad (label: median distance to its spot [mm])
                               "excludedMarkers": {e["label"]: e["median_distance_mm"] for e in result.info.get("excluded_markers", [])},
                               "swappedMarkers": [" <-> ".join(pair) for pair in result.info.get("swapped_markers", [])]}},
        check=_check_layer,
    )  # fmt: skip
    take.write_metrics(STAGE_NAME, result.metrics())
    return path
