"""Small inline-SVG charts: lines, bars, a missing-sample timeline, ranges, horizontal bars.

Each function returns one `<svg>` element as a string (a `viewBox`, so the page scales it), with
`<title>` tooltips on the marks. NaN values break lines and leave bars out. No dependencies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape
from typing import Sequence

import numpy as np

__all__ = [
    "Series",
    "PALETTE",
    "nice_ticks",
    "line_chart",
    "bar_chart",
    "timeline_chart",
    "range_chart",
    "hbar_chart",
]

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")
_FONT = "font-family=\"system-ui,-apple-system,'Segoe UI',sans-serif\""
_AXIS = "#444"
_GRID = "#e3e3e3"
_MAX_LINE_POINTS = 1200


@dataclass(frozen=True)
class Series:
    """One line of a line chart: y values over the chart's x, a legend label and a colour."""

    label: str
    y: np.ndarray
    colour: str = ""
    dashed: bool = False


def _fmt(value: float) -> str:
    """A tick or tooltip number, short."""
    if value == 0 or not math.isfinite(value):
        return "0" if value == 0 else str(value)
    magnitude = abs(value)
    if magnitude >= 1000:
        return f"{value:.0f}"
    if magnitude >= 10:
        return f"{value:.1f}".rstrip("0").rstrip(".")
    if magnitude >= 0.01:
        return f"{value:.3f}".rstrip("0").rstrip(".")
    return f"{value:.2g}"


def nice_ticks(lo: float, hi: float, count: int = 5) -> np.ndarray:
    """Round tick values covering [lo, hi], about `count` of them."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return np.array([0.0, 1.0])
    if hi <= lo:
        hi = lo + (abs(lo) if lo else 1.0)
    raw = (hi - lo) / max(count, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= raw)
    start = math.floor(lo / step + 1e-9) * step
    stop = math.ceil(hi / step - 1e-9) * step
    return np.round(np.arange(start, stop + step / 2, step), 12)


def _svg_open(width: int, height: int, label: str) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" class="chart" viewBox="0 0 {width} {height}" '
            f'width="{width}" height="{height}" role="img" aria-label="{escape(label)}" {_FONT} font-size="11">')


@dataclass(frozen=True)
class _Frame:
    """Plot area and axis mapping."""

    left: float
    top: float
    width: float
    height: float
    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float

    def x(self, value):
        span = (self.x_hi - self.x_lo) or 1.0
        return self.left + (np.asarray(value, dtype=np.float64) - self.x_lo) / span * self.width

    def y(self, value):
        span = (self.y_hi - self.y_lo) or 1.0
        return self.top + self.height - (np.asarray(value, dtype=np.float64) - self.y_lo) / span * self.height


def _axes(frame: _Frame, x_ticks, y_ticks, x_label: str, y_label: str, title: str, x_tick_text=None) -> list[str]:
    parts = []
    if title:
        parts.append(f'<text x="{frame.left}" y="14" font-size="13" font-weight="600">{escape(title)}</text>')
    bottom = frame.top + frame.height
    for value in y_ticks:
        y = float(frame.y(value))
        parts.append(f'<line x1="{frame.left:.1f}" x2="{frame.left + frame.width:.1f}" y1="{y:.1f}" y2="{y:.1f}" stroke="{_GRID}"/>')
        parts.append(f'<text x="{frame.left - 5:.1f}" y="{y + 3.5:.1f}" text-anchor="end" fill="{_AXIS}">{_fmt(float(value))}</text>')
    for i, value in enumerate(x_ticks):
        x = float(frame.x(value))
        text = _fmt(float(value)) if x_tick_text is None else x_tick_text[i]
        parts.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{bottom:.1f}" y2="{bottom + 4:.1f}" stroke="{_AXIS}"/>')
        parts.append(f'<text x="{x:.1f}" y="{bottom + 15:.1f}" text-anchor="middle" fill="{_AXIS}">{escape(text)}</text>')
    parts.append(f'<rect x="{frame.left:.1f}" y="{frame.top:.1f}" width="{frame.width:.1f}" height="{frame.height:.1f}" '
                 f'fill="none" stroke="{_AXIS}" stroke-width="0.8"/>')
    if x_label:
        parts.append(f'<text x="{frame.left + frame.width / 2:.1f}" y="{bottom + 30:.1f}" text-anchor="middle" fill="{_AXIS}">{escape(x_label)}</text>')
    if y_label:
        cy = frame.top + frame.height / 2
        parts.append(f'<text transform="translate(12 {cy:.1f}) rotate(-90)" text-anchor="middle" fill="{_AXIS}">{escape(y_label)}</text>')
    return parts


def _decimate(x: np.ndarray, y: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ~`limit` points keeping each bucket's min and max (peaks survive)."""
    if x.size <= limit:
        return x, y
    buckets = limit // 2
    edges = np.linspace(0, x.size, buckets + 1).astype(np.int64)
    keep = []
    for a, b in zip(edges[:-1], edges[1:]):
        seg = y[a:b]
        finite = np.isfinite(seg)
        if not finite.any():
            keep.append(a)
            continue
        idx = np.nonzero(finite)[0]
        lo = a + idx[np.argmin(seg[idx])]
        hi = a + idx[np.argmax(seg[idx])]
        keep.extend(sorted({int(lo), int(hi)}))
    keep = np.asarray(keep, dtype=np.int64)
    return x[keep], y[keep]


