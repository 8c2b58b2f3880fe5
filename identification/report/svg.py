"""Charts as SVG text, from numpy: the report's figures without a plotting library.

A :class:`Chart` is a canvas in pixels holding :class:`Axes` (a box in pixels, data limits,
ticks, labels) and the marks drawn in them, each kept in data units (:class:`Mark`: what a
test reads back) and turned into SVG only by :meth:`Chart.svg`. Linear and base-10 log
scales; lines, markers, filled steps, bars, bands, coloured dots, error bars and a colour
bar: what the report draws. Text is the browser's (sans-serif); its width is estimated
(:data:`CHAR_EM` per character) to place legends and titles clear of each other.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["Axes", "Chart", "Mark", "VIRIDIS", "colormap", "linear_ticks", "log_ticks", "text_width"]

Array = NDArray[np.float64]

FONT_PX = 12.0
SMALL_PX = 10.0
CHAR_EM = 0.58
"""Estimated width of a character of the sans-serif font, in font sizes (a little wide)."""
VIRIDIS = ("#440154", "#482878", "#3e4989", "#31688e", "#26828e", "#1f9e89", "#35b779", "#6ece58",
           "#b5de2b", "#fde725")
"""matplotlib's viridis at 10 evenly spaced stops, interpolated linearly between them."""


def text_width(text: str, size_px: float = FONT_PX) -> float:
    """Estimated width (px) of the longest line of ``text``."""
    return max(len(line) for line in text.split("\n")) * CHAR_EM * size_px


def colormap(values: Array, low: float, high: float) -> list[str]:
    """A viridis colour per value, ``low`` to ``high`` mapped to the map's ends."""
    stops = np.array([[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in VIRIDIS], float)
    t = np.clip((np.asarray(values, float) - low) / ((high - low) or 1.0), 0.0, 1.0) * (len(stops) - 1)
    i = np.minimum(t.astype(int), len(stops) - 2)
    rgb = stops[i] + (t - i)[:, None] * (stops[i + 1] - stops[i])
    return [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in np.rint(rgb).astype(int)]


def linear_ticks(low: float, high: float, most: int = 8) -> Array:
    """Round values (1, 2, 2.5 or 5 times a power of ten apart) from ``low`` to ``high``."""
    lo, hi = min(low, high), max(low, high)
    if not hi > lo:
        return np.array([lo])
    raw = (hi - lo) / most
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9)
    ticks = (first + np.arange(int(math.floor(hi / step + 1e-9)) - first + 1)) * step
    return np.round(ticks, 12) + 0.0


def log_ticks(low: float, high: float) -> tuple[Array, Array]:
    """(major, minor) ticks of a log axis: the powers of ten, and 2..9 times each."""
    lo, hi = math.floor(math.log10(low)), math.ceil(math.log10(high))
    decades = np.power(10.0, np.arange(lo, hi + 1, dtype=float))
    minor = np.asarray((decades[:, None] * np.arange(2, 10)).ravel(), float)
    return decades[_within(decades, low, high)], minor[_within(minor, low, high)]


def _within(values: Array, low: float, high: float) -> NDArray[np.bool_]:
    """``low`` <= values <= ``high``, but for a billionth (a limit that is a tick keeps it)."""
    return (values >= low * (1 - 1e-9)) & (values <= high * (1 + 1e-9))


def _tick_text(value: float) -> str:
    return f"{value:g}".replace("-", "−")


@dataclass
class Mark:
    """One thing drawn in an axes, in data units: ``kind`` is line, steps, bars, band,
    dots, xerr, yerr, hline, vline or text; ``style`` its colour, width, dash, marker."""

    kind: str
    x: Array
    y: Array
    style: dict = field(default_factory=dict)
    label: str | None = None
    extra: Array = field(default_factory=lambda: np.zeros(0))
    """steps: the edges; bars: the widths; band: the upper edge; xerr, yerr: the +- half-lengths."""


