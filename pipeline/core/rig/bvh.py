"""BVH (Biovision hierarchy) motion files: reader and writer.

The reader takes any BVH: arbitrary channel orders per joint, position channels on any joint,
End Sites, CRLF / mixed line endings, Y-up or Z-up files, any length unit (auto-detected from the
skeleton's size, or given). It returns a `SkeletalMotion` in metres, Y-up, with the file's channel
layout kept in `bvh_layout`, so that `write_bvh(read_bvh(f))` reproduces the file's numbers at the
file's precision. BVH semantics used: rest frames are world-aligned, the rotation channels of a
joint compose in the order listed (`Zrotation Xrotation Yrotation` = R_z R_x R_y), and position
channels hold the joint's full local translation (the OFFSET supplies any axis without a channel).
"""

from __future__ import annotations

import gzip
import math
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from .motion import SkeletalMotion
from .quat import euler_to_unitquat, unitquat_to_euler

__all__ = [
    "BvhLayout",
    "UNIT_SCALES",
    "read_bvh",
    "write_bvh",
    "default_bvh_layout",
    "guess_unit_scale",
]

UNIT_SCALES: dict[str, float] = {
    "m": 1.0,
    "dm": 0.1,
    "cm": 0.01,
    "mm": 0.001,
    "in": 0.0254,
    "ft": 0.3048,
    # CMU's ASF/AMC (and the BVH conversions of it): 1 unit = 1/0.45 inch.
    "cmu": 0.0254 / 0.45,
}
"""Metres per file unit of the length units `read_bvh(scale=...)` accepts by name."""

# A standing adult's joint extent (ankle/toe to head tip) is ~0.85-0.9 of their stature.
_TYPICAL_JOINT_HEIGHT = 1.5

_CHANNEL_NAMES = {f"{a.lower()}{k}": f"{a}{k}" for a in "XYZ" for k in ("position", "rotation")}

# File frame -> ours: Y-up is ours; Z-up files (-Y forward) map (x, y, z) -> (x, z, -y).
_UP_TO_OURS = {
    "y": np.eye(3),
    "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}


@dataclass(frozen=True)
class BvhLayout:
    """How a BVH file lays out a skeleton's channels.

    Attributes:
        channels: per joint, its channel names in file order ("Xposition", ..., "Zrotation").
        unit_scale: metres per file unit.
        up_axis: "y" or "z", the file's vertical axis.
        decimals: digits after the decimal point of the motion values.
    """

    channels: tuple[tuple[str, ...], ...]
    unit_scale: float = 0.01
    up_axis: str = "y"
    decimals: int = 6


def default_bvh_layout(joint_count: int, *, unit_scale: float = 0.01, decimals: int = 6, translating: tuple[int, ...] = ()) -> BvhLayout:
    """The common layout: the root (and joints in `translating`) with 6 channels, others 3 (ZXY)."""
    rot = ("Zrotation", "Xrotation", "Yrotation")
    pos = ("Xposition", "Yposition", "Zposition")
    channels = tuple(pos + rot if (j == 0 or j in translating) else rot for j in range(joint_count))
    return BvhLayout(channels=channels, unit_scale=unit_scale, up_axis="y", decimals=decimals)


class _Tokens:
    """Hierarchy tokens with their line numbers."""

    def __init__(self, lines: list[str], source: str):
        self.items: list[tuple[str, int]] = []
        for lineno, line in enumerate(lines, start=1):
            for token in re.findall(r"[{}]|[^\s{}]+", line):
                self.items.append((token, lineno))
        self.pos = 0
        self.source = source
        self.last_line = len(lines)

    def error(self, problem: str, line: int | None = None) -> InputError:
        if line is None:
            line = self.items[self.pos][1] if self.pos < len(self.items) else self.last_line
        return InputError(f"{self.source}: line {line}: {problem}")

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"file ends where {what} was expected")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        token, line = self.next(f"'{word}'")
        if token.lower() != word.lower():
            raise self.error(f"expected '{word}', found '{token}'", line)
        return line

    def rest_of_line(self, line: int) -> list[str]:
        out = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line and self.items[self.pos][0] != "{":
            out.append(self.items[self.pos][0])
            self.pos += 1
        return out

    def floats(self, count: int, what: str) -> list[float]:
        values = []
        for _ in range(count):
            token, line = self.next(what)
            try:
                value = float(token)
            except ValueError:
                raise self.error(f"{what}: '{token}' is not a number", line) from None
            if not math.isfinite(value):
                raise self.error(f"{what}: '{token}' is not finite", line)
            values.append(value)
        return values


