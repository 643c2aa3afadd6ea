"""The numpy C3D decoder on all six encodings (Intel / DEC / MIPS x int / float), written here."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.config import load_config
from stages.ingest import ingest_file, read_c3d, read_layout
from stages.ingest.c3d_reader import _floats

PROCESSOR_BYTE = {"Intel": 84, "DEC": 85, "MIPS": 86}


def _float_bytes(values, processor: str) -> bytes:
    values = np.asarray(values, dtype=np.float32).reshape(-1)
    if processor == "MIPS":
        return values.astype(">f4").tobytes()
    if processor == "DEC":  # VAX F-float: IEEE bits of 4x the value, 16-bit words swapped
        bits = (values * np.float32(4.0)).astype("<f4").view("<u4")
        words = np.stack([bits >> 16, bits & 0xFFFF], axis=1).astype("<u2")
        return words.tobytes()
    return values.astype("<f4").tobytes()


def _int_bytes(values, processor: str, kind: str = "i2") -> bytes:
    return np.asarray(values).astype((">" if processor == "MIPS" else "<") + kind).tobytes()


def write_minimal_c3d(path: Path, positions_mm: np.ndarray, labels, *, processor: str, floats: bool,
                      rate: float = 60.0, first_frame: int = 5, missing=None) -> Path:
    """A C3D from scratch: header, a POINT group (USED, SCALE, RATE, UNITS, LABELS), point data."""
    frame_count, point_count, _ = positions_mm.shape
    scale = -1.0 if floats else 0.1

    def parameter(name: str, group_id: int, kind: int, dims, data: bytes, last: bool = False) -> bytes:
        body = struct.pack("b", kind) + bytes([len(dims)]) + bytes(dims) + data + b"\x00"
        offset = 0 if last else 2 + len(body)
        return bytes([len(name), group_id]) + name.encode() + _int_bytes([offset], processor) + body

    width = max(len(l) for l in labels)
    records = [
        bytes([5, 0xFF]) + b"POINT" + _int_bytes([3], processor) + b"\x00",  # group id -1
        parameter("USED", 1, 2, [], _int_bytes([point_count], processor)),
        parameter("SCALE", 1, 4, [], _float_bytes([scale], processor)),
        parameter("RATE", 1, 4, [], _float_bytes([rate], processor)),
        parameter("UNITS", 1, -1, [4], b"mm  "),
        parameter("LABELS", 1, -1, [width, point_count], b"".join(l.ljust(width).encode() for l in labels), last=True),
    ]
    params = bytes([1, 0x50, 1, PROCESSOR_BYTE[processor]]) + b"".join(records)
    params = params.ljust(512, b"\x00")
    header = bytearray(512)
    header[0], header[1] = 2, 0x50
    header[2:12] = _int_bytes([point_count, 0, first_frame, first_frame + frame_count - 1, 10], processor, "u2")
    header[12:16] = _float_bytes([scale], processor)
    header[16:20] = _int_bytes([3, 0], processor, "u2")
    header[20:24] = _float_bytes([rate], processor)
    residual = np.zeros((frame_count, point_count, 1))
    if missing is not None:
        residual[missing] = -1.0
    if floats:
        block = np.concatenate([positions_mm, residual], axis=2)
        data = _float_bytes(block, processor)
    else:
        block = np.concatenate([np.round(positions_mm / abs(scale)), residual], axis=2)
        data = _int_bytes(block, processor)
    path.write_bytes(bytes(header) + params + data)
    return path


@pytest.mark.parametrize("processor", ["Intel", "DEC", "MIPS"])
@pytest.mark.parametrize("floats", [False, True])
def test_every_encoding_decodes_to_the_same_positions(tmp_path, processor, floats):
    """Decode each encoding to the written positions (within 0.05 mm for the 0.1 mm integer step)."""
    rng = np.random.default_rng(3)
    positions = rng.uniform(-2000, 2000, size=(7, 3, 3)).round(1)
    missing = np.zeros((7, 3), dtype=bool)
    missing[2, 1] = missing[5, 0] = True
    path = write_minimal_c3d(tmp_path / "take.c3d", positions, ["LFHD", "RFHD", "*3"], processor=processor,
                             floats=floats, missing=missing)
    layout = read_layout(path)
    assert layout.processor == processor and layout.is_float == floats
    assert layout.rate == 60.0 and layout.first_frame == 5 and layout.frame_count == 7
    recording = read_c3d(path)
    assert recording.labels == ("LFHD", "RFHD", "*3") and recording.units == "mm"
    np.testing.assert_array_equal(recording.frame_numbers, np.arange(5, 12))
    np.testing.assert_array_equal(recording.missing, missing)
    np.testing.assert_allclose(recording.positions[~missing], positions[~missing], atol=0.05 + 1e-9)
    if processor != "MIPS":  # ezc3d reads Intel and DEC itself: both readers agree
        assert recording.reader == "ezc3d"
        numpy_read = read_c3d(path, prefer="numpy")
        np.testing.assert_allclose(numpy_read.positions[~missing], recording.positions[~missing], atol=1e-9)


def test_dec_and_mips_float_decoding():
    """Decode known DEC (VAX F) and big-endian float bit patterns."""
    assert _floats(bytes([0x80, 0x40, 0, 0]), "DEC").tolist() == [1.0]
    assert _floats(struct.pack(">f", -2.5), "MIPS").tolist() == [-2.5]
    values = np.array([0.1449, 160.0, -1.0, 1e-3], dtype=np.float32)
    np.testing.assert_array_equal(_floats(_float_bytes(values, "DEC"), "DEC"), values)


def test_a_written_mips_take_ingests(tmp_path):
    """Ingest a big-endian integer take of a standing person end to end (head above the feet)."""
    labels = ["LFHD", "RFHD", "LBHD", "RBHD", "C7", "LHEE", "RHEE", "LTOE", "RTOE"]
    base = np.array([[80, 60, 1720], [80, -60, 1720], [-80, 60, 1700], [-80, -60, 1700], [-70, 0, 1500],
                     [-80, 110, 50], [-80, -110, 50], [130, 110, 40], [130, -110, 40]], dtype=np.float64)
    positions = np.repeat(base[None], 30, axis=0)
    path = write_minimal_c3d(tmp_path / "sgi.c3d", positions, labels, processor="MIPS", floats=False, rate=59.94)
    result = ingest_file(path, load_config())
    data = result.markers
    assert result.report.reader.startswith("numpy c3d reader (MIPS") and data.marker_set == "pig39"  # tie: smaller set
    assert data.fps == pytest.approx(59.94, abs=1e-4) and data.frame_numbers[0] == 5
    assert data.positions[0, data.index("LFHD"), 1] - data.positions[0, data.index("LHEE"), 1] == pytest.approx(1.67, abs=1e-4)