@dataclass
class Axes:
    """A plotting box at ``left``, ``top`` (px from the chart's top left), ``width`` x ``height``."""

    left: float
    top: float
    width: float
    height: float
    marks: list[Mark] = field(default_factory=list)
    title: str = ""
    title_loc: str = "center"
    xlabel: str = ""
    ylabel: str = ""
    xlim: tuple[float | None, float | None] = (None, None)
    ylim: tuple[float | None, float | None] = (None, None)
    xlog: bool = False
    ylog: bool = False
    xticks: tuple[Array, list[str]] | None = None
    yticks: tuple[Array, list[str]] | None = None
    grid: str = ""
    """'x', 'y', 'both' (log minor ticks too) or ''."""
    y_margin: float = 0.05
    equal: bool = False
    """One data unit the same length along x and y (the limits widened to fit)."""
    legend: bool = False
    legend_box: tuple[float, float, float, float] | None = None
    """(left, top, right, bottom) px, once drawn."""
    title_box: tuple[float, float, float, float] | None = None

    def add(self, kind: str, x: object, y: object, label: str | None = None, extra: object = (),
            **style: object) -> Mark:
        """Draw a mark (:class:`Mark`); ``style``: color, linewidth, linestyle, marker, ..."""
        mark = Mark(kind, _floats(x), _floats(y), dict(style), label, _floats(extra))
        self.marks.append(mark)
        return mark

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(x low, x high), (y bottom, y top) in data units: given, else the marks' extent
        with a margin (5% on x, ``y_margin`` on y; bars and steps keep 0 at their base)."""
        extents = [_extent(m) for m in self.marks if m.kind != "text"]
        x = _span([v for e in extents for v in e[0]], self.xlim, self.xlog, 0.05, False)
        y = _span([v for e in extents for v in e[1]], self.ylim, self.ylog, self.y_margin,
                  any(e[2] for e in extents))
        return (x, y) if not self.equal else _equal(x, y, self.width, self.height)


def _floats(values: object) -> Array:
    return np.atleast_1d(np.asarray(values, float))


def _extent(m: Mark) -> tuple[list[Array], list[Array], bool]:
    """(x values, y values, whether 0 is the y base) that a mark spans, in data units."""
    if m.kind == "steps":
        return [m.extra], [m.y], True
    if m.kind == "bars":
        return [m.x - m.extra / 2, m.x + m.extra / 2], [m.y], True
    if m.kind in ("hline", "vline"):
        return ([], [m.y], False) if m.kind == "hline" else ([m.x], [], False)
    if m.kind == "band":
        return [m.x], [m.y, m.extra], False
    if m.kind == "xerr":
        return [m.x - m.extra, m.x + m.extra], [m.y], False
    if m.kind == "yerr":
        return [m.x], [m.y - m.extra, m.y + m.extra], False
    return [m.x], [m.y], False


def _span(parts: list, given: tuple, log: bool, margin: float, base: bool) -> tuple[float, float]:
    values = np.concatenate([np.ravel(p) for p in parts]) if parts else np.array([0.0, 1.0])
    values = values[np.isfinite(values) & ((values > 0) if log else True)]
    if values.size == 0:
        values = np.array([1.0, 10.0] if log else [0.0, 1.0])
    lo, hi = float(values.min()), float(values.max())
    if log:
        lo, hi = math.log10(lo), math.log10(hi)
    pad = margin * ((hi - lo) or (abs(hi) or 1.0))
    lo, hi = lo - pad, hi + pad
    if base and not log:
        lo, hi = (0.0 if float(values.min()) >= 0 else lo), (0.0 if float(values.max()) <= 0 else hi)
    if log:
        lo, hi = 10.0**lo, 10.0**hi
    return (lo if given[0] is None else given[0], hi if given[1] is None else given[1])


def _equal(x: tuple[float, float], y: tuple[float, float], width: float,
           height: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Widen one span so that a data unit is as long along x as along y."""
    half_w, half_h = (np.array([width, height]) / 2 * max((x[1] - x[0]) / width, (y[1] - y[0]) / height))
    cx, cy = (x[0] + x[1]) / 2, (y[0] + y[1]) / 2
    return (cx - half_w, cx + half_w), (cy - half_h, cy + half_h)


