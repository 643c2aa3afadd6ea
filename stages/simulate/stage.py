"""The simulate stage: body.usdc -> garment.usdc (+ the `simulate` section of metrics.json).

`STAGE.check` validates `[simulate] garment` before any stage runs (a built-in name, "none", or an
existing .obj / .usd file); `run` drapes and animates it on the solved body and writes the layer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.config import Config, SimulateConfig
from pipeline.core.errors import InputError
from pipeline.core.stage import Progress, StageDef, no_progress
from pipeline.core.take import Take
from usd_out.garment import write_garment_layer

from .driver import simulate_garment
from .garments import BUILTIN_GARMENTS, Garment, build_builtin_garment, offset_garment
from .motion import motion_from_body_layer
from .user_garment import GARMENT_SUFFIXES, check_user_garment, load_user_garment

__all__ = ["STAGE", "STAGE_NAME", "GARMENT_NAMES", "garment_file", "resolve_garment", "base_garment", "provenance_for", "run"]

STAGE_NAME = "simulate"
GARMENT_NAMES: tuple[str, ...] = tuple(BUILTIN_GARMENTS)
"""Built-in garment names (the runner checks `--garment` against them)."""


def garment_file(spec: str) -> Path | None:
    """The garment file `spec` names, or None for a built-in garment name; raises InputError for
    a file that is missing or of a type we cannot read, and for an unknown name."""
    spec = str(spec).strip()
    path = Path(spec).expanduser()
    if path.suffix != "" or "/" in spec or "\\" in spec or path.exists():
        if not path.is_file():
            raise InputError(f"{spec}: no such garment file")
        if path.suffix.lower() not in GARMENT_SUFFIXES:
            raise InputError(f"{spec}: unsupported garment file type {path.suffix!r} (expected {', '.join(GARMENT_SUFFIXES)})")
        return path
    if spec not in BUILTIN_GARMENTS:
        raise InputError(f"--garment {spec}: unknown garment; built-in: {', '.join(BUILTIN_GARMENTS)}, none, or a .obj / .usd file")
    return None


def _garment_spec(config: Config) -> str:
    return str(config.simulate.garment).strip() or "none"


def enabled(config: Config) -> bool:
    """No garment ("none") switches the stage off."""
    return _garment_spec(config) != "none"


def check(config: Config) -> None:
    """Refuse an unknown garment, a missing or unreadable garment file, or one of no plausible size
    in its unit, before any stage runs (the body fit itself is checked when the stage runs)."""
    if enabled(config):
        path = garment_file(_garment_spec(config))
        if path is not None:
            check_user_garment(path, config.simulate.garment_units)
    _check_output_rate(config)


def _check_output_rate(config: Config) -> None:
    if config.simulate.output_fps <= 0:
        raise InputError(f"simulate.output_fps = {config.simulate.output_fps}: must be positive")


def resolve_garment(spec: str, model: BodyModel, betas: np.ndarray | None, config: SimulateConfig) -> Garment:
    """A built-in garment generated on the shaped rest body, or a user file read and placed, then
    moved by `garment_offset` along its normals."""
    return offset_garment(base_garment(spec, model, betas, config), config.garment_offset)


def base_garment(spec: str, model: BodyModel, betas: np.ndarray | None, config: SimulateConfig) -> Garment:
    """The garment as built or read, before `garment_offset`."""
    path = garment_file(spec)
    if path is not None:
        return load_user_garment(path, model, betas, units=config.garment_units)
    return build_builtin_garment(
        str(spec).strip(), model, betas, vertex_count=config.garment_vertices, ease=config.garment_ease,
        clearance=config.body_inflation + config.thickness + 0.002, cache_dir=config.garment_cache.strip() or None,
    )


def _input_hash(take: Take, config: Config) -> str:
    from usd_out.stage import file_hash

    from pipeline.core.config import section_hash

    parts = [file_hash(take.layer("body"))]
    path = garment_file(_garment_spec(config))
    if path is not None:
        parts.append(file_hash(path))
    return section_hash(*parts)


def provenance_for(take: Take, config: Config):
    """What a garment layer records: version, the [simulate] and [body] sections, the inputs' hash
    (the body layer and a user garment file); None while there is no body layer."""
    from usd_out.stage import Provenance

    if not take.layer("body").is_file():
        return None
    return Provenance.for_config(STAGE_NAME, {"simulate": config.simulate, "body": config.body}, _input_hash(take, config))


def run(take: Take, config: Config, progress: Progress = no_progress) -> list[Path]:
    """Simulate the configured garment on the take's solved body and write `garment.usdc`."""
    from usd_out.body import read_body_layer

    # The garment itself is checked as it is read (`resolve_garment`): not read twice here.
    _check_output_rate(config)
    sim_config = config.simulate
    body_path = take.layer("body")
    if not body_path.is_file():
        raise InputError(f"{body_path}: no body layer (run the solve stage first)")
    # Hashed before the body is read: the garment layer records the body it was simulated on.
    provenance = provenance_for(take, config)
    layer = read_body_layer(body_path, markers=False)
    model = layer.load_model()
    motion = motion_from_body_layer(layer)
    garment = resolve_garment(sim_config.garment, model, motion.betas, sim_config)
    animation = simulate_garment(garment, model, motion, sim_config, progress=progress)
    path = write_garment_layer(
        take.layer("garment"), animation, sim_config, provenance=provenance,
        start_time_code=round(motion.start_time * sim_config.output_fps, 6),
    )
    take.write_metrics(STAGE_NAME, animation.metrics | {"garment": garment.name, "garment_source": garment.source})
    return [path]


def layers(take: Take, config: Config) -> list[Path]:
    return [take.layer("garment")] if enabled(config) else []


def summary(take: Take, config: Config) -> dict[str, Any]:
    """The garment's peak share of vertices deeper than the tolerance inside the body."""
    section = take.read_metrics().get(STAGE_NAME, {})
    value = section.get("penetration_share_peak") if isinstance(section, dict) else None
    if not isinstance(value, (int, float)):
        return {}
    return {"garment": section.get("garment"), "penetration": float(value), "penetration_key": "penetration_share_peak"}


STAGE = StageDef(
    name=STAGE_NAME, needs=("solve",), layers=layers, provenance=provenance_for, run=run,
    enabled=enabled, check=check, summary=summary,
)