@dataclass
class _RawJoint:
    name: str
    parent: int
    line: int
    offset: list[float] | None = None
    channels: tuple[str, ...] = ()
    end_offset: list[float] | None = None


def _parse_hierarchy(tokens: _Tokens) -> list[_RawJoint]:
    first = tokens.peek()
    if first is None or first[0].upper() != "HIERARCHY":
        raise tokens.error("not a BVH file: it must start with HIERARCHY", first[1] if first else 1)
    tokens.next("HIERARCHY")
    joints: list[_RawJoint] = []
    token, line = tokens.next("ROOT")
    if token.upper() != "ROOT":
        raise tokens.error(f"expected ROOT, found '{token}'", line)
    _parse_joint(tokens, joints, parent=-1, line=line)
    extra = tokens.peek()
    if extra is not None:
        if extra[0].upper() == "ROOT":
            raise tokens.error("several ROOT hierarchies in one file are not supported", extra[1])
        raise tokens.error(f"unexpected '{extra[0]}' after the hierarchy", extra[1])
    return joints


def _parse_joint(tokens: _Tokens, joints: list[_RawJoint], parent: int, line: int) -> None:
    name_parts = tokens.rest_of_line(line)
    if not name_parts:
        raise tokens.error("joint without a name", line)
    name = " ".join(name_parts)
    if any(j.name == name for j in joints):
        raise tokens.error(f"duplicate joint name '{name}'", line)
    joint = _RawJoint(name=name, parent=parent, line=line)
    index = len(joints)
    joints.append(joint)
    tokens.expect("{")
    while True:
        token, tline = tokens.next(f"'}}' closing joint '{name}'")
        word = token.upper()
        if word == "}":
            break
        if word == "OFFSET":
            joint.offset = tokens.floats(3, f"OFFSET of '{name}'")
        elif word == "CHANNELS":
            count_token, cline = tokens.next("channel count")
            if not count_token.isdigit() or int(count_token) > 6:
                raise tokens.error(f"CHANNELS of '{name}': bad channel count '{count_token}'", cline)
            channels = []
            for _ in range(int(count_token)):
                ch, chline = tokens.next(f"channel name of '{name}'")
                canonical = _CHANNEL_NAMES.get(ch.lower())
                if canonical is None:
                    raise tokens.error(
                        f"unknown channel '{ch}' of '{name}' (expected X/Y/Z position/rotation)", chline
                    )
                if canonical in channels:
                    raise tokens.error(f"channel '{canonical}' repeated in '{name}'", chline)
                channels.append(canonical)
            joint.channels = tuple(channels)
        elif word == "JOINT":
            _parse_joint(tokens, joints, parent=index, line=tline)
        elif word == "END":
            nxt = tokens.peek()
            if nxt is not None and nxt[0].upper() == "SITE":
                tokens.next("Site")
            tokens.rest_of_line(tline)
            if joint.end_offset is not None:
                raise tokens.error(f"joint '{name}' has several End Sites", tline)
            tokens.expect("{")
            tokens.expect("OFFSET")
            joint.end_offset = tokens.floats(3, f"End Site OFFSET of '{name}'")
            tokens.expect("}")
        else:
            raise tokens.error(f"unexpected '{token}' in joint '{name}'", tline)
    if joint.offset is None:
        raise tokens.error(f"joint '{name}' has no OFFSET", line)


def _read_lines(path: Path) -> list[str]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: BVH file not found") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read BVH file ({err.strerror or err})") from None
    if data[:2] == b"\x1f\x8b":  # gzip (.bvh.gz corpora)
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as err:
            raise InputError(f"{path}: damaged gzip BVH file ({err})") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return text.splitlines()


