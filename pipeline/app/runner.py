"""The stage runner: one take through every installed stage, each writing its layer, then the root layer.

    summary = run_take("take.c3d", "out", config, garment="tshirt", exports=("amass",))

Stages run in order (ingest, solve, simulate, retarget); a stage is offered only when its package
provides `run(take, config) -> Path` (stages still being written are simply not offered). Each
stage writes its layer into `DIR/<take>/` (atomically: a failing stage leaves no partial file);
the runner validates it, then composes `DIR/<take>/<take>.usda` with every layer present
(strongest first) and writes its own `run` section of metrics.json.

Up to date: a stage is skipped when its layer's provenance (customLayerData: pipeline version,
the stage's config sections, the hash of its inputs: the source file for ingest, the upstream
layers for the others) equals what the stage would record now, which its package's
`provenance_for(take, config)` tells (ingest's takes the source file instead of the take). A
stage without `provenance_for`, or a layer without provenance, counts as stale: a doubt re-runs
the stage, never skips it.

Failures are `InputError`s (the CLI prints one line and exits 2): bad input found before any stage
runs (missing take, output folder not writable, unknown garment or rig, unknown stage), or a stage
that fails (`StageFailed`, naming the stage). The layers written before stay as they were; the
root layer and the `run` metrics are only written when every selected stage succeeded.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import os
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

from pipeline.core.config import Config
from pipeline.core.errors import InputError
from pipeline.core.take import Take

__all__ = [
    "StageSpec",
    "STAGES",
    "STAGE_NAMES",
    "EXPORT_FORMATS",
    "StageFailed",
    "available_stages",
    "run_take",
    "format_summary",
]

EXPORT_FORMATS: tuple[str, ...] = ("amass", "bvh")
"""Formats `--export` writes beside the layers (see `pipeline.app.exports`)."""

_SOURCE_SUFFIXES = (".c3d", ".trc")
_GARMENT_SUFFIXES = (".obj", ".usd", ".usda", ".usdc")
_RIG_SUFFIXES = (".bvh", ".usd", ".usda", ".usdc", ".usdz")


class StageFailed(InputError):
    """A stage raised: the message names the stage and the take; earlier layers are untouched."""

    def __init__(self, stage: str, message: str):
        self.stage = stage
        super().__init__(f"{stage}: {message}")


@dataclass(frozen=True)
class StageSpec:
    """A stage the runner knows.

    Attributes:
        name: the stage name (`--from` / `--only` and the provenance's `stage`).
        module: the package that provides `run(take, config) -> Path`.
        needs: the stages whose layers it reads (it is offered only when they are).
    """

    name: str
    module: str
    needs: tuple[str, ...] = ()

    def load(self):
        """The stage's module, or None when it is not installed or provides no `run` yet."""
        try:
            module = importlib.import_module(self.module)
        except ImportError:
            return None
        return module if callable(getattr(module, "run", None)) else None

    def enabled(self, config: Config) -> bool:
        """Whether the config asks for this stage at all (no garment / no rigs turn stages off)."""
        if self.name == "simulate":
            return _garment_spec(config) != "none"
        if self.name == "retarget":
            return bool(config.retarget.rigs)
        return True

    def layers(self, take: Take, config: Config) -> list[Path]:
        """The layer(s) this stage writes for `take`."""
        if self.name == "ingest":
            return [take.layer("markers")]
        if self.name == "solve":
            return [take.layer("body")]
        if self.name == "simulate":
            return [take.layer("garment")] if self.enabled(config) else []
        if self.name == "retarget":
            from pipeline.core.rig.rig import rig_label

            return [take.layer(f"retarget_{rig_label(r)}") for r in config.retarget.rigs]
        raise KeyError(self.name)  # pragma: no cover - the registry below is closed


STAGES: tuple[StageSpec, ...] = (
    StageSpec("ingest", "stages.ingest"),
    StageSpec("solve", "stages.solve", needs=("ingest",)),
    StageSpec("simulate", "stages.simulate", needs=("solve",)),
    StageSpec("retarget", "stages.retarget", needs=("solve",)),
)
"""Every stage in run order; `available_stages()` filters those installed."""

STAGE_NAMES: tuple[str, ...] = tuple(s.name for s in STAGES)


def _offered() -> list[tuple[StageSpec, Any]]:
    """(spec, module) of the stages that provide `run` and whose upstream stages are offered too."""
    offered: list[tuple[StageSpec, Any]] = []
    names: set[str] = set()
    for spec in STAGES:
        module = spec.load()
        if module is not None and all(n in names for n in spec.needs):
            offered.append((spec, module))
            names.add(spec.name)
    return offered


def available_stages() -> list[StageSpec]:
    """The stages offered in this install, in run order: those whose package provides `run`
    and whose upstream stages are offered (a simulate stage without a solve has nothing to read)."""
    return [spec for spec, _ in _offered()]


def _garment_spec(config: Config) -> str:
    return str(config.simulate.garment).strip() or "none"


# -- up-to-date checks


def _expected_provenance(spec: StageSpec, module: Any, take: Take, config: Config):
    """What an up-to-date layer of this stage records (its `provenance_for`), or None if unknown."""
    hook = getattr(module, "provenance_for", None)
    if not callable(hook):
        return None
    try:
        return hook(take.source, config) if spec.name == "ingest" else hook(take, config)
    except (FileNotFoundError, InputError):
        return None


def is_stage_up_to_date(spec: StageSpec, module: Any, take: Take, config: Config) -> bool:
    """Whether every layer of the stage exists and records the provenance it would record now."""
    from usd_out.stage import is_up_to_date

    layers = spec.layers(take, config)
    if not layers or not all(p.is_file() for p in layers):
        return False
    expected = _expected_provenance(spec, module, take, config)
    return expected is not None and all(is_up_to_date(layer, expected) for layer in layers)


# -- pre-flight checks


def _check_source(source: Path) -> None:
    if not source.exists():
        raise InputError(f"{source}: no such take file")
    if source.is_dir():
        raise InputError(f"{source}: is a folder, not a take file (.c3d or .trc)")
    if not os.access(source, os.R_OK):
        raise InputError(f"{source}: cannot read the take file")


def _check_writable(directory: Path) -> None:
    """Create `directory` and a scratch file in it, or fail with one line naming it."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".write-check.", delete=True):
            pass
    except OSError as err:
        raise InputError(f"{directory}: cannot write the take's output there ({err.strerror or err})") from None


def _check_garment(spec: str, simulate: Any) -> None:
    if spec == "none":
        return
    path = Path(spec).expanduser()
    looks_like_path = path.suffix != "" or os.sep in spec or path.exists()
    if looks_like_path:
        if not path.is_file():
            raise InputError(f"{spec}: no such garment file")
        if path.suffix.lower() not in _GARMENT_SUFFIXES:
            raise InputError(f"{spec}: unsupported garment file type {path.suffix!r} (expected {', '.join(_GARMENT_SUFFIXES)})")
        return
    names = _builtin_garments(simulate)
    if names is not None and spec not in names:
        raise InputError(f"--garment {spec}: unknown garment; built-in: {', '.join(names)}, none, or a .obj / .usd file")


def _builtin_garments(simulate: Any) -> tuple[str, ...] | None:
    """The simulate stage's built-in garment names, when it publishes them."""
    if simulate is None:
        return None
    for attr in ("BUILTIN_GARMENTS", "GARMENT_NAMES"):
        names = getattr(simulate, attr, None)
        if names:
            return tuple(names)
    names_fn = getattr(simulate, "garment_names", None)
    return tuple(names_fn()) if callable(names_fn) else None


def _check_rig(spec: str) -> None:
    from pipeline.core.rig.rig import BUILTIN_RIGS

    if spec in BUILTIN_RIGS:
        return
    path = Path(spec).expanduser()
    if not path.suffix and not path.exists():
        raise InputError(f"--rig {spec}: unknown rig; built-in rigs: {', '.join(BUILTIN_RIGS)}, or a .bvh / .usd file")
    if not path.is_file():
        raise InputError(f"{spec}: no such rig file")
    if path.suffix.lower() not in _RIG_SUFFIXES:
        raise InputError(f"{spec}: unsupported rig file type {path.suffix!r} (expected {', '.join(_RIG_SUFFIXES)})")


def _stage_by_name(name: str, offered: Sequence[StageSpec], flag: str) -> StageSpec:
    if name not in STAGE_NAMES:
        raise InputError(f"{flag} {name}: unknown stage; stages: {', '.join(STAGE_NAMES)}")
    for spec in offered:
        if spec.name == name:
            return spec
    raise InputError(
        f"{flag} {name}: that stage is not available in this install (available: {', '.join(s.name for s in offered) or 'none'})"
    )


# -- running


@dataclass
class _StageReport:
    name: str
    status: str  # "ran" | "up to date" | "kept" (before --from/--only) | "off" (no garment / rigs)
    seconds: float = 0.0
    layers: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "seconds": round(self.seconds, 3), "layers": list(self.layers)}


