"""The batch report: a row per take from batch.json (as `pipeline batch` writes it), links to the
take reports (written when missing), failed takes marked, rows from folders without a batch.json."""

from __future__ import annotations

import json
import os
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pytest

from pipeline.core.errors import InputError
from pipeline.app.report import ReportOptions, write_batch_report

from report.synthetic import make_take

QUICK = ReportOptions(sheet_frames=2, gif_frames=2, sheet_tile=(100, 140), gif_tile=(70, 100), supersample=1)


class _Rows(HTMLParser):
    """Rows of the summary table: take name, css class, cell texts and data-sort keys, links."""

    def __init__(self):
        super().__init__()
        self.heads: list[str] = []
        self.rows: list[dict] = []
        self._cell = None
        self._in_head = False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "th":
            self._in_head = True
            self.heads.append("")
        elif tag == "tr" and "data-take" in attrs:
            self.rows.append({"take": attrs["data-take"], "class": attrs.get("class", ""), "cells": [], "sort": [], "links": []})
        elif tag == "td" and self.rows:
            self.rows[-1]["sort"].append(attrs.get("data-sort"))
            self.rows[-1]["cells"].append("")
            self._cell = True
        elif tag == "a" and self.rows and self._cell:
            self.rows[-1]["links"].append(attrs["href"])

    def handle_endtag(self, tag):
        if tag == "th":
            self._in_head = False
        if tag == "td":
            self._cell = None

    def handle_data(self, data):
        if self._in_head:
            self.heads[-1] += data
        elif self._cell and self.rows:
            self.rows[-1]["cells"][-1] += data


def read_rows(path: Path) -> _Rows:
    parser = _Rows()
    parser.feed(path.read_text())
    return parser


def batch_record(take: str, status: str, frames: int | None, median: float | None, error: str | None = None) -> dict:
    """A take record shaped like pipeline.app.batch's."""
    return {"take": take, "status": status, "error": error, "frames": frames, "marker_residual_median_mm": median,
            "marker_residual_p95_mm": None if median is None else 2 * median, "garment_penetration": None,
            "wall_s": 12.5, "worker": "tcp://127.0.0.1:1", "attempts": 1, "source": f"/data/{take}.c3d",
            "stages": {"ingest": "ran", "solve": "ran"}, "stage_wall_s": {"ingest": 0.5, "solve": 12.0}}


@pytest.fixture
def batch_dir(synthetic_take, tmp_path) -> Path:
    """A batch folder: one take with a report, one without, one failed take without a folder."""
    out = tmp_path / "batch"
    out.mkdir()
    shutil.copytree(synthetic_take, out / "walk_a")
    (out / "walk_a" / "report.html").write_text("<!DOCTYPE html><title>already here</title>")
    make_take(out / "walk_b", garment=False)
    (out / "walk_b" / "report.html").write_text("<!DOCTYPE html><title>stale</title>")
    os.utime(out / "walk_b" / "report.html", (1_000_000, 1_000_000))  # older than its metrics.json
    records = [batch_record("walk_a", "ok", 49, 9.5), batch_record("walk_b", "ok", 120, 4.25),
               batch_record("broken", "failed", None, None, "broken.c3d: not a C3D file")]
    document = {"version": "0.1.0", "counts": {"ok": 2, "failed": 1}, "takes": records}
    (out / "batch.json").write_text(json.dumps(document))
    return out


def test_batch_report_links_every_take(batch_dir):
    """Write a row per batch.json take, link existing reports, rewrite the stale one."""
    path = write_batch_report(batch_dir, options=QUICK)
    assert path == batch_dir / "batch.html"
    table = read_rows(path)
    assert [r["take"] for r in table.rows] == ["walk_a", "walk_b", "broken"]
    assert table.heads[:3] == ["take", "status", "error"]
    expected_columns = {"marker_residual_median_mm", "stage_wall_s.solve"}
    assert expected_columns <= set(table.heads)
    assert (batch_dir / "walk_a" / "report.html").read_text().endswith("<title>already here</title>"), "kept as it was"
    assert "Take report: walk_b" in (batch_dir / "walk_b" / "report.html").read_text()
    for row in table.rows[:2]:
        assert row["links"] == [f"{row['take']}/report.html"]
        assert (batch_dir / row["links"][0]).is_file()
    broken = table.rows[2]
    assert broken["class"] == "failed" and broken["links"] == []
    assert "broken.c3d: not a C3D file" in broken["cells"]


def test_batch_table_cells_sort_numerically(batch_dir):
    """Give number cells their raw value as the sort key and the sort script its hooks."""
    path = write_batch_report(batch_dir, write_missing=False, options=QUICK)
    html = path.read_text()
    table = read_rows(path)
    col = table.heads.index("marker_residual_median_mm")
    assert [r["sort"][col] for r in table.rows] == ["9.5", "4.25", ""]
    assert re.search(r'<td data-sort="9.5" data-num="">9.5</td>', html)
    assert "aria-sort" in html and "#sort=" in html
    assert "stale" in (batch_dir / "walk_b" / "report.html").read_text(), "write_missing=False writes no take report"


def test_batch_without_summary_uses_take_folders(synthetic_take, tmp_path):
    """Build rows from each take folder's metrics when there is no batch.json."""
    out = tmp_path / "loose"
    out.mkdir()
    shutil.copytree(synthetic_take, out / "only_take")
    (out / "not_a_take").mkdir()
    table = read_rows(write_batch_report(out, options=QUICK))
    assert [r["take"] for r in table.rows] == ["only_take"]
    assert "frames" in table.heads and "time s" in table.heads
    assert (out / "only_take" / "report.html").is_file()


def test_batch_input_errors(tmp_path):
    """Refuse a missing folder and a batch.json that is not JSON, naming the file."""
    with pytest.raises(InputError, match="no batch folder"):
        write_batch_report(tmp_path / "nope")
    (tmp_path / "batch.json").write_text("{not json")
    with pytest.raises(InputError, match="batch.json: not JSON"):
        write_batch_report(tmp_path)


def test_cli_detects_a_batch_folder(batch_dir, capsys):
    """Write batch.html when `pipeline report` is given a folder with a batch.json."""
    from pipeline.app.cli import main

    assert main(["report", str(batch_dir), "--frames", "1", "--gif-frames", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"report": str(batch_dir / "batch.html"), "kind": "batch"}