def _parse_motion(lines: list[str], start: int, channel_count: int, source: str) -> tuple[np.ndarray, float, int]:
    """Frames (F, C) in file units/degrees, frame time [s], decimals seen; `start` = first line after MOTION."""
    i = start
    def next_nonblank(what: str) -> tuple[int, str]:
        nonlocal i
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise InputError(f"{source}: line {len(lines)}: file ends where {what} was expected")
        i += 1
        return i, lines[i - 1].strip()

    lineno, text = next_nonblank("'Frames:'")
    m = re.fullmatch(r"frames\s*:?\s*(\S+)", text, flags=re.IGNORECASE)
    if not m or not m.group(1).isdigit():
        raise InputError(f"{source}: line {lineno}: expected 'Frames: <count>', found '{text[:40]}'")
    frame_count = int(m.group(1))
    lineno, text = next_nonblank("'Frame Time:'")
    m = re.fullmatch(r"frame\s*time\s*:?\s*(\S+)", text, flags=re.IGNORECASE)
    try:
        frame_time = float(m.group(1)) if m else float("nan")
    except ValueError:
        frame_time = float("nan")
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise InputError(f"{source}: line {lineno}: expected 'Frame Time: <seconds>' (positive), found '{text[:40]}'")

    rows: list[list[str]] = []
    row_lines: list[int] = []
    for k in range(i, len(lines)):
        parts = lines[k].split()
        if not parts:
            continue
        if len(rows) == frame_count:
            raise InputError(f"{source}: line {k + 1}: more frame lines than the {frame_count} declared")
        if len(parts) != channel_count:
            raise InputError(
                f"{source}: line {k + 1}: frame {len(rows)} has {len(parts)} values, the hierarchy has {channel_count} channels"
            )
        rows.append(parts)
        row_lines.append(k + 1)
    if len(rows) != frame_count:
        raise InputError(f"{source}: line {len(lines)}: {len(rows)} frame lines but 'Frames: {frame_count}' declared")
    if frame_count == 0:
        return np.zeros((0, channel_count)), frame_time, 6
    try:
        values = np.array(rows, dtype=np.float64)
    except ValueError:
        for parts, line in zip(rows, row_lines):
            for token in parts:
                try:
                    float(token)
                except ValueError:
                    raise InputError(f"{source}: line {line}: '{token}' is not a number") from None
        raise
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise InputError(f"{source}: line {row_lines[row]}: non-finite value in frame {row}")
    decimals = max((len(t) - t.index(".") - 1 for r in rows[:20] for t in r if "." in t), default=0)
    if any(("e" in t or "E" in t) for r in rows[:20] for t in r):
        decimals = max(decimals, 6)
    return values, frame_time, decimals


def guess_unit_scale(rest_positions: np.ndarray, up_index: int = 1) -> tuple[float, str]:
    """Metres per file unit for a human skeleton whose rest joints (and tips) are given in file units.

    Picks the named unit of `UNIT_SCALES` that makes the joints' vertical extent closest to a
    standing adult's (~1.5 m from ankle to head tip), on a log scale.
    """
    extent = float(np.ptp(rest_positions[:, up_index])) if len(rest_positions) else 0.0
    if not extent > 0:
        return 1.0, "m"
    name = min(UNIT_SCALES, key=lambda n: abs(math.log(extent * UNIT_SCALES[n] / _TYPICAL_JOINT_HEIGHT)))
    return UNIT_SCALES[name], name


def _resolve_up(up: str, points: np.ndarray, source: str) -> str:
    up = up.lower()
    if up in _UP_TO_OURS:
        return up
    if up != "auto":
        raise InputError(f"{source}: up axis must be auto, y or z, got {up!r}")
    if len(points) < 2:
        return "y"
    extent = np.ptp(points, axis=0)
    return "z" if extent[2] > 1.5 * extent[1] else "y"


def _resolve_scale(scale: float | str, points: np.ndarray, up: str, source: str) -> float:
    if isinstance(scale, (int, float)) and not isinstance(scale, bool):
        if not (math.isfinite(scale) and scale > 0):
            raise InputError(f"{source}: scale must be a positive number of metres per unit, got {scale!r}")
        return float(scale)
    key = str(scale).lower()
    if key == "auto":
        return guess_unit_scale(points, 2 if up == "z" else 1)[0]
    if key in UNIT_SCALES:
        return UNIT_SCALES[key]
    raise InputError(f"{source}: unknown unit {scale!r}; use a number (metres per unit), auto or one of {', '.join(UNIT_SCALES)}")


