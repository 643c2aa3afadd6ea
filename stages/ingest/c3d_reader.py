"""C3D reading: a strict structural check, ezc3d for the data, a numpy reader as the fallback.

Every file first goes through `read_layout`: the 512-byte header and the parameter section are
parsed here with bounds checks on every record, and the point data the header promises must fit
in the file. That turns not-a-C3D, truncated and corrupt files into one-line `InputError`s
before any C++ reader sees them (ezc3d silently returns fewer frames for a truncated file).

The data then comes from ezc3d. For the encodings ezc3d rejects (SGI/MIPS big-endian files:
"MIPS processor type not supported") or any other ezc3d failure, `read_points_numpy` decodes the
point block itself: Intel, DEC (VAX floats) and MIPS, integer or float storage.

Labels, units, rate and frame numbers always come from our own parameter parse, so both readers
describe a file the same way. First frame: the header's (1-based) value as written; ezc3d
reports it 0-based, we keep the file's real numbers.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.errors import InputError

from .recording import Recording, finite_rows, unit_to_metres

__all__ = ["C3DLayout", "read_layout", "read_c3d", "read_points_numpy", "ezc3d_unsafe_reason", "is_c3d", "PROCESSORS"]

BLOCK = 512
PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_MAX_FRAMES = 50_000_000
_MODEL_OUTPUT_PARAMETERS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
_NOT_MODEL_OUTPUTS = {"MARKERS", "LABELS", "DESCRIPTIONS", "UNITS", "USED", "TYPE_GROUPS"}


@dataclass(frozen=True)
class C3DLayout:
    """Where everything is in a C3D file, from its header and parameter section.

    Attributes:
        processor: "Intel", "DEC" or "MIPS" (integer and float encoding of the file).
        point_count: 3D points per frame.
        analog_per_frame: analog values stored after the points in each frame.
        analog_samples_per_frame: samples of each analog channel per frame (header word 10).
        irregularities: parameter-section oddities this parser tolerates (see `_parse_parameters`).
        first_frame: the file's first frame number (1-based as written).
        frame_count: frames of point data.
        scale: POINT:SCALE; negative means float storage.
        data_start: byte offset of the point data.
        rate: frame rate [Hz].
        parameters: GROUP -> NAME -> value (list[str] for text, numpy array otherwise).
        file_size: size of the file [bytes].
    """

    processor: str
    point_count: int
    analog_per_frame: int
    first_frame: int
    frame_count: int
    scale: float
    data_start: int
    rate: float
    parameters: dict[str, dict[str, Any]] = field(repr=False)
    file_size: int = 0
    analog_samples_per_frame: int = 0
    irregularities: tuple[str, ...] = ()

    @property
    def is_float(self) -> bool:
        return self.scale < 0

    @property
    def value_size(self) -> int:
        return 4 if self.is_float else 2

    @property
    def frame_values(self) -> int:
        return self.point_count * 4 + self.analog_per_frame

    @property
    def data_bytes(self) -> int:
        return self.frame_count * self.frame_values * self.value_size

    def parameter(self, group: str, name: str, default: Any = None) -> Any:
        return self.parameters.get(group, {}).get(name, default)


# Decoding in the file's encoding ---------------------------------------------------------------


def _int_dtype(processor: str, kind: str = "i2") -> np.dtype:
    return np.dtype((">" if processor == "MIPS" else "<") + kind)


def _floats(raw: bytes | np.ndarray, processor: str) -> np.ndarray:
    """float32 values from raw bytes in the file's float encoding (DEC = VAX F-float)."""
    buf = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, (bytes, bytearray, memoryview)) else raw
    if processor == "MIPS":
        return buf.view(">f4").astype(np.float32)
    if processor == "DEC":
        # VAX F-float: 16-bit words swapped relative to IEEE, exponent bias 2 higher (factor 4).
        words = buf.view("<u2").reshape(-1, 2)[:, ::-1].copy()
        values = words.view("<u4").view("<f4").reshape(-1)
        return (values / np.float32(4.0)).astype(np.float32)
    return buf.view("<f4").astype(np.float32)


def _float_at(data: bytes, offset: int, processor: str) -> float:
    return float(_floats(data[offset:offset + 4], processor)[0])


def _u16_at(data: bytes, offset: int, processor: str) -> int:
    return struct.unpack_from(">H" if processor == "MIPS" else "<H", data, offset)[0]


