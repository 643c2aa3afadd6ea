"""The batch report: `DIR/batch.html`, a sortable table of every take linking to its report.

Rows come from `DIR/batch.json` (written by `pipeline batch`): a list of take records, either the
document itself or under `takes` / `results`, or a mapping take -> record. Each record's scalar
fields become columns (nested mappings flattened as `parent.key`); `take` / `name` names the take
and `status`, `error` come first. Take folders under DIR that batch.json does not list (or all of
them, without a batch.json) get a row from their metrics.json. A take folder without a
report.html, or with one older than its metrics.json, gets one written first (`write_missing`).
"""

from __future__ import annotations

import json
import math
from html import escape
from pathlib import Path
from typing import Any

from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.take import Take
from .data import stage_timings
from .page import page
from .take_report import REPORT_NAME, ReportOptions, write_report

__all__ = ["BATCH_REPORT_NAME", "BATCH_SUMMARY_NAME", "batch_rows", "build_batch_report", "write_batch_report"]

BATCH_REPORT_NAME = "batch.html"
BATCH_SUMMARY_NAME = "batch.json"
_NAME_KEYS = ("take", "name", "take_name", "id")
_FIRST = ("take", "status", "error")
_FAILED = ("failed", "error", "errored", "crashed")

# Sort a column by clicking its header (numbers numerically, empty cells last); click again to
# reverse. A link may ask for an order: batch.html#sort=COLUMN or #sort=COLUMN:desc.
_SORT_JS = """
(function () {
  function sortBy(table, heads, th, col, ascending) {
    heads.forEach(function (h) { h.removeAttribute("aria-sort"); });
    th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var ca = a.cells[col], cb = b.cells[col];
      var x = ca.getAttribute("data-sort"), y = cb.getAttribute("data-sort");
      if (x === "" || y === "") { return x === y ? 0 : (x === "" ? 1 : -1); }
      var d = (ca.hasAttribute("data-num") && cb.hasAttribute("data-num"))
        ? parseFloat(x) - parseFloat(y) : x.localeCompare(y);
      return ascending ? d : -d;
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  var wanted = /^#sort=([^:]+)(:desc)?$/.exec(decodeURIComponent(window.location.hash || ""));
  document.querySelectorAll("table.summary").forEach(function (table) {
    var heads = table.querySelectorAll("thead th");
    heads.forEach(function (th, col) {
      th.addEventListener("click", function () {
        sortBy(table, heads, th, col, th.getAttribute("aria-sort") !== "ascending");
      });
      if (wanted && th.textContent === wanted[1]) { sortBy(table, heads, th, col, !wanted[2]); }
    });
  });
})();
"""


def _flatten(record: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}."))
        elif value is None or isinstance(value, (str, int, float, bool)):
            out[name] = value
    return out


def _records(summary: Any) -> list[dict[str, Any]]:
    if isinstance(summary, dict):
        for key in ("takes", "results", "rows"):
            if key in summary:
                return _records(summary[key])
        if summary and all(isinstance(v, dict) for v in summary.values()):
            return [{"take": str(name), **value} for name, value in summary.items()]
        return []
    if isinstance(summary, list):
        return [r for r in summary if isinstance(r, dict)]
    return []


def _is_take_folder(path: Path) -> bool:
    return path.is_dir() and not path.name.startswith(".") and (
        (path / "metrics.json").is_file() or any(path.glob("*.usdc")) or any(path.glob("*.usda"))
    )


def _row_from_metrics(take_dir: Path) -> dict[str, Any]:
    metrics = Take.from_directory(take_dir).read_metrics()
    row: dict[str, Any] = {"take": take_dir.name, "status": "not in batch.json"}
    ingest = metrics.get("ingest") if isinstance(metrics.get("ingest"), dict) else {}
    if isinstance(ingest.get("frame_count"), int):
        row["frames"] = ingest["frame_count"]
    if isinstance(ingest.get("missing_share"), (int, float)):
        row["missing %"] = round(100.0 * float(ingest["missing_share"]), 3)
    for section in ("solve", "simulate"):
        if isinstance(metrics.get(section), dict):
            for key, value in _flatten(metrics[section]).items():
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    row[f"{section}.{key}"] = value
    timings, _ = stage_timings(metrics)
    if timings:
        row["time s"] = round(sum(timings.values()), 3)
    return row


