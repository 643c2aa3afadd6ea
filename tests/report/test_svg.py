"""Inline SVG charts: well-formed XML, NaN gaps, peaks kept when decimating, escaped labels."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from pipeline.app.report import svg

NS = "{http://www.w3.org/2000/svg}"


def parse(text: str) -> ET.Element:
    root = ET.fromstring(text)
    assert root.tag == f"{NS}svg" and root.get("viewBox")
    return root


def test_nice_ticks_cover_the_range_with_round_steps():
    """Cover [lo, hi] with round, evenly spaced ticks."""
    ticks = svg.nice_ticks(0.013, 0.087)
    assert ticks[0] <= 0.013 and ticks[-1] >= 0.087
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0]) and steps[0] in (0.01, 0.02, 0.025)


def test_line_chart_breaks_lines_at_nan():
    """Draw one polyline per finite run of a series."""
    x = np.arange(10.0)
    y = np.array([1, 2, np.nan, np.nan, 3, 4, 5, np.nan, 6, 7], dtype=float)
    root = parse(svg.line_chart(x, [svg.Series("a & b", y)], title="t <1>"))
    assert len(root.findall(f".//{NS}polyline")) == 3
    assert "a & b" in "".join(root.itertext()) and "t <1>" in "".join(root.itertext())


def test_long_series_are_decimated_but_keep_peaks():
    """Keep at most ~1200 points of a long line, including its single spike."""
    x = np.arange(20000.0)
    y = np.zeros_like(x)
    y[12345] = 50.0
    root = parse(svg.line_chart(x, [svg.Series("s", y)]))
    points = root.find(f".//{NS}polyline").get("points").split()
    assert len(points) <= 1300
    ys = [float(p.split(",")[1]) for p in points]
    assert min(ys) < max(ys) - 100, "the spike reaches the top of the plot"


def test_bar_chart_has_one_bar_per_finite_value():
    """Draw a bar per finite value (none for NaN) and a p95 mark per finite mark."""
    values = np.array([0.004, np.nan, 0.012])
    root = parse(svg.bar_chart(["A", "B", "C"], values, marks=values * 2, value_label="median", mark_label="p95"))
    bars = [r for r in root.findall(f".//{NS}rect") if r.find(f"{NS}title") is not None]
    assert len(bars) == 2
    assert "B: no data" in "".join(root.itertext())


def test_timeline_marks_missing_runs():
    """Draw one rectangle per run of missing frames of each marker."""
    missing = np.zeros((100, 3), dtype=bool)
    missing[10:20, 0] = True
    missing[50:60, 0] = True
    missing[:, 2] = True
    root = parse(svg.timeline_chart(["A", "B", "C"], missing, np.arange(100) + 1))
    runs = [r for r in root.findall(f".//{NS}rect") if r.find(f"{NS}title") is not None]
    tips = sorted(r.find(f"{NS}title").text for r in runs)
    assert tips == ["A: missing in frames 11-20", "A: missing in frames 51-60", "C: missing in frames 1-100"]


def test_range_chart_flags_values_outside_the_band():
    """Colour coefficients outside +-2 std differently from those inside."""
    root = parse(svg.range_chart(["b0", "b1"], np.array([0.5, -2.6]), band=2.0))
    dots = root.findall(f".//{NS}circle")
    assert len(dots) == 2
    assert dots[0].get("fill") != dots[1].get("fill")
    assert "outside the population range" in dots[1].find(f"{NS}title").text


def test_hbar_chart_writes_values():
    """Label each bar with its value and unit."""
    text = "".join(parse(svg.hbar_chart(["ingest", "solve"], np.array([0.5, 12.25]), unit="s")).itertext())
    assert "0.5 s" in text and "12.2 s" in text