class _Scale:
    """Data to pixels along one axis: ``low`` at ``p0``, ``high`` at ``p1``."""

    def __init__(self, low: float, high: float, p0: float, p1: float, log: bool):
        self.log = log
        self.a, self.b = (math.log10(low), math.log10(high)) if log else (low, high)
        self.p0, self.p1 = p0, p1

    def __call__(self, values: object) -> Array:
        v = np.asarray(values, float)
        if self.log:
            v = np.log10(np.maximum(v, 10.0 ** (self.a - 3 * abs(self.b - self.a) - 1)))
        return self.p0 + (v - self.a) / ((self.b - self.a) or 1.0) * (self.p1 - self.p0)


def _f(value: float) -> str:
    return f"{value:.2f}".rstrip("0").rstrip(".")


def _points(x: Array, y: Array) -> str:
    return " ".join(f"{_f(a)},{_f(b)}" for a, b in zip(x, y))


def _text(x: float, y: float, text: str, size: float = FONT_PX, anchor: str = "middle",
          rotate: float = 0.0, baseline: str = "auto") -> str:
    """A text element; lines of ``text`` stacked below ``y``."""
    turn = f' transform="rotate({_f(rotate)} {_f(x)} {_f(y)})"' if rotate else ""
    shift = "" if baseline == "auto" else f' dominant-baseline="{baseline}"'
    lines = text.split("\n")
    if len(lines) == 1:
        return (f'<text x="{_f(x)}" y="{_f(y)}" font-size="{_f(size)}" text-anchor="{anchor}"{shift}'
                f'{turn}>{html.escape(text)}</text>')
    spans = "".join(f'<tspan x="{_f(x)}" dy="{0 if i == 0 else _f(1.2 * size)}">{html.escape(line)}</tspan>'
                    for i, line in enumerate(lines))
    return (f'<text y="{_f(y)}" font-size="{_f(size)}" text-anchor="{anchor}"{shift}{turn}>'
            f'{spans}</text>')


@dataclass
class Chart:
    """An SVG canvas ``width`` x ``height`` px: its axes, a title and free text."""

    width: float
    height: float
    axes: list[Axes] = field(default_factory=list)
    title: str = ""
    title_size: float = FONT_PX * 1.15
    texts: list[tuple[float, float, str, float]] = field(default_factory=list)
    """(x px, y px, text, size px), centred."""
    colorbar: tuple[tuple[float, float, float, float], float, float, str] | None = None
    """((left, top, width, height) px, low, high, label): viridis from low to high."""

    def grid(self, rows: int, cols: int, left: float, right: float, bottom: float, top: float,
             wspace: float = 0.0, hspace: float = 0.0) -> list[Axes]:
        """``rows`` x ``cols`` axes inside fixed margins and gaps (px), row by row."""
        w = (self.width - left - right - (cols - 1) * wspace) / cols
        h = (self.height - top - bottom - (rows - 1) * hspace) / rows
        new = [Axes(left + c * (w + wspace), top + r * (h + hspace), w, h)
               for r in range(rows) for c in range(cols)]
        self.axes += new
        return new

    def svg(self) -> str:
        body = [_draw_axes(ax, f"clip{i}") for i, ax in enumerate(self.axes)]
        if self.title:
            body.append(_text(self.width / 2, 6 + self.title_size, self.title, self.title_size))
        body += [_text(x, y, t, size) for x, y, t, size in self.texts]
        if self.colorbar is not None:
            body.append(_draw_colorbar(*self.colorbar))
        w, h = _f(self.width), _f(self.height)
        return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
                'font-family="DejaVu Sans, Arial, sans-serif">\n'
                '<rect width="100%" height="100%" fill="white"/>\n' + "\n".join(body) + "\n</svg>\n")

    def save(self, path: Path) -> None:
        Path(path).write_text(self.svg(), encoding="utf-8")