def _polylines(frame: _Frame, x: np.ndarray, y: np.ndarray) -> list[str]:
    """`points` strings of the finite runs of (x, y)."""
    x, y = _decimate(x, y, _MAX_LINE_POINTS)
    finite = np.isfinite(y)
    runs, start = [], None
    for i, ok in enumerate(np.append(finite, False)):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            runs.append((start, i))
            start = None
    out = []
    px, py = frame.x(x), frame.y(np.clip(y, frame.y_lo, frame.y_hi))
    for a, b in runs:
        if b - a == 1:
            out.append(f"{px[a] - 0.8:.1f},{py[a]:.1f} {px[a] + 0.8:.1f},{py[a]:.1f}")
        else:
            out.append(" ".join(f"{u:.1f},{v:.1f}" for u, v in zip(px[a:b], py[a:b])))
    return out


def line_chart(
    x: np.ndarray,
    series: Sequence[Series],
    *,
    title: str = "",
    x_label: str = "",
    y_label: str = "",
    width: int = 760,
    height: int = 240,
    y_min: float | None = None,
    y_max: float | None = None,
    guides: Sequence[tuple[float, str]] = (),
) -> str:
    """Lines of `series` over `x` (same length), a legend, optional horizontal guide lines."""
    x = np.asarray(x, dtype=np.float64)
    values = [np.asarray(s.y, dtype=np.float64) for s in series]
    finite = np.concatenate([v[np.isfinite(v)] for v in values] + [np.array([g for g, _ in guides], dtype=np.float64)])
    lo = float(finite.min()) if finite.size else 0.0
    hi = float(finite.max()) if finite.size else 1.0
    lo = lo if y_min is None else y_min
    hi = hi if y_max is None else max(y_max, lo)
    if hi <= lo:
        hi = lo + (abs(lo) * 0.1 or 1.0)
    y_ticks = nice_ticks(lo, hi)
    x_lo, x_hi = (float(x.min()), float(x.max())) if x.size else (0.0, 1.0)
    if x_hi <= x_lo:
        x_hi = x_lo + 1.0
    x_ticks = nice_ticks(x_lo, x_hi, 8)
    x_ticks = x_ticks[(x_ticks >= x_lo - 1e-9) & (x_ticks <= x_hi + 1e-9)]
    frame = _Frame(58, 24, width - 58 - 14, height - 24 - 40, x_lo, x_hi, float(y_ticks[0]), float(y_ticks[-1]))
    # The legend gets its own row under the axis label: never drawn over the curves.
    legend_y = height + 8
    parts = [_svg_open(width, height + 18, title or y_label)]
    parts += _axes(frame, x_ticks, y_ticks, x_label, y_label, title)
    for value, label in guides:
        y = float(frame.y(value))
        parts.append(f'<line x1="{frame.left:.1f}" x2="{frame.left + frame.width:.1f}" y1="{y:.1f}" y2="{y:.1f}" '
                     f'stroke="#999" stroke-dasharray="4 3"><title>{escape(label)}</title></line>')
        parts.append(f'<text x="{frame.left + frame.width - 3:.1f}" y="{y - 3:.1f}" text-anchor="end" fill="#777">{escape(label)}</text>')
    legend_x = frame.left + 8
    for k, (s, y) in enumerate(zip(series, values)):
        colour = s.colour or PALETTE[k % len(PALETTE)]
        dash = ' stroke-dasharray="5 3"' if s.dashed else ""
        for points in _polylines(frame, x, y):
            parts.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.4"{dash} points="{points}">'
                         f'<title>{escape(s.label)}</title></polyline>')
        text_width = 7 * len(s.label) + 26
        parts.append(f'<line x1="{legend_x:.1f}" x2="{legend_x + 16:.1f}" y1="{legend_y - 4:.1f}" y2="{legend_y - 4:.1f}" '
                     f'stroke="{colour}" stroke-width="2.5"{dash}/>')
        parts.append(f'<text x="{legend_x + 20:.1f}" y="{legend_y:.1f}">{escape(s.label)}</text>')
        legend_x += text_width
    parts.append("</svg>")
    return "".join(parts)


