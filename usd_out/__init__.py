"""USD authoring and reading: all of the project's `pxr` use lives in this package.

Submodules, one layer or file kind each: `stage` (metadata, provenance, plain data), `validate`,
`markers`, `body`, `garment` (the garment layer), `retarget` (retargeted rig layers), `rig` (UsdSkel
rigs / motions read from files, and the full `--rig` loader), `mesh` (a user's USD mesh),
`compose` (the take's root layer). Submodules import `pxr` (usd-core); importing this package alone
does not, its names load lazily.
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
    "plain_data",
    "USD_ERRORS",
    "validate_layer",
    "validate_stage",
    "write_markers_layer",
    "read_markers_layer",
    "MARKERS_PRIM_PATH",
    "GARMENT_PRIM_PATH",
    "GarmentLayer",
    "write_garment_layer",
    "read_garment_layer",
    "read_garment_points",
    "material_params",
    "write_rig_usd",
    "rig_prim_path",
    "usd_local_transforms",
    "read_usd_rig",
    "read_usd_motion",
    "load_rig",
    "read_usd_mesh",
]

_HOME = {
    "Provenance": "stage",
    "file_hash": "stage",
    "write_layer_stage": "stage",
    "set_stage_metadata": "stage",
    "open_layer_stage": "stage",
    "read_provenance": "stage",
    "is_up_to_date": "stage",
    "plain_data": "stage",
    "USD_ERRORS": "stage",
    "validate_layer": "validate",
    "validate_stage": "validate",
    "write_markers_layer": "markers",
    "read_markers_layer": "markers",
    "MARKERS_PRIM_PATH": "markers",
    "GARMENT_PRIM_PATH": "garment",
    "GarmentLayer": "garment",
    "write_garment_layer": "garment",
    "read_garment_layer": "garment",
    "read_garment_points": "garment",
    "material_params": "garment",
    "write_rig_usd": "retarget",
    "rig_prim_path": "retarget",
    "usd_local_transforms": "retarget",
    "read_usd_rig": "rig",
    "read_usd_motion": "rig",
    "load_rig": "rig",
    "read_usd_mesh": "mesh",
}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