class _Progress:
    """One tqdm bar per stage on stderr (nothing when disabled); messages go above the bars."""

    def __init__(self, enabled: bool):
        self.enabled = enabled

    def say(self, text: str) -> None:
        if self.enabled:
            from tqdm import tqdm

            tqdm.write(text, file=sys.stderr)
            sys.stderr.flush()

    @contextlib.contextmanager
    def bar(self, name: str, take: str) -> Iterator[Callable[..., None]]:
        from tqdm import tqdm

        with tqdm(
            total=1, desc=f"{name:<8} {take}", unit="step", file=sys.stderr, leave=True,
            # Bars only on a terminal (tqdm's disable=None), never when progress is off.
            disable=None if self.enabled else True, dynamic_ncols=True,
        ) as bar:
            def report(done: float, total: float | None = None) -> None:
                if total is not None and total != bar.total:
                    bar.total = total
                bar.n = done
                bar.refresh()

            yield report
            bar.n = bar.total
            bar.refresh()


def _call_stage(module: Any, take: Take, config: Config, report: Callable[..., None]) -> list[Path]:
    run = module.run
    kwargs = {}
    with contextlib.suppress(TypeError, ValueError):
        if "progress" in inspect.signature(run).parameters:
            kwargs["progress"] = report
    result = run(take, config, **kwargs)
    if result is None:
        return []
    if isinstance(result, (str, os.PathLike)):
        return [Path(result)]
    return [Path(p) for p in result]


