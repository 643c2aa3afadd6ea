"""Ingest on the real recordings of ../shared/data/c3d (skipped when the folder is absent)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.config import load_config
from pipeline.core.errors import InputError
from pipeline.core.markers import match_labels, SET_LABELS
from stages.ingest import ingest_file, read_c3d, read_layout
from stages.ingest.c3d_reader import read_points_numpy
from stages.ingest.labels import IGNORE_UNLABELLED

HEAD = ("LFHD", "RFHD", "LBHD", "RBHD")
FEET = ("LHEE", "RHEE", "LTOE", "RTOE")


@pytest.fixture(scope="module")
def config():
    return load_config()


def _head_above_feet(data, frame: int = 0) -> float:
    head = [data.index(label) for label in HEAD]
    feet = [data.index(label) for label in FEET]
    return float(data.positions[frame, head, 1].mean() - data.positions[frame, feet, 1].min())


def _ezc3d_missing(path) -> np.ndarray:
    """The file's own gap marks, straight from ezc3d: residual < 0 or NaN, shape (F, P)."""
    import ezc3d

    c3d = ezc3d.c3d(str(path))
    points = c3d["data"]["points"]
    residuals = c3d["data"]["meta_points"]["residuals"][0]
    return ((residuals < 0) | np.isnan(points[:3]).any(axis=0)).T


def test_cmu_85_02(real_c3d, config):
    """Read 810 frames at 120 Hz, 41 labels as cmu41, nothing missing, head 1.5-1.9 m above the feet."""
    result = ingest_file(real_c3d("cmu_85_02.c3d"), config)
    data = result.markers
    assert data.frame_count == 810 and data.fps == 120.0 and data.marker_count == 41
    assert data.marker_set == "cmu41" and result.report.set_detected
    assert data.valid.all() and data.subject == "Male"
    assert result.report.up.axis == "+z" and result.report.up.how == "detected"
    assert 1.5 <= _head_above_feet(data) <= 1.9
    assert data.frame_numbers[0] == 1 and data.frame_numbers[-1] == 810


def test_pig_tennis_serve_in_metres_and_its_gaps(real_c3d, config):
    """Read both PiG files (metres) as pig39: same positions where both are valid, gaps where the file says."""
    clean_path, gaps_path = real_c3d("pig_tennis_serve.c3d"), real_c3d("pig_tennis_serve_gaps.c3d")
    clean = ingest_file(clean_path, config).markers
    gaps = ingest_file(gaps_path, config).markers
    for data in (clean, gaps):
        assert data.marker_set == "pig39" and data.marker_count == 39 and data.frame_count == 1092
        assert 1.5 <= _head_above_feet(data) <= 1.9  # metres kept as metres, not divided by 1000
    assert read_c3d(clean_path).units == "m"
    assert clean.labels == gaps.labels and clean.valid.all()
    both = clean.valid & gaps.valid
    np.testing.assert_allclose(gaps.positions[both], clean.positions[both], atol=1e-6)
    expected_missing = _ezc3d_missing(gaps_path)  # file order == kept order here (no label dropped)
    assert expected_missing.any()
    np.testing.assert_array_equal(~gaps.valid, expected_missing)


def test_vicon_zerowire_unlabelled_points(real_c3d, config):
    """Keep 39 PiG markers, ignore 16 *NN points, report ~27.7 % missing, keep first frame 306."""
    result = ingest_file(real_c3d("vicon_zerowire_gaps_unlabelled.c3d"), config)
    data, report = result.markers, result.report
    assert data.marker_count == 39 and data.marker_set == "pig39"
    assert len(report.ignored[IGNORE_UNLABELLED]) == 16 and report.ignored_count == 16
    assert report.source_missing_share == pytest.approx(0.277, abs=0.002)
    assert data.frame_numbers[0] == 306 and data.fps == 100.0
    # The file's gaps are all in its unlabelled points: the labelled ones are complete.
    assert data.missing_share_total == 0.0


def test_qualisys_labels_map_through_aliases(real_c3d, config):
    """Read the Qualisys export: its ISB-style labels map, the rest are reported as unknown."""
    result = ingest_file(real_c3d("qualisys.c3d"), config)
    data, report = result.markers, result.report
    assert data.fps == 200.0 and data.frame_numbers[0] == 705
    assert data.marker_count + len(report.unknown) == 55
    assert data.marker_count >= 30 and "L_WAND1" in report.unknown
    assert {"C7", "CLAV", "LFHD"} <= set(data.labels)
    assert 1.2 <= _head_above_feet_any(data) <= 1.9