def _scales(ax: Axes) -> tuple[_Scale, _Scale]:
    (x0, x1), (y0, y1) = ax.limits()
    return (_Scale(x0, x1, ax.left, ax.left + ax.width, ax.xlog),
            _Scale(y0, y1, ax.top + ax.height, ax.top, ax.ylog))


def _draw_axes(ax: Axes, clip: str) -> str:
    sx, sy = _scales(ax)
    out = [f'<clipPath id="{clip}"><rect x="{_f(ax.left)}" y="{_f(ax.top)}" width="{_f(ax.width)}" '
           f'height="{_f(ax.height)}"/></clipPath>']
    out += _draw_ticks(ax, sx, sy)
    out.append(f'<g clip-path="url(#{clip})">')
    out += [_draw_mark(m, sx, sy) for m in ax.marks if m.kind != "text"]
    out.append("</g>")
    out += [_text(ax.left + m.x[0] * ax.width, ax.top + (1 - m.y[0]) * ax.height, m.style["text"],
                  anchor=m.style.get("anchor", "middle"), baseline="central")
            for m in ax.marks if m.kind == "text"]
    out.append(f'<rect x="{_f(ax.left)}" y="{_f(ax.top)}" width="{_f(ax.width)}" height="{_f(ax.height)}" '
               'fill="none" stroke="black" stroke-width="0.8"/>')
    out += _draw_labels(ax)
    return "\n".join(out)


def _ticks(given: tuple[Array, list[str]] | None, low: float, high: float,
           log: bool) -> tuple[Array, list[str], Array, list[str]]:
    """(major values, their labels, minor values, their labels) inside ``low``..``high``."""
    if given is not None:
        return np.asarray(given[0], float), list(given[1]), np.array([]), []
    lo, hi = min(low, high), max(low, high)
    if not log:
        major = linear_ticks(lo, hi)
        return major, [_tick_text(v) for v in major], np.array([]), []
    major, minor = log_ticks(lo, hi)
    minor_labels = [_tick_text(float(f"{v:.3g}")) for v in minor] if hi < 30 * lo else [""] * len(minor)
    return major, [_tick_text(v) for v in major], minor, minor_labels


def _draw_ticks(ax: Axes, sx: _Scale, sy: _Scale) -> list[str]:
    """Tick marks and labels on the bottom and left edges; grid lines where ``ax.grid`` asks."""
    (x0, x1), (y0, y1) = ax.limits()
    out = []
    for axis, scale, lim, log, given in (("x", sx, (x0, x1), ax.xlog, ax.xticks),
                                         ("y", sy, (y0, y1), ax.ylog, ax.yticks)):
        major, labels, minor, minor_labels = _ticks(given, *lim, log)
        for values, texts, length in ((major, labels, 4.0), (minor, minor_labels, 2.0)):
            grid = ax.grid in (axis, "both") and (length > 3 or ax.grid == "both")
            for v, label in zip(values, texts):
                out += _tick(ax, axis, float(scale(v)), label, length, grid)
    return out


def _tick(ax: Axes, axis: str, p: float, label: str, length: float, grid: bool) -> list[str]:
    """One tick at pixel ``p`` along ``axis``: its grid line, mark and label."""
    size = SMALL_PX if length > 3 else SMALL_PX * 0.9
    bottom, left = ax.top + ax.height, ax.left
    if axis == "x":
        lines = [(p, ax.top, p, bottom)] if grid else []
        lines.append((p, bottom, p, bottom + length))
        text = _text(p, bottom + length + 2 + size, label, size) if label else ""
    else:
        lines = [(left, p, left + ax.width, p)] if grid else []
        lines.append((left - length, p, left, p))
        text = _text(left - length - 3, p, label, size, "end", baseline="central") if label else ""
    styles = ['stroke="#b0b0b0" stroke-opacity="0.3"'] * grid + ['stroke="black"']
    out = [f'<line x1="{_f(a)}" y1="{_f(b)}" x2="{_f(c)}" y2="{_f(d)}" {style} stroke-width="0.8"/>'
           for (a, b, c, d), style in zip(lines, styles)]
    return [*out, text] if text else out