def _validate_written(stage: str, layers: Iterable[Path]) -> None:
    """Validate the stage's new layers; an invalid one is removed (no invalid layer stays)."""
    from usd_out.validate import validate_layer

    for layer in layers:
        if not layer.is_file():
            raise StageFailed(stage, f"reported {layer} but did not write it")
        problems = validate_layer(layer)
        if problems:
            with contextlib.suppress(FileNotFoundError):
                layer.unlink()
            raise StageFailed(stage, f"{layer.name} fails USD validation ({len(problems)} problems): {problems[0]}")


def _run_stage(spec: StageSpec, module: Any, take: Take, config: Config, progress: _Progress, debug: bool) -> _StageReport:
    started = time.perf_counter()
    try:
        with progress.bar(spec.name, take.name) as report:
            written = _call_stage(module, take, config, report)
    except StageFailed:
        raise
    except InputError as err:
        raise StageFailed(spec.name, str(err)) from err
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001 - a failing stage is reported as one line
        if debug:
            traceback.print_exc()
        raise StageFailed(spec.name, f"failed on {take.name}: {type(err).__name__}: {err}") from err
    expected = spec.layers(take, config)
    layers = written or expected
    _validate_written(spec.name, layers)
    return _StageReport(spec.name, "ran", time.perf_counter() - started, tuple(p.name for p in layers))