def _head_above_feet_any(data) -> float:
    head = [i for i, label in enumerate(data.labels) if label in HEAD]
    feet = [i for i, label in enumerate(data.labels) if label in ("LHEE", "RHEE", "LMT5", "RMT5", "LANK", "RANK")]
    return float(data.positions[0, head, 1].mean() - data.positions[0, feet, 1].min())


def test_optitrack_reads_but_maps_to_no_set(real_c3d, config):
    """Read the OptiTrack clusters (12 labels, 160 Hz, ~7.4 % missing); ingest refuses them naming labels."""
    path = real_c3d("optitrack_walking.c3d")
    recording = read_c3d(path)
    assert recording.point_count == 12 and recording.rate == 160.0
    assert recording.missing.mean() == pytest.approx(0.074, abs=0.002)
    for name in SET_LABELS:
        assert len(match_labels(recording.labels, name).unknown) == 12
    with pytest.raises(InputError) as err:
        ingest_file(path, config)
    message = str(err.value)
    assert str(path) in message and "Foot_Marker1" in message and "\n" not in message


def test_pc_real_and_sgi_int_encodings_agree(real_c3d):
    """Read the Intel-float and the SGI/MIPS-int encodings of one recording to the same positions."""
    pc, sgi = read_c3d(real_c3d("c3dorg_pc_real.c3d")), read_c3d(real_c3d("c3dorg_sgi_int.c3d"))
    assert pc.reader == "ezc3d" and sgi.reader.startswith("numpy c3d reader (MIPS")
    assert pc.labels == sgi.labels and pc.rate == sgi.rate
    np.testing.assert_array_equal(pc.frame_numbers, sgi.frame_numbers)
    np.testing.assert_array_equal(pc.missing, sgi.missing)
    quantum = abs(read_layout(real_c3d("c3dorg_sgi_int.c3d")).scale)
    ok = ~pc.missing
    diff = np.abs(pc.positions[ok] - sgi.positions[ok])
    # Within one integer step everywhere (the two exports rounded 59 of 8928 values differently),
    # and exactly equal (to float precision) for nearly all.
    assert diff.max() <= quantum * (1 + 1e-5)
    assert (diff < 1e-3).mean() > 0.99


def test_sgi_int_matches_the_c3d_package(real_c3d):
    """Decode the MIPS file as the pure-python c3d package does (independent reader)."""
    c3d = pytest.importorskip("c3d")
    path = real_c3d("c3dorg_sgi_int.c3d")
    with open(path, "rb") as handle:
        frames = [points for _, points, _ in c3d.Reader(handle).read_frames()]
    theirs = np.asarray(frames)
    ours = read_c3d(path)
    ok = ~ours.missing
    np.testing.assert_array_equal(theirs[..., 3] < 0, ours.missing)
    np.testing.assert_allclose(ours.positions[ok], theirs[..., :3][ok], atol=1e-3)


@pytest.mark.parametrize(
    "name",
    ["c3dorg_pc_real.c3d", "cmu_85_02.c3d", "optitrack_walking.c3d", "pig_tennis_serve.c3d",
     "pig_tennis_serve_gaps.c3d", "qualisys.c3d", "vicon_zerowire_gaps_unlabelled.c3d"],
)
def test_numpy_fallback_equals_ezc3d(real_c3d, name):
    """Decode every file ezc3d reads with the numpy fallback too: identical positions and gaps."""
    path = real_c3d(name)
    primary = read_c3d(path)
    assert primary.reader == "ezc3d"
    positions, missing = read_points_numpy(path, read_layout(path))
    np.testing.assert_array_equal(missing, primary.missing)
    ok = ~missing
    np.testing.assert_allclose(positions[ok], primary.positions[ok], rtol=0, atol=1e-9)


def test_long_take_reads_completely(real_c3d, config):
    """Read cmu_135_02 (5202 frames) whole, with the file's frame numbers."""
    data = ingest_file(real_c3d("cmu_135_02.c3d"), config).markers
    assert data.frame_count == 5202 and data.frame_numbers[-1] == 5202 and data.marker_set == "cmu41"


def test_resampling_a_gappy_real_take(real_c3d, config):
    """Resample pig_tennis_serve_gaps 50 -> 25 Hz: valid output only where both inputs are valid."""
    path = real_c3d("pig_tennis_serve_gaps.c3d")
    full = ingest_file(path, config).markers
    half = ingest_file(path, config.replace("ingest", rate_out=25.0)).markers
    # Output frame k is at k/25 s = input frame 2k exactly: validity carries over unchanged.
    rows = np.searchsorted(full.frame_numbers, half.frame_numbers * 2)
    np.testing.assert_array_equal(half.valid, full.valid[rows])
    np.testing.assert_allclose(half.positions, full.positions[rows], atol=1e-6)