def bar_chart(
    labels: Sequence[str],
    values: np.ndarray,
    *,
    title: str = "",
    y_label: str = "",
    marks: np.ndarray | None = None,
    mark_label: str = "",
    value_label: str = "",
    width: int = 760,
    height: int = 260,
    highlight_above: float | None = None,
) -> str:
    """Vertical bars, one per label (rotated labels below), optional dot `marks` (e.g. p95) above them."""
    values = np.asarray(values, dtype=np.float64)
    both = values if marks is None else np.concatenate([values, np.asarray(marks, dtype=np.float64)])
    finite = both[np.isfinite(both)]
    hi = float(finite.max()) if finite.size else 1.0
    y_ticks = nice_ticks(0.0, hi if hi > 0 else 1.0)
    longest = max((len(s) for s in labels), default=1)
    bottom_pad = 16 + 6 * min(longest, 14)
    frame = _Frame(58, 24, width - 58 - 14, height - 24 - bottom_pad, 0, max(len(labels), 1), 0.0, float(y_ticks[-1]))
    parts = [_svg_open(width, height, title or y_label)]
    parts += _axes(frame, [], y_ticks, "", y_label, title)
    slot = frame.width / max(len(labels), 1)
    base = frame.y(0.0)
    for i, label in enumerate(labels):
        x = frame.left + i * slot
        v = values[i]
        tip = f"{label}: {value_label} {_fmt(v)}" if np.isfinite(v) else f"{label}: no data"
        if marks is not None and np.isfinite(marks[i]):
            tip += f", {mark_label} {_fmt(float(marks[i]))}"
        if np.isfinite(v):
            top = float(frame.y(v))
            hot = highlight_above is not None and v > highlight_above
            colour = "#d62728" if hot else PALETTE[0]
            parts.append(f'<rect x="{x + slot * 0.15:.1f}" y="{top:.1f}" width="{slot * 0.7:.1f}" height="{max(base - top, 0.5):.1f}" '
                         f'fill="{colour}"><title>{escape(tip)}</title></rect>')
        else:
            parts.append(f'<text x="{x + slot / 2:.1f}" y="{base - 3:.1f}" text-anchor="middle" fill="#999" font-size="9">'
                         f'n/a<title>{escape(tip)}</title></text>')
        if marks is not None and np.isfinite(marks[i]):
            my = float(frame.y(marks[i]))
            parts.append(f'<line x1="{x + slot * 0.2:.1f}" x2="{x + slot * 0.8:.1f}" y1="{my:.1f}" y2="{my:.1f}" '
                         f'stroke="#222" stroke-width="2"><title>{escape(tip)}</title></line>')
        tx, ty = x + slot / 2 + 3, frame.top + frame.height + 6
        parts.append(f'<text transform="translate({tx:.1f} {ty:.1f}) rotate(-65)" text-anchor="end" font-size="10">{escape(label)}</text>')
    if marks is not None and mark_label:
        lx = frame.left + frame.width - 8
        parts.append(f'<line x1="{lx - 110:.1f}" x2="{lx - 94:.1f}" y1="{frame.top + 10:.1f}" y2="{frame.top + 10:.1f}" stroke="#222" stroke-width="2"/>')
        parts.append(f'<text x="{lx - 90:.1f}" y="{frame.top + 14:.1f}">{escape(mark_label)}</text>')
        parts.append(f'<rect x="{lx - 180:.1f}" y="{frame.top + 5:.1f}" width="12" height="10" fill="{PALETTE[0]}"/>')
        parts.append(f'<text x="{lx - 164:.1f}" y="{frame.top + 14:.1f}">{escape(value_label)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def timeline_chart(
    labels: Sequence[str],
    missing: np.ndarray,
    frame_numbers: np.ndarray,
    *,
    title: str = "",
    width: int = 760,
    max_columns: int = 600,
) -> str:
    """Which marker is missing when: one row per label, dark where samples are missing.

    `missing` is bool (frame_count, marker_count). Frames are pooled into at most `max_columns`
    columns; a column's shade is the share of its frames missing. Each row ends with its total.
    """
    missing = np.asarray(missing, dtype=bool)
    frame_count, marker_count = missing.shape
    frames = np.asarray(frame_numbers, dtype=np.int64)
    row_h = 11
    left = 70
    right_pad = 52
    top = 24
    plot_w = width - left - right_pad
    height = top + row_h * max(marker_count, 1) + 36
    columns = max(1, min(frame_count, max_columns))
    edges = np.linspace(0, frame_count, columns + 1).astype(np.int64)
    counts = np.add.reduceat(missing.astype(np.int64), edges[:-1], axis=0) if frame_count else np.zeros((1, marker_count))
    share = counts / np.maximum(np.diff(edges), 1)[:, None]
    level = np.ceil(share * 4).astype(np.int64)  # 0 = none missing, 1..4 = up to a quarter ... all
    col_x = left + edges / max(frame_count, 1) * plot_w
    first = int(frames[0]) if frames.size else 0
    last = int(frames[-1]) if frames.size else 0
    frame = _Frame(left, top, plot_w, row_h * marker_count, first, max(last, first + 1), 0, 1)
    parts = [_svg_open(width, height, title or "missing markers")]
    if title:
        parts.append(f'<text x="{left}" y="14" font-size="13" font-weight="600">{escape(title)}</text>')
    opacity = {1: 0.35, 2: 0.55, 3: 0.75, 4: 1.0}
    for m, label in enumerate(labels):
        y = top + m * row_h
        if m % 2 == 0:
            parts.append(f'<rect x="{left}" y="{y}" width="{plot_w:.1f}" height="{row_h}" fill="#f3f3f3"/>')
        parts.append(f'<text x="{left - 4}" y="{y + row_h - 2}" text-anchor="end" font-size="9.5">{escape(label)}</text>')
        total = float(missing[:, m].mean()) if frame_count else 0.0
        parts.append(f'<text x="{left + plot_w + 4:.1f}" y="{y + row_h - 2}" font-size="9.5" fill="{_AXIS}">{total * 100:.1f} %</text>')
        lv = level[:, m]
        c = 0
        while c < columns:
            if lv[c] == 0:
                c += 1
                continue
            d = c
            while d + 1 < columns and lv[d + 1] == lv[c]:
                d += 1
            f0, f1 = edges[c], edges[d + 1] - 1
            tip = f"{label}: missing in frames {int(frames[f0])}-{int(frames[f1])}" if lv[c] == 4 else \
                f"{label}: partly missing in frames {int(frames[f0])}-{int(frames[f1])}"
            parts.append(f'<rect x="{col_x[c]:.1f}" y="{y + 1}" width="{max(col_x[d + 1] - col_x[c], 0.8):.1f}" height="{row_h - 2}" '
                         f'fill="#c0392b" fill-opacity="{opacity[int(lv[c])]}"><title>{escape(tip)}</title></rect>')
            c = d + 1
    bottom = top + row_h * marker_count
    parts.append(f'<rect x="{left}" y="{top}" width="{plot_w:.1f}" height="{row_h * marker_count}" fill="none" stroke="{_AXIS}" stroke-width="0.8"/>')
    ticks = nice_ticks(first, max(last, first + 1), 8)
    ticks = ticks[(ticks >= first) & (ticks <= max(last, first + 1))]
    for t in ticks:
        x = float(frame.x(t))
        parts.append(f'<line x1="{x:.1f}" x2="{x:.1f}" y1="{bottom}" y2="{bottom + 4}" stroke="{_AXIS}"/>')
        parts.append(f'<text x="{x:.1f}" y="{bottom + 15}" text-anchor="middle" fill="{_AXIS}">{int(t)}</text>')
    parts.append(f'<text x="{left + plot_w / 2:.1f}" y="{bottom + 30}" text-anchor="middle" fill="{_AXIS}">frame</text>')
    parts.append("</svg>")
    return "".join(parts)


