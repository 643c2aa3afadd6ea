"""usd_out.markers: the markers layer written from a MarkerData and read back."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from pipeline.core.errors import InputError
from pipeline.core.markers.data import MarkerData
from usd_out.markers import (
    MARKERS_PRIM_PATH,
    hold_positions,
    read_markers_custom_data,
    read_markers_layer,
    write_markers_layer,
)
from usd_out.stage import Provenance, read_provenance
from usd_out.validate import validate_layer


def _markers(frame_count: int = 50, marker_count: int = 4, first: int = 306, fps: float = 100.0) -> MarkerData:
    rng = np.random.default_rng(7)
    positions = rng.normal(size=(frame_count, marker_count, 3)).astype(np.float32)
    valid = np.ones((frame_count, marker_count), dtype=bool)
    valid[10:14, 1] = False       # a gap
    valid[:5, 2] = False          # missing at the start
    valid[:, 3] = False           # never seen
    return MarkerData(
        labels=tuple(f"M{i}" for i in range(marker_count)),
        raw_labels=tuple(f"Ann:M{i}" for i in range(marker_count)),
        positions=positions, valid=valid, frame_numbers=np.arange(frame_count) + first, fps=fps,
        marker_set="cmu41", source="/data/take.c3d", subject="Ann",
    )


@pytest.fixture
def written(tmp_path):
    markers = _markers()
    path = write_markers_layer(tmp_path / "markers.usdc", markers, Provenance(stage="ingest", input_hash="ab"),
                               custom_data={"ingest": {"upAxis": "+z", "unknownLabels": ["X"]}})
    return path, markers


def test_round_trip(written):
    """Read back labels, positions, validity, frame numbers, rate, set, source and subject."""
    path, markers = written
    back = read_markers_layer(path)
    assert back.labels == markers.labels and back.raw_labels == markers.raw_labels
    np.testing.assert_array_equal(back.positions, markers.positions)
    np.testing.assert_array_equal(back.valid, markers.valid)
    np.testing.assert_array_equal(back.frame_numbers, markers.frame_numbers)
    assert back.fps == 100.0 and back.marker_set == "cmu41" and str(back.source) == "/data/take.c3d"
    assert back.subject == "Ann"
    assert read_markers_custom_data(path)["ingest"]["unknownLabels"] == ["X"]
    assert read_provenance(path).stage == "ingest"
    assert validate_layer(path) == []


def test_layer_layout(written):
    """Author Points with one points sample per frame at the frame number, validity, constant widths."""
    path, markers = written
    stage = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(path)))
    assert stage.GetTimeCodesPerSecond() == 100.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (306.0, 355.0)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    points = UsdGeom.Points(stage.GetPrimAtPath(MARKERS_PRIM_PATH))
    assert points and stage.GetDefaultPrim().GetPath() == Sdf.Path("/Take")
    assert points.GetPointsAttr().GetTimeSamples() == [float(f) for f in markers.frame_numbers]
    assert points.GetWidthsInterpolation() == UsdGeom.Tokens.constant and len(points.GetWidthsAttr().Get()) == 1
    primvar = UsdGeom.PrimvarsAPI(points).GetPrimvar("markers:valid")
    assert primvar.GetInterpolation() == UsdGeom.Tokens.vertex
    for i, frame in enumerate(markers.frame_numbers):  # held between samples: exact at every frame
        np.testing.assert_array_equal(np.asarray(primvar.Get(float(frame))), markers.valid[i])
    prim = points.GetPrim()
    assert list(prim.GetAttribute("markers:labels").Get()) == list(markers.labels)
    assert list(prim.GetAttribute("markers:frameNumbers").Get()) == markers.frame_numbers.tolist()
    # Invalid samples hold the previous valid position (first valid before any; 0 if never seen).
    at = lambda f: np.asarray(points.GetPointsAttr().Get(float(markers.frame_numbers[f])))
    np.testing.assert_array_equal(at(12)[1], markers.positions[9, 1])
    np.testing.assert_array_equal(at(0)[2], markers.positions[5, 2])
    np.testing.assert_array_equal(at(20)[3], np.zeros(3))
    lo, hi = np.asarray(points.GetExtentAttr().Get())
    seen = markers.positions[markers.valid]
    assert (lo <= seen.min(axis=0)).all() and (hi >= seen.max(axis=0)).all()


def test_hold_positions():
    """Fill invalid samples from the last valid one, the first valid before any, 0 if none."""
    positions = np.arange(5 * 2 * 3, dtype=np.float32).reshape(5, 2, 3)
    valid = np.array([[False, False], [True, False], [False, False], [True, False], [False, False]])
    held = hold_positions(positions, valid)
    np.testing.assert_array_equal(held[:, 0], positions[[1, 1, 1, 3, 3], 0])
    np.testing.assert_array_equal(held[:, 1], np.zeros((5, 3)))


def test_write_failure_leaves_nothing(tmp_path):
    """Leave no file when the pre-save check raises."""
    def refuse(stage):
        raise RuntimeError("invalid")

    with pytest.raises(RuntimeError):
        write_markers_layer(tmp_path / "markers.usdc", _markers(), Provenance(stage="ingest"), check=refuse)
    assert list(tmp_path.iterdir()) == []


def test_reading_a_non_markers_layer_is_an_input_error(tmp_path):
    """Refuse a missing file and a layer without the Points prim, naming the file."""
    with pytest.raises(InputError, match="no markers layer"):
        read_markers_layer(tmp_path / "absent.usdc")
    other = tmp_path / "other.usda"
    stage = Usd.Stage.CreateNew(str(other))
    UsdGeom.Xform.Define(stage, "/Take")
    stage.GetRootLayer().Save()
    with pytest.raises(InputError, match="not a markers layer") as err:
        read_markers_layer(other)
    assert str(other) in str(err.value)


def test_writes_many_frames_through_vt_arrays(tmp_path):
    """Write and read 5000 frames x 41 markers (the size of the longest real take)."""
    rng = np.random.default_rng(1)
    markers = MarkerData(
        labels=tuple(f"M{i}" for i in range(41)), raw_labels=tuple(f"M{i}" for i in range(41)),
        positions=rng.normal(size=(5000, 41, 3)).astype(np.float32), valid=rng.random((5000, 41)) > 0.05,
        frame_numbers=np.arange(1, 5001), fps=120.0, marker_set="cmu41",
    )
    back = read_markers_layer(write_markers_layer(tmp_path / "m.usdc", markers, Provenance(stage="ingest")))
    np.testing.assert_array_equal(back.valid, markers.valid)
    np.testing.assert_array_equal(back.positions, markers.positions)