def _effective_config(
    config: Config,
    *,
    garment: str | None,
    rigs: Sequence[str] | None,
    frames: str | None,
) -> Config:
    if garment is not None:
        config = config.replace("simulate", garment=str(garment).strip() or "none")
    if rigs is not None:
        config = config.replace("retarget", rigs=[str(r) for r in rigs])
    if frames is not None:
        config = config.replace("ingest", frames=str(frames))
    return config


def _compose(take: Take, offered: Sequence[StageSpec], config: Config) -> Path | None:
    """Write the root layer with every present layer of the offered, enabled stages."""
    from usd_out.compose import compose_take
    from usd_out.validate import validate_stage

    layers: list[Path] = []
    for spec in offered:
        if spec.enabled(config):
            layers.extend(p for p in spec.layers(take, config) if p.is_file())
    if not layers:
        return None

    def check(stage) -> None:
        problems = validate_stage(stage)
        if problems:
            raise StageFailed("compose", f"{take.root_layer.name} fails USD validation: {problems[0]}")

    return compose_take(
        take.root_layer,
        list(reversed(layers)),  # later stages are stronger
        take_name=take.name,
        source=str(take.source or ""),
        check=check,
    )


def run_take(
    source: str | os.PathLike,
    out_dir: str | os.PathLike | None = None,
    config: Config | None = None,
    *,
    garment: str | None = None,
    rigs: Sequence[str] | None = None,
    frames: str | None = None,
    from_stage: str | None = None,
    only: str | None = None,
    force: bool = False,
    exports: Sequence[str] = (),
    progress: bool = False,
    debug: bool = False,
) -> dict[str, Any]:
    """Run one take through the pipeline; return its summary (JSON-ready).

    Args:
        source: the recording (.c3d / .trc).
        out_dir: the folder under which `<take>/` is written (default: `[output] dir`).
        config: the loaded configuration (default: the repository defaults).
        garment: overrides `[simulate] garment` (a built-in name, a file, or "none").
        rigs: overrides `[retarget] rigs`.
        frames: overrides `[ingest] frames` ("START:END", the file's frame numbers).
        from_stage: re-run this stage and every later one; earlier layers must exist.
        only: re-run only this stage; earlier layers must exist.
        force: re-run every selected stage even when up to date.
        exports: formats of `EXPORT_FORMATS` to write beside the layers.
        progress: show one progress bar per stage (stderr) and the skip messages.
        debug: print a failing stage's traceback on stderr.
    Returns:
        {"take", "directory", "root_layer", "status": "ok", "stages": {name: {status, seconds,
        layers}}, "frames", "fps", "duration_s", "residual_median_mm", "residual_p95_mm",
        "penetration", "exports": {format: path}, "seconds"}.
    Raises:
        InputError (or its subclass StageFailed) for bad input or a failing stage.
    """
    started = time.perf_counter()
    config = Config() if config is None else config
    config = _effective_config(config, garment=garment, rigs=rigs, frames=frames)
    source = Path(source).expanduser()
    out_dir = Path(out_dir if out_dir is not None else config.output.dir).expanduser()
    _check_source(source)
    take = Take.for_source(source, out_dir)
    bad_exports = [e for e in exports if e not in EXPORT_FORMATS]
    if bad_exports:
        raise InputError(f"--export {bad_exports[0]}: unknown format; formats: {', '.join(EXPORT_FORMATS)}")
    if from_stage is not None and only is not None:
        raise InputError("--from and --only exclude each other")

    offered = _offered()
    offered_specs = [spec for spec, _ in offered]
    if not offered:
        raise InputError("no pipeline stage is installed (stages.ingest provides no run())")
    modules = {spec.name: module for spec, module in offered}
    garment_spec = _garment_spec(config)
    if garment is not None and garment_spec != "none" and "simulate" not in modules:
        raise InputError(f"--garment {garment_spec}: the simulate stage is not available in this install")
    if "simulate" in modules:
        _check_garment(garment_spec, modules["simulate"])
    if rigs and "retarget" not in modules:
        raise InputError(f"--rig {rigs[0]}: the retarget stage is not available in this install")
    if "retarget" in modules:
        for rig in config.retarget.rigs:
            _check_rig(str(rig))
    if "solve" not in modules and exports:
        raise InputError(f"--export {exports[0]}: needs the solve stage, which is not available in this install")

    names = [s.name for s in offered_specs]
    if only is not None:
        first = names.index(_stage_by_name(only, offered_specs, "--only").name)
        selected = [offered_specs[first]]
    elif from_stage is not None:
        first = names.index(_stage_by_name(from_stage, offered_specs, "--from").name)
        selected = offered_specs[first:]
    else:
        first = 0
        selected = offered_specs
    rerun = force or from_stage is not None or only is not None
    for spec in offered_specs[:first]:
        if spec.enabled(config):
            missing = [p for p in spec.layers(take, config) if not p.is_file()]
            if missing:
                raise InputError(
                    f"{missing[0]}: missing; run the {spec.name} stage first (without --from/--only)"
                )
    _check_writable(take.directory)

    shown = _Progress(progress)
    reports: list[_StageReport] = [
        _StageReport(spec.name, "kept" if spec.enabled(config) else "off", 0.0,
                     tuple(p.name for p in spec.layers(take, config)))
        for spec in offered_specs[:first]
    ]
    for spec in selected:
        module = modules[spec.name]
        if not spec.enabled(config):
            reports.append(_StageReport(spec.name, "off"))
            continue
        if not rerun and is_stage_up_to_date(spec, module, take, config):
            layers = tuple(p.name for p in spec.layers(take, config))
            shown.say(f"{spec.name:<8} {take.name}: up to date ({', '.join(layers)})")
            reports.append(_StageReport(spec.name, "up to date", 0.0, layers))
            continue
        reports.append(_run_stage(spec, module, take, config, shown, debug))

    root = _compose(take, offered_specs, config)
    exported: dict[str, str] = {}
    if exports:
        from .exports import export_take

        try:
            exported = {k: str(v) for k, v in export_take(take, exports, config).items()}
        except InputError:
            raise
        except Exception as err:  # noqa: BLE001
            if debug:
                traceback.print_exc()
            raise StageFailed("export", f"failed on {take.name}: {type(err).__name__}: {err}") from err

    summary = _summary(take, root, reports, exported, time.perf_counter() - started)
    take.write_metrics("run", {k: v for k, v in summary.items() if k not in ("take", "directory")})
    if config.output.report:
        summary["report"] = _write_report(take, shown, debug)
    return summary


