"""Marker layouts: each label of a set -> a patch of body-model vertex ids (moshpp JSON format).

File format (as moshpp and SOMA read it, so layouts travel between tools):
    {"surface_model_type": "default",
     "markersets": [{"type": "body", "distance_from_skin": 0.0095,
                     "indices": {"C7": [vid, ...], "LFHD": vid, ...}}]}
A list of ids is a patch (the marker may sit on any of them); a single int is a one-vertex patch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from pipeline.core.errors import InputError
from .vocabulary import MARKER_SET_NAMES, SET_LABELS, SUPERSET_LABELS, superset_label
from ..paths import ASSETS_DIR

__all__ = [
    "DEFAULT_DISTANCE_FROM_SKIN",
    "LAYOUT_DIR",
    "MarkerLayout",
    "load_layout",
    "read_layout_file",
    "set_labels_to_superset",
    "superset_to_set_labels",
    "write_layout_file",
]

DEFAULT_DISTANCE_FROM_SKIN = 0.0095
LAYOUT_DIR = ASSETS_DIR / "markers"


@dataclass(frozen=True, eq=False)
class MarkerLayout:
    """A marker set on one body model.

    Attributes:
        name: set name (cmu41, pig39, mosh, superset, or a user layout's file stem).
        labels: (M,) marker labels in layout order.
        patches: M int arrays of vertex ids.
        distance_from_skin: (M,) marker centre to skin [m].
        surface_model_type: body model the vertex ids refer to.
    """

    name: str
    labels: tuple[str, ...]
    patches: tuple[np.ndarray, ...]
    distance_from_skin: np.ndarray
    surface_model_type: str = "default"

    @property
    def marker_count(self) -> int:
        return len(self.labels)

    def index(self, label: str) -> int:
        return self.labels.index(label)

    def padded_patches(self) -> tuple[np.ndarray, np.ndarray]:
        """Patches as a padded (M, K) int32 array (padding repeats the first id) and (M,) counts."""
        counts = np.array([len(p) for p in self.patches], dtype=np.int32)
        padded = np.zeros((self.marker_count, int(counts.max())), dtype=np.int32)
        for m, patch in enumerate(self.patches):
            padded[m, : len(patch)] = patch
            padded[m, len(patch):] = patch[0]
        return padded, counts

    def median_vertices(self, vertices: np.ndarray) -> np.ndarray:
        """(M,) the patch vertex nearest to each patch's centroid on mesh `vertices` (V, 3)."""
        out = np.empty(self.marker_count, dtype=np.int64)
        for m, patch in enumerate(self.patches):
            pts = vertices[patch]
            out[m] = patch[np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1))]
        return out

    def marker_positions(self, vertices: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(M, 3) nominal marker centres: patch centroid pushed out by distance_from_skin [m]."""
        centres = np.stack([vertices[p].mean(axis=0) for p in self.patches])
        n = np.stack([normals[p].mean(axis=0) for p in self.patches])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return centres + self.distance_from_skin[:, None] * n

    def subset(self, labels: Sequence[str], name: str | None = None) -> "MarkerLayout":
        """The layout restricted to `labels` (in that order)."""
        idx = [self.index(l) for l in labels]
        return MarkerLayout(
            name=name or self.name,
            labels=tuple(labels),
            patches=tuple(self.patches[i] for i in idx),
            distance_from_skin=self.distance_from_skin[idx],
            surface_model_type=self.surface_model_type,
        )

    def to_json(self) -> dict:
        groups: dict[float, dict[str, list[int]]] = {}
        for label, patch, dist in zip(self.labels, self.patches, self.distance_from_skin):
            groups.setdefault(round(float(dist), 6), {})[label] = [int(v) for v in patch]
        return {
            "surface_model_type": self.surface_model_type,
            "markersets": [
                {"type": "body", "distance_from_skin": dist, "indices": indices}
                for dist, indices in groups.items()
            ],
        }


def read_layout_file(path: str | Path, *, vertex_count: int | None = None) -> MarkerLayout:
    """Read a moshpp-format layout; vertex ids are checked against `vertex_count` if given."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: marker layout not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not a JSON marker layout ({err})") from None
    if not isinstance(data, Mapping) or not isinstance(data.get("markersets"), list):
        raise InputError(f"{path}: marker layout needs a 'markersets' list")
    labels, patches, dists = [], [], []
    for entry in data["markersets"]:
        if not isinstance(entry, Mapping) or not isinstance(entry.get("indices"), Mapping):
            raise InputError(f"{path}: every markerset needs an 'indices' table")
        dist = entry.get("distance_from_skin", DEFAULT_DISTANCE_FROM_SKIN)
        if not isinstance(dist, (int, float)) or not 0 <= dist < 0.2:
            raise InputError(f"{path}: distance_from_skin {dist!r} is not a distance in metres")
        for label, ids in entry["indices"].items():
            ids = [ids] if isinstance(ids, int) else ids
            if not isinstance(ids, list) or not ids or not all(isinstance(i, int) and i >= 0 for i in ids):
                raise InputError(f"{path}: marker {label!r} needs a vertex id or a non-empty list of ids")
            if vertex_count is not None and max(ids) >= vertex_count:
                raise InputError(f"{path}: marker {label!r} uses vertex {max(ids)} but the body has {vertex_count}")
            labels.append(str(label))
            patches.append(np.asarray(ids, dtype=np.int64))
            dists.append(float(dist))
    if not labels:
        raise InputError(f"{path}: marker layout has no markers")
    return MarkerLayout(
        name=path.stem,
        labels=tuple(labels),
        patches=tuple(patches),
        distance_from_skin=np.asarray(dists),
        surface_model_type=str(data.get("surface_model_type", "unknown")),
    )


def write_layout_file(layout: MarkerLayout, path: str | Path) -> Path:
    from pipeline.core.atomic import atomic_write_text

    return atomic_write_text(path, json.dumps(layout.to_json(), indent=1) + "\n")


def load_layout(name: str, *, body_name: str = "default", layout_file: str = "") -> MarkerLayout:
    """A shipped set by name for the default body, or a user layout file (overrides the name).

    User SMPL bodies have other vertex ids: they need their own `layout_file`.
    """
    if layout_file:
        return read_layout_file(layout_file)
    if name not in MARKER_SET_NAMES:
        raise InputError(f"unknown marker set {name!r}; known: {', '.join(MARKER_SET_NAMES)}")
    if body_name != "default":
        raise InputError(
            f"the shipped marker sets are authored on the default body; give a layout for the "
            f"{body_name} body with [markers] layout_file"
        )
    layout = read_layout_file(LAYOUT_DIR / f"{name}.json")
    # The file groups labels by distance from skin; shipped sets keep their canonical order.
    order = SET_LABELS.get(name, SUPERSET_LABELS)
    return layout.subset(order, name=name)


def set_labels_to_superset(set_name: str) -> dict[str, str]:
    """Label of `set_name` -> its superset label."""
    if set_name == "superset":
        return {l: l for l in SUPERSET_LABELS}
    return {l: superset_label(l, set_name) for l in SET_LABELS[set_name]}


def superset_to_set_labels(set_name: str) -> Callable[[str], str]:
    """superset label -> the label `set_name` calls it (the file's `LSHN`, not the superset's
    `LSHIN`), the label itself where the set has none (or the set is unknown)."""
    try:
        to_set = {network: label for label, network in set_labels_to_superset(set_name).items()}
    except (InputError, KeyError):
        to_set = {}
    return lambda label: to_set.get(label, label)
