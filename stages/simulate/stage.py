"""The simulate stage entry: body.usdc -> garment.usdc (+ the `simulate` section of metrics.json)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.core.body import BodyModel
from pipeline.core.config import Config, SimulateConfig
from pipeline.core.errors import InputError
from pipeline.core.take import Take

from .driver import simulate_garment
from .garments import BUILTIN_GARMENTS, Garment, build_builtin_garment
from .motion import motion_from_body_layer
from .user_garment import GARMENT_SUFFIXES, load_user_garment
from .usd_writer import write_garment_layer

__all__ = ["STAGE_NAME", "GARMENT_NAMES", "resolve_garment", "provenance_for", "run"]

STAGE_NAME = "simulate"
GARMENT_NAMES: tuple[str, ...] = tuple(BUILTIN_GARMENTS)
"""Built-in garment names (the runner checks `--garment` against them)."""


def _is_path(spec: str) -> bool:
    return Path(spec).suffix != "" or "/" in spec or "\\" in spec


def resolve_garment(spec: str, model: BodyModel, betas: np.ndarray | None, config: SimulateConfig) -> Garment:
    """A built-in garment generated on the shaped rest body, or a user file read and placed."""
    spec = str(spec).strip()
    if _is_path(spec):
        path = Path(spec).expanduser()
        if path.suffix.lower() not in GARMENT_SUFFIXES:
            raise InputError(f"garment {spec}: unsupported file type {path.suffix!r}; use {', '.join(GARMENT_SUFFIXES)}")
        return load_user_garment(path, model, betas)
    if spec not in BUILTIN_GARMENTS:
        raise InputError(f"garment {spec!r}: unknown; built-in: {', '.join(BUILTIN_GARMENTS)}, or a .obj / .usd file")
    return build_builtin_garment(
        spec, model, betas, vertex_count=config.garment_vertices, ease=config.garment_ease,
        clearance=config.body_inflation + config.thickness + 0.002, cache_dir=config.garment_cache.strip() or None,
    )


def _input_hash(take: Take, config: Config) -> str:
    from usd_out.stage import file_hash

    from pipeline.core.config import section_hash

    parts = [file_hash(take.layer("body"))]
    spec = str(config.simulate.garment).strip()
    if _is_path(spec) and Path(spec).expanduser().is_file():
        parts.append(file_hash(Path(spec).expanduser()))
    return section_hash(*parts)


def provenance_for(take: Take, config: Config):
    """What a garment layer records: version, the [simulate] and [body] sections, the inputs' hash
    (the body layer and a user garment file)."""
    from usd_out.stage import Provenance

    return Provenance.for_config(STAGE_NAME, {"simulate": config.simulate, "body": config.body}, _input_hash(take, config))


def run(take: Take, config: Config, *, progress: Callable[..., None] | None = None) -> Path:
    """Simulate the configured garment on the take's solved body and write `garment.usdc`."""
    from usd_out.body import read_body_layer

    sim_config = config.simulate
    if sim_config.output_fps <= 0:
        raise InputError(f"simulate.output_fps = {sim_config.output_fps}: must be positive")
    layer = read_body_layer(take.layer("body"), markers=False)
    model = layer.load_model()
    motion = motion_from_body_layer(layer)
    garment = resolve_garment(sim_config.garment, model, motion.betas, sim_config)
    animation = simulate_garment(garment, model, motion, sim_config, progress=progress)
    path = write_garment_layer(
        take.layer("garment"), animation, sim_config, provenance=provenance_for(take, config),
        start_time_code=round(motion.start_time * sim_config.output_fps, 6),
    )
    problems = _validate(path)
    if problems:
        path.unlink(missing_ok=True)
        raise RuntimeError(f"{path}: the written garment layer is invalid: {problems[0]}")
    take.write_metrics(STAGE_NAME, animation.metrics | {"garment": garment.name, "garment_source": garment.source})
    return path


def _validate(path: Path) -> list[str]:
    try:
        from usd_out.validate import validate_layer
    except ImportError:  # pragma: no cover - usd_out ships with the project
        return []
    return validate_layer(path)
