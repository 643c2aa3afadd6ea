"""USD authoring and reading: stage metadata and provenance, markers, validation.

Submodules import `pxr` (usd-core); importing this package alone does not, its names load lazily.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "Provenance",
    "file_hash",
    "write_layer_stage",
    "set_stage_metadata",
    "open_layer_stage",
    "read_provenance",
    "is_up_to_date",
    "validate_layer",
    "validate_stage",
    "write_markers_layer",
    "read_markers_layer",
    "MARKERS_PRIM_PATH",
]

_HOME = {
    "Provenance": "stage",
    "file_hash": "stage",
    "write_layer_stage": "stage",
    "set_stage_metadata": "stage",
    "open_layer_stage": "stage",
    "read_provenance": "stage",
    "is_up_to_date": "stage",
    "validate_layer": "validate",
    "validate_stage": "validate",
    "write_markers_layer": "markers",
    "read_markers_layer": "markers",
    "MARKERS_PRIM_PATH": "markers",
}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
