"""The solve stage: `markers.usdc` -> `body.usdc` + the `solve` section of metrics.json.

`run` reads the markers layer, solves it (`inference.solve_markers`: the weights for its marker
set, DeepMurf, alignment, refinement; then the hands, when the take has hand markers, on the
52-joint body: `with_hands.add_hands`; a take of a hand alone has only that), writes the UsdSkel body layer through
`usd_out.body.write_body_layer` (validated with `pxr.UsdValidation` before it is saved) and the
metrics (residual statistics, and per frame every marker's residual). It runs torch on
`[solve] torch_threads` threads (default 1: see pipeline.toml).
"""

from __future__ import annotations

import contextlib
import warnings
from pathlib import Path
from typing import Any

from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.stage import Progress, StageDef, no_progress
from pipeline.core.take import Take

__all__ = ["STAGE", "STAGE_NAME", "provenance_for", "run"]

STAGE_NAME = "solve"


def provenance_for(take: Take, config: Config):
    """What the body layer records: version, the solve and body config, hash of markers + weights
    (None while there is no markers layer to hash)."""
    from usd_out.stage import Provenance, file_hash

    from .weights import DEDICATED_WEIGHTS_PATHS, weights_path

    markers = take.layer("markers")
    if not markers.is_file():
        return None
    weights = [weights_path(config.solve.weights)]
    if config.solve.weights == "default":  # which shipped file solves the take depends on its markers
        weights += list(DEDICATED_WEIGHTS_PATHS.values())
    inputs = [markers] + [w for w in weights if w.exists()]
    return Provenance.for_config(STAGE_NAME, {"solve": config.solve, "body": config.body}, file_hash(*inputs))


def run(take: Take, config: Config, progress: Progress = no_progress) -> list[Path]:
    """Stage entry: solve `take.layer("markers")` into `take.layer("body")`; return [its path]."""
    from usd_out.body import write_body_layer
    from usd_out.markers import read_markers_layer

    from pipeline.core.body import load_body_model
    from pipeline.core.markers.hands import HANDS_ONLY
    from pipeline.core.markers.layout import superset_to_set_labels

    from .inference import solve_markers
    from .quality import body_checks
    from .weights import load_weights_cached, weights_for
    from .with_hands import add_hands, hand_sides

    markers_path = take.layer("markers")
    if not markers_path.exists():
        raise InputError(f"{take.directory}: no markers layer (run the ingest stage first)")
    # Hashed before it is read: the body layer records the markers it was solved from.
    provenance = provenance_for(take, config)
    markers = read_markers_layer(markers_path)
    progress(0, 2)
    hands_alone = markers.marker_set == HANDS_ONLY
    with_hands = hands_alone or bool(hand_sides(markers))
    unseen: list[str] = []
    if not hands_alone:
        model, _ = load_weights_cached(weights_for(config.solve.weights, markers.marker_set, markers.labels), config.body.model)
        unseen = _unseen_regions(markers, config, model.body.model)
    # the hands are solved on the 52-joint SMPL-H layout of the same body
    body_model = load_body_model(config.body.model, hands=True) if with_hands else model.body.model
    with warnings.catch_warnings(), torch_threads(config.solve.torch_threads):
        # NaN-aware reductions over markers missing in every frame are expected (a missing marker
        # is NaN) and handled; numpy's "All-NaN slice" would only break the one-line stderr.
        warnings.simplefilter("ignore", RuntimeWarning)
        result = None if hands_alone else solve_markers(markers, config)
        # is the body right? (what a low residual cannot say: skin distance, feet, spots; ~1 s)
        checks = None if hands_alone else body_checks(model.body.model, markers, result)
        if with_hands:  # the hands on the solved body (or alone)
            result = add_hands(markers, body_model, result, steps=config.solve.hand_refine_steps)
    progress(1, 2)
    take_label = superset_to_set_labels(markers.marker_set)
    stats = result.residual_stats()
    path = write_body_layer(
        take.layer("body"),
        result.to_body_result(),
        provenance,
        model=body_model,
        model_spec=config.body.model,
        gender=config.body.gender,
        joint_influences=config.output.joint_influences,
        custom_data={"solve": {"weights": result.info.get("weights", ""), "refineSteps": int(config.solve.refine_steps),
                               "residualMedian": stats.get("median", float("nan")),
                               # left out of the fit as bad (label: median distance to its spot [mm])
                               "excludedMarkers": {take_label(e["label"]): e["median_distance_mm"] for e in result.info.get("excluded_markers", [])},
                               "swappedMarkers": [" <-> ".join(map(take_label, pair)) for pair in result.info.get("swapped_markers", [])],
                               # body regions no marker of the take watches: their pose is the network's guess
                               "unseenRegions": unseen,
                               # is the body right (quality.body_checks; floor left out where not checked)
                               "bodyChecks": {k: v for k, v in (checks or {}).items() if v is not None}}},
    )  # fmt: skip
    take.write_metrics(STAGE_NAME, result.metrics() | {"unseen_regions": unseen, "body_checks": checks})
    progress(2, 2)
    return [path]