def _write_report(take: Take, shown, debug: bool) -> str | None:
    """report.html is derived from the layers: a failure to draw it is reported, never fatal."""
    from .report import write_report

    try:
        return str(write_report(take.directory))
    except Exception as err:  # noqa: BLE001 - the layers are complete and valid at this point
        if debug:
            traceback.print_exc()
        print(f"pipeline run: warning: report for {take.name} not written ({type(err).__name__}: {err})", file=sys.stderr)
        return None


# -- the summary


def _markers_info(take: Take) -> dict[str, Any]:
    """Frame count, rate and duration of the markers layer (metadata and one attribute only)."""
    path = take.layer("markers")
    if not path.is_file():
        return {}
    from usd_out.compose import layer_timing
    from usd_out.markers import MARKERS_PRIM_PATH
    from usd_out.stage import open_layer_stage

    fps, _, _ = layer_timing(path)
    stage = open_layer_stage(path)
    prim = stage.GetPrimAtPath(MARKERS_PRIM_PATH)
    frames = prim.GetAttribute("markers:frameNumbers").Get() if prim else None
    count = len(frames) if frames is not None else 0
    return {"frames": count, "fps": fps, "duration_s": round(count / fps, 4) if fps else None}


def _residual_info(take: Take) -> dict[str, Any]:
    """Marker residual median / p95 [mm] from the body layer's statistics."""
    path = take.layer("body")
    if not path.is_file():
        return {}
    from usd_out.body import BODY_ROOT_PATH
    from usd_out.stage import _plain, open_layer_stage

    stage = open_layer_stage(path)
    prim = stage.GetPrimAtPath(BODY_ROOT_PATH)
    custom = (_plain(dict(prim.GetCustomData())) if prim else {}).get("body", {}) or {}
    stats = custom.get("residual", {})
    out: dict[str, Any] = {}
    for key in ("median", "p95"):
        if isinstance(stats.get(key), (int, float)):
            out[f"residual_{key}_mm"] = round(1000.0 * float(stats[key]), 3)
    solve = custom.get("solve", {}) or {}
    out["excluded_markers"] = {str(k): float(v) for k, v in (solve.get("excludedMarkers") or {}).items()}
    out["swapped_markers"] = [str(v) for v in solve.get("swappedMarkers") or []]
    return out


