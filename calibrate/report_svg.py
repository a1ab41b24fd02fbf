"""A small SVG chart kit for the report: axes with readable ticks, lines, points, bars, dashed
marks, labels and a legend, written as SVG text the browser draws (no plotting library: a chart
costs milliseconds, where matplotlib's import alone took a second on a loaded machine).

A :class:`Panel` is one set of axes at an offset inside a figure; :func:`figure` joins panels
into one ``<svg>`` document.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from xml.sax.saxutils import escape

FONT = "font-family='system-ui,sans-serif'"
PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]


def colors(names) -> dict[str, str]:
    return {n: PALETTE[i % len(PALETTE)] for i, n in enumerate(names)}


def nice_ticks(lo: float, hi: float, n: int = 5, integer: bool = False) -> list[float]:
    """About ``n`` ticks over ``[lo, hi]`` at a step of 1, 2 or 5 x 10^k (at least 1 if ``integer``)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / max(n, 1)
    e = 10.0 ** math.floor(math.log10(raw))
    step = next(m * e for m in (1.0, 2.0, 5.0, 10.0) if m * e >= raw * (1 - 1e-9))
    if integer:
        step = max(1.0, round(step))
    first = math.ceil(lo / step - 1e-9) * step
    out, v = [], first
    while v <= hi + 1e-9 * step:
        out.append(0.0 if abs(v) < 1e-12 * step else v)
        v += step
    return out


def log_ticks(lo: float, hi: float) -> list[float]:
    """Ticks of a log axis: the powers of ten in range, with 2 and 5 times them when there are few."""
    k0, k1 = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    mult = (1.0,) if k1 - k0 > 3 else (1.0, 2.0, 5.0)
    return [m * 10.0 ** k for k in range(k0, k1 + 1) for m in mult if lo <= m * 10.0 ** k <= hi] or [lo, hi]


def tick_label(v: float) -> str:
    """A plain number (no exponent notation), as short as it stays exact to 4 digits."""
    return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.0f}"