def _y_label_room(ax: Axes) -> float:
    """How far left of the axes the y tick labels reach (px), so the y label sits beyond them."""
    (_, _), (y0, y1) = ax.limits()
    labels = _ticks(ax.yticks, y0, y1, ax.ylog)
    texts = [t for t in labels[1] + labels[3] if t]
    return 7 + max((text_width(t, SMALL_PX) for t in texts), default=0.0)


def _draw_labels(ax: Axes) -> list[str]:
    out = []
    if ax.xlabel:
        lines = 1 + max((t.count("\n") for t in ax.xticks[1]), default=0) if ax.xticks else 1
        below = ax.top + ax.height + 6 + lines * 1.2 * SMALL_PX + 4 + FONT_PX
        out.append(_text(ax.left + ax.width / 2, below, ax.xlabel))
    if ax.ylabel:
        x = ax.left - _y_label_room(ax) - 6
        out.append(_text(x, ax.top + ax.height / 2, ax.ylabel, rotate=-90.0))
    if ax.title:
        lines = ax.title.count("\n")
        x = ax.left if ax.title_loc == "left" else ax.left + ax.width / 2
        y = ax.top - 6 - lines * 1.2 * FONT_PX
        out.append(_text(x, y, ax.title, anchor="start" if ax.title_loc == "left" else "middle"))
        w = text_width(ax.title)
        x_left = x if ax.title_loc == "left" else x - w / 2
        ax.title_box = (x_left, y - FONT_PX, x_left + w, ax.top - 6 + 0.3 * FONT_PX)
    if ax.legend:
        out += _draw_legend(ax)
    return out


def _draw_legend(ax: Axes) -> list[str]:
    """The labelled marks, one a line, stacked upwards from just above the axes' top right."""
    entries = [m for m in ax.marks if m.label]
    line_h, swatch = 1.3 * SMALL_PX, 22.0
    right = ax.left + ax.width
    width = swatch + 6 + max((text_width(m.label or "", SMALL_PX) for m in entries), default=0.0)
    bottom = ax.top - 3
    ax.legend_box = (right - width, bottom - line_h * len(entries), right, bottom)
    out = []
    for i, m in enumerate(reversed(entries)):
        y = bottom - (i + 0.5) * line_h
        x0 = right - width
        out.append(_swatch(m, x0, y, swatch))
        out.append(_text(x0 + swatch + 6, y, m.label or "", SMALL_PX, "start", baseline="central"))
    return out


def _swatch(m: Mark, x: float, y: float, length: float) -> str:
    colour = m.style.get("color", "black")
    if m.kind in ("bars", "steps", "band"):
        opacity = m.style.get("alpha", 1.0)
        return (f'<rect x="{_f(x)}" y="{_f(y - 4)}" width="{_f(length)}" height="8" fill="{colour}" '
                f'fill-opacity="{opacity}"/>')
    parts = []
    if m.style.get("linestyle", "-") or m.kind in ("hline", "vline"):
        parts.append(_line_element([x, x + length], [y, y], m.style))
    marker = m.style.get("marker") or ("o" if m.kind in ("xerr", "yerr", "dots") else None)
    if marker:
        at_x, at_y = np.array([x + length / 2]), np.array([y])
        parts.append(_marker_elements(at_x, at_y, {**m.style, "marker": marker}))
    return "".join(parts)


_DASH = {"-": "", "--": "5,3", ":": "1.5,2.5", "": ""}


def _finite(px: Array, py: Array) -> NDArray[np.bool_]:
    """The points whose pixel position exists (a NaN or infinite value has none: not drawn)."""
    return np.isfinite(px) & np.isfinite(py)


