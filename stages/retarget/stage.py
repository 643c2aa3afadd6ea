"""The retarget stage: the solved body motion (body.usdc) onto every rig of `[retarget] rigs`.

    layers = run(take, config)        # -> [DIR/<take>/retarget_<rig>.usdc, ...]

Per rig: one layer `retarget_<rig>.usdc` (see `usd_writer.py`), optionally `retarget_<rig>.bvh`
(`[retarget] export = ["bvh"]`), and the rig's metrics in the `retarget` section of metrics.json
(mapped joints, world-direction error, foot skating before/after clean-up, frames per second).
The same core also retargets a motion file directly (`retarget_file`: a .bvh or UsdSkel motion).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Sequence

from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.rig.bvh import write_bvh
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.rig import Rig, body_rig, load_rig, rig_label
from pipeline.core.take import Take

from .contacts import ContactOptions
from .core import RetargetOptions, RetargetResult, retarget
from .usd_writer import write_rig_usd

__all__ = [
    "STAGE_NAME",
    "EXPORT_FORMATS",
    "options_from_config",
    "provenance_for",
    "read_body_motion",
    "run",
    "write_retarget",
    "retarget_file",
]

STAGE_NAME = "retarget"
EXPORT_FORMATS: tuple[str, ...] = ("bvh",)
"""What `[retarget] export` may list, beside each rig's USD layer."""


def options_from_config(config: Config) -> RetargetOptions:
    """Stage options from `[retarget]` (keys not in the config yet take their defaults)."""
    section = config.retarget
    defaults = RetargetOptions()
    contacts = ContactOptions(
        height=float(getattr(section, "contact_height", defaults.contacts.height)),
        speed=float(getattr(section, "contact_speed", defaults.contacts.speed)),
    )
    return RetargetOptions(
        clean_feet=bool(getattr(section, "clean_feet", defaults.clean_feet)),
        mapping_file=str(getattr(section, "mapping_file", defaults.mapping_file) or ""),
        min_core_joints=int(getattr(section, "min_core_joints", defaults.min_core_joints)),
        contacts=contacts,
    )


def _exports(config: Config) -> tuple[str, ...]:
    exports = tuple(str(e) for e in getattr(config.retarget, "export", ()) or ())
    bad = [e for e in exports if e not in EXPORT_FORMATS]
    if bad:
        raise InputError(f"[retarget] export {bad[0]!r}: unknown format; formats: {', '.join(EXPORT_FORMATS)}")
    return exports


def provenance_for(take: Take, config: Config):
    """What a retarget layer records: version, the [retarget] and [body] sections, the body layer's hash."""
    from usd_out.stage import Provenance, file_hash

    return Provenance.for_config(STAGE_NAME, {"retarget": config.retarget, "body": config.body}, file_hash(take.layer("body")))


def read_body_motion(path: Path) -> tuple[SkeletalMotion, Any]:
    """The solved body motion of a body layer as a SkeletalMotion, and the `BodyLayer` itself."""
    from usd_out.body import read_body_layer

    body = read_body_layer(path, markers=False)
    return body.skeletal_motion("body"), body


def write_retarget(
    result: RetargetResult,
    directory: Path,
    *,
    provenance=None,
    start_time_code: float = 0.0,
    exports: Sequence[str] = (),
) -> list[Path]:
    """Write a retarget's layer (and exports) into `directory`; return the written paths."""
    label = rig_label(result.rig.name)
    layer = directory / f"retarget_{label}.usdc"
    metrics = {k: v for k, v in result.metrics.items() if k not in ("mapping", "direction_error_per_bone_deg")}
    custom = {"mapping": result.mapping.to_dict()["joints"], "metrics": _json_safe(metrics)}
    paths = [write_rig_usd(layer, result.rig, result.motion, provenance, start_time_code=start_time_code, custom_data=custom)]
    if "bvh" in exports:
        paths.append(write_bvh(directory / f"retarget_{label}.bvh", result.motion))
    return paths


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _rig_for(spec: str, body) -> Rig:
    """The rig of a spec; "body" is the take's own shaped body when a body layer is at hand."""
    if spec == "body" and body is not None:
        return body_rig(body.load_model(), body.betas)
    return load_rig(spec)


