"""The retarget stage: the solved body motion (body.usdc) onto every rig of `[retarget] rigs`.

    layers = STAGE.run(take, config, progress)     # -> [DIR/<take>/retarget_<rig>.usdc, ...]

`STAGE.check` refuses unknown rigs, missing rig files and unknown export formats before any stage
runs. Every option comes from `[retarget]` (the CLI's flags are config overrides), so the layer's
provenance says exactly how it was made.

Per rig: one layer `retarget_<rig>.usdc` (see `usd_out/retarget.py`), optionally `retarget_<rig>.bvh`
(`[retarget] export = ["bvh"]`), and the rig's metrics in the `retarget` section of metrics.json
(mapped joints and fingers, world-direction error, foot skating before/after clean-up, frames per
second). A body solved with fingers (52 joints) drives every rig's finger bones its mapping finds.
The same core also retargets a motion file directly (`retarget_file`: a .bvh or UsdSkel motion).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.rig.bvh import write_bvh
from pipeline.core.rig.motion import SkeletalMotion
from pipeline.core.rig.rig import Rig, body_rig, rig_label
from pipeline.core.stage import Progress, StageDef, no_progress
from pipeline.core.take import Take
from usd_out.retarget import write_rig_usd
from usd_out.rig import USD_SUFFIXES, load_rig, rig_reader

from .core import RetargetOptions, RetargetResult, retarget

__all__ = [
    "STAGE",
    "STAGE_NAME",
    "RIG_EXPORT_FORMATS",
    "provenance_for",
    "read_body_motion",
    "run",
    "write_retarget",
    "retarget_file",
]

STAGE_NAME = "retarget"
RIG_EXPORT_FORMATS: tuple[str, ...] = ("bvh",)
"""What `[retarget] export` may list, beside each rig's USD layer."""



def check_rig(spec: str) -> None:
    """Refuse a rig spec that is neither a built-in rig nor an existing rig file of a type we read
    (the loader's own name and suffix rules, without reading the file)."""
    if rig_reader(spec) is not None and not Path(spec).expanduser().is_file():
        raise InputError(f"{spec}: no such rig file")


def enabled(config: Config) -> bool:
    """No rigs switch the stage off."""
    return bool(config.retarget.rigs)


def check(config: Config) -> None:
    """Refuse unknown rigs, missing rig files and unknown export formats before any stage runs."""
    for spec in config.retarget.rigs:
        check_rig(str(spec))
    _exports(config)


def layers(take: Take, config: Config) -> list[Path]:
    return [take.layer(f"retarget_{rig_label(str(r))}") for r in config.retarget.rigs]


def _exports(config: Config) -> tuple[str, ...]:
    exports = tuple(str(e) for e in config.retarget.export)
    bad = [e for e in exports if e not in RIG_EXPORT_FORMATS]
    if bad:
        raise InputError(f"--export {bad[0]}: unknown rig export format; formats: {', '.join(RIG_EXPORT_FORMATS)}")
    return exports


def provenance_for(take: Take, config: Config):
    """What a retarget layer records: version, the [retarget] and [body] sections, the body layer's
    hash; None while there is no body layer."""
    from usd_out.stage import Provenance, file_hash

    if not take.layer("body").is_file():
        return None
    return Provenance.for_config(STAGE_NAME, {"retarget": config.retarget, "body": config.body}, file_hash(take.layer("body")))


def read_body_motion(path: Path) -> tuple[SkeletalMotion, Any]:
    """The solved body motion of a body layer as a SkeletalMotion (SMPL-H's 52 joints where the
    solve had fingers: they drive the rigs' finger bones), and the `BodyLayer` itself."""
    from usd_out.body import read_body_layer

    body = read_body_layer(path, markers=False, hands=True)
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


def run(take: Take, config: Config, progress: Progress = no_progress) -> list[Path]:
    """Stage entry: retarget `take`'s body layer onto each rig of `[retarget] rigs`; return the
    layers written, one `retarget_<rig>.usdc` per rig (unknown rigs and export formats are
    refused as they are read, `load_rig` and `_exports`)."""
    rigs = [str(r) for r in config.retarget.rigs]
    if not rigs:
        return []
    body_path = take.layer("body")
    if not body_path.is_file():
        raise InputError(f"{body_path}: no body layer (run the solve stage first)")
    options = RetargetOptions.from_config(config.retarget)
    exports = _exports(config)
    # Hashed before the body is read: the layers record the body they were retargeted from.
    provenance = provenance_for(take, config)
    motion, body = read_body_motion(body_path)
    start = float(body.frame_numbers[0]) if len(body.frame_numbers) else 0.0
    written: list[Path] = []
    metrics: dict[str, Any] = {}
    progress(0, len(rigs))
    for k, spec in enumerate(rigs):
        rig = _rig_for(spec, body)
        rig = dataclasses.replace(rig, name=rig_label(spec))
        result = retarget(motion, rig, options)
        paths = write_retarget(result, take.directory, provenance=provenance, start_time_code=start, exports=exports)
        written.append(paths[0])
        metrics[rig.name] = dict(result.metrics) | {"layer": paths[0].name, "exports": [p.name for p in paths[1:]]}
        progress(k + 1, len(rigs))
    take.write_metrics(STAGE_NAME, metrics)
    return written


def summary(take: Take, config: Config) -> dict[str, Any]:
    """Per rig: mapped joints and world-direction error [deg], from the stage's metrics."""
    section = take.read_metrics().get(STAGE_NAME, {})
    rigs = {}
    for name, m in (section.items() if isinstance(section, dict) else ()):
        if isinstance(m, dict):
            rigs[name] = {"mapped_joints": m.get("mapped_joints"), "direction_error_deg": m.get("direction_error_deg")}
    return {"rigs": rigs} if rigs else {}


STAGE = StageDef(
    name=STAGE_NAME, needs=("solve",), layers=layers, provenance=provenance_for, run=run,
    enabled=enabled, check=check, summary=summary,
)


def retarget_file(
    source: str | Path,
    rigs: Sequence[str],
    out_dir: str | Path,
    options: RetargetOptions | None = None,
    *,
    exports: Sequence[str] = (),
    scale: float | str = "auto",
) -> dict[str, Any]:
    """Retarget a motion file (.bvh, or a UsdSkel .usd* with a SkelAnimation) onto rigs.

    Writes `out_dir/retarget_<rig>.usdc` (+ exports) per rig; returns {rig: metrics + paths}.
    """
    options = RetargetOptions() if options is None else options
    source = Path(source)
    suffix = source.suffix.lower()
    if suffix == ".bvh":
        from pipeline.core.rig.bvh import read_bvh

        motion = read_bvh(source, scale=scale)
    elif suffix in USD_SUFFIXES:
        from usd_out.rig import read_usd_motion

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
