"""Stage basics shared by every layer the pipeline writes.

Every layer gets its metadata set explicitly (upAxis Y, metersPerUnit 1, timeCodesPerSecond,
framesPerSecond, start/end time codes, defaultPrim), is written under a temporary name with the
right suffix and renamed when complete, and records its provenance in `customLayerData`:

    customLayerData = {"pipeline": {"version": "0.1.0", "stage": "ingest",
                                    "config": {...the stage's config sections...},
                                    "configHash": "...", "inputHash": "..."}}

`read_provenance(path)` reads that back from the layer's metadata alone (fast: no time samples),
for the runner's up-to-date checks. `plain_data` turns what USD hands back for such dictionaries
(customData, customLayerData) into plain Python; `USD_ERRORS` are what OpenUSD raises for a
damaged file, for callers that catch them without importing pxr.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

try:
    from pxr import Sdf, Tf, Usd, UsdGeom, Vt
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline import __version__
from pipeline.core.atomic import atomic_path
from pipeline.core.config import section_hash

__all__ = [
    "Provenance",
    "PROVENANCE_KEY",
    "file_hash",
    "open_layer_stage",
    "set_stage_metadata",
    "write_layer_stage",
    "read_provenance",
    "is_up_to_date",
    "plain_data",
    "USD_ERRORS",
]

PROVENANCE_KEY = "pipeline"
"""Key of the provenance dictionary in a layer's customLayerData."""

USD_ERRORS: tuple[type[BaseException], ...] = (Tf.ErrorException,)
"""Exceptions OpenUSD raises when a file is damaged or unreadable (beyond OSError)."""


@dataclass(frozen=True, kw_only=True)
class Provenance:
    """Where a layer came from: enough to tell whether it is up to date.

    Attributes:
        stage: the stage that wrote the layer ("ingest", "solve", ...).
        config: the stage's config section(s) as plain data, e.g. `{"ingest": {...}}`.
        input_hash: a hash of everything the stage read (files, upstream layers' hashes).
        version: the pipeline version that wrote it.
    """

    stage: str
    config: Mapping[str, Any] = field(default_factory=dict)
    input_hash: str = ""
    version: str = __version__

    @property
    def config_hash(self) -> str:
        return section_hash(plain_data(self.config))

    @classmethod
    def for_config(cls, stage: str, sections: Mapping[str, Any], input_hash: str) -> "Provenance":
        """Provenance from config dataclasses (`{"ingest": config.ingest, ...}`)."""
        plain = {name: dataclasses.asdict(s) if dataclasses.is_dataclass(s) else dict(s) for name, s in sections.items()}
        return cls(stage=stage, config=plain, input_hash=input_hash)

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "stage": self.stage,
            "config": plain_data(self.config),
            "configHash": self.config_hash,
            "inputHash": self.input_hash,
        }


def file_hash(*paths: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """SHA-256 (hex, 16 characters) of the contents of one or more files, in order."""
    digest = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as handle:
            while block := handle.read(chunk):
                digest.update(block)
    return digest.hexdigest()[:16]


def set_stage_metadata(
    stage: Usd.Stage,
    *,
    time_codes_per_second: float,
    start_time_code: float,
    end_time_code: float,
    default_prim: str,
    frames_per_second: float | None = None,
) -> None:
    """Author the metadata every pipeline layer carries (Y-up, metres, rates, range, defaultPrim)."""
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(float(time_codes_per_second))
    stage.SetFramesPerSecond(float(frames_per_second or time_codes_per_second))
    stage.SetStartTimeCode(float(start_time_code))
    stage.SetEndTimeCode(float(end_time_code))
    prim = stage.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(default_prim))
    if not prim:
        prim = UsdGeom.Xform.Define(stage, Sdf.Path.absoluteRootPath.AppendChild(default_prim)).GetPrim()
    stage.SetDefaultPrim(prim)


class LayerInvalid(RuntimeError):
    """A layer about to be written fails `pxr.UsdValidation` (a bug of its writer, not bad input)."""