def run(
    take: Take,
    config: Config,
    *,
    progress: Callable[..., None] | None = None,
    options: RetargetOptions | None = None,
    exports: Sequence[str] | None = None,
) -> list[Path]:
    """Stage entry: retarget `take`'s body layer onto each rig of `[retarget] rigs`.

    `options` / `exports` default to the config's (the CLI passes its flags here). Returns the
    layers written, one `retarget_<rig>.usdc` per rig (the runner accepts a list).
    """
    rigs = [str(r) for r in config.retarget.rigs]
    if not rigs:
        return []
    body_path = take.layer("body")
    if not body_path.is_file():
        raise InputError(f"{body_path}: no body layer (run the solve stage first)")
    options = options_from_config(config) if options is None else options
    exports = _exports(config) if exports is None else tuple(exports)
    motion, body = read_body_motion(body_path)
    provenance = provenance_for(take, config)
    if options != options_from_config(config) or tuple(exports) != _exports(config):
        # Flags beyond the config: record them, so a later `pipeline run` sees the layer as stale.
        provenance = dataclasses.replace(
            provenance, config=dict(provenance.config) | {"retarget_flags": dataclasses.asdict(options) | {"export": list(exports)}}
        )
    start = float(body.frame_numbers[0]) if len(body.frame_numbers) else 0.0
    written: list[Path] = []
    metrics: dict[str, Any] = {}
    for k, spec in enumerate(rigs):
        rig = _rig_for(spec, body)
        rig = dataclasses.replace(rig, name=rig_label(spec))
        result = retarget(motion, rig, options)
        paths = write_retarget(result, take.directory, provenance=provenance, start_time_code=start, exports=exports)
        written.append(paths[0])
        metrics[rig.name] = dict(result.metrics) | {"layer": paths[0].name, "exports": [p.name for p in paths[1:]]}
        if progress is not None:
            progress(k + 1, len(rigs))
    take.write_metrics(STAGE_NAME, metrics)
    return written


def retarget_file(
    source: str | Path,
    rigs: Sequence[str],
    out_dir: str | Path,
    options: RetargetOptions = RetargetOptions(),
    *,
    exports: Sequence[str] = (),
    scale: float | str = "auto",
) -> dict[str, Any]:
    """Retarget a motion file (.bvh, or a UsdSkel .usd* with a SkelAnimation) onto rigs.

    Writes `out_dir/retarget_<rig>.usdc` (+ exports) per rig; returns {rig: metrics + paths}.
    """
    source = Path(source)
    suffix = source.suffix.lower()
    if suffix == ".bvh":
        from pipeline.core.rig.bvh import read_bvh

        motion = read_bvh(source, scale=scale)
    elif suffix in (".usd", ".usda", ".usdc", ".usdz"):
        from pipeline.core.rig.usd_rig import read_usd_motion

        motion = read_usd_motion(source)
    else:
        raise InputError(f"{source}: unsupported motion file {source.suffix!r} (expected .bvh or a UsdSkel .usd file)")
    from usd_out.stage import Provenance, file_hash

    out_dir = Path(out_dir)
    provenance = Provenance(stage=STAGE_NAME, config={"retarget": dataclasses.asdict(options)}, input_hash=file_hash(source))
    results: dict[str, Any] = {}
    for spec in rigs:
        rig = dataclasses.replace(load_rig(spec), name=rig_label(spec))
        result = retarget(motion, rig, options)
        paths = write_retarget(result, out_dir, provenance=provenance, exports=exports)
        results[rig.name] = dict(result.metrics) | {"paths": [str(p) for p in paths]}
    return results
