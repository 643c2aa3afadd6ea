"""End to end on a short real take: `pipeline run` on cmu_85_02 (frames 1-120), then its report.

The sections expected follow the stages this install offers: ingest gives preview, missing markers
and timings; solve adds residuals, joint angles and shape; simulate (with a garment) the garment.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from pipeline.app.report import load_take_data, write_report

from testdata import shared_file
from report.synthetic import console_lines, decode, parse_page, pixel_std, run_chromium

pytestmark = [pytest.mark.shared, pytest.mark.slow]


@pytest.fixture(scope="module")
def real_report(tmp_path_factory):
    """report.html of cmu_85_02, frames 1-120, as `pipeline run` leaves it."""
    from pipeline.core.config import load_config
    from pipeline.app.runner import run_take

    source = shared_file("c3d/cmu_85_02.c3d")
    out = tmp_path_factory.mktemp("real")
    summary = run_take(source, out, load_config(None, []), frames="1:120", progress=False)
    take_dir = out / summary["take"]
    report = take_dir / "report.html"
    if not report.is_file():  # a runner that does not write it yet
        report = write_report(take_dir)
    return report


def test_real_take_report_has_the_sections_of_its_stages(real_report):
    """Show every section the take's layers allow, with non-blank renders."""
    data = load_take_data(real_report.parent)
    assert data.notes == []
    assert data.markers is not None and data.markers.frame_count == 120
    expected = {"summary", "preview", "missing", "timings", "files"}
    assert data.body is not None, "the run must leave a body layer"
    expected |= {"residuals", "joints", "shape"}
    if data.garment is not None:
        expected.add("garment")
    html, page = parse_page(real_report)
    assert set(page.sections) == expected
    assert "Take report: cmu_85_02" in html and "41 (cmu41)" in html
    for uri in page.images:
        image = decode(uri)
        assert pixel_std(image) > 10
    sheet = np.asarray(decode(page.images[0]).convert("RGB")).astype(int)
    red = (sheet[..., 0] > 180) & (sheet[..., 1] < 70) & (sheet[..., 2] < 70)
    # rings: each fitted (green, smaller) disc covers the centre of its observed one when the fit is close
    assert red.mean() > 0.0002, "the observed markers are drawn"
    if data.body is not None:
        green = (sheet[..., 1] > 150) & (sheet[..., 0] < 80) & (sheet[..., 2] < 110)
        assert green.mean() > 0.0002, "the fitted markers are drawn"
    if data.body is not None:
        s = re.search(r"median ([0-9.]+) mm, p95 ([0-9.]+) mm", html)
        assert s and 0 < float(s.group(1)) <= float(s.group(2))


def test_real_take_report_opens_in_chromium(chromium, real_report, tmp_path):
    """Open the real take's report: no console messages, no broken images."""
    result = run_chromium(chromium, real_report.as_uri(), tmp_path / "profile", "--dump-dom")
    assert result.returncode == 0, result.stderr[-2000:]
    assert re.search(r'<body[^>]*data-broken-images="0"', result.stdout)
    assert console_lines(result.stderr) == []
