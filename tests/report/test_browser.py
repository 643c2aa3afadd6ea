"""The reports in headless Chromium: no console errors, no broken images, a screenshot with the
renders and charts on it, and the batch table sorted by its script; plus a control page proving
that these checks see a broken image and a script error."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from PIL import Image

from pipeline.app.report import ReportOptions, write_batch_report
from pipeline.app.report.page import page

from report.synthetic import console_lines, run_chromium

pytestmark = pytest.mark.slow

WINDOW = (1280, 2400)


def body_attributes(dom: str) -> dict[str, str]:
    match = re.search(r"<body([^>]*)>", dom)
    assert match, "no <body> in the dumped DOM"
    return dict(re.findall(r'([\w-]+)="([^"]*)"', match.group(1)))


def test_report_opens_without_errors_or_broken_images(chromium, synthetic_report, tmp_path):
    """Load report.html: every image decodes and the console stays silent."""
    result = run_chromium(chromium, synthetic_report.as_uri(), tmp_path / "profile", "--dump-dom")
    assert result.returncode == 0, result.stderr[-2000:]
    attrs = body_attributes(result.stdout)
    assert attrs.get("data-images") == "2" and attrs.get("data-broken-images") == "0", attrs
    assert console_lines(result.stderr) == []
    assert 'id="garment"' in result.stdout and not re.search(r'<p class="warn">\d+ of \d+ pictures', result.stdout)


def test_report_screenshot_shows_renders_and_charts(chromium, synthetic_report, tmp_path):
    """Screenshot the report: the right size, not blank, with the shaded body and chart lines on it."""
    shot = tmp_path / "report.png"
    result = run_chromium(chromium, synthetic_report.as_uri(), tmp_path / "profile",
                          f"--screenshot={shot}", f"--window-size={WINDOW[0]},{WINDOW[1]}")
    assert result.returncode == 0 and shot.is_file(), result.stderr[-2000:]
    image = Image.open(shot)
    assert image.size == WINDOW
    rgb = np.asarray(image.convert("RGB"), dtype=np.int64)
    assert rgb.std() > 20
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    not_page = (np.abs(rgb - np.array([250, 250, 250])).sum(axis=2) > 30).mean()
    assert not_page > 0.05, "content beyond the page background"
    skin = ((r > b + 15) & (r > 60) & (g > b)).mean()
    assert skin > 0.005, "the contact sheet's shaded bodies are on screen"
    chart_blue = ((np.abs(r - 31) < 25) & (np.abs(g - 119) < 25) & (np.abs(b - 180) < 25)).mean()
    assert chart_blue > 0.0005, "chart lines and bars are on screen"


def test_checks_catch_a_broken_page(chromium, tmp_path):
    """See a broken image and a script error on a deliberately broken page (the checks can fail)."""
    broken = tmp_path / "broken.html"
    body = '<img alt="bad" src="data:image/png;base64,AAAA"><img alt="good" src="data:image/gif;base64,' \
           'R0lGODlhAQABAIAAAAAAAP///yH5BAEAAAAALAAAAAABAAEAAAIBRAA7">'
    broken.write_text(page("control", "a broken page", [("s", "S", body)], script="undefinedFunction();"))
    result = run_chromium(chromium, broken.as_uri(), tmp_path / "profile", "--dump-dom")
    attrs = body_attributes(result.stdout)
    assert attrs.get("data-images") == "2" and attrs.get("data-broken-images") == "1", attrs
    assert '<p class="warn">1 of 2 pictures in this report could not be shown.</p>' in result.stdout
    assert any("undefinedFunction" in line for line in console_lines(result.stderr))


def test_batch_table_sorts_in_the_browser(chromium, synthetic_take, tmp_path):
    """Open batch.html#sort=frames:desc: rows come in descending frames, empty cells last, no errors."""
    out = tmp_path / "batch"
    out.mkdir()
    for name in ("a_take", "b_take"):
        shutil.copytree(synthetic_take, out / name)
    records = [{"take": "a_take", "status": "ok", "frames": 49}, {"take": "gone", "status": "failed", "error": "boom"},
               {"take": "b_take", "status": "ok", "frames": 120}]
    (out / "batch.json").write_text(json.dumps({"takes": records}))
    quick = ReportOptions(sheet_frames=1, gif_frames=0, sheet_tile=(80, 110), supersample=1)
    path = write_batch_report(out, options=quick)
    for url, order in ((path.as_uri(), ["a_take", "gone", "b_take"]),
                       (path.as_uri() + "#sort=frames:desc", ["b_take", "a_take", "gone"]),
                       (path.as_uri() + "#sort=take", ["a_take", "b_take", "gone"])):
        result = run_chromium(chromium, url, tmp_path / f"profile{len(url)}", "--dump-dom")
        assert re.findall(r'<tr class="[^"]*" data-take="([^"]+)"', result.stdout) == order, url
        assert console_lines(result.stderr) == []
        assert body_attributes(result.stdout).get("data-broken-images") == "0"
