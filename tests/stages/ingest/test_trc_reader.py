"""TRC input: a TRC written from a C3D in the test ingests to the same markers as the C3D."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.core.config import load_config
from pipeline.core.errors import InputError
from stages.ingest import ingest_file, read_recording


def _assert_same_markers(a, b, atol: float) -> None:
    assert a.labels == b.labels and a.raw_labels == b.raw_labels and a.marker_set == b.marker_set
    assert a.fps == b.fps and a.subject == b.subject
    np.testing.assert_array_equal(a.frame_numbers, b.frame_numbers)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.positions, b.positions, atol=atol)


def test_trc_from_synthetic_c3d_gives_the_same_result(synthetic_c3d, write_trc, tmp_path):
    """Ingest a synthetic C3D with gaps and its TRC conversion to identical markers."""
    config = load_config()
    source = synthetic_c3d(first_frame=7, nan_gaps=[(3, 2), (4, 2), (50, 10)])
    trc = write_trc(source, tmp_path / "synthetic.trc")
    assert read_recording(trc).reader == "trc"
    _assert_same_markers(ingest_file(trc, config).markers, ingest_file(source, config).markers, atol=1e-7)


@pytest.mark.parametrize("name", ["pig_tennis_serve_gaps.c3d", "cmu_85_02.c3d"])
def test_trc_from_real_c3d_gives_the_same_result(real_c3d, write_trc, tmp_path, name):
    """Ingest a real C3D (metres with gaps; mm with prefixes) and its TRC to identical markers."""
    config = load_config()
    source = real_c3d(name)
    trc = write_trc(source, tmp_path / (Path(name).stem + ".trc"))
    _assert_same_markers(ingest_file(trc, config).markers, ingest_file(source, config).markers, atol=1e-7)


def test_bad_trc_files_are_input_errors(synthetic_c3d, write_trc, tmp_path):
    """Refuse a truncated TRC and a TRC with a broken header, naming the file in one line."""
    config = load_config()
    trc = write_trc(synthetic_c3d(), tmp_path / "good.trc")
    lines = trc.read_text().splitlines()
    truncated = tmp_path / "truncated.trc"
    truncated.write_text("\n".join(lines[:40]) + "\n")
    broken = tmp_path / "broken.trc"
    broken.write_text("\n".join(lines[:2] + ["abc\tdef"] + lines[3:]) + "\n")
    for path, pattern in ((truncated, "truncated"), (broken, "malformed TRC header")):
        with pytest.raises(InputError, match=pattern) as err:
            ingest_file(path, config)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
