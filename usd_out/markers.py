"""The markers layer: one `UsdGeom.Points` prim with time-sampled marker positions.

Layout (`/Take/Markers`, time code = the recording's frame number, timeCodesPerSecond = fps):

    points                      point3f[]  time-sampled, one sample per frame, (marker_count,) each
    primvars:markers:valid      bool[]     time-sampled, vertex: False where the recording has no
                                           sample; `points` then holds the nearest earlier valid
                                           position (the first valid one before any), or 0 when the
                                           marker is never seen. Readers get 0 there again.
                                           Sampled at the first frame and wherever the mask changes:
                                           bool[] is not interpolated, USD holds each sample until
                                           the next, so `Get(frame)` is exact at every frame.
    extent                      float3[2]  bounds of the points over the whole take
    widths                      float[1]   constant: the marker diameter [m]
    markers:labels              string[]   uniform: the marker set's labels ("LFHD", ...)
    markers:rawLabels           string[]   uniform: the labels as the file wrote them
    markers:frameNumbers        int64[]    uniform: the frame numbers, (frame_count,)
    markers:fps                 double     uniform: frame rate [Hz]
    markers:markerSet           string     uniform: cmu41 | pig39 | mosh | superset
    markers:source              string     uniform: the recording's path
    markers:subject             string     uniform: the subject ("" when none)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

try:
    from pxr import Sdf, Tf, UsdGeom, Vt
except ImportError as err:  # pragma: no cover - usd-core is a dependency
    raise ImportError("usd_out needs OpenUSD's Python bindings: pip install usd-core") from err

from pipeline.core.errors import InputError
from pipeline.core.markers.data import MarkerData

from .stage import Provenance, _to_vt, open_layer_stage, plain_data, write_layer_stage

__all__ = [
    "MARKERS_PRIM_PATH",
    "DEFAULT_MARKER_WIDTH",
    "write_markers_layer",
    "read_markers_layer",
    "read_markers_custom_data",
    "hold_positions",
]

MARKERS_PRIM_PATH = "/Take/Markers"
DEFAULT_MARKER_WIDTH = 0.014
"""Display diameter of a marker [m] (14 mm, a common full-body marker)."""

_VALID = "markers:valid"
_ATTRS = {
    "labels": ("markers:labels", Sdf.ValueTypeNames.StringArray),
    "raw_labels": ("markers:rawLabels", Sdf.ValueTypeNames.StringArray),
    "frame_numbers": ("markers:frameNumbers", Sdf.ValueTypeNames.Int64Array),
    "fps": ("markers:fps", Sdf.ValueTypeNames.Double),
    "marker_set": ("markers:markerSet", Sdf.ValueTypeNames.String),
    "source": ("markers:source", Sdf.ValueTypeNames.String),
    "subject": ("markers:subject", Sdf.ValueTypeNames.String),
}


def hold_positions(positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Positions with every invalid sample replaced by the marker's previous valid one.

    Before a marker's first valid sample its first valid position is used; a marker never
    valid stays 0. Shapes: positions (F, M, 3), valid (F, M) -> (F, M, 3) float32.
    """
    frame_count, marker_count = valid.shape
    frames = np.arange(frame_count)[:, None]
    last = np.maximum.accumulate(np.where(valid, frames, -1), axis=0)
    first = np.where(valid.any(axis=0), valid.argmax(axis=0), -1)
    source = np.where(last >= 0, last, first[None, :])
    columns = np.broadcast_to(np.arange(marker_count), source.shape)
    held = positions[np.maximum(source, 0), columns]
    held[source < 0] = 0.0
    return np.ascontiguousarray(held, dtype=np.float32)


def _extent(held: np.ndarray, seen: np.ndarray, pad: float) -> np.ndarray:
    """Bounds (2, 3) over all frames of the markers ever seen (zeros when none is).

    One conservative extent for the whole take instead of one per frame: renderers only need a
    bound, and it keeps the layer small.
    """
    if not seen.any():
        return np.zeros((2, 3), dtype=np.float32)
    pts = held if seen.all() else held[:, seen]
    lo = [pts[..., k].min() - pad for k in range(3)]  # per component: fast contiguous reductions
    hi = [pts[..., k].max() + pad for k in range(3)]
    return np.array([lo, hi], dtype=np.float32)