@contextlib.contextmanager
def torch_threads(count: int):
    """torch's intra-op threads set to `count` inside the block (0: left as they are), restored after."""
    import torch

    if count < 0:
        raise InputError(f"[solve] torch_threads must be 0 (torch's default) or more, got {count}")
    before = torch.get_num_threads()
    if count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _unseen_regions(markers, config: Config, body_model) -> list[str]:
    """Body regions the take's layout covers where none of its markers is ever observed."""
    from pipeline.core.markers.layout import load_layout
    from pipeline.core.markers.regions import marker_regions, unseen_regions

    try:
        layout = load_layout(markers.marker_set, layout_file=config.markers.layout_file)
        regions = marker_regions(layout, body_model)
    except (InputError, IndexError, OSError):  # a user layout for another body: no region check
        return []
    return unseen_regions(markers.labels, markers.valid, regions)


def layers(take: Take, config: Config) -> list[Path]:
    return [take.layer("body")]


def summary(take: Take, config: Config) -> dict[str, Any]:
    """Marker residual median / p95 [mm], the markers left out or swapped and the body checks, from the body layer."""
    from usd_out.body import read_body_custom_data

    custom = read_body_custom_data(take.layer("body"))
    stats = custom.get("residual", {})
    out: dict[str, Any] = {}
    for key in ("median", "p95"):
        if isinstance(stats.get(key), (int, float)):
            out[f"residual_{key}_mm"] = round(1000.0 * float(stats[key]), 3)
    solve = custom.get("solve", {}) or {}
    out["excluded_markers"] = {str(k): float(v) for k, v in (solve.get("excludedMarkers") or {}).items()}
    out["swapped_markers"] = [str(v) for v in solve.get("swappedMarkers") or []]
    if solve.get("bodyChecks"):
        out["body_checks"] = dict(solve["bodyChecks"])
    warnings = []
    unseen = [str(r) for r in solve.get("unseenRegions") or []]
    if unseen:
        warnings.append(f"no marker observed on the {', '.join(unseen)}: the pose there is a guess")
    if out["excluded_markers"]:
        warnings.append("markers left out of the fit as bad: "
                        + ", ".join(f"{label} ({mm:.0f} mm)" for label, mm in out["excluded_markers"].items()))
    median = out.get("residual_median_mm")
    if median is not None and median > config.run.warn_residual_mm:
        warnings.append(f"marker residual median {median:.1f} mm is above [run] warn_residual_mm "
                        f"= {config.run.warn_residual_mm:g} mm")
    out["warnings"] = warnings
    return out


STAGE = StageDef(name=STAGE_NAME, needs=("ingest",), layers=layers, provenance=provenance_for, run=run, summary=summary)
