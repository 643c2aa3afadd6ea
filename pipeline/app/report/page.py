"""HTML scaffolding shared by the take and batch reports: one self-contained page, inline CSS/JS."""

from __future__ import annotations

import base64
from datetime import datetime, timezone
from html import escape
from importlib import metadata

__all__ = ["page", "data_uri", "img_tag", "facts_table", "pipeline_version", "CSS", "SELF_CHECK_JS"]

# After load: count the images that failed to decode, record it on <body> (data-images,
# data-broken-images: what a headless browser test reads back) and say so on the page.
SELF_CHECK_JS = """
window.addEventListener("load", function () {
  var images = document.images, broken = 0;
  for (var i = 0; i < images.length; i++) {
    if (!images[i].complete || images[i].naturalWidth === 0) { broken++; }
  }
  document.body.setAttribute("data-images", String(images.length));
  document.body.setAttribute("data-broken-images", String(broken));
  if (broken) {
    var p = document.createElement("p");
    p.className = "warn";
    p.textContent = broken + " of " + images.length + " pictures in this report could not be shown.";
    document.querySelector("header").appendChild(p);
  }
});
"""

CSS = """
:root { --ink:#1d1d1f; --muted:#666; --line:#ddd; --accent:#1f77b4; --bad:#c0392b; }
* { box-sizing: border-box; }
body { margin: 0; font: 14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif; color: var(--ink); background: #fafafa; }
header { padding: 18px 28px 10px; background: #fff; border-bottom: 1px solid var(--line); }
header h1 { margin: 0 0 2px; font-size: 22px; }
header p { margin: 0; color: var(--muted); }
nav { margin-top: 8px; display: flex; flex-wrap: wrap; gap: 4px 14px; }
nav a { color: var(--accent); text-decoration: none; }
main { padding: 8px 28px 40px; max-width: 1320px; }
section { background: #fff; border: 1px solid var(--line); border-radius: 8px; padding: 14px 18px; margin: 16px 0; }
section h2 { margin: 0 0 10px; font-size: 17px; }
.note { color: var(--muted); margin: 4px 0 10px; }
.warn { color: var(--bad); }
svg.chart { max-width: 100%; height: auto; display: block; margin: 6px 0 12px; }
.grid { display: grid; grid-template-columns: repeat(auto-fill, minmax(430px, 1fr)); gap: 4px 18px; }
img.render { max-width: 100%; height: auto; border: 1px solid var(--line); display: block; margin: 6px 0 12px; image-rendering: auto; }
table { border-collapse: collapse; }
table.facts td, table.facts th { text-align: left; padding: 3px 14px 3px 0; vertical-align: top; }
table.facts th { color: var(--muted); font-weight: 500; }
table.summary { width: 100%; font-variant-numeric: tabular-nums; }
table.summary th, table.summary td { border-bottom: 1px solid var(--line); padding: 5px 10px; text-align: right; white-space: nowrap; }
table.summary th { background: #f2f4f7; cursor: pointer; user-select: none; position: sticky; top: 0; }
table.summary th[aria-sort="ascending"]::after { content: " \\25B2"; font-size: 10px; }
table.summary th[aria-sort="descending"]::after { content: " \\25BC"; font-size: 10px; }
table.summary td.text, table.summary th.text { text-align: left; }
table.summary tr.failed td { background: #fdf0ef; }
table.summary td.wrap { white-space: normal; min-width: 16em; max-width: 32em; }
.scroll { overflow-x: auto; }
code { background: #f2f2f2; padding: 0 4px; border-radius: 3px; }
"""


def pipeline_version() -> str:
    try:
        return metadata.version("mocap-pipeline")
    except metadata.PackageNotFoundError:
        return "unknown"


def data_uri(payload: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(payload).decode('ascii')}"


def img_tag(payload: bytes, mime: str, alt: str, css_class: str = "render") -> str:
    return f'<img class="{css_class}" alt="{escape(alt)}" src="{data_uri(payload, mime)}">'


def facts_table(rows: list[tuple[str, str]]) -> str:
    """A two-column table of (name, already-escaped HTML value)."""
    body = "".join(f"<tr><th>{escape(name)}</th><td>{value}</td></tr>" for name, value in rows)
    return f'<table class="facts">{body}</table>'


def page(title: str, subtitle: str, sections: list[tuple[str, str, str]], script: str = "") -> str:
    """A whole document: header with a section index, then (id, heading, html) sections."""
    nav = "".join(f'<a href="#{sid}">{escape(heading)}</a>' for sid, heading, _ in sections)
    body = "".join(
        f'<section id="{sid}" data-section="{sid}"><h2>{escape(heading)}</h2>{html}</section>'
        for sid, heading, html in sections
    )
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    script_tag = f"<script>{SELF_CHECK_JS}{script}</script>"
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
        f"<title>{escape(title)}</title><style>{CSS}</style></head><body>"
        f"<header><h1>{escape(title)}</h1><p>{subtitle} &middot; pipeline {escape(pipeline_version())} &middot; {stamp}</p>"
        f"<nav>{nav}</nav></header><main>{body}</main>{script_tag}</body></html>\n"
    )