def write_markers_layer(
    path: str | os.PathLike,
    markers: MarkerData,
    provenance: Provenance,
    *,
    width: float = DEFAULT_MARKER_WIDTH,
    custom_data: Mapping[str, Any] | None = None,
    check=None,
) -> Path:
    """Write `markers` as a markers layer at `path` (atomically) and return the path.

    Args:
        custom_data: extra plain data stored in the Points prim's customData (e.g. ingest notes).
        check: optional callable(stage) run on the complete stage before it is saved; raising
            there leaves nothing behind (used to validate the layer before the rename).
    """
    frames = np.asarray(markers.frame_numbers, dtype=np.int64)
    if markers.frame_count == 0:
        raise ValueError("a markers layer needs at least one frame")
    if frames.size > 1 and not np.all(np.diff(frames) > 0):
        raise ValueError("frame numbers must increase")
    path = Path(path)
    held = hold_positions(markers.positions, markers.valid)
    extent = _extent(held, markers.valid.any(axis=0), width / 2)
    valid = np.ascontiguousarray(markers.valid)
    times = frames.astype(np.float64).tolist()

    with write_layer_stage(
        path,
        provenance,
        time_codes_per_second=markers.fps,
        start_time_code=float(frames[0]),
        end_time_code=float(frames[-1]),
    ) as stage:
        points = UsdGeom.Points.Define(stage, MARKERS_PRIM_PATH)
        prim = points.GetPrim()
        points_path = points.CreatePointsAttr().GetPath()
        points.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(extent))
        points.CreateWidthsAttr(Vt.FloatArray([float(width)]))
        points.SetWidthsInterpolation(UsdGeom.Tokens.constant)
        valid_primvar = UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
            _VALID, Sdf.ValueTypeNames.BoolArray, UsdGeom.Tokens.vertex
        )
        valid_path = valid_primvar.GetAttr().GetPath()
        values = {
            "labels": Vt.StringArray(list(markers.labels)),
            "raw_labels": Vt.StringArray(list(markers.raw_labels)),
            "frame_numbers": Vt.Int64Array.FromNumpy(frames),
            "fps": float(markers.fps),
            "marker_set": str(markers.marker_set),
            "source": str(markers.source or ""),
            "subject": str(markers.subject),
        }
        for key, (name, type_name) in _ATTRS.items():
            prim.CreateAttribute(name, type_name, custom=True, variability=Sdf.VariabilityUniform).Set(values[key])
        if custom_data:
            prim.SetCustomData(_to_vt(dict(custom_data)))

        layer = stage.GetRootLayer()
        changes = np.flatnonzero(np.concatenate([[True], (valid[1:] != valid[:-1]).any(axis=1)]))
        with Sdf.ChangeBlock():
            for i, time in enumerate(times):
                layer.SetTimeSample(points_path, time, Vt.Vec3fArray.FromNumpy(held[i]))
            for i in changes.tolist():
                layer.SetTimeSample(valid_path, times[i], Vt.BoolArray.FromNumpy(valid[i]))
        if check is not None:
            check(stage)
    return path


def read_markers_layer(path: str | os.PathLike) -> MarkerData:
    """Read a markers layer written by `write_markers_layer` back into a `MarkerData`.

    Raises InputError (one line, naming the file) when the file is missing or not a markers layer.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no markers layer here (run `pipeline ingest` first)")
    try:
        stage = open_layer_stage(path)
    except (OSError, Tf.ErrorException) as err:
        raise InputError(f"{path}: not a USD layer ({err})") from None
    prim = stage.GetPrimAtPath(MARKERS_PRIM_PATH)
    if not prim or not prim.IsA(UsdGeom.Points):
        raise InputError(f"{path}: not a markers layer (no UsdGeom.Points at {MARKERS_PRIM_PATH})")
    values = {}
    for key, (name, _) in _ATTRS.items():
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            raise InputError(f"{path}: not a markers layer (missing attribute {name})")
        values[key] = attr.Get()
    layer = stage.GetRootLayer()
    points_path = UsdGeom.Points(prim).GetPointsAttr().GetPath()
    valid_path = UsdGeom.PrimvarsAPI(prim).GetPrimvar(_VALID).GetAttr().GetPath()
    frames = np.asarray(values["frame_numbers"], dtype=np.int64)
    marker_count = len(values["labels"])
    times = layer.ListTimeSamplesForPath(points_path)
    valid_times = np.asarray(layer.ListTimeSamplesForPath(valid_path), dtype=np.float64)
    if len(times) != frames.size or valid_times.size == 0:
        raise InputError(f"{path}: markers layer has {len(times)} samples for {frames.size} frames")
    positions = np.empty((frames.size, marker_count, 3), dtype=np.float32)
    valid = np.empty((frames.size, marker_count), dtype=bool)
    try:
        for i, time in enumerate(frames.astype(np.float64).tolist()):
            positions[i] = np.asarray(layer.QueryTimeSample(points_path, time), dtype=np.float32).reshape(marker_count, 3)
        # Validity is sampled where it changes and held in between.
        samples = np.stack([np.asarray(layer.QueryTimeSample(valid_path, t), dtype=bool).reshape(marker_count) for t in valid_times.tolist()])
        which = np.clip(np.searchsorted(valid_times, frames.astype(np.float64), side="right") - 1, 0, None)
        valid[:] = samples[which]
    except (TypeError, ValueError) as err:
        raise InputError(f"{path}: markers layer samples do not match its {marker_count} labels ({err})") from None
    source = values["source"]
    return MarkerData(
        labels=tuple(values["labels"]),
        raw_labels=tuple(values["raw_labels"]),
        positions=positions,
        valid=valid,
        frame_numbers=frames,
        fps=float(values["fps"]),
        marker_set=str(values["marker_set"]),
        source=Path(source) if source else None,
        subject=str(values["subject"]),
    )


def read_markers_custom_data(path: str | os.PathLike) -> dict[str, Any]:
    """The Points prim's customData (ingest notes) as plain data."""
    stage = open_layer_stage(path)
    prim = stage.GetPrimAtPath(MARKERS_PRIM_PATH)
    return plain_data(dict(prim.GetCustomData())) if prim else {}


def read_markers_timing(path: str | os.PathLike) -> tuple[int, float]:
    """(frame count, frames per second) of a markers layer: its rate metadata and one attribute only."""
    stage = open_layer_stage(path)
    prim = stage.GetPrimAtPath(MARKERS_PRIM_PATH)
    frames = prim.GetAttribute(_ATTRS["frame_numbers"][0]).Get() if prim else None
    return (len(frames) if frames is not None else 0), float(stage.GetTimeCodesPerSecond())