def read_bvh(path: str | Path, *, scale: float | str = "auto", up: str = "auto") -> SkeletalMotion:
    """Read a BVH file into a `SkeletalMotion` (metres, Y-up, radians inside).

    Args:
        path: the .bvh file.
        scale: metres per file unit, a unit name of `UNIT_SCALES`, or "auto" (from the skeleton size).
        up: the file's vertical axis: "y", "z" or "auto" (the longer of the two rest extents).
    Raises:
        InputError: "<file>: line N: <problem>" for anything malformed.
    """
    path = Path(path)
    source = str(path)
    lines = _read_lines(path)
    motion_line = next((k for k, line in enumerate(lines) if line.strip().upper() == "MOTION"), None)
    if motion_line is None:
        if not any(line.strip() for line in lines):
            raise InputError(f"{source}: empty file")
        tokens = _Tokens(lines, source)
        _parse_hierarchy(tokens)  # reports a hierarchy problem first, if any
        raise InputError(f"{source}: line {len(lines)}: no MOTION section")
    tokens = _Tokens(lines[:motion_line], source)
    joints = _parse_hierarchy(tokens)
    channel_count = sum(len(j.channels) for j in joints)
    values, frame_time, decimals = _parse_motion(lines, motion_line + 1, channel_count, source)

    J = len(joints)
    parents = np.array([j.parent for j in joints], dtype=np.int64)
    offsets_file = np.array([j.offset for j in joints], dtype=np.float64)
    ends_file = np.full((J, 3), np.nan)
    for k, j in enumerate(joints):
        if j.end_offset is not None:
            ends_file[k] = j.end_offset

    rest_file = offsets_file.copy()
    for k in range(1, J):
        rest_file[k] += rest_file[parents[k]]
    tips = rest_file[~np.isnan(ends_file[:, 0])] + ends_file[~np.isnan(ends_file[:, 0])]
    points = np.concatenate((rest_file, tips))
    up_axis = _resolve_up(up, points, source)
    unit = _resolve_scale(scale, points, up_axis, source)
    C = _UP_TO_OURS[up_axis]

    F = values.shape[0]
    local_file = np.empty((F, J, 4))
    joint_offsets_file = np.repeat(offsets_file[None], F, axis=0)
    translating = False
    column = 0
    for k, j in enumerate(joints):
        rot_axes = "".join(ch[0] for ch in j.channels if ch.endswith("rotation"))
        rot_cols = [column + c for c, ch in enumerate(j.channels) if ch.endswith("rotation")]
        for c, ch in enumerate(j.channels):
            if ch.endswith("position"):
                joint_offsets_file[:, k, "XYZ".index(ch[0])] = values[:, column + c]
                translating |= k > 0
        if rot_axes:
            local_file[:, k] = euler_to_unitquat(np.deg2rad(values[:, rot_cols]), rot_axes)
        else:
            local_file[:, k] = (0.0, 0.0, 0.0, 1.0)
        column += len(j.channels)

    # Into our frame: vectors v -> C v, rotations R -> C R C^T (the quaternion's axis turns with C).
    local = local_file.copy()
    local[..., :3] = local_file[..., :3] @ C.T
    rest_positions = (rest_file @ C.T) * unit
    end_offsets = (ends_file @ C.T) * unit
    root_translation = (joint_offsets_file[:, 0] @ C.T) * unit
    joint_offsets = None
    if translating:
        joint_offsets = (joint_offsets_file @ C.T) * unit
        joint_offsets[:, 0] = rest_positions[0]  # unused: the root moves by root_translation
    layout = BvhLayout(
        channels=tuple(j.channels for j in joints),
        unit_scale=unit,
        up_axis=up_axis,
        decimals=decimals,
    )
    return SkeletalMotion(
        joint_names=tuple(j.name for j in joints),
        parents=parents,
        rest_positions=rest_positions,
        local_rotations=local,
        root_translation=root_translation,
        fps=1.0 / frame_time,
        joint_offsets=joint_offsets,
        end_offsets=end_offsets if np.isfinite(end_offsets).any() else None,
        bvh_layout=layout,
        name=path.stem,
    )


def _fmt(value: float, decimals: int = 9) -> str:
    """Fixed-point text of `value` without trailing zeros ("1.24777", "0", "-3.5")."""
    text = f"{round(float(value), decimals) + 0.0:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _bvh_name(name: str, used: set[str]) -> str:
    base = re.sub(r"[\s{}]+", "_", name.strip()) or "joint"
    out, k = base, 1
    while out in used:
        k += 1
        out = f"{base}_{k}"
    used.add(out)
    return out


