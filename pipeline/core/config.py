"""Configuration: `pipeline.toml` parsed once into frozen dataclasses, one per section.

The defaults below are the values of the repository's `pipeline.toml`, which documents every key
with a comment (a test keeps the two identical). A user file given with `--config FILE` only needs
the keys it changes; `--set section.key=value` overrides single keys on top. Unknown sections or
keys and values of the wrong type are rejected with the list of valid keys.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

from .errors import InputError
from .paths import REPO_ROOT

__all__ = [
    "BodyConfig",
    "MarkersConfig",
    "IngestConfig",
    "SolveConfig",
    "SimulateConfig",
    "RetargetConfig",
    "RunConfig",
    "OutputConfig",
    "BatchConfig",
    "Config",
    "load_config",
    "parse_override",
    "section_hash",
    "REPO_CONFIG_PATH",
]

REPO_CONFIG_PATH = REPO_ROOT / "pipeline.toml"


@dataclass(frozen=True, kw_only=True)
class BodyConfig:
    model: str = "default"
    gender: str = "neutral"


@dataclass(frozen=True, kw_only=True)
class MarkersConfig:
    marker_set: str = "auto"
    layout_file: str = ""
    min_detect_share: float = 0.5


@dataclass(frozen=True, kw_only=True)
class IngestConfig:
    up: str = "auto"
    subject: str = ""
    frames: str = ""
    rate_out: float = 0.0
    zero_is_missing: bool = True
    min_mapped_markers: int = 4


@dataclass(frozen=True, kw_only=True)
class SolveConfig:
    weights: str = "default"
    batch_size: int = 256
    refine_steps: int = 0
    jitter_threshold: float = 0.1
    min_valid_markers: int = 6
    refine_learning_rate: float = 0.1
    refine_round_steps: int = 200
    refine_smoothing: float = 0.01
    align_passes: int = 3
    align_sweeps: int = 4
    align_smoothing: float = 0.01
    robust_scale_mm: float = 20.0
    refine_robust_scale_mm: float = 0.0
    bad_marker_mm: float = 30.0
    bad_marker_rounds: int = 3
    floor_contact: bool = True
    refine_floor_weight: float = 3.0
    skin_sliding: bool = True
    spot_gauge: bool = True
    shape_fit_steps: int = 80
    hand_refine_steps: int = 200
    torch_threads: int = 1


@dataclass(frozen=True, kw_only=True)
class SimulateConfig:
    garment: str = "tshirt"
    garment_units: str = "auto"
    output_fps: float = 30.0
    garment_vertices: int = 4000
    garment_ease: float = 0.02
    garment_offset: float = 0.0
    garment_cache: str = "~/.cache/mocap-pipeline/garments"
    areal_density: float = 0.18
    stretch_compliance: float = 1.0e-6
    shear_compliance: float = 1.0e-5
    bend_compliance: float = 1.0e-2
    damping: float = 0.0
    air_drag: float = 0.054
    iterations: int = 3
    min_substeps: int = 12
    max_substeps: int = 40
    max_body_step: float = 0.006
    body_inflation: float = 0.01
    thickness: float = 0.003
    friction: float = 0.4
    collision_query_distance: float = 0.03
    collision_query_interval: int = 3
    collision_exclude_hands: bool = True
    self_collision: bool = False
    self_collision_radius: float = 0.004
    settle_time: float = 0.5
    blend_time: float = 0.5
    hold_time: float = 0.2
    fit_time: float = 0.6
    max_fit_penetration: float = 0.02
    penetration_depth: float = 0.003
    max_speed: float = 20.0
    blowup_strain: float = 1.0
    blowup_pinch_strain: float = 5.0
    blowup_pinch_time: float = 1.0
    max_stretch: float = 0.15
    strain_limit_sweeps: int = 4
    contact_strain_sweeps: int = 16
    contact_max_stretch: float = 0.15
    contact_slack: float = 0.003
    crush_limit_sweeps: int = 4
    max_compression: float = 0.3
    pinch_friction: float = -1.0
    pinch_hold: bool = False
    deflate_contacts: bool = True
    write_normals: bool = True


@dataclass(frozen=True, kw_only=True)
class RetargetConfig:
    rigs: list[str] = field(default_factory=list)
    clean_feet: bool = True
    mapping_file: str = ""
    min_core_joints: int = 10
    contact_height: float = 0.05
    contact_speed: float = 0.3
    export: list[str] = field(default_factory=list)


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """When a take that ran is reported "degraded" (with `run.warnings`) instead of "ok"."""

    warn_residual_mm: float = 20.0
    warn_gap_s: float = 1.0


@dataclass(frozen=True, kw_only=True)
class OutputConfig:
    dir: str = "out"
    exports: list[str] = field(default_factory=list)
    joint_influences: int = 8
    report: bool = True


@dataclass(frozen=True, kw_only=True)
class BatchConfig:
    workers: int = 0
    retries: int = 2
    scheduler: str = ""


@dataclass(frozen=True, kw_only=True)
class Config:
    body: BodyConfig = field(default_factory=BodyConfig)
    markers: MarkersConfig = field(default_factory=MarkersConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    solve: SolveConfig = field(default_factory=SolveConfig)
    simulate: SimulateConfig = field(default_factory=SimulateConfig)
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    run: RunConfig = field(default_factory=RunConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    batch: BatchConfig = field(default_factory=BatchConfig)

    def replace(self, section: str, **values: Any) -> "Config":
        """Return a copy with keys of one section replaced (values are validated)."""
        current = dataclasses.asdict(getattr(self, section))
        current.update(values)
        return dataclasses.replace(self, **{section: _build_section(section, current, "replace()")})

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return dataclasses.asdict(self)


_SECTIONS: dict[str, type] = {f.name: f.default_factory for f in fields(Config)}  # type: ignore[misc]


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check `value` against the annotation `tp`; ints are accepted for floats."""
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        (item_tp, *_) = typing.get_args(tp) or (Any,)
        if not isinstance(value, (list, tuple)):
            raise InputError(f"config {where}: expected a list of {_type_name(item_tp)}, got {value!r}")
        return [_coerce(v, item_tp, where) for v in value]
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in typing.get_args(tp):
            try:
                return _coerce(value, option, where)
            except InputError as err:
                errors.append(str(err))
        raise InputError(f"config {where}: {value!r} matches none of {typing.get_args(tp)}")
    if tp is Any:
        return value
    if tp is type(None):
        if value is None:
            return None
        raise InputError(f"config {where}: expected nothing, got {value!r}")
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp is bool and not isinstance(value, bool):
        raise InputError(f"config {where}: expected true or false, got {value!r}")
    if tp in (int, float) and isinstance(value, bool):
        raise InputError(f"config {where}: expected {_type_name(tp)}, got {value!r}")
    if not isinstance(value, tp):
        raise InputError(f"config {where}: expected {_type_name(tp)}, got {type(value).__name__} {value!r}")
    return value