def _line_element(x: object, y: object, style: dict) -> str:
    """A polyline through the points, broken where a point is not finite (as matplotlib's)."""
    dash = _DASH[style.get("linestyle", "-") or "-"]
    dash_attr = f' stroke-dasharray="{dash}"' if dash else ""
    width = _f(style.get("linewidth", 1.5))
    px, py = np.asarray(x, float), np.asarray(y, float)
    breaks = np.flatnonzero(~_finite(px, py))
    runs = [(a, b) for a, b in zip(np.r_[0, breaks + 1], np.r_[breaks, px.size]) if b > a]
    return "".join(f'<polyline points="{_points(px[a:b], py[a:b])}" fill="none" '
                   f'stroke="{style.get("color", "black")}" stroke-width="{width}"{dash_attr}/>'
                   for a, b in runs)


def _marker_elements(px: Array, py: Array, style: dict, colours: list[str] | None = None) -> str:
    """Markers at pixel positions: o (circle), s (square), v (triangle down)."""
    marker, size = style.get("marker", "o"), float(style.get("markersize", 6.0))
    r = size / 2
    shown = _finite(px, py)
    fills = [c for c, s in zip(colours or [style.get("color", "black")] * len(px), shown) if s]
    px, py = px[shown], py[shown]
    if marker == "v":
        return "".join(f'<path d="M{_f(a - r)},{_f(b - r)}h{_f(2 * r)}l{_f(-r)},{_f(2 * r)}z" fill="{c}"/>'
                       for a, b, c in zip(px, py, fills))
    if marker == "s":
        return "".join(f'<rect x="{_f(a - r)}" y="{_f(b - r)}" width="{_f(size)}" height="{_f(size)}" '
                       f'fill="{c}"/>' for a, b, c in zip(px, py, fills))
    return "".join(f'<circle cx="{_f(a)}" cy="{_f(b)}" r="{_f(r)}" fill="{c}"/>'
                   for a, b, c in zip(px, py, fills))


def _draw_mark(m: Mark, sx: _Scale, sy: _Scale) -> str:
    colour, style = m.style.get("color", "black"), m.style
    if m.kind == "line":
        out = _line_element(sx(m.x), sy(m.y), style) if style.get("linestyle", "-") else ""
        return out + (_marker_elements(sx(m.x), sy(m.y), style) if style.get("marker") else "")
    if m.kind == "dots":
        return _marker_elements(sx(m.x), sy(m.y), style, style.get("colors"))
    if m.kind in ("hline", "vline"):
        x, y = ((sx.p0, sx.p1), (float(sy(m.y[0])),) * 2) if m.kind == "hline" else (
            (float(sx(m.x[0])),) * 2, (sy.p0, sy.p1))  # across the axes' box, as clipped
        return _line_element(np.array(x), np.array(y), style)
    if m.kind == "steps":
        edges = sx(m.extra)
        tops = sy(m.y)
        base = float(sy(0.0))
        xs = np.concatenate([[edges[0]], np.repeat(edges[1:-1], 2), [edges[-1]]])
        ys = np.repeat(tops, 2)
        outline = _points(xs, ys).replace(" ", "L")
        path = f"M{_f(edges[0])},{_f(base)}L{outline}L{_f(edges[-1])},{_f(base)}Z"
        return f'<path d="{path}" fill="{colour}" stroke="none"/>'
    if m.kind == "bars":
        left, right = sx(m.x - m.extra / 2), sx(m.x + m.extra / 2)
        top, base = sy(m.y), float(sy(0.0))
        edge = style.get("edgecolor")
        stroke = f' stroke="{edge}" stroke-width="0.8"' if edge else ""
        return "".join(f'<rect x="{_f(a)}" y="{_f(min(t, base))}" width="{_f(max(b - a, 0.3))}" '
                       f'height="{_f(abs(base - t))}" fill="{colour}"{stroke}/>'
                       for a, b, t in zip(left, right, top))
    if m.kind == "band":
        xs, low, high = sx(m.x), sy(m.y), sy(m.extra)
        outline = _points(np.concatenate([xs, xs[::-1]]), np.concatenate([high, low[::-1]]))
        return (f'<polygon points="{outline}" fill="{colour}" fill-opacity="{style.get("alpha", 1.0)}" '
                'stroke="none"/>')
    return _draw_errors(m, sx, sy)