def _i16_at(data: bytes, offset: int, processor: str) -> int:
    return struct.unpack_from(">h" if processor == "MIPS" else "<h", data, offset)[0]


# Parameter section ------------------------------------------------------------------------------


def _decode_text(raw: bytes) -> str:
    return raw.decode("latin-1").replace("\x00", " ").strip()


def _description_end(data: bytes, pos: int, end: int, source: Path) -> int:
    """Position after the description (length byte + text) that starts at `pos`."""
    if pos + 1 > end or pos + 1 + data[pos] > end:
        raise InputError(f"{source}: corrupt C3D parameter section (description runs past its end)")
    return pos + 1 + data[pos]


def _parameter_value(data: bytes, pos: int, end: int, processor: str, source: Path) -> tuple[Any, int]:
    """Decode one parameter's value at `pos`; return (value, position after the data)."""
    if pos + 2 > end:
        raise InputError(f"{source}: corrupt C3D parameter section (record runs past its end)")
    kind = struct.unpack_from("b", data, pos)[0]
    ndims = data[pos + 1]
    pos += 2
    if kind not in (-1, 1, 2, 4) or ndims > 7 or pos + ndims > end:
        raise InputError(f"{source}: corrupt C3D parameter section (type {kind}, {ndims} dimensions)")
    dims = list(data[pos:pos + ndims])
    pos += ndims
    count = math.prod(dims) if dims else 1
    size = count * abs(kind)
    if pos + size > end:
        raise InputError(f"{source}: corrupt C3D parameter section (value runs past its end)")
    raw = data[pos:pos + size]
    pos += size
    if kind == -1:
        if not dims:
            value: Any = [_decode_text(raw)]
        else:
            width = dims[0]
            value = [_decode_text(raw[i:i + width]) for i in range(0, size, width)] if width else []
    elif kind == 1:
        value = np.frombuffer(raw, dtype=np.uint8).copy()
    elif kind == 2:
        value = np.frombuffer(raw, dtype=_int_dtype(processor)).astype(np.int64)
    else:
        value = _floats(raw, processor).astype(np.float64)
    if kind != -1 and len(dims) > 1:
        value = value.reshape(dims[::-1])  # C3D arrays are column-major: first index fastest
    return value, pos


