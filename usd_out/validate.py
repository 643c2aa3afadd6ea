"""Validate a written layer with OpenUSD's validation framework (`pxr.UsdValidation`).

Every validator registered with the `UsdValidation.ValidationRegistry` runs (core, UsdGeom,
UsdSkel, UsdShade, UsdPhysics, ... as usd-core ships them), except the package validators for
.usdz files when the layer is not one. Schema-typed validators only visit prims of their type.
"""

from __future__ import annotations

import os
from pathlib import Path

try:
    from pxr import Sdf, Tf, Usd, UsdValidation
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

__all__ = ["validate_layer", "validate_stage", "validator_names"]

_USDZ_KEYWORD = "UsdzValidators"


def validator_names(*, usdz: bool = False) -> list[str]:
    """Names of the registered validators `validate_layer` runs (usdz ones only for packages)."""
    registry = UsdValidation.ValidationRegistry()
    return sorted(
        meta.name
        for meta in registry.GetAllValidatorMetadata()
        if not meta.isSuite and (usdz or _USDZ_KEYWORD not in meta.GetKeywords())
    )


def validate_stage(stage: Usd.Stage, *, usdz: bool = False, include_warnings: bool = True) -> list[str]:
    """Problems the registered validators find on an open stage, one line each ([] = clean)."""
    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadValidatorsByName(validator_names(usdz=usdz))
    context = UsdValidation.ValidationContext(validators)
    kinds = {UsdValidation.ValidationErrorType.Error}
    if include_warnings:
        kinds.add(UsdValidation.ValidationErrorType.Warn)
    problems = []
    for error in context.Validate(stage):
        if error.GetType() not in kinds:
            continue
        sites = sorted({str(s.GetPrim().GetPath()) for s in error.GetSites() if s.IsPrim()})
        where = f" at {', '.join(sites)}" if sites else ""
        problems.append(f"{error.GetValidator().GetMetadata().name}: {error.GetName()}{where}: {error.GetMessage()}")
    return problems


def validate_layer(path: str | os.PathLike, *, include_warnings: bool = True) -> list[str]:
    """Open the layer at `path` as a stage and return its validation problems ([] = clean).

    A file that is missing or that USD cannot open is reported as a problem, not raised.
    """
    path = Path(path)
    if not path.is_file():
        return [f"{path}: no such file"]
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
        if layer is not None and not layer.dirty:
            layer.Reload()  # a layer still cached from an earlier open: see the file as it is now
    except Tf.ErrorException as err:
        return [f"{path}: USD cannot open it: {' '.join(str(err).split())}"]
    if layer is None:
        return [f"{path}: USD cannot open it"]
    stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    return validate_stage(stage, usdz=path.suffix.lower() == ".usdz", include_warnings=include_warnings)
