"""A dependency-free SVG line plot with error bars, for the experiment reports (no matplotlib needed)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from html import escape

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
MARKERS = ("circle", "square", "triangle", "diamond")


def _marker(shape: str, x: float, y: float, colour: str, r: float = 3.5) -> str:
    """The SVG element of one point of the given shape, centred on (x, y)."""
    if shape == "circle":
        return f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r - 0.5:g}" fill="{colour}"/>'
    if shape == "square":
        return f'<rect x="{x - r:.1f}" y="{y - r:.1f}" width="{2 * r:g}" height="{2 * r:g}" fill="{colour}"/>'
    corners = {"triangle": ((0, -1.2), (1.1, 0.9), (-1.1, 0.9)), "diamond": ((0, -1.3), (1.3, 0), (0, 1.3), (-1.3, 0))}
    if shape not in corners:
        raise ValueError(f"unknown marker {shape!r}; choose one of {', '.join(MARKERS)}")
    pts = " ".join(f"{x + r * dx:.1f},{y + r * dy:.1f}" for dx, dy in corners[shape])
    return f'<polygon points="{pts}" fill="{colour}"/>'


@dataclass
class Series:
    label: str
    x: list[float]
    y: list[float]
    lo: list[float] = field(default_factory=list)  # error bar ends (empty: none)
    hi: list[float] = field(default_factory=list)
    dashed: bool = False
    colour: int | None = None  # index into COLOURS (default: the series' own index)
    marker: str = "circle"  # one of MARKERS: the point's shape, e.g. to tell seeds of one colour apart


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values (1, 2 or 5 times a power of ten apart) covering [lo, hi]."""
    raw = (hi - lo) / max(n, 1) or 1.0
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return [k * step for k in range(math.ceil(lo / step), math.floor(hi / step) + 1)]


def line_plot(series: list[Series], *, title: str, xlabel: str, ylabel: str, ymin: float = 0.0, ymax: float = 1.0,
              xmax: float | None = None, hlines: tuple[tuple[float, str], ...] = (),
              yfmt=lambda v: f"{100 * v:.0f} %", xfmt=lambda v: f"{v / 1e6:g}M", width: int = 720, height: int = 420) -> str:
    """The SVG text of one plot: a line per series (points with their error bars) and labelled horizontal lines."""
    left, right, top, bottom = 64, 180, 36, 48
    xs = [x for s in series for x in s.x] or [0.0, 1.0]
    x0, x1 = 0.0, xmax or max(xs) * 1.04 or 1.0
    px = lambda x: left + (x - x0) / (x1 - x0) * (width - left - right)  # noqa: E731
    py = lambda y: top + (ymax - y) / (ymax - ymin) * (height - top - bottom)  # noqa: E731
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
           f'font-size="12"><rect width="100%" height="100%" fill="white"/>',
           f'<text x="{width / 2 - right / 2:.0f}" y="20" text-anchor="middle" font-size="14">{escape(title)}</text>']
    for i in range(6):  # grid and axis labels
        y = ymin + i * (ymax - ymin) / 5
        out.append(f'<line x1="{left}" x2="{width - right}" y1="{py(y):.1f}" y2="{py(y):.1f}" stroke="#e5e5e5"/>'
                   f'<text x="{left - 6}" y="{py(y) + 4:.1f}" text-anchor="end">{escape(yfmt(y))}</text>')
    for x in nice_ticks(x0, x1):
        out.append(f'<text x="{px(x):.1f}" y="{height - bottom + 18}" text-anchor="middle">{escape(xfmt(x))}</text>')
    out.append(f'<rect x="{left}" y="{top}" width="{width - left - right}" height="{height - top - bottom}" '
               'fill="none" stroke="#444"/>')
    out.append(f'<text x="{(left + width - right) / 2:.0f}" y="{height - 10}" text-anchor="middle">{escape(xlabel)}</text>'
               f'<text transform="translate(16 {(top + height - bottom) / 2:.0f}) rotate(-90)" '
               f'text-anchor="middle">{escape(ylabel)}</text>')
    for y, label in hlines:
        out.append(f'<line x1="{left}" x2="{width - right}" y1="{py(y):.1f}" y2="{py(y):.1f}" stroke="#888" '
                   f'stroke-dasharray="2 3"/><text x="{width - right - 4}" y="{py(y) - 4:.1f}" text-anchor="end" '
                   f'fill="#666">{escape(label)}</text>')
    for k, s in enumerate(series):
        c = COLOURS[(k if s.colour is None else s.colour) % len(COLOURS)]
        pts = sorted(zip(s.x, s.y, s.lo or s.y, s.hi or s.y))
        dash = ' stroke-dasharray="6 3"' if s.dashed else ""
        if len(pts) > 1:
            path = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y, _, _ in pts)
            out.append(f'<polyline points="{path}" fill="none" stroke="{c}" stroke-width="2"{dash}/>')
        for x, y, lo, hi in pts:
            if s.lo:
                out.append(f'<line x1="{px(x):.1f}" x2="{px(x):.1f}" y1="{py(lo):.1f}" y2="{py(hi):.1f}" stroke="{c}"/>')
            out.append(_marker(s.marker, px(x), py(y), c))
        ly = top + 16 + 18 * k
        out.append(f'<line x1="{width - right + 12}" x2="{width - right + 36}" y1="{ly - 4}" y2="{ly - 4}" stroke="{c}" '
                   f'stroke-width="2"{dash}/>{_marker(s.marker, width - right + 24, ly - 4, c)}'
                   f'<text x="{width - right + 42}" y="{ly}">{escape(s.label)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"