def _parse_parameters(
    data: bytes, start: int, end: int, processor: str, source: Path
) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Parse the parameter records in data[start:end] (after the 4-byte section header).

    Returns the parameters and the irregularities seen (records that do not end where the next
    begins, group ids that are not 1..G, duplicate names, parameters of no group): harmless to
    this parser, but files with them are kept away from ezc3d, which crashes on some.
    """
    groups: dict[int, str] = {}
    params: list[tuple[int, str, Any]] = []
    irregular: list[str] = []
    pos = start
    for _ in range(100_000):  # far more records than any real file; a loop guard, not a limit
        if pos + 2 > end:
            break
        name_length = struct.unpack_from("b", data, pos)[0]
        group_id = struct.unpack_from("b", data, pos + 1)[0]
        if name_length == 0 or group_id == 0:
            break
        n = abs(name_length)
        if pos + 2 + n + 2 > end:
            raise InputError(f"{source}: corrupt C3D parameter section (name runs past its end)")
        name = _decode_text(data[pos + 2:pos + 2 + n]).upper()
        offset_pos = pos + 2 + n
        offset = _i16_at(data, offset_pos, processor)
        following = offset_pos + offset
        # A record must end where the next begins: readers that walk the fields instead of the
        # offsets (ezc3d) would otherwise drift into garbage.
        # An offset past the section's end marks the last record too (SGI exports do that).
        limit = end if offset == 0 or following > end else following
        if offset != 0 and following <= pos:
            raise InputError(f"{source}: corrupt C3D parameter section (record offset {offset})")
        body = offset_pos + 2
        if group_id < 0:
            if -group_id in groups or name in groups.values() or not name:
                irregular.append(f"duplicate or unnamed group {name!r}")
            groups.setdefault(-group_id, name)
            record_end = _description_end(data, body, limit, source)
        else:
            value, after = _parameter_value(data, body, limit, processor, source)
            record_end = _description_end(data, after, limit, source)
            params.append((group_id, name, value))
        if offset == 0 or following > end:
            break
        if record_end != following:
            irregular.append(f"parameter record {name!r} does not end where the next begins")
        pos = following
    if sorted(groups) != list(range(1, len(groups) + 1)):
        irregular.append(f"group ids {sorted(groups)[:8]} are not 1..{len(groups)}")
    result: dict[str, dict[str, Any]] = {name: {} for name in groups.values()}
    for group_id, name, value in params:
        group = groups.get(group_id)
        if group is None:
            irregular.append(f"parameter {name!r} of no group ({group_id})")
        elif name in result[group] or not name:
            irregular.append(f"duplicate or unnamed parameter {group}:{name}")
        else:
            result[group][name] = value
    return result, irregular


def is_c3d(head: bytes) -> bool:
    """Whether the first bytes look like a C3D header (parameter block pointer, 0x50 key)."""
    return len(head) >= 2 and head[1] == 0x50 and head[0] >= 2


def read_layout(path: str | os.PathLike) -> C3DLayout:
    """Parse and check a C3D file's header and parameters (never the point data).

    Raises InputError (one line naming the file) for: not a C3D, unknown processor, a corrupt
    parameter section, zero frames or points, an implausible rate or scale, and a file shorter
    than the point data its header describes (truncated).
    """
    source = Path(path)
    try:
        size = source.stat().st_size
        with open(source, "rb") as handle:
            head = handle.read(BLOCK)
            if not is_c3d(head) or len(head) < BLOCK:
                raise InputError(f"{source}: not a C3D file (no C3D header)")
            param_start = (head[0] - 1) * BLOCK
            handle.seek(param_start)
            section_head = handle.read(4)
            if len(section_head) < 4:
                raise InputError(f"{source}: truncated C3D file (parameter section missing)")
            block_count = section_head[2]
            handle.seek(param_start)
            section = handle.read(max(block_count, 1) * BLOCK)
    except InputError:
        raise
    except IsADirectoryError:
        raise InputError(f"{source}: is a folder, not a C3D file") from None
    except OSError as err:
        raise InputError(f"{source}: cannot read ({err.strerror or err})") from None

    processor = PROCESSORS.get(section_head[3], "")
    if not processor:
        raise InputError(f"{source}: not a C3D file (unknown processor type byte {section_head[3]})")
    if block_count == 0 or len(section) < block_count * BLOCK:
        raise InputError(f"{source}: truncated C3D file (parameter section has {len(section)} bytes)")
    data_block = _u16_at(head, 16, processor)
    section_end = len(section)
    if data_block and param_start < (data_block - 1) * BLOCK < param_start + section_end:
        # Some exporters (OptiTrack) overstate the block count: the records end before the data.
        section_end = (data_block - 1) * BLOCK - param_start
    parameters, irregularities = _parse_parameters(section, 4, section_end, processor, source)

    point_count = _u16_at(head, 2, processor)
    analog_per_frame = _u16_at(head, 4, processor)
    first_frame = _u16_at(head, 6, processor)
    last_frame = _u16_at(head, 8, processor)
    header_scale = _float_at(head, 12, processor)
    header_rate = _float_at(head, 20, processor)
    frame_count = last_frame - first_frame + 1
    point = parameters.get("POINT", {})
    frames_param = _first_number(point.get("FRAMES"))
    if last_frame == 0xFFFF and frames_param is not None and frames_param > frame_count:
        frame_count = int(frames_param)  # long takes: the header's 16-bit last frame saturates

    scale = _first_number(point.get("SCALE"))
    if scale is None:
        scale = header_scale
    if not math.isfinite(scale) or not math.isfinite(header_scale):
        raise InputError(f"{source}: corrupt C3D file (point scale {scale})")
    if (scale < 0) != (header_scale < 0) and header_scale != 0:
        raise InputError(f"{source}: corrupt C3D file (header and POINT:SCALE disagree on int/float storage)")
    rate = _first_number(point.get("RATE"))
    if rate is None or not (0.01 <= rate <= 1e5):
        rate = header_rate
    if not (math.isfinite(rate) and 0.01 <= rate <= 1e5):
        raise InputError(f"{source}: implausible frame rate {rate!r} Hz in the C3D file")
    if point_count == 0:
        raise InputError(f"{source}: the C3D file has no 3D points")
    if frame_count <= 0:
        raise InputError(f"{source}: the C3D file has zero frames (first {first_frame}, last {last_frame})")
    if frame_count > _MAX_FRAMES:
        raise InputError(f"{source}: implausible frame count {frame_count} in the C3D file")
    if data_block == 0:
        raise InputError(f"{source}: corrupt C3D file (data block 0)")

    layout = C3DLayout(
        processor=processor,
        point_count=point_count,
        analog_per_frame=analog_per_frame,
        first_frame=first_frame,
        frame_count=frame_count,
        scale=float(scale),
        data_start=(data_block - 1) * BLOCK,
        rate=float(rate),
        parameters=parameters,
        file_size=size,
        analog_samples_per_frame=_u16_at(head, 18, processor),
        irregularities=tuple(irregularities),
    )
    if layout.data_start + layout.data_bytes > size:
        have = max(size - layout.data_start, 0) // max(layout.frame_values * layout.value_size, 1)
        raise InputError(
            f"{source}: truncated C3D file ({have} of {frame_count} frames of point data present)"
        )
    return layout


def _first_number(value: Any) -> float | None:
    if isinstance(value, np.ndarray) and value.size:
        number = float(value.reshape(-1)[0])
        return number if math.isfinite(number) else None
    return None


def _labels(layout: C3DLayout) -> tuple[str, ...]:
    """POINT:LABELS, LABELS2, ... joined; cut or padded ("") to the point count."""
    point = layout.parameters.get("POINT", {})
    labels: list[str] = list(point.get("LABELS", []) or [])
    for k in range(2, 100):
        more = point.get(f"LABELS{k}")
        if more is None:
            break
        labels.extend(more)
    labels = [str(label) for label in labels[: layout.point_count]]
    labels.extend("" for _ in range(layout.point_count - len(labels)))
    return tuple(labels)


def _model_outputs(layout: C3DLayout) -> frozenset[str]:
    """Labels listed by POINT:ANGLES/FORCES/MOMENTS/POWERS/... and by POINT:TYPE_GROUPS groups."""
    point = layout.parameters.get("POINT", {})
    names = set(_MODEL_OUTPUT_PARAMETERS)
    for entry in point.get("TYPE_GROUPS", []) or []:
        key = str(entry).strip().upper()
        if key in point and key not in _NOT_MODEL_OUTPUTS and not key.startswith("LABELS"):
            names.add(key)
    found = set()
    for name in names:
        value = point.get(name)
        if isinstance(value, list):
            found.update(str(v).strip() for v in value if str(v).strip())
    return frozenset(found)


def read_points_numpy(path: str | os.PathLike, layout: C3DLayout) -> tuple[np.ndarray, np.ndarray]:
    """Decode the point block: positions (F, P, 3) float64 in file units, missing (F, P) bool.

    Integer storage is scaled by |POINT:SCALE|; the fourth word of each point is its residual
    word, negative for a missing sample. Handles Intel, DEC and MIPS encodings.
    """
    count = layout.frame_count * layout.frame_values
    if layout.is_float:
        raw = np.fromfile(path, dtype=np.uint8, count=count * 4, offset=layout.data_start)
        values = _floats(raw, layout.processor)
    else:
        values = np.fromfile(path, dtype=_int_dtype(layout.processor), count=count, offset=layout.data_start)
    if values.size != count:
        raise InputError(f"{path}: truncated C3D file (point data ends early)")
    frames = values.reshape(layout.frame_count, layout.frame_values)
    points = frames[:, : layout.point_count * 4].reshape(layout.frame_count, layout.point_count, 4)
    with np.errstate(all="ignore"):  # signalling NaNs / overflow in corrupt data: masked below
        positions = points[..., :3].astype(np.float64)
        if not layout.is_float:
            positions *= abs(layout.scale)
        residual_word = points[..., 3]
        missing = (residual_word < 0) | ~np.isfinite(residual_word) | ~finite_rows(positions)
    return positions, missing


def _count(value: Any) -> int:
    return int(value.size) if isinstance(value, np.ndarray) else len(value) if isinstance(value, list) else 0


def _joined_count(group: dict[str, Any], name: str) -> int:
    total, k = _count(group.get(name)), 2
    while f"{name}{k}" in group:
        total += _count(group[f"{name}{k}"])
        k += 1
    return total


def ezc3d_unsafe_reason(layout: C3DLayout) -> str:
    """Why ezc3d must not see this file ("" = it may).

    ezc3d indexes some parameters without checking them (POINT:SCALE[0], ANALOG:GEN_SCALE[0],
    ANALOG:SCALE/OFFSET per channel, header analog counts as divisors): on a corrupt file that
    is a segfault, not an exception. Such files go to the numpy reader, which needs none of them.
    """
    params = layout.parameters
    point = params.get("POINT", {})
    if layout.irregularities:
        return layout.irregularities[0]
    if "ROTATION" in params:
        return "ROTATION group"
    for name in ("SCALE", "RATE", "USED"):
        if not isinstance(point.get(name), np.ndarray) or point[name].size == 0:
            return f"POINT:{name} missing"
    if int(point["USED"].reshape(-1)[0]) != layout.point_count:
        return "POINT:USED differs from the header"
    if _joined_count(point, "LABELS") < layout.point_count:
        return "fewer POINT:LABELS than points"
    analog = params.get("ANALOG")
    if analog is not None and _count(analog.get("GEN_SCALE")) == 0:
        return "ANALOG:GEN_SCALE missing"
    if layout.analog_per_frame:
        per_frame = layout.analog_samples_per_frame
        if analog is None or per_frame == 0 or layout.analog_per_frame % per_frame:
            return "analog counts inconsistent"
        channels = layout.analog_per_frame // per_frame
        used = analog.get("USED")
        if not isinstance(used, np.ndarray) or used.size == 0 or int(used.reshape(-1)[0]) != channels:
            return "ANALOG:USED differs from the header"
        for name in ("SCALE", "OFFSET", "LABELS"):
            if _joined_count(analog, name) < channels:
                return f"ANALOG:{name} shorter than ANALOG:USED"
        if _count(analog.get("RATE")) == 0:
            return "ANALOG:RATE missing"
    return ""


def _read_points_ezc3d(path: Path, layout: C3DLayout) -> tuple[np.ndarray, np.ndarray]:
    import ezc3d

    c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    points = c3d["data"]["points"]
    residuals = c3d["data"]["meta_points"]["residuals"]
    expected = (layout.point_count, layout.frame_count)
    if points.shape[1:] != expected or residuals.shape[1:] != expected:
        raise ValueError(f"ezc3d read {points.shape[1]} points x {points.shape[2]} frames, header says {expected[0]} x {expected[1]}")
    missing = (residuals[0] < 0) | np.isnan(points[0]) | np.isnan(points[1]) | np.isnan(points[2])
    positions = np.ascontiguousarray(points[:3].transpose(2, 1, 0), dtype=np.float64)
    return positions, np.ascontiguousarray(missing.T)


def read_c3d(path: str | os.PathLike, *, prefer: str = "ezc3d") -> Recording:
    """Read a C3D file into a `Recording` (positions in the file's units and axes).

    Args:
        prefer: "ezc3d" (ezc3d, falling back to the numpy reader when ezc3d fails) or "numpy".
    """
    source = Path(path)
    layout = read_layout(source)
    notes: list[str] = []
    reader = ""
    unsafe = ezc3d_unsafe_reason(layout) if prefer == "ezc3d" else ""
    if unsafe:
        notes.append(f"ezc3d not used ({unsafe}): numpy reader used")
    elif prefer == "ezc3d":
        try:
            positions, missing = _read_points_ezc3d(source, layout)
            reader = "ezc3d"
        except ImportError:
            notes.append("ezc3d not installed: numpy reader used")
        except Exception as err:  # noqa: BLE001 - any ezc3d failure: try our own decoder
            notes.append(f"ezc3d failed ({' '.join(str(err).split())[:120]}): numpy reader used")
    if not reader:
        positions, missing = read_points_numpy(source, layout)
        reader = f"numpy c3d reader ({layout.processor}, {'float' if layout.is_float else 'int'})"

    point = layout.parameters.get("POINT", {})
    units_value = point.get("UNITS", [""])
    units, metres = unit_to_metres(units_value[0] if units_value else "", source, "POINT:UNITS")
    frame_numbers = layout.first_frame + np.arange(layout.frame_count, dtype=np.int64)
    return Recording(
        path=source,
        labels=_labels(layout),
        positions=positions,
        missing=missing,
        frame_numbers=frame_numbers,
        rate=layout.rate,
        units=units,
        metres_per_unit=metres,
        model_outputs=_model_outputs(layout),
        reader=reader,
        notes=tuple(notes),
    )