def _build_section(name: str, values: Mapping[str, Any], source: str):
    cls = _SECTIONS[name]
    hints = typing.get_type_hints(cls)
    valid = [f.name for f in fields(cls)]
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise InputError(
            f"{source}: unknown key {name}.{unknown[0]}; valid keys of [{name}]: {', '.join(valid)}"
        )
    kwargs = {k: _coerce(v, hints[k], f"{name}.{k} in {source}") for k, v in values.items()}
    return cls(**kwargs)


def _merge(config: Config, data: Mapping[str, Any], source: str) -> Config:
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise InputError(f"{source}: unknown section [{unknown[0]}]; valid sections: {', '.join(_SECTIONS)}")
    updates = {}
    for name, values in data.items():
        if not isinstance(values, Mapping):
            raise InputError(f"{source}: [{name}] must be a table of keys, got {values!r}")
        merged = dataclasses.asdict(getattr(config, name)) | dict(values)
        updates[name] = _build_section(name, merged, source)
    return dataclasses.replace(config, **updates)


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse `section.key=value` (value as a TOML literal, else a bare string)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise InputError(f"--set {text!r}: expected section.key=value")
    dotted, raw = text.split("=", 1)
    section, key = dotted.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read config file ({err})") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML ({err})") from None


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """Defaults, then the file at `path` (partial files allowed), then `--set` overrides."""
    config = Config()
    if path is not None:
        config = _merge(config, _read_toml(Path(path)), str(path))
    for text in overrides:
        section, key, value = parse_override(text)
        if section not in _SECTIONS:
            raise InputError(f"--set {text}: unknown section [{section}]; valid sections: {', '.join(_SECTIONS)}")
        config = _merge(config, {section: {key: value}}, f"--set {text}")
    return config


def section_hash(*parts: Any) -> str:
    """Stable short hash of config sections / input fingerprints, for stage up-to-date checks."""
    def norm(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj):
            return dataclasses.asdict(obj)
        if isinstance(obj, Path):
            return str(obj)
        return obj

    blob = json.dumps([norm(p) for p in parts], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