def _penetration_info(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The garment penetration figure the simulate stage reported in metrics.json, if any."""
    section = metrics.get("simulate")
    if not isinstance(section, Mapping):
        return {}
    # The simulate stage's peak share of garment vertices deeper than its tolerance inside the body.
    for key in ("penetration_share_peak", "penetration_share_max", "penetration_share", "penetration"):
        value = section.get(key)
        if isinstance(value, (int, float)):
            return {"penetration": float(value), "penetration_key": key}
    return {}


def _summary(take: Take, root: Path | None, reports: list[_StageReport], exported: dict[str, str],
             seconds: float) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "take": take.name,
        "directory": str(take.directory),
        "root_layer": str(root) if root else None,
        "status": "ok",
        "stages": {r.name: r.to_dict() for r in reports},
    }
    summary |= _markers_info(take)
    summary |= _residual_info(take)
    if any(r.name == "simulate" and r.status != "off" for r in reports):
        summary |= _penetration_info(take.read_metrics())
    summary["exports"] = exported
    summary["seconds"] = round(seconds, 3)
    return summary


def format_summary(summary: Mapping[str, Any]) -> str:
    """The human summary table of `run_take`'s result."""
    lines = [f"take {summary['take']} -> {summary.get('root_layer') or summary['directory']}"]
    lines.append(f"  {'stage':<9} {'status':<11} {'time':>8}  layer")
    for name, st in summary["stages"].items():
        took = f"{st['seconds']:.1f} s" if st["status"] == "ran" else "-"
        lines.append(f"  {name:<9} {st['status']:<11} {took:>8}  {', '.join(st['layers']) or '-'}")
    facts = []
    if summary.get("frames"):
        facts.append(f"frames {summary['frames']} at {summary['fps']:g} Hz ({summary['duration_s']:.2f} s)")
    if "residual_median_mm" in summary:
        facts.append(
            f"marker residual median {summary['residual_median_mm']:.1f} mm, p95 {summary.get('residual_p95_mm', float('nan')):.1f} mm"
        )
    if summary.get("excluded_markers"):
        facts.append("bad markers left out of the fit (median distance to their spot): "
                     + ", ".join(f"{label} {mm:.0f} mm" for label, mm in summary["excluded_markers"].items()))
    if summary.get("swapped_markers"):
        facts.append("left/right-swapped labels undone: " + ", ".join(summary["swapped_markers"]))
    if "penetration" in summary:
        facts.append(f"garment penetration {100.0 * summary['penetration']:.2f} % of vertices (peak frame)")
    for fact in facts:
        lines.append(f"  {fact}")
    for fmt, path in summary.get("exports", {}).items():
        lines.append(f"  export {fmt:<6} {path}")
    lines.append(f"  total {summary['seconds']:.1f} s")
    return "\n".join(lines)