def batch_rows(batch_dir: Path) -> list[dict[str, Any]]:
    """One flat record per take: batch.json's, then take folders it does not list."""
    rows: list[dict[str, Any]] = []
    summary_path = batch_dir / BATCH_SUMMARY_NAME
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except json.JSONDecodeError as err:
            raise InputError(f"{summary_path}: not JSON ({err})") from None
        for record in _records(summary):
            flat = _flatten(record)
            name = next((str(flat.pop(k)) for k in _NAME_KEYS if k in flat and flat[k] not in (None, "")), None)
            if name is None:
                continue
            rows.append({"take": name, **flat})
    listed = {r["take"] for r in rows}
    for folder in sorted(p for p in batch_dir.iterdir() if _is_take_folder(p)):
        if folder.name not in listed:
            rows.append(_row_from_metrics(folder))
    return rows


def _cell(value: Any) -> str:
    """One `<td>`: shown text, sort key, and `data-num` for numbers (sorted numerically)."""
    if value is None or value == "":
        return '<td data-sort=""></td>'
    if isinstance(value, bool):
        return f'<td class="text" data-sort="{int(value)}">{"yes" if value else "no"}</td>'
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            return f'<td data-sort="">{escape(str(value))}</td>'
        text = str(value) if isinstance(value, int) else f"{value:.4g}"
        return f'<td data-sort="{value!r}" data-num="">{escape(text)}</td>'
    return f'<td class="text" data-sort="{escape(str(value))}">{escape(str(value))}</td>'


def _take_folder(batch_dir: Path, name: str) -> Path | None:
    folder = batch_dir / name
    return folder if folder.is_dir() else None


def build_batch_report(batch_dir: Path, rows: list[dict[str, Any]]) -> str:
    """The batch page: one row per take, the take's name linking to its report when it has one."""
    columns: list[str] = list(_FIRST)
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    head = "".join(f'<th class="{"text" if c in _FIRST else ""}" scope="col">{escape(c)}</th>' for c in columns)
    body = []
    failed = 0
    for row in rows:
        status = str(row.get("status", "")).lower()
        bad = status in _FAILED or bool(row.get("error"))
        failed += bad
        cells = [_cell(row.get(c)) for c in columns]
        if "error" in columns:  # long messages wrap instead of widening the table
            k = columns.index("error")
            cells[k] = cells[k].replace('<td class="text"', '<td class="text wrap"', 1)
        name = escape(row["take"])
        folder = _take_folder(batch_dir, row["take"])
        if folder is not None and (folder / REPORT_NAME).is_file():
            cells[0] = f'<td class="text" data-sort="{name}"><a href="{name}/{REPORT_NAME}">{name}</a></td>'
        body.append(f'<tr class="{"failed" if bad else ""}" data-take="{name}">{"".join(cells)}</tr>')
    table = f'<div class="scroll"><table class="summary"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table></div>'
    note = (f'<p class="note">{len(rows)} takes, {failed} failed. A take name links to its report; click a column header to sort.'
            f'{"" if (batch_dir / BATCH_SUMMARY_NAME).is_file() else " No batch.json here: rows come from each take folder."}</p>')
    return page(f"Batch report: {batch_dir.name}", f"<code>{escape(str(batch_dir))}</code>",
                [("takes", "Takes", note + table)], script=_SORT_JS)


def _report_outdated(take_dir: Path) -> bool:
    """No report.html, or one older than the take's metrics.json (a stage ran since)."""
    report, metrics = take_dir / REPORT_NAME, take_dir / "metrics.json"
    if not report.is_file():
        return True
    return metrics.is_file() and metrics.stat().st_mtime > report.stat().st_mtime


def write_batch_report(
    batch_dir: str | Path,
    *,
    write_missing: bool = True,
    options: ReportOptions = ReportOptions(),
) -> Path:
    """Write `batch_dir/batch.html` and return its path.

    Args:
        write_missing: first write report.html for every take folder that has none, or one
            older than its metrics.json.
        options: how those take reports render.
    Raises InputError when `batch_dir` is not a folder or its batch.json is not JSON.
    """
    batch_dir = Path(batch_dir)
    if not batch_dir.is_dir():
        raise InputError(f"{batch_dir}: no batch folder here")
    rows = batch_rows(batch_dir)
    if write_missing:
        for row in rows:
            folder = _take_folder(batch_dir, row["take"])
            # a take that failed before writing any layer gets no (empty) report: its row says why
            if folder is not None and any(folder.glob("*.usd*")) and _report_outdated(folder):
                write_report(folder, options)
    return atomic_write_text(batch_dir / BATCH_REPORT_NAME, build_batch_report(batch_dir, rows))
