"""Fixtures for the ingest tests: the real C3D files (skipped when absent) and synthetic takes.

The synthetic take is a standing, walking person with the CMU 41-marker labels, Z-up, written by
ezc3d in the test itself, so the suite has ingest coverage without ../shared/data.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pytest
from testdata import shared_file

# CMU 41 marker positions of a standing person [mm]: x forward, y left, z up.
STANDING_MM: dict[str, tuple[float, float, float]] = {
    "LFHD": (80, 60, 1720), "RFHD": (80, -60, 1720), "LBHD": (-80, 60, 1700), "RBHD": (-80, -60, 1700),
    "C7": (-70, 0, 1500), "T10": (-110, 0, 1250), "CLAV": (60, 0, 1450), "STRN": (100, 0, 1300),
    "RBAC": (-120, -80, 1350),
    "LSHO": (0, 190, 1450), "RSHO": (0, -190, 1450), "LUPA": (-20, 220, 1300), "RUPA": (-20, -220, 1300),
    "LELB": (-30, 230, 1130), "RELB": (-30, -230, 1130), "LFRM": (0, 240, 1000), "RFRM": (0, -240, 1000),
    "LWRA": (30, 240, 860), "RWRA": (30, -240, 860), "LWRB": (-20, 250, 860), "RWRB": (-20, -250, 860),
    "LFIN": (10, 250, 760), "RFIN": (10, -250, 760),
    "LFWT": (100, 120, 1000), "RFWT": (100, -120, 1000), "LBWT": (-110, 80, 1020), "RBWT": (-110, -80, 1020),
    "LTHI": (40, 140, 700), "RTHI": (40, -140, 700), "LKNE": (30, 130, 500), "RKNE": (30, -130, 500),
    "LSHN": (50, 120, 330), "RSHN": (50, -120, 330), "LANK": (-30, 120, 80), "RANK": (-30, -120, 80),
    "LHEE": (-80, 110, 50), "RHEE": (-80, -110, 50), "LTOE": (130, 110, 40), "RTOE": (130, -110, 40),
    "LMT5": (80, 150, 40), "RMT5": (80, -150, 40),
}
CMU_LABELS = tuple(STANDING_MM)


def walking_positions(frame_count: int, rate: float, labels: Sequence[str] = CMU_LABELS) -> np.ndarray:
    """A person walking along +x at 1.2 m/s with a little sway [mm], shape (F, M, 3), Z-up."""
    t = np.arange(frame_count) / rate
    base = np.array([STANDING_MM.get(label, (0.0, 0.0, 900.0)) for label in labels], dtype=np.float64)
    sway = np.stack([1200.0 * t, 20.0 * np.sin(2 * np.pi * t), 10.0 * np.sin(4 * np.pi * t)], axis=1)
    return base[None, :, :] + sway[:, None, :]


def write_c3d(
    path: Path,
    positions_mm: np.ndarray,
    labels: Sequence[str],
    *,
    rate: float = 100.0,
    units: str = "mm",
    first_frame: int = 1,
    extra_parameters: dict[str, Sequence[str]] | None = None,
) -> Path:
    """Write a C3D with ezc3d. positions (F, M, 3) in `units` (NaN = missing sample)."""
    import ezc3d

    c3d = ezc3d.c3d()
    frame_count, marker_count, _ = positions_mm.shape
    points = np.ones((4, marker_count, frame_count))
    points[:3] = positions_mm.transpose(2, 1, 0)
    c3d["parameters"]["POINT"]["RATE"]["value"] = np.array([float(rate)])
    c3d["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c3d["header"]["points"]["first_frame"] = first_frame - 1  # ezc3d counts from 0
    for name, value in (extra_parameters or {}).items():
        c3d.add_parameter("POINT", name, list(value))
    c3d["data"]["points"] = points
    c3d.write(str(path))
    return path


def write_trc_from_c3d(c3d_path: Path, trc_path: Path) -> Path:
    """Convert with ezc3d directly (independent of the reader under test): gaps as empty fields."""
    import ezc3d

    c3d = ezc3d.c3d(str(c3d_path))
    point = c3d["parameters"]["POINT"]
    labels = [label.strip() for label in point["LABELS"]["value"]][: c3d["data"]["points"].shape[1]]
    rate = float(point["RATE"]["value"][0])
    units = point["UNITS"]["value"][0].strip()
    xyz = c3d["data"]["points"][:3].transpose(2, 1, 0)  # (F, M, 3)
    gaps = (c3d["data"]["meta_points"]["residuals"][0].T < 0) | np.isnan(xyz).any(axis=2)
    first = int(c3d["header"]["points"]["first_frame"]) + 1  # ezc3d reports it 0-based
    frame_count, marker_count, _ = xyz.shape
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{trc_path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:g}\t{rate:g}\t{frame_count}\t{marker_count}\t{units}\t{rate:g}\t{first}\t{frame_count}",
        "Frame#\tTime\t" + "\t\t\t".join(labels),
        "\t\t" + "\t".join(f"{axis}{i + 1}" for i in range(marker_count) for axis in "XYZ"),
        "",
    ]
    for f in range(frame_count):
        fields = [str(first + f), f"{f / rate:.6f}"]
        for m in range(marker_count):
            fields += ["", "", ""] if gaps[f, m] else [f"{v:.9f}" for v in xyz[f, m]]
        lines.append("\t".join(fields))
    trc_path.write_text("\n".join(lines) + "\n")
    return trc_path


@pytest.fixture
def write_trc() -> Callable[[Path, Path], Path]:
    """`write_trc(c3d_path, trc_path)`: a TRC of a C3D, converted with ezc3d (not our reader)."""
    return write_trc_from_c3d


@pytest.fixture
def real_c3d() -> Callable[[str], Path]:
    """`real_c3d("cmu_85_02.c3d")` -> the path of ../shared/data/c3d/cmu_85_02.c3d, or skip naming it."""

    def get(name: str) -> Path:
        return shared_file(f"c3d/{name}")

    return get


@pytest.fixture
def synthetic_c3d(tmp_path: Path) -> Callable[..., Path]:
    """Factory: a synthetic walking take as C3D (CMU labels, optional prefix/extras/gaps)."""

    def make(
        name: str = "synthetic.c3d",
        *,
        frame_count: int = 120,
        rate: float = 100.0,
        prefix: str = "Sam:",
        extra_labels: Sequence[str] = (),
        units: str = "mm",
        first_frame: int = 1,
        nan_gaps: Sequence[tuple[int, int]] = (),
        zero_gaps: Sequence[tuple[int, int]] = (),
        extra_parameters: dict[str, Sequence[str]] | None = None,
        labels: Sequence[str] | None = None,
    ) -> Path:
        base = list(labels) if labels is not None else [prefix + label for label in CMU_LABELS]
        all_labels = base + list(extra_labels)
        bare = [label.split(":")[-1] for label in all_labels]
        positions = walking_positions(frame_count, rate, bare)
        scale = {"mm": 1.0, "cm": 0.1, "m": 0.001}[units.strip()]
        positions = positions * scale
        for frame, marker in nan_gaps:
            positions[frame, marker] = np.nan
        for frame, marker in zero_gaps:
            positions[frame, marker] = 0.0
        return write_c3d(
            tmp_path / name, positions, all_labels, rate=rate, units=units, first_frame=first_frame,
            extra_parameters=extra_parameters,
        )

    return make
