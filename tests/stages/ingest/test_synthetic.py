"""Ingest on synthetic C3D takes written by ezc3d in the test (no ../shared/data needed)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.core.config import load_config
from pipeline.core.errors import InputError
from pipeline.core.markers import SET_LABELS
from pipeline.core.take import Take
from stages.ingest import ingest_file, run
from stages.ingest.labels import IGNORE_MODEL_OUTPUT, IGNORE_OTHER_SUBJECT, IGNORE_UNLABELLED
from usd_out.markers import read_markers_layer
from usd_out.stage import read_provenance
from usd_out.validate import validate_layer

MARKER_COUNT = 41
CMU_LABELS = SET_LABELS["cmu41"]


@pytest.fixture
def config():
    return load_config()


def test_synthetic_take_passes_through_the_stage(synthetic_c3d, config, tmp_path):
    """Run the stage on a synthetic take and read back a valid layer equal to the in-memory result."""
    source = synthetic_c3d(frame_count=90, rate=100.0, first_frame=11)
    take = Take.for_source(source, tmp_path / "out")
    [layer] = run(take, config)
    assert layer == take.layer("markers") and layer.is_file()
    assert validate_layer(layer) == []
    data = read_markers_layer(layer)
    expected = ingest_file(source, config).markers
    assert data.labels == expected.labels and data.marker_set == "cmu41"
    assert data.frame_count == 90 and data.frame_numbers[0] == 11 and data.fps == 100.0
    np.testing.assert_array_equal(data.positions, expected.positions)
    np.testing.assert_array_equal(data.valid, expected.valid)
    assert data.subject == "Sam" and data.raw_labels[0] == "Sam:LFHD"
    metrics = json.loads(take.metrics_path.read_text())["ingest"]
    assert metrics["frame_count"] == 90 and metrics["marker_set"] == "cmu41"
    assert set(metrics["markers"]) == set(data.labels)
    provenance = read_provenance(layer)
    assert provenance.stage == "ingest" and provenance.config["ingest"]["up"] == "auto"


def test_units_are_converted_to_metres_and_z_up_to_y_up(synthetic_c3d, config):
    """Read the same take in mm, space-padded 'cm  ' and m; all give metres, Y-up, head above feet."""
    results = [ingest_file(synthetic_c3d(f"u{i}.c3d", units=u), config).markers for i, u in enumerate(("mm", "cm  ", "m"))]
    for data in results[1:]:
        np.testing.assert_allclose(data.positions, results[0].positions, atol=2e-6)
    data = results[0]
    head = data.positions[0, data.index("LFHD")]
    heel = data.positions[0, data.index("LHEE")]
    assert head[1] - heel[1] == pytest.approx(1.67, abs=1e-4)
    # Z-up -> Y-up keeps the handedness: file +y (left) becomes -z.
    assert head[2] == pytest.approx(-0.06, abs=1e-4)


def test_up_flag_overrides_detection(synthetic_c3d, config):
    """Given --up y the data stay as they are; auto detects +z from the head above the feet."""
    source = synthetic_c3d()
    auto = ingest_file(source, config)
    given = ingest_file(source, config.replace("ingest", up="y"))
    assert auto.report.up.axis == "+z" and auto.report.up.how == "detected"
    assert given.report.up.how == "given"
    i = given.markers.index("LFHD")
    assert given.markers.positions[0, i, 2] == pytest.approx(1.72, abs=1e-4)  # untouched z


def test_gaps_from_nan_and_zeros_are_marked_not_filled(synthetic_c3d, config):
    """Mark NaN samples and exact (0, 0, 0) as missing; with zero_is_missing off zeros stay valid."""
    source = synthetic_c3d(nan_gaps=[(5, 0), (6, 0), (7, 0)], zero_gaps=[(10, 3), (40, 3)])
    data = ingest_file(source, config).markers
    assert not data.valid[5:8, 0].any() and data.valid[8, 0] and data.valid[4, 0]
    assert not data.valid[10, 3] and not data.valid[40, 3]
    assert data.longest_gap_frames[0] == 3 and data.gap_count[3] == 2
    assert (data.positions[~data.valid] == 0).all()
    assert data.valid.sum() == data.valid.size - 5
    kept = ingest_file(source, config.replace("ingest", zero_is_missing=False)).markers
    assert kept.valid[10, 3] and not kept.valid[5, 0]


def test_unlabelled_and_model_outputs_are_ignored_and_counted(synthetic_c3d, config):
    """Ignore *NN points, PiG angle/force/moment/power outputs and POINT:ANGLES entries; count them."""
    extras = ["*41", "*42", "Sam:LHipAngles", "Sam:RKneeMoment", "Sam:LAnkleForce", "Sam:RHipPower",
              "Sam:PELO", "Sam:CentreOfMass", "Sam:Custom1"]
    source = synthetic_c3d(extra_labels=extras, extra_parameters={"ANGLES": ["Custom1"]})
    result = ingest_file(source, config)
    ignored = result.report.ignored
    assert ignored[IGNORE_UNLABELLED] == ["*41", "*42"]
    assert sorted(ignored[IGNORE_MODEL_OUTPUT]) == sorted(extras[2:])
    assert result.report.ignored_count == 9
    assert result.markers.marker_count == MARKER_COUNT and result.report.unknown == ()


def test_unknown_labels_are_reported_when_enough_map(synthetic_c3d, config):
    """Report labels that map to no set but keep going when the set is still clear."""
    source = synthetic_c3d(extra_labels=["Sam:WAND1", "Sam:HELMET"])
    result = ingest_file(source, config)
    assert result.report.unknown == ("Sam:WAND1", "Sam:HELMET")
    assert result.markers.marker_count == MARKER_COUNT


def test_several_subjects_need_a_choice(synthetic_c3d, config):
    """Exit with a one-line error listing both subjects; with a subject chosen read only that one."""
    labels = [f"Ann:{label}" for label in CMU_LABELS] + [f"Bob:{label}" for label in CMU_LABELS]
    source = synthetic_c3d(labels=labels)
    with pytest.raises(InputError) as err:
        ingest_file(source, config)
    message = str(err.value)
    assert str(source) in message and "Ann" in message and "Bob" in message and "\n" not in message
    result = ingest_file(source, config.replace("ingest", subject="bob"))
    assert result.markers.subject == "Bob" and result.markers.raw_labels[0] == "Bob:LFHD"
    assert len(result.report.ignored[IGNORE_OTHER_SUBJECT]) == MARKER_COUNT
    with pytest.raises(InputError, match="no subject 'Eve'"):
        ingest_file(source, config.replace("ingest", subject="Eve"))


def test_explicit_marker_set_and_unknown_name(synthetic_c3d, config):
    """Map onto a given set; an unknown set name is a one-line error listing the known ones."""
    source = synthetic_c3d()
    result = ingest_file(source, config.replace("markers", marker_set="mosh"))
    assert result.markers.marker_set == "mosh" and not result.report.set_detected
    superset = ingest_file(source, config.replace("markers", marker_set="superset")).markers
    assert "RSCAP" in superset.labels and "RBAC" not in superset.labels  # CMU RBAC: the scapula
    with pytest.raises(InputError, match="cmu41"):
        ingest_file(source, config.replace("markers", marker_set="vicon99"))


def test_frame_range_and_resampling(synthetic_c3d, config):
    """Cut frames by the file's own numbers; resample to 50 Hz keeping the clock and gaps."""
    source = synthetic_c3d(frame_count=100, rate=100.0, first_frame=1, nan_gaps=[(20, 0), (21, 0)])
    full = ingest_file(source, config).markers
    cut = ingest_file(source, config.replace("ingest", frames="11:30")).markers
    assert cut.frame_numbers[0] == 11 and cut.frame_numbers[-1] == 30 and cut.frame_count == 20
    np.testing.assert_array_equal(cut.positions, full.positions[10:30])
    half = ingest_file(source, config.replace("ingest", rate_out=50.0)).markers
    assert half.fps == 50.0
    np.testing.assert_allclose(half.times, full.times[1::2], atol=1e-9)  # same clock: frame k at k/50 s
    np.testing.assert_allclose(half.positions[:, 1], full.positions[1::2, 1], atol=1e-6)
    # Frames 20, 21 (file numbers 21, 22) are missing: output frame 11 (t = 0.22 s) is too.
    assert not half.valid[half.frame_numbers == 11, 0].any()
    up = ingest_file(source, config.replace("ingest", rate_out=300.0)).markers
    t = up.times
    inside_gap = (t > full.times[19] + 1e-9) & (t < full.times[22] - 1e-9)
    assert not up.valid[inside_gap, 0].any() and up.valid[~inside_gap, 0].all()
    for bad in ("30:11", "x:y", "500:600"):
        with pytest.raises(InputError, match="--frames"):
            ingest_file(source, config.replace("ingest", frames=bad))


def test_every_marker_missing_is_an_input_error(synthetic_c3d, config):
    """Refuse a take whose markers are all missing in all frames, naming the file."""
    gaps = [(f, m) for f in range(20) for m in range(MARKER_COUNT)]
    source = synthetic_c3d(frame_count=20, nan_gaps=gaps)
    with pytest.raises(InputError, match="every marker is missing") as err:
        ingest_file(source, config)
    assert str(source) in str(err.value)