def write_bvh(
    path: str | Path, motion: SkeletalMotion, *, layout: BvhLayout | None = None, continuous: bool = False
) -> Path:
    """Write `motion` as a BVH file (atomically) and return its path.

    The layout (channel orders, unit, up axis, decimals) is `layout`, else the one the motion was
    read with, else `default_bvh_layout` (centimetres, Y-up, ZXY rotations, 6 decimals). Leaf joints
    without an End Site get one along their bone. Angles are written in the principal range (first
    and last in (-180, 180], middle in [-90, 90]), as most exporters do; `continuous=True` unwraps
    them over time instead (no 360-degree jumps in curves).
    """
    path = Path(path)
    J = motion.joint_count
    if layout is None:
        layout = motion.bvh_layout
    if layout is None or len(layout.channels) != J:
        translating = tuple(range(1, J)) if motion.joint_offsets is not None else ()
        layout = default_bvh_layout(J, translating=translating)
    C = _UP_TO_OURS[layout.up_axis]
    unit = layout.unit_scale
    to_file = lambda v: (np.asarray(v) @ C) / unit  # noqa: E731 - C^T v for row vectors
    offsets_file = to_file(motion.rest_offsets)
    offsets_file[0] = to_file(motion.rest_positions[0])
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[int(motion.parents[j])].append(j)
    ends = motion.end_offsets
    names: list[str] = []
    used: set[str] = set()
    for n in motion.joint_names:
        names.append(_bvh_name(n, used))

    out: list[str] = ["HIERARCHY"]

    def tip_of(j: int) -> np.ndarray:
        if ends is not None and np.all(np.isfinite(ends[j])):
            return to_file(ends[j])
        bone = offsets_file[j] if j > 0 else np.zeros(3)
        if np.linalg.norm(bone) > 0:
            return 0.25 * bone
        return np.array([0.0, 0.05, 0.0]) @ C / unit

    # BVH stores the motion columns in the order the hierarchy lists the joints (depth first),
    # which need not be the motion's joint order (SMPL's is not).
    file_order: list[int] = []

    def emit(j: int, depth: int) -> None:
        file_order.append(j)
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(_fmt(v) for v in offsets_file[j])}")
        channels = layout.channels[j]
        out.append(f"{pad}\tCHANNELS {len(channels)}{''.join(' ' + c for c in channels)}")
        for c in children[j]:
            emit(c, depth + 1)
        has_end = ends is not None and np.all(np.isfinite(ends[j]))
        if has_end or not children[j]:
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET {' '.join(_fmt(v) for v in tip_of(j))}")
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    emit(0, 0)

    F = motion.frame_count
    columns: list[np.ndarray] = []
    local_file = motion.local_rotations.copy()
    local_file[..., :3] = motion.local_rotations[..., :3] @ C  # R -> C^T R C
    joint_offsets_file = to_file(motion.offsets())
    joint_offsets_file = np.broadcast_to(joint_offsets_file, (F, J, 3)) if joint_offsets_file.ndim == 2 else joint_offsets_file
    root_file = to_file(motion.root_translation)
    for j in file_order:
        channels = layout.channels[j]
        rot_axes = "".join(ch[0] for ch in channels if ch.endswith("rotation"))
        angles = None
        if rot_axes and F:
            angles = np.rad2deg(unitquat_to_euler(local_file[:, j], rot_axes, continuous=continuous))
        r = 0
        for ch in channels:
            if ch.endswith("rotation"):
                columns.append(angles[:, r] if angles is not None else np.zeros(F))
                r += 1
            else:
                axis = "XYZ".index(ch[0])
                columns.append(root_file[:, axis] if j == 0 else joint_offsets_file[:, j, axis])
    out.append("MOTION")
    out.append(f"Frames: {F}")
    out.append(f"Frame Time: {1.0 / motion.fps:.10g}")
    d = layout.decimals
    if columns and F:
        data = np.round(np.stack(columns, axis=1), d) + 0.0
        fmt = f"{{:.{d}f}}"
        out.extend(" ".join(fmt.format(v) for v in row) for row in data.tolist())
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(out) + "\n")
    return path
