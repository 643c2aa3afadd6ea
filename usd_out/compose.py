"""The take's root layer `<take>.usda`: every stage layer as a sublayer, strongest first.

    #usda 1.0
    (
        customLayerData = {dictionary pipeline = {string version, string stage = "compose",
                           string take, string source, string[] layers}}
        defaultPrim = "Take"
        endTimeCode = 5202
        framesPerSecond = 120
        metersPerUnit = 1
        startTimeCode = 1
        subLayers = [@./garment.usdc@, @./body.usdc@, @./markers.usdc@]
        timeCodesPerSecond = 120
        upAxis = "Y"
    )

Sublayer paths are relative to the root layer, so a take folder can be moved or copied as a
whole. Later stages are stronger (a stage may refine what an earlier one wrote). A sublayer
with another timeCodesPerSecond (the garment, at the simulation rate) is retimed by USD itself
(the sublayer offset scale is the ratio of the two rates), so its samples land at the right
seconds in the take's frame-number time codes. The root layer holds no prims of its own.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

try:
    from pxr import Sdf, Usd
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline import __version__
from pipeline.core.atomic import atomic_path

from .stage import PROVENANCE_KEY, _to_vt, set_stage_metadata

__all__ = ["compose_take", "layer_timing", "sublayer_paths"]


def layer_timing(path: str | os.PathLike) -> tuple[float, float, float]:
    """(timeCodesPerSecond, startTimeCode, endTimeCode) of a layer, read from its metadata only."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    if layer is None:
        raise OSError(f"{path}: cannot open as a USD layer")
    return float(layer.timeCodesPerSecond), float(layer.startTimeCode), float(layer.endTimeCode)


def _relative(layer: Path, root_dir: Path) -> str:
    relative = os.path.relpath(Path(layer).resolve(), root_dir.resolve())
    relative = relative.replace(os.sep, "/")
    return relative if relative.startswith(".") else f"./{relative}"


def compose_take(
    path: str | os.PathLike,
    layers: Sequence[str | os.PathLike],
    *,
    time_codes_per_second: float | None = None,
    start_time_code: float | None = None,
    end_time_code: float | None = None,
    default_prim: str = "Take",
    take_name: str = "",
    source: str = "",
    custom_data: Mapping[str, Any] | None = None,
    check: Callable[[Usd.Stage], None] | None = None,
) -> Path:
    """Write the root layer at `path` (.usda, atomically) sublayering `layers`, strongest first.

    The rate and range default to those of the weakest layer that has samples (the markers or
    body layer: the take's own rate). `check(stage)` runs on the composed stage before the rename
    (raise there to keep the old root layer).
    """
    path = Path(path)
    layers = [Path(p) for p in layers]
    if not layers:
        raise ValueError("a root layer needs at least one sublayer")
    missing = [str(p) for p in layers if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"sublayer(s) missing: {', '.join(missing)}")
    if time_codes_per_second is None or start_time_code is None or end_time_code is None:
        tcps, start, end = layer_timing(layers[-1])
        time_codes_per_second = tcps if time_codes_per_second is None else time_codes_per_second
        start_time_code = start if start_time_code is None else start_time_code
        end_time_code = end if end_time_code is None else end_time_code
    relative = [_relative(p, path.parent) for p in layers]

    with atomic_path(path) as tmp:
        layer = Sdf.Layer.CreateNew(str(tmp))
        if layer is None:  # pragma: no cover
            raise OSError(f"{path}: cannot create a USD layer")
        try:
            layer.subLayerPaths = relative
            stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
            # The sublayers define the default prim; setting it here authors only metadata.
            set_stage_metadata(
                stage,
                time_codes_per_second=float(time_codes_per_second),
                start_time_code=float(start_time_code),
                end_time_code=float(end_time_code),
                default_prim=default_prim,
            )
            characters = _author_character_variants(stage, default_prim)
            layer.documentation = f"Take {take_name or path.stem}: composed by the mocap pipeline {__version__}"
            info = {
                "version": __version__,
                "stage": "compose",
                "take": take_name or path.stem,
                "source": str(source),
                "layers": relative,
                "characters": characters,
            } | dict(custom_data or {})
            data = dict(layer.customLayerData)
            data[PROVENANCE_KEY] = _to_vt(info)
            layer.customLayerData = data
            if check is not None:
                check(stage)
            if not layer.Save():  # pragma: no cover
                raise OSError(f"{path}: USD could not save the layer")
        finally:
            del layer
    return path


CHARACTER_VARIANT_SET = "character"
"""The variant set on the take's prim that shows one character at a time (see `compose_take`)."""

_SOLVED_BODY_PRIMS = ("Body", "FittedMarkers", "Garment")
"""The solved body and what belongs to it: the fitted markers and the garment fitted to its shape."""


def _author_character_variants(stage: Usd.Stage, default_prim: str) -> list[str]:
    """Give the take's prim a `character` variant set when it holds retargeted rigs besides the
    solved body, so a DCC shows one character at a time instead of the rigs standing inside the
    body: variant "solved" (the default) deactivates the rigs, variant "<rig>" the solved body, its
    fitted markers and garment, and the other rigs. The observed markers stay in every variant.
    Returns the variant names (empty when there is nothing to choose)."""
    take = stage.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(default_prim))
    if not take:
        return []
    children = [c.GetName() for c in take.GetChildren()]
    rigs = [name for name in children if name.startswith("Retarget_")]
    if not rigs or "Body" not in children:
        return []
    solved = [name for name in _SOLVED_BODY_PRIMS if name in children]
    # "solved", not "body": a rig may be called "body" (the solved body's own skeleton as a rig)
    hidden = {"solved": rigs} | {rig[len("Retarget_"):]: solved + [r for r in rigs if r != rig] for rig in rigs}
    variants = take.GetVariantSets().AddVariantSet(CHARACTER_VARIANT_SET)
    for name, prims in hidden.items():
        variants.AddVariant(name)
        variants.SetVariantSelection(name)
        with variants.GetVariantEditContext():
            for prim in prims:
                stage.OverridePrim(take.GetPath().AppendChild(prim)).SetActive(False)
    variants.SetVariantSelection("solved")
    return list(hidden)


def sublayer_paths(path: str | os.PathLike) -> list[Path]:
    """The sublayers of a root layer, resolved to absolute paths, strongest first."""
    path = Path(path)
    layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    if layer is None:
        raise OSError(f"{path}: cannot open as a USD layer")
    return [(path.parent / p).resolve() for p in layer.subLayerPaths]
