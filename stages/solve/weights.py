"""Solver weights on disk: the network, what it reads, and how it was trained.

A weights file (`torch.save` of a plain dict, loaded with `weights_only=True`) holds:
    format        "deepmurf-weights/1"
    spec          NetworkSpec fields
    labels        the marker labels of the network's columns (superset names)
    layout        the marker layout the patches came from ("superset", or a user layout's name)
    body          {"name", "fingerprint"} of the body model it was trained on
    state         the network's parameters (float16 to keep the shipped file small)
    train         the training recipe (config, seed, steps, data) and its final loss terms

`load_solver("default")` reads the shipped superset weights under `pipeline/assets/`; a set with
its own shipped model (`DEDICATED_WEIGHTS_PATHS`: mosh) is solved with that one when a take has
enough of its labels (`shipped_weights_for`).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.core.body.model import BodyModel
from pipeline.core.errors import InputError

from .body import SolveBody
from .limits import joint_limits
from .model import DeepMurf
from .network import NetworkSpec
from pipeline.core.paths import ASSETS_DIR

__all__ = [
    "DEDICATED_WEIGHTS_PATHS", "DEFAULT_WEIGHTS_PATH", "WEIGHTS_FORMAT", "SolverInfo", "body_fingerprint", "build_model",
    "load_solver", "load_weights_cached", "save_weights", "shipped_weights_for", "weights_for", "weights_path",
]  # fmt: skip

WEIGHTS_FORMAT = "deepmurf-weights/1"
_ASSETS = ASSETS_DIR
DEFAULT_WEIGHTS_PATH = _ASSETS / "solve_deepmurf_superset.pt"
DEDICATED_WEIGHTS_PATHS: dict[str, Path] = {"mosh": _ASSETS / "solve_deepmurf_mosh.pt"}
"""Shipped models of one marker set each (trained on its layouts only: mosh and mosh67)."""

DEDICATED_MIN_COVERAGE = 0.5
"""A take goes to its set's dedicated model when it has at least this share of the labels of one
of the layouts the model was trained on, else to the superset model, which has seen sparser sets
(the 37-marker qualisys sample, 55 % of the 67: feed-forward median residual 6.0 mm with the mosh
model, 6.7 mm with the superset model)."""


def _dedicated_layouts(marker_set: str) -> list[set[str]]:
    """Superset labels of each layout a dedicated model of `marker_set` is trained on."""
    from pipeline.core.markers.vocabulary import SUPERSET_LABELS

    from .layouts import trained_layout_masks

    masks = trained_layout_masks(SUPERSET_LABELS, marker_set)
    return [{l for l, keep in zip(SUPERSET_LABELS, mask) if keep} for mask in masks.values()]


def shipped_weights_for(marker_set: str, labels) -> Path:
    """The shipped weights file that "default" means for a take of `marker_set` with these labels
    (of that set): its set's dedicated model when shipped and the take covers at least
    `DEDICATED_MIN_COVERAGE` of one of its layouts, else the superset model."""
    from pipeline.core.markers.layout import set_labels_to_superset

    path = DEDICATED_WEIGHTS_PATHS.get(marker_set)
    if path is None or not path.exists():
        return DEFAULT_WEIGHTS_PATH
    to_super = set_labels_to_superset(marker_set)
    take = {to_super[l] for l in labels if l in to_super}
    if any(len(take & layout) >= DEDICATED_MIN_COVERAGE * len(layout) for layout in _dedicated_layouts(marker_set)):
        return path
    return DEFAULT_WEIGHTS_PATH


def body_fingerprint(model: BodyModel) -> str:
    """Short hash of a body's template, faces, blend shapes and skin weights."""
    h = hashlib.sha256()
    for array in (model.v_template, model.faces, model.shapedirs, model.weights, model.J_regressor):
        h.update(np.ascontiguousarray(array, dtype=np.float32 if array.dtype.kind == "f" else np.int64).tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class SolverInfo:
    """What a weights file says about itself (everything but the parameters)."""

    path: Path
    spec: NetworkSpec
    labels: tuple[str, ...]
    layout: str
    body_name: str
    body_fingerprint: str
    train: dict[str, Any]


def build_model(spec: NetworkSpec, body: SolveBody) -> DeepMurf:
    """A DeepMurf model (fresh parameters) for `spec` on `body`."""
    limits = joint_limits(body.model)
    return DeepMurf(spec, body, torch.as_tensor(limits.lower), torch.as_tensor(limits.upper))


def save_weights(path: str | Path, model: DeepMurf, *, train: dict[str, Any] | None = None) -> Path:
    """Write the network's weights (float16) and metadata atomically."""
    from pipeline.core.atomic import atomic_path

    body = model.body
    payload = {
        "format": WEIGHTS_FORMAT,
        "spec": model.spec.to_dict(),
        "labels": list(body.layout.labels),
        "layout": body.layout.name,
        "body": {"name": body.model.name, "fingerprint": body_fingerprint(body.model)},
        "state": {k: v.detach().to(torch.float16) for k, v in model.net.state_dict().items()},
        "train": train or {},
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def _read(path: Path) -> dict[str, Any]:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise InputError(f"{path}: solver weights not found") from None
    except Exception as err:  # noqa: BLE001 - any unreadable file is the user's input
        raise InputError(f"{path}: not a solver weights file ({type(err).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise InputError(f"{path}: not a solver weights file (expected format {WEIGHTS_FORMAT})")
    return payload


def load_solver(spec: str | Path = "default", body_model: BodyModel | None = None, *, layout=None) -> tuple[DeepMurf, SolverInfo]:
    """Load weights ("default" = the shipped ones) into a DeepMurf model in eval mode.

    Args:
        spec: "default" or a path written by `pipeline train`.
        body_model: the body to solve with (default body if None); must be the one trained on.
        layout: the MarkerLayout of the weights' labels (loaded by name if None).
    Raises InputError when the file is missing or unreadable, or was trained on another body.
    """
    from pipeline.core.body import load_body_model
    from pipeline.core.markers.layout import load_layout
    from pipeline.core.markers.vocabulary import SET_LABELS

    path = DEFAULT_WEIGHTS_PATH if str(spec) == "default" else Path(spec)
    if str(spec) == "default" and not path.exists():
        raise InputError(f"the shipped solver weights are missing ({path}); train them with the recipe in stages/solve/RECIPE.md")
    payload = _read(path)
    model = body_model if body_model is not None else load_body_model("default")
    if payload["body"]["fingerprint"] != body_fingerprint(model):
        raise InputError(
            f"{path}: weights were trained on body model {payload['body']['name']!r} "
            f"({payload['body']['fingerprint']}), not on {model.name!r}; train weights for this body"
        )
    known = {f.name for f in fields(NetworkSpec)}
    net_spec = NetworkSpec(**{k: v for k, v in payload["spec"].items() if k in known})
    labels = tuple(payload["labels"])
    if layout is None:
        # a network of one shipped set reads superset names on superset patches (recipe.network_layout)
        name = payload["layout"]
        layout = load_layout("superset" if name in SET_LABELS else name)
        if tuple(layout.labels) != labels:
            layout = layout.subset(labels, name=name)
    if tuple(layout.labels) != labels:
        layout = layout.subset(labels)
    deepmurf = build_model(net_spec, SolveBody(model, layout))
    state = {k: v.to(torch.float32) for k, v in payload["state"].items()}
    deepmurf.net.load_state_dict(state)
    deepmurf.eval()
    if payload.get("train", {}).get("augment_poses"):  # trained on mirrored poses: symmetric
        deepmurf.use_mirror_average(True)
    info = SolverInfo(
        path=path, spec=net_spec, labels=labels, layout=payload["layout"],
        body_name=payload["body"]["name"], body_fingerprint=payload["body"]["fingerprint"], train=payload.get("train", {}),
    )  # fmt: skip
    return deepmurf, info


def weights_path(spec: str) -> Path:
    """The file of a `[solve] weights` spec ("default" is the shipped superset model)."""
    return DEFAULT_WEIGHTS_PATH if spec == "default" else Path(spec)


def weights_for(spec: str, marker_set: str, labels) -> str:
    """The weights spec a take of `marker_set` with `labels` is solved with: `spec` itself, or for
    "default" the shipped file for the take (`shipped_weights_for`: a set's own model)."""
    if spec != "default":
        return spec
    path = shipped_weights_for(marker_set, labels)
    return "default" if path == DEFAULT_WEIGHTS_PATH else str(path)


@lru_cache(maxsize=4)
def _load_cached(spec: str, body_spec: str, mtime: float):
    from pipeline.core.body import load_body_model

    return load_solver(spec, load_body_model(body_spec))


def load_weights_cached(spec: str, body_spec: str = "default"):
    """(DeepMurf model, SolverInfo) for a weights spec, cached per file version (its mtime), so a
    process that solves many takes loads each network once."""
    path = weights_path(spec)
    mtime = path.stat().st_mtime if path.exists() else 0.0
    return _load_cached(spec, body_spec, mtime)