def _draw_errors(m: Mark, sx: _Scale, sy: _Scale) -> str:
    """Error bars (xerr: horizontal, yerr: vertical) with caps, then the marker at each value."""
    style, cap = m.style, float(m.style.get("capsize", 4.0))
    ecolour, width = style.get("ecolor", style.get("color", "black")), _f(style.get("elinewidth", 1.5))
    px, py = sx(m.x), sy(m.y)
    out = []
    paint = f'stroke="{ecolour}" stroke-width="{width}" fill="none"'
    along, scale = (m.x, sx) if m.kind == "xerr" else (m.y, sy)
    ends = _bar_ends(scale, along - m.extra, along + m.extra)
    for i in np.flatnonzero(_finite(px, py) & ~np.isnan(ends).any(axis=1)):
        a, b = ends[i]
        if m.kind == "xerr":
            y = float(py[i])
            caps = "".join(f"M{_f(e)},{_f(y - cap)}V{_f(y + cap)}" for e in (a, b) if abs(e) < _BEYOND)
            out.append(f'<path d="M{_f(a)},{_f(y)}H{_f(b)}{caps}" {paint}/>')
        else:
            x = float(px[i])
            caps = "".join(f"M{_f(x - cap)},{_f(e)}H{_f(x + cap)}" for e in (a, b) if abs(e) < _BEYOND)
            out.append(f'<path d="M{_f(x)},{_f(a)}V{_f(b)}{caps}" {paint}/>')
    out.append(_marker_elements(px, py, {**style, "marker": style.get("marker", "o")}))
    return "".join(out)


_BEYOND = 1e6
"""px: an error bar's end at an infinite value (an infinite std) is drawn this far out, past
the axes that clip it, and without its cap: the bar runs off the chart."""


def _bar_ends(scale: _Scale, low: Array, high: Array) -> Array:
    """(n, 2) pixel ends of error bars from ``low`` to ``high``: an infinite one at
    :data:`_BEYOND` on its side, NaN where the bar's length is unknown (a NaN std: no bar)."""
    ends = np.column_stack([scale(low), scale(high)])
    ends[np.isnan(low) | np.isnan(high)] = np.nan
    return np.where(np.isinf(ends), np.sign(ends) * _BEYOND, ends)


def _draw_colorbar(box: tuple[float, float, float, float], low: float, high: float, label: str) -> str:
    left, top, width, height = box
    stops = "".join(f'<stop offset="{i / (len(VIRIDIS) - 1):.3f}" stop-color="{c}"/>'
                    for i, c in enumerate(VIRIDIS))
    out = [f'<linearGradient id="viridis" x1="0" y1="1" x2="0" y2="0">{stops}</linearGradient>',
           f'<rect x="{_f(left)}" y="{_f(top)}" width="{_f(width)}" height="{_f(height)}" '
           'fill="url(#viridis)" stroke="black" stroke-width="0.8"/>']
    scale = _Scale(low, high, top + height, top, False)
    ticks = linear_ticks(low, high, 6)
    for v in ticks:
        p = float(scale(v))
        out.append(f'<line x1="{_f(left + width)}" y1="{_f(p)}" x2="{_f(left + width + 4)}" y2="{_f(p)}" '
                   'stroke="black" stroke-width="0.8"/>')
        out.append(_text(left + width + 7, p, _tick_text(v), SMALL_PX, "start", baseline="central"))
    room = max((text_width(_tick_text(v), SMALL_PX) for v in ticks), default=0.0)
    out.append(_text(left + width + 12 + room + FONT_PX / 2, top + height / 2, label, rotate=-90.0,
                     baseline="central"))
    return "\n".join(out)