@contextlib.contextmanager
def write_layer_stage(
    path: str | os.PathLike,
    provenance: Provenance,
    *,
    time_codes_per_second: float,
    start_time_code: float,
    end_time_code: float,
    default_prim: str = "Take",
    frames_per_second: float | None = None,
) -> Iterator[Usd.Stage]:
    """Yield a new stage on a temporary layer beside `path`; save and rename it on success.

    The format follows `path`'s suffix (.usdc binary, .usda text). The finished stage is checked
    with `pxr.UsdValidation` before it is saved: an invalid layer raises `LayerInvalid` and, as on
    any exception, nothing is left under `path` (an older file there stays as it was). Every
    pipeline layer is written through here, so this is the one place layers are validated.
    """
    from .validate import validate_stage

    with atomic_path(path) as tmp:
        layer = Sdf.Layer.CreateNew(str(tmp))
        if layer is None:  # pragma: no cover - Sdf raises itself on most failures
            raise OSError(f"{path}: cannot create a USD layer")
        try:
            stage = Usd.Stage.Open(layer)
            set_stage_metadata(
                stage,
                time_codes_per_second=time_codes_per_second,
                start_time_code=start_time_code,
                end_time_code=end_time_code,
                default_prim=default_prim,
                frames_per_second=frames_per_second,
            )
            yield stage
            data = dict(layer.customLayerData)
            data[PROVENANCE_KEY] = _to_vt(provenance.to_dict())
            layer.customLayerData = data
            problems = validate_stage(stage)
            if problems:
                raise LayerInvalid(f"{Path(path).name} fails USD validation ({len(problems)} problems): {problems[0]}")
            if not layer.Save():  # pragma: no cover
                raise OSError(f"{path}: USD could not save the layer")
        finally:
            del layer


def open_layer_stage(path: str | os.PathLike) -> Usd.Stage:
    """Open a layer read-only from disk, bypassing the layer registry (always the file's content)."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    if layer is None:
        raise OSError(f"{path}: cannot open as a USD layer")
    return Usd.Stage.Open(layer, Usd.Stage.LoadAll)


def read_provenance(path: str | os.PathLike) -> Provenance | None:
    """The provenance recorded in a layer, or None when the file is missing or has none."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    except Exception:  # noqa: BLE001 - an unreadable layer is simply not up to date
        return None
    if layer is None:
        return None
    data = layer.customLayerData.get(PROVENANCE_KEY)
    if not isinstance(data, Mapping):
        return None
    data = plain_data(data)
    return Provenance(
        stage=str(data.get("stage", "")),
        config=data.get("config", {}) or {},
        input_hash=str(data.get("inputHash", "")),
        version=str(data.get("version", "")),
    )


def is_up_to_date(path: str | os.PathLike, expected: Provenance) -> bool:
    """Whether the layer at `path` was written by this version, stage, config and inputs."""
    found = read_provenance(path)
    return (
        found is not None
        and found.version == expected.version
        and found.stage == expected.stage
        and found.config_hash == expected.config_hash
        and found.input_hash == expected.input_hash
    )


def _to_vt(value: Any) -> Any:
    """Plain data -> values a VtDictionary stores faithfully (lists become typed arrays)."""
    if isinstance(value, Mapping):
        return {str(k): _to_vt(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (list, tuple)):
        items = list(value)
        if all(isinstance(v, bool) for v in items) and items:
            return Vt.BoolArray(items)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in items) and items:
            return Vt.Int64Array(items)
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items) and items:
            return Vt.DoubleArray([float(v) for v in items])
        return Vt.StringArray([str(v) for v in items])
    if value is None:
        return ""
    return value


def plain_data(value: Any) -> Any:
    """VtDictionary / Vt arrays -> plain Python (dicts, lists, scalars), recursively.

    For what USD hands back from `GetCustomData()` / `customLayerData`: mappings become dicts with
    string keys, Vt arrays, lists and tuples become lists, paths strings; other values pass.
    """
    if isinstance(value, Mapping):
        return {str(k): plain_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) or type(value).__module__.startswith("pxr.Vt"):
        return [plain_data(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value