def range_chart(
    labels: Sequence[str],
    values: np.ndarray,
    *,
    band: float = 2.0,
    title: str = "",
    unit: str = "std",
    width: int = 560,
) -> str:
    """Each value as a dot on a horizontal axis with the band [-band, band] shaded (population range)."""
    values = np.asarray(values, dtype=np.float64)
    row_h = 20
    left, right_pad, top = 70, 60, 24
    height = top + row_h * len(labels) + 34
    finite = np.abs(values[np.isfinite(values)])
    reach = max(band * 1.5, float(finite.max()) * 1.1 if finite.size else 0.0)
    frame = _Frame(left, top, width - left - right_pad, row_h * len(labels), -reach, reach, 0, 1)
    parts = [_svg_open(width, height, title or "ranges")]
    if title:
        parts.append(f'<text x="{left}" y="14" font-size="13" font-weight="600">{escape(title)}</text>')
    bx0, bx1 = float(frame.x(-band)), float(frame.x(band))
    bottom = top + row_h * len(labels)
    parts.append(f'<rect x="{bx0:.1f}" y="{top}" width="{bx1 - bx0:.1f}" height="{row_h * len(labels)}" fill="#e8f1fa">'
                 f'<title>population range: -{_fmt(band)} to +{_fmt(band)} {escape(unit)}</title></rect>')
    zero = float(frame.x(0.0))
    parts.append(f'<line x1="{zero:.1f}" x2="{zero:.1f}" y1="{top}" y2="{bottom}" stroke="#9ab"/>')
    for m, label in enumerate(labels):
        y = top + m * row_h + row_h / 2
        v = values[m]
        parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{escape(label)}</text>')
        parts.append(f'<line x1="{left}" x2="{left + frame.width:.1f}" y1="{y:.1f}" y2="{y:.1f}" stroke="{_GRID}"/>')
        if not np.isfinite(v):
            continue
        outside = abs(v) > band
        colour = "#d62728" if outside else "#1f77b4"
        x = float(frame.x(np.clip(v, -reach, reach)))
        parts.append(f'<line x1="{zero:.1f}" x2="{x:.1f}" y1="{y:.1f}" y2="{y:.1f}" stroke="{colour}" stroke-width="3"/>')
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="{colour}"><title>{escape(label)} = {v:+.2f} {escape(unit)}'
                     f'{" (outside the population range)" if outside else ""}</title></circle>')
        parts.append(f'<text x="{left + frame.width + 6:.1f}" y="{y + 4:.1f}" fill="{colour}">{v:+.2f}</text>')
    for t in nice_ticks(-reach, reach, 6):
        if -reach <= t <= reach:
            x = float(frame.x(t))
            parts.append(f'<text x="{x:.1f}" y="{bottom + 15}" text-anchor="middle" fill="{_AXIS}">{_fmt(float(t))}</text>')
    parts.append(f'<text x="{left + frame.width / 2:.1f}" y="{bottom + 29}" text-anchor="middle" fill="{_AXIS}">'
                 f'coefficient [{escape(unit)}]; shaded: population range +-{_fmt(band)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def hbar_chart(
    labels: Sequence[str],
    values: np.ndarray,
    *,
    title: str = "",
    unit: str = "s",
    width: int = 560,
) -> str:
    """Horizontal bars with their values written beside them (e.g. seconds per stage)."""
    values = np.asarray(values, dtype=np.float64)
    row_h = 22
    left, right_pad, top = 90, 70, 24
    height = top + row_h * len(labels) + 10
    finite = values[np.isfinite(values)]
    hi = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    frame = _Frame(left, top, width - left - right_pad, row_h * len(labels), 0.0, hi, 0, 1)
    parts = [_svg_open(width, height, title or "bars")]
    if title:
        parts.append(f'<text x="{left}" y="14" font-size="13" font-weight="600">{escape(title)}</text>')
    for m, label in enumerate(labels):
        y = top + m * row_h
        v = values[m]
        parts.append(f'<text x="{left - 6}" y="{y + row_h / 2 + 4:.1f}" text-anchor="end">{escape(label)}</text>')
        if not np.isfinite(v):
            continue
        w = max(float(frame.x(v)) - left, 1.0)
        parts.append(f'<rect x="{left}" y="{y + 3}" width="{w:.1f}" height="{row_h - 6}" fill="{PALETTE[m % len(PALETTE)]}">'
                     f'<title>{escape(label)}: {_fmt(v)} {escape(unit)}</title></rect>')
        parts.append(f'<text x="{left + w + 5:.1f}" y="{y + row_h / 2 + 4:.1f}">{_fmt(v)} {escape(unit)}</text>')
    parts.append("</svg>")
    return "".join(parts)
