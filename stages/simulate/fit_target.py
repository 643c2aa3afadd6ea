"""Targets of `pipeline garment fit`: what the simulated garment should match, read and checked.

A target is one of
- a time-sampled garment mesh in USD (another run's `garment.usdc`, a 4D capture converted to
  USD): its samples are matched to the take's output frames by time;
- a folder of per-frame meshes (.obj / .ply): the number in each file name is the output frame
  (`frame_0012.obj` is frame 12); files without a number are frames 0, 1, ... in name order;
- one mesh or point cloud (.obj / .ply / .usd*) at one output frame (`--target-frame F`).

With the garment's vertex count (its topology) the loss is the mean squared vertex distance;
one frame of another topology (a scan, a point cloud) is matched by a chamfer loss. Positions
are metres in the body's frame (Y up), as the pipeline writes them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.errors import InputError

__all__ = ["FitTarget", "load_target", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".ply")
USD_SUFFIXES = (".usd", ".usda", ".usdc")


@dataclass(frozen=True)
class FitTarget:
    """Target positions per output frame: {frame: (P, 3) float64 [m]}; `same_topology` when
    every frame has the garment's vertices in its order (vertex loss), else chamfer."""

    frames: dict[int, np.ndarray]
    same_topology: bool
    source: str

    @property
    def frame_ids(self) -> list[int]:
        return sorted(self.frames)


def _read_mesh_points(path: Path) -> np.ndarray:
    """(P, 3) vertices of an .obj / .ply mesh or point cloud (trimesh, no processing)."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False, force=None)
    except Exception as err:  # trimesh raises many types for unreadable files
        raise InputError(f"{path}: cannot read the target ({' '.join(str(err).split())[:160]})") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = list(loaded.geometry.values())
        if not geometries:
            raise InputError(f"{path}: the target has no geometry")
        loaded = geometries[0]
    points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), np.float64)
    return points.reshape(-1, 3) if points.size else np.zeros((0, 3))


def _frame_number(path: Path) -> int | None:
    found = re.findall(r"\d+", path.stem)
    return int(found[-1]) if found else None


def load_target(path: str | Path, *, vertex_count: int, output_times: np.ndarray, start_time: float,
                target_frame: int | None = None, garment_extent: float = 1.0) -> FitTarget:
    """Read a target (see the module docstring) for a garment of `vertex_count` vertices whose
    output frames lie at `start_time + output_times` (K,) [s] (what a USD target's time codes are
    matched to); target_frame: the output frame of a single mesh / point cloud. InputError (one
    line, naming the file) for a missing, empty or non-finite target, a target of another topology
    without `target_frame`, or one whose size says it is not in metres (`garment_extent` [m]:
    the garment's bounding-box diagonal)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such target")
    count = len(output_times)
    if target_frame is not None and not 0 <= target_frame < count:
        raise InputError(f"{path}: --target-frame {target_frame} is outside the take's output frames 0-{count - 1}")
    frames: dict[int, np.ndarray] = {}
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise InputError(f"{path}: no .obj or .ply files in the target folder")
        numbers = [_frame_number(p) for p in files]
        if any(n is None for n in numbers) or len(set(numbers)) != len(numbers):
            numbers = list(range(len(files)))
        for number, file in zip(numbers, files):
            frames[int(number)] = _read_mesh_points(file)
        if target_frame is not None:
            raise InputError(f"{path}: --target-frame is for one mesh, the target is a folder of frames")
    elif path.suffix.lower() in USD_SUFFIXES:
        from usd_out.garment import read_garment_layer, read_static_points

        try:
            layer = read_garment_layer(path)
            samples = {float(t): layer.points[k] for k, t in enumerate(layer.time_codes)}
            fps = layer.fps
        except InputError:
            if target_frame is None:
                raise
            samples, fps = {0.0: read_static_points(path)}, 1.0
        if target_frame is not None:
            frames[int(target_frame)] = np.asarray(
                _nearest_sample(samples, fps, start_time + output_times[target_frame]), np.float64)
        else:
            for k, t in enumerate(output_times):
                match = _nearest_sample(samples, fps, start_time + t, tolerance=0.5 / max(fps, 1e-9))
                if match is not None:
                    frames[k] = np.asarray(match, np.float64)
            if not frames:
                raise InputError(f"{path}: no time sample of the target falls on the take's frames "
                                 f"({start_time:.3f}-{start_time + output_times[-1]:.3f} s)")
    elif path.suffix.lower() in MESH_SUFFIXES:
        if target_frame is None:
            raise InputError(f"{path}: one mesh is a target at one frame: give --target-frame F")
        frames[int(target_frame)] = _read_mesh_points(path)
    else:
        raise InputError(f"{path}: unsupported target type {path.suffix!r} (a .usd* garment, a folder of "
                         f".obj/.ply frames, or one .obj/.ply with --target-frame)")
    for frame, points in frames.items():
        if not 0 <= frame < count:
            raise InputError(f"{path}: target frame {frame} is outside the take's output frames 0-{count - 1}")
        if len(points) == 0:
            raise InputError(f"{path}: the target at frame {frame} is empty")
        if not np.isfinite(points).all():
            raise InputError(f"{path}: the target at frame {frame} has NaN or infinite coordinates")
    same = all(len(p) == vertex_count for p in frames.values())
    if not same and (target_frame is None or len(frames) > 1):
        sizes = sorted({len(p) for p in frames.values()})
        raise InputError(f"{path}: the target has {', '.join(map(str, sizes))} vertices and the garment {vertex_count}: "
                         "a target of another topology is fitted at one frame (--target-frame F, chamfer loss)")
    extent = max(float(np.linalg.norm(np.ptp(p, axis=0))) for p in frames.values())
    ratio = extent / max(garment_extent, 1e-9)
    for unit, factor in (("millimetres", 1000.0), ("centimetres", 100.0), ("inches", 39.37)):
        if 0.5 * factor < ratio < 2.0 * factor:
            raise InputError(f"{path}: the target is {ratio:.0f} times the garment's size: it looks like {unit}; "
                             "the target must be in metres")
    if ratio > 5.0 or ratio < 0.05:
        raise InputError(f"{path}: the target's size ({extent:.3g}) is not a garment's in metres "
                         f"(the garment's: {garment_extent:.2f} m)")
    return FitTarget(frames=frames, same_topology=same, source=str(path))


def _nearest_sample(samples: dict[float, np.ndarray], fps: float, seconds: float, tolerance: float | None = None):
    codes = np.array(sorted(samples))
    k = int(np.argmin(np.abs(codes / fps - seconds)))
    if tolerance is not None and abs(codes[k] / fps - seconds) > tolerance:
        return None
    return samples[float(codes[k])]
