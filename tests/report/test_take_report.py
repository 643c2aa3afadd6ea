"""The take report: every section for a full take, decodable non-blank images, self-contained HTML,
sections left out (and said so) when their data is missing, damaged layers noted, the CLI."""

from __future__ import annotations

import json
import re
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import ImageSequence

from pipeline.core.errors import InputError
from pipeline.app.report import SECTION_IDS, ReportOptions, load_take_data, write_report
from pipeline.core.take import Take

from report.synthetic import FRAME_COUNT, GAPS, colour_share, decode, make_take, parse_page, pixel_std

QUICK = ReportOptions(sheet_frames=2, gif_frames=3, sheet_tile=(120, 160), gif_tile=(80, 110), supersample=1)


def test_full_take_has_every_section(synthetic_report):
    """List every section, in order, for a take with markers, body, garment and metrics."""
    _, page = parse_page(synthetic_report)
    assert page.sections == list(SECTION_IDS)
    html = synthetic_report.read_text()
    assert "Not in this take" not in html
    assert "could not be read" not in html


def test_images_decode_and_are_not_blank(synthetic_report):
    """Decode the contact sheet (PNG) and the animation (GIF); both show body, garment and markers."""
    _, page = parse_page(synthetic_report)
    assert len(page.images) == 2
    sheet, gif = (decode(uri) for uri in page.images)
    assert sheet.format == "PNG" and sheet.size == (46 + 6 * 200, 22 + 2 * 280 + 26)
    assert pixel_std(sheet) > 20
    rgb = np.asarray(sheet.convert("RGB"))
    assert colour_share(rgb, lambda r, g, b: (r > b + 15) & (r > 60) & (g > b)) > 0.03, "shaded skin"
    assert colour_share(rgb, lambda r, g, b: (b > r + 50) & (b > 90)) > 0.005, "garment"
    assert colour_share(rgb, lambda r, g, b: (r > 180) & (g < 70) & (b < 70)) > 0.0005, "observed markers"
    assert colour_share(rgb, lambda r, g, b: (g > 140) & (r < 90) & (b < 120)) > 0.0002, "fitted markers"
    frames = [f.convert("RGB") for f in ImageSequence.Iterator(gif)]
    assert gif.format == "GIF" and len(frames) == 30 and gif.info.get("loop") == 0
    assert all(pixel_std(f) > 15 for f in frames)
    assert np.abs(np.asarray(frames[0], dtype=int) - np.asarray(frames[len(frames) // 2], dtype=int)).mean() > 1.0, "it moves"


def test_report_is_self_contained(synthetic_report):
    """Reference nothing outside the file except the take's own layers (plain links)."""
    html, page = parse_page(synthetic_report)
    assert "link" not in page.tags
    assert not re.search(r"<script[^>]+src=", html)
    assert not re.search(r"url\(\s*['\"]?(https?:)?//", html)
    for link in page.links:
        assert link.startswith(("data:image/", "#")) or (synthetic_report.parent / link).is_file(), link


def test_charts_are_well_formed_and_show_the_data(synthetic_report):
    """Parse every inline chart as SVG; check residual, gap and shape numbers against the layers."""
    html = synthetic_report.read_text()
    charts = re.findall(r"<svg .*?</svg>", html, flags=re.S)
    assert len(charts) >= 1 + 1 + 1 + 6 + 1 + 4 + 1  # residual bars+lines, timeline, 6 joints, shape, 4 cloth, timings
    for chart in charts:
        ET.fromstring(chart)
    from usd_out.body import read_body_layer

    body = read_body_layer(synthetic_report.parent / "body.usdc")
    median_mm = np.nanmedian(body.residuals) * 1000
    assert f"median {median_mm:.1f} mm" in html
    start, end = GAPS["LFHD"]
    first = int(body.frame_numbers[0])
    assert f"LFHD: missing in frames {first + start}-{first + end - 1}" in html
    assert "Never observed: STRN" in html
    assert "beta 3 = +2.40 std (outside the population range)" in html
    assert "Not run this time: ingest (up to date)" in html


def test_take_without_garment_says_so(synthetic_take, tmp_path):
    """Leave the garment section out and name it under 'Not in this take'."""
    take = make_take(tmp_path / "no_garment", garment=False)
    html, page = parse_page(write_report(take, QUICK))
    assert "garment" not in page.sections and "joints" in page.sections
    assert "Not in this take: garment (no garment layer or simulate metrics)" in html


def test_summary_reads_the_body_checks(synthetic_take, tmp_path):
    """Say the solve's body checks in the summary: skin distance, feet, spots, shake; feet left
    unchecked where the take is not on the floor; no row without checks."""
    take = tmp_path / "checked"
    shutil.copytree(synthetic_take, take)
    checks = {"skin_median_mm": 11.24, "skin_p95_mm": 23.5, "floor_p05_mm": -31.6, "spot_max_mm": 83.7,
              "spot_worst": "RBAK", "shake_median": 0.62, "shake_p99": 0.79, "knee_centre_mm": 27.4, "frames_checked": 60}
    Take.from_directory(take).write_metrics("solve", {"body_checks": checks})
    html, _ = parse_page(write_report(take, QUICK))
    assert "markers 11.2 mm from the skin, p95 23.5 mm" in html
    assert "lowest point 32 mm below the floor in 5 % of frames" in html
    assert "within 84 mm of their layout spots (farthest: RBAK)" in html and "shakes 0.62x" in html
    assert "knees turn 27 mm from the solved knee joints" in html
    Take.from_directory(take).write_metrics("solve", {"body_checks": checks | {"floor_p05_mm": None, "knee_centre_mm": None}})
    html, _ = parse_page(write_report(take, QUICK))
    assert "feet not checked" in html and "knees turn" not in html
    Take.from_directory(take).write_metrics("solve", {"body_checks": None})
    html, _ = parse_page(write_report(take, QUICK))
    assert "body checks" not in html


def test_markers_only_take(synthetic_take, tmp_path):
    """Render the observed markers alone and leave out what needs a body."""
    take = tmp_path / "markers_only"
    take.mkdir()
    shutil.copy(synthetic_take / "markers.usdc", take / "markers.usdc")
    html, page = parse_page(write_report(take, QUICK))
    assert page.sections == ["summary", "preview", "missing", "files"]
    for gone in ("marker residuals (no solve residuals)", "joint angles (no body layer)", "shape (no body layer)",
                 "stage timings (no stage timings in metrics.json)"):
        assert gone in html
    sheet = decode(page.images[0])
    assert pixel_std(sheet) > 10
    assert colour_share(np.asarray(sheet.convert("RGB")), lambda r, g, b: (r > 180) & (g < 70) & (b < 70)) > 0.001


def test_damaged_layer_is_noted_and_the_report_still_written(synthetic_take, tmp_path):
    """Note a body layer that cannot be read instead of failing the report."""
    take = tmp_path / "damaged"
    shutil.copytree(synthetic_take, take)
    (take / "body.usdc").write_bytes(b"PXR-USDC this is not a crate file")
    html, page = parse_page(write_report(take, QUICK))
    assert "body.usdc could not be read" in html
    assert "joints" not in page.sections and "missing" in page.sections and "garment" in page.sections


def test_metrics_fallbacks(synthetic_take, tmp_path):
    """Read residuals from the solve metrics and cloth metrics given as per-frame records."""
    take = tmp_path / "metrics_only"
    take.mkdir()
    shutil.copy(synthetic_take / "markers.usdc", take / "markers.usdc")
    t = Take.from_directory(take)
    rows = [[0.004, None, 0.006]] * 5
    t.write_metrics("solve", {"markers": ["A", "B", "C"], "frame_numbers": list(range(5)), "residual_per_frame": rows,
                              "residual": {"median": 0.005}, "frames": 5})
    t.write_metrics("simulate", {"per_frame": [{"time_s": k / 30, "penetration_share": 0.001 * k, "strain_max": 0.02}
                                               for k in range(6)]})
    t.write_metrics("timings", {"ingest": 0.5, "solve": {"seconds": 2.0}})
    data = load_take_data(take)
    assert data.residuals.source == "metrics.json" and data.residuals.labels == ("A", "B", "C")
    assert np.isnan(data.residuals.values[0, 1])
    assert data.cloth.x_label == "time [s]" and set(data.cloth.series) == {"penetration_share", "strain_max"}
    assert data.timings == {"ingest": 0.5, "solve": 2.0}
    html, page = parse_page(write_report(take, QUICK))
    assert {"residuals", "garment", "timings"} <= set(page.sections)
    assert "(metrics.json)" in html and "B: no data" in html


def test_missing_folder_is_an_input_error(tmp_path):
    """Refuse a take folder that does not exist with an InputError naming it."""
    with pytest.raises(InputError, match="no take folder"):
        write_report(tmp_path / "nope")


def test_cli_writes_the_report(synthetic_take, tmp_path, capsys):
    """Write report.html with `pipeline report TAKE_DIR` and print its path as JSON."""
    from pipeline.app.cli import main

    take = tmp_path / "cli_take"
    shutil.copytree(synthetic_take, take)
    assert main(["report", str(take), "--frames", "2", "--gif-frames", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result == {"report": str(take / "report.html"), "kind": "take"}
    _, page = parse_page(take / "report.html")
    assert len(page.images) == 2 and page.sections == list(SECTION_IDS)
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["report", str(take), "--frames", "0"]) == 2


def test_frame_count_matches_fixture(synthetic_take):
    """Read the synthetic take back whole (guards the fixture itself)."""
    data = load_take_data(synthetic_take)
    assert data.notes == []
    assert data.body.frame_count == FRAME_COUNT == data.markers.frame_count
    assert data.garment.points.shape[0] == (FRAME_COUNT + 1) // 2