@dataclass
class Panel:
    """Axes of ``w`` x ``h`` px at ``(x0, y0)`` in the figure, with data limits and scale."""

    x0: float
    y0: float
    w: float
    h: float
    xlim: tuple[float, float] = (0.0, 1.0)
    ylim: tuple[float, float] = (0.0, 1.0)
    ylog: bool = False
    yflip: bool = False  # y grows downwards (image coordinates)
    items: list[str] = field(default_factory=list)

    def X(self, x: float) -> float:
        lo, hi = self.xlim
        return self.x0 + (x - lo) / ((hi - lo) or 1.0) * self.w

    def Y(self, y: float) -> float:
        lo, hi = self.ylim
        if self.ylog:
            y, lo, hi = (math.log10(max(v, 1e-300)) for v in (y, lo, hi))
        f = (y - lo) / ((hi - lo) or 1.0)
        return self.y0 + (f if self.yflip else 1.0 - f) * self.h

    def axes(self, xlabel: str = "", ylabel: str = "", title: str = "", integer_x: bool = False,
             xticks: list[tuple[float, str]] | None = None) -> None:
        """Frame, grid, ticks and labels."""
        it = self.items
        yt = log_ticks(*self.ylim) if self.ylog else nice_ticks(*sorted(self.ylim))
        xt = xticks if xticks is not None else [(v, tick_label(v)) for v in nice_ticks(*self.xlim, integer=integer_x)]
        for v in yt:
            y = self.Y(v)
            it.append(f"<line x1='{self.x0:.1f}' y1='{y:.1f}' x2='{self.x0 + self.w:.1f}' y2='{y:.1f}' "
                      "stroke='#ddd' stroke-width='0.7'/>")
            it.append(f"<text x='{self.x0 - 5:.1f}' y='{y + 4:.1f}' text-anchor='end' font-size='11' {FONT}>"
                      f"{tick_label(v)}</text>")
        for v, label in xt:
            x = self.X(v)
            it.append(f"<line x1='{x:.1f}' y1='{self.y0:.1f}' x2='{x:.1f}' y2='{self.y0 + self.h:.1f}' "
                      "stroke='#eee' stroke-width='0.7'/>")
            it.append(f"<text x='{x:.1f}' y='{self.y0 + self.h + 15:.1f}' text-anchor='middle' font-size='11' "
                      f"{FONT}>{escape(label)}</text>")
        it.append(f"<rect x='{self.x0:.1f}' y='{self.y0:.1f}' width='{self.w:.1f}' height='{self.h:.1f}' "
                  "fill='none' stroke='#444' stroke-width='0.8'/>")
        if xlabel:
            it.append(f"<text x='{self.x0 + self.w / 2:.1f}' y='{self.y0 + self.h + 32:.1f}' text-anchor='middle' "
                      f"font-size='12' {FONT}>{escape(xlabel)}</text>")
        if ylabel:
            x, y = self.x0 - 48, self.y0 + self.h / 2
            it.append(f"<text x='{x:.1f}' y='{y:.1f}' text-anchor='middle' font-size='12' {FONT} "
                      f"transform='rotate(-90 {x:.1f} {y:.1f})'>{escape(ylabel)}</text>")
        if title:
            it.append(f"<text x='{self.x0 + self.w / 2:.1f}' y='{self.y0 - 8:.1f}' text-anchor='middle' "
                      f"font-size='12' {FONT}>{escape(title)}</text>")

    def line(self, xs, ys, color: str, width: float = 1.0, dash: str = "") -> None:
        pts = " ".join(f"{self.X(x):.1f},{self.Y(y):.1f}" for x, y in zip(xs, ys))
        if pts:
            d = f" stroke-dasharray='{dash}'" if dash else ""
            self.items.append(f"<polyline points='{pts}' fill='none' stroke='{color}' stroke-width='{width}'{d}/>")

    def points(self, xs, ys, color: str, r: float = 2.5, hollow: bool = False, opacity: float = 1.0) -> None:
        style = (f"fill='none' stroke='{color}' stroke-width='1.5'" if hollow else
                 f"fill='{color}'" + (f" fill-opacity='{opacity}'" if opacity < 1 else ""))
        self.items.append(f"<g {style}>" + "".join(f"<circle cx='{self.X(x):.1f}' cy='{self.Y(y):.1f}' r='{r}'/>"
                                                    for x, y in zip(xs, ys)) + "</g>")

    def squares(self, xs, ys, color: str, size: float = 8.0) -> None:
        self.items.append("".join(f"<rect x='{self.X(x) - size / 2:.1f}' y='{self.Y(y) - size / 2:.1f}' "
                                  f"width='{size}' height='{size}' fill='{color}'/>" for x, y in zip(xs, ys)))

    def vline(self, x: float, color: str = "#999", dash: str = "4 3") -> None:
        self.items.append(f"<line x1='{self.X(x):.1f}' y1='{self.y0:.1f}' x2='{self.X(x):.1f}' "
                          f"y2='{self.y0 + self.h:.1f}' stroke='{color}' stroke-width='0.8' "
                          f"stroke-dasharray='{dash}'/>")

    def bar(self, x: float, width: float, y: float, color: str) -> None:
        x0, x1 = self.X(x - width / 2), self.X(x + width / 2)
        y0, y1 = self.Y(self.ylim[0]), self.Y(y)
        self.items.append(f"<rect x='{x0:.1f}' y='{min(y0, y1):.1f}' width='{x1 - x0:.1f}' "
                          f"height='{abs(y1 - y0):.1f}' fill='{color}'/>")

    def text(self, x: float, y: float, s: str, size: int = 10) -> None:
        self.items.append(f"<text x='{self.X(x) + 3:.1f}' y='{self.Y(y) - 3:.1f}' font-size='{size}' {FONT}>"
                          f"{escape(s)}</text>")

    def legend(self, entries: list[tuple[str, str]]) -> None:
        """``(label, color)`` entries at the top right inside the axes."""
        for k, (label, color) in enumerate(entries):
            y = self.y0 + 14 + 15 * k
            x = self.x0 + self.w - 10
            self.items.append(f"<rect x='{x - 10:.1f}' y='{y - 8:.1f}' width='10' height='10' fill='{color}'/>"
                              f"<text x='{x - 14:.1f}' y='{y + 1:.1f}' text-anchor='end' font-size='11' {FONT}>"
                              f"{escape(label)}</text>")


def figure(width: float, height: float, panels: list[Panel]) -> str:
    """One SVG document of ``width`` x ``height`` px holding ``panels``."""
    body = "".join("".join(p.items) for p in panels)
    return (f"<svg xmlns='http://www.w3.org/2000/svg' width='{width:.0f}' height='{height:.0f}' "
            f"viewBox='0 0 {width:.0f} {height:.0f}'><rect width='100%' height='100%' fill='white'/>{body}</svg>")


def span(values, pad: float = 0.05, floor: float | None = None) -> tuple[float, float]:
    """Limits around ``values`` with ``pad`` of their range on each side (``floor``: the low limit)."""
    vals = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return (0.0, 1.0)
    lo, hi = min(vals), max(vals)
    d = (hi - lo) or max(abs(hi), 1.0)
    lo, hi = lo - pad * d, hi + pad * d
    return (floor if floor is not None else lo, hi)
