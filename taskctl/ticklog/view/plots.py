"""Inline SVG charts for the run page: signals over simulated time, and an x/y path.

Plain SVG strings (no scripts, no external resources). Time charts share the timeline's
horizontal axis (:data:`LABEL_W` + :data:`CHART_W`), so a force peak sits under the node
that was running.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

LABEL_W, CHART_W = 280, 840


@dataclass(frozen=True)
class Series:
    """A line: label, colour and (x, y) points; a None y breaks the line."""

    label: str
    colour: str
    points: Sequence[tuple[float, float | None]]
    dashed: bool = False


@dataclass(frozen=True)
class Level:
    """A horizontal threshold line (f_z, the safety limit, h_t, ...)."""

    label: str
    value: float
    colour: str = "#80868b"


@dataclass(frozen=True)
class Marker:
    """A vertical marker at time ``t`` (a fault, a recovery, the safety trip)."""

    t: float
    label: str
    colour: str


@dataclass
class Axis:
    lo: float
    hi: float
    ticks: list[float] = field(default_factory=list)


def nice_step(span: float, target: int = 8) -> float:
    raw = max(span, 1e-9) / target
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)


def axis(values: Sequence[float], target: int = 4, pad: float = 0.08) -> Axis:
    """A padded range over ``values`` with round tick values."""
    finite = [v for v in values if math.isfinite(v)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    span = hi - lo
    lo, hi = lo - pad * span, hi + pad * span
    step = nice_step(hi - lo, target)
    first = math.ceil(lo / step) * step
    ticks = [first + i * step for i in range(int((hi - first) / step) + 1)]
    return Axis(lo, hi, ticks)


def _fmt(v: float) -> str:
    return f"{v:.6g}" if abs(v) >= 1e-9 else "0"


def _polylines(points: Sequence[tuple[float, float | None]], fx: object, fy: object) -> list[str]:
    runs: list[list[str]] = [[]]
    for x, y in points:
        if y is None or not math.isfinite(y):
            if runs[-1]:
                runs.append([])
            continue
        runs[-1].append(f"{fx(x):.1f},{fy(y):.1f}")  # type: ignore[operator]
    return [" ".join(r) for r in runs if r]


def time_chart(title: str, unit: str, series: Sequence[Series], t_max: float, *,
               levels: Sequence[Level] = (), markers: Sequence[Marker] = (), height: int = 170) -> str:
    """Signals over simulated time, with threshold lines and event markers."""
    top, bottom = 10, 26
    width = LABEL_W + CHART_W + 20
    total = max(t_max, 1e-3)
    ys = [y for s in series for _, y in s.points if y is not None] + [lv.value for lv in levels]
    ax = axis(ys)

    def fx(t: float) -> float:
        return LABEL_W + CHART_W * min(max(t, 0.0), total) / total

    def fy(v: float) -> float:
        return top + (height - top - bottom) * (ax.hi - v) / (ax.hi - ax.lo)

    out = [f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
           f'aria-label="{html.escape(title)}">',
           f'<text x="6" y="{top + 12}" font-weight="600">{html.escape(title)}</text>',
           f'<text class="axis" x="6" y="{top + 30}">{html.escape(unit)}</text>']
    for v in ax.ticks:
        out.append(f'<line x1="{LABEL_W}" y1="{fy(v):.1f}" x2="{LABEL_W + CHART_W}" y2="{fy(v):.1f}" stroke="#eef0f2"/>'
                   f'<text class="axis" x="{LABEL_W - 6}" y="{fy(v) + 4:.1f}" text-anchor="end">{_fmt(v)}</text>')
    step = nice_step(total)
    k = 0
    while k * step <= total + 1e-9:
        out.append(f'<text class="axis" x="{fx(k * step):.1f}" y="{height - 8}" text-anchor="middle">{k * step:g}</text>')
        k += 1
    for lv in levels:
        out.append(f'<line x1="{LABEL_W}" y1="{fy(lv.value):.1f}" x2="{LABEL_W + CHART_W}" y2="{fy(lv.value):.1f}" '
                   f'stroke="{lv.colour}" stroke-dasharray="5 4"><title>{html.escape(lv.label)}</title></line>'
                   f'<text class="axis" x="{LABEL_W + CHART_W + 2}" y="{fy(lv.value) - 3:.1f}" text-anchor="end">'
                   f'{html.escape(lv.label)}</text>')
    for m in markers:
        out.append(f'<line class="marker" x1="{fx(m.t):.1f}" y1="{top}" x2="{fx(m.t):.1f}" y2="{height - bottom}" '
                   f'stroke="{m.colour}" stroke-width="2"><title>{html.escape(m.label)}</title></line>')
    for s in series:
        dash = ' stroke-dasharray="4 3"' if s.dashed else ""
        for pts in _polylines(s.points, fx, fy):
            out.append(f'<polyline points="{pts}" fill="none" stroke="{s.colour}" stroke-width="1.5"{dash}>'
                       f"<title>{html.escape(s.label)}</title></polyline>")
    legend_x = LABEL_W + 8
    for s in series:
        out.append(f'<rect x="{legend_x}" y="{top + 2}" width="10" height="3" fill="{s.colour}"/>'
                   f'<text x="{legend_x + 14}" y="{top + 8}">{html.escape(s.label)}</text>')
        legend_x += 24 + 7 * len(s.label)
    out.append(f'<rect x="{LABEL_W}" y="{top}" width="{CHART_W}" height="{height - top - bottom}" fill="none" '
               'stroke="#bdc1c6"/></svg>')
    return "\n".join(out)


def xy_chart(title: str, series: Sequence[Series], *, circles: Sequence[tuple[float, str]] = (),
             size: int = 340) -> str:
    """Paths in a plane (mm about the peg estimate), equal scales, circles about the origin."""
    pad = 34
    vals = [abs(v) for s in series for x, y in s.points if y is not None for v in (x, y)] + [r for r, _ in circles]
    half = max(vals, default=1.0) * 1.1 or 1.0
    ax = axis([-half, half], target=4, pad=0.0)

    def f(v: float, flip: bool = False) -> float:
        frac = (v - ax.lo) / (ax.hi - ax.lo)
        return pad + (size - 2 * pad) * (1 - frac if flip else frac)

    out = [f'<svg class="chart" width="{size + 160}" height="{size}" viewBox="0 0 {size + 160} {size}" role="img" '
           f'aria-label="{html.escape(title)}">',
           f'<text x="{pad}" y="16" font-weight="600">{html.escape(title)}</text>']
    for v in ax.ticks:
        out.append(f'<line x1="{f(v):.1f}" y1="{pad}" x2="{f(v):.1f}" y2="{size - pad}" stroke="#eef0f2"/>'
                   f'<line x1="{pad}" y1="{f(v, True):.1f}" x2="{size - pad}" y2="{f(v, True):.1f}" stroke="#eef0f2"/>'
                   f'<text class="axis" x="{f(v):.1f}" y="{size - pad + 14}" text-anchor="middle">{_fmt(v)}</text>'
                   f'<text class="axis" x="{pad - 4}" y="{f(v, True) + 4:.1f}" text-anchor="end">{_fmt(v)}</text>')
    scale = (size - 2 * pad) / (ax.hi - ax.lo)
    for r, label in circles:
        out.append(f'<circle cx="{f(0):.1f}" cy="{f(0, True):.1f}" r="{max(r * scale, 1.5):.1f}" fill="none" '
                   f'stroke="#2e9e44" stroke-dasharray="3 2"><title>{html.escape(label)}</title></circle>')
    out.append(f'<circle cx="{f(0):.1f}" cy="{f(0, True):.1f}" r="3" fill="#202124"><title>peg estimate</title></circle>')
    for s in series:
        pts = " ".join(f"{f(x):.1f},{f(y, True):.1f}" for x, y in s.points if y is not None)
        if pts:
            out.append(f'<polyline points="{pts}" fill="none" stroke="{s.colour}" stroke-width="1.5">'
                       f"<title>{html.escape(s.label)}</title></polyline>")
    for i, s in enumerate(series):
        out.append(f'<rect x="{size + 4}" y="{pad + 18 * i}" width="10" height="3" fill="{s.colour}"/>'
                   f'<text x="{size + 18}" y="{pad + 18 * i + 5}">{html.escape(s.label)}</text>')
    out.append(f'<rect x="{pad}" y="{pad}" width="{size - 2 * pad}" height="{size - 2 * pad}" fill="none" '
               'stroke="#bdc1c6"/></svg>')
    return "\n".join(out)
