"""A tick log as one self-contained HTML page (inline CSS and SVG, images as data URIs).

No external URL, no script: it opens from a file on a machine without network. Top to
bottom: the outcome card (status, why, seated/meshed, lateral error, peak contact force and
peak wrist reading, recoveries, faults, simulated and wall time); the stage table; the run's
provenance; the tree, drawn once, with each node's final
status; the status timeline with markers for faults, recoveries and a safety trip; under
it, on the same time axis, F_z and the lateral force with the f_z, f_catch and safety
thresholds, and the tool height with the contact height and h_t; the x/y path about the peg
estimate; the Detect frame with its box and the first Align frame; the events; the
blackboard; the stage table.
"""

from __future__ import annotations

import html
import json
import math
from typing import Any

from taskctl.bt.display import STATUS_SYMBOL, guard_answer, legend, printable
from taskctl.ticklog.view.plots import (
    CHART_W,
    LABEL_W,
    Level,
    Marker,
    Series,
    nice_step,
    time_chart,
    xy_chart,
)
from taskctl.ticklog.view.reader import RunLog
from taskctl.ticklog.view.sections import (
    blackboard_html,
    events_html,
    images_html,
    provenance_html,
    stages_html,
)

COLOURS = {
    "RUNNING": "#2f6fdf", "SUCCESS": "#2e9e44", "FAILURE": "#d43c3c",
    "STOPPED": "#e08a1e", "NOT RUN": "#9aa0a6", "INVALID": "#9aa0a6", "INCOMPLETE": "#9aa0a6",
}
EVENT_COLOURS = {"fault": "#e08a1e", "recovery": "#8e44ad", "safety": "#d43c3c"}
KIND_SYMBOL = {"sequence": "→", "selector": "?", "parallel": "⇉", "decorator": "◇", "composite": "□", "leaf": "•"}

_CSS = """
body { font: 14px/1.4 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 24px; color: #202124; }
h1 { font-size: 20px; margin: 0 0 4px 0; } h2 { font-size: 16px; margin: 24px 0 8px 0; }
.meta { color: #5f6368; } .badge { display: inline-block; padding: 1px 8px; border-radius: 10px;
  color: #fff; font-weight: 600; font-size: 12px; }
ul.tree, ul.tree ul { list-style: none; margin: 0; padding-left: 20px; }
ul.tree { padding-left: 0; } ul.tree li { margin: 2px 0; }
.sym { display: inline-block; width: 16px; color: #5f6368; } .ntype { color: #80868b; font-size: 12px; }
.fb { color: #5f6368; font-size: 12px; margin-left: 6px; }
table { border-collapse: collapse; } th, td { padding: 3px 10px; text-align: left; border-bottom: 1px solid #e0e0e0;
  vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; } td.val { font: 12px ui-monospace, monospace;
  max-width: 640px; overflow-wrap: anywhere; }
.bar { height: 10px; background: #2f6fdf; display: inline-block; vertical-align: middle; }
svg text { font: 12px system-ui, sans-serif; fill: #202124; } svg .axis { fill: #5f6368; }
svg g.row:hover rect.bg { fill: #f1f3f4; } svg.chart { display: block; margin-top: 6px; }
.legend span { margin-right: 14px; } .legend i { display: inline-block; width: 12px; height: 12px;
  margin-right: 4px; vertical-align: -1px; }
.card { border: 2px solid; border-radius: 8px; margin: 0 0 12px 0; padding: 0 16px 10px 16px; max-width: 1100px; }
.card .band { height: 10px; margin: 0 -16px 8px -16px; border-radius: 6px 6px 0 0; }
.card .status { font-size: 24px; font-weight: 700; } .card .reason { font-size: 15px; margin: 2px 0 6px 0; }
.card dl.facts { display: flex; flex-wrap: wrap; margin: 4px 0 0 0; } .card dl.facts div { margin: 0 22px 4px 0; }
.card dt { color: #5f6368; font-size: 12px; } .card dd { margin: 0; font-weight: 600; font-variant-numeric: tabular-nums; }
.frames figure { display: inline-block; margin: 0 16px 8px 0; } figcaption { color: #5f6368; font-size: 12px; }
"""


def badge(status: str, *, guard: bool = False) -> str:
    """A status badge; a guard's SUCCESS / FAILURE is its answer, ``yes`` / ``no``, in grey."""
    answer = guard_answer(status) if guard else None
    if answer:
        return f'<span class="badge" style="background:#9aa0a6">{answer}</span>'
    return (f'<span class="badge" style="background:{COLOURS.get(status, "#9aa0a6")}">'
            f'{STATUS_SYMBOL.get(status, "")} {html.escape(status)}</span>')


def _tree_html(log: RunLog, d: dict[str, Any]) -> str:
    hist = log.history(d["path"])
    fb = next((c.get("feedback") for c in reversed(hist) if c.get("feedback")), "")
    node_type = d.get("node_type", d.get("type", ""))
    params = d.get("params") or {}
    title = ", ".join(f"{k}={json.dumps(v)}" for k, v in params.items()) if isinstance(params, dict) else ""
    s = (f'<li title="{html.escape(title)}"><span class="sym">{KIND_SYMBOL.get(d.get("kind", "leaf"), "•")}</span>'
         f'{html.escape(d["name"])} ' + (f'<span class="ntype">{html.escape(str(node_type))}</span> '
                                         if node_type and node_type != d["name"] else "")
         + badge(log.final_status(d["path"]), guard=d.get("guard") is True)
         + (f'<span class="fb">{html.escape(str(fb))}</span>' if fb else ""))
    children = d.get("children", [])
    if children:
        s += "<ul>" + "".join(_tree_html(log, c) for c in children) + "</ul>"
    return s + "</li>"


def markers(log: RunLog) -> list[Marker]:
    """Faults, recoveries and the safety trip, as markers for the timeline and the charts."""
    return [Marker(float(e["t"]), f"t={float(e['t']):.3f} {e['event']}: {e.get('message', '')}",
                   EVENT_COLOURS[e["event"]]) for e in log.events if e["event"] in EVENT_COLOURS]


def _timeline_svg(log: RunLog) -> str:
    nodes = list(log.nodes())
    total = max(log.sim_time, 1e-3)
    row_h, top, bottom = 22, 8, 34
    height = top + row_h * len(nodes) + bottom
    width = LABEL_W + CHART_W + 20

    def x(t: float) -> float:
        return LABEL_W + CHART_W * min(max(t, 0.0), total) / total

    out = [f'<svg width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
           f'aria-label="status timeline">']
    step = nice_step(total)
    k = 0
    while k * step <= total + 1e-9:
        tx = x(k * step)
        out.append(f'<line x1="{tx:.1f}" y1="{top}" x2="{tx:.1f}" y2="{height - bottom + 4}" stroke="#e8eaed"/>')
        out.append(f'<text class="axis" x="{tx:.1f}" y="{height - bottom + 18}" text-anchor="middle">'
                   f"{k * step:g}</text>")
        k += 1
    out.append(f'<text class="axis" x="{LABEL_W + CHART_W / 2}" y="{height - 4}" text-anchor="middle">'
               "simulated time (s)</text>")
    for i, (depth, d) in enumerate(nodes):
        out += _timeline_row(log, d, depth, top + i * row_h, row_h, width, x, total)
    for m in markers(log):
        out.append(f'<line class="marker" x1="{x(m.t):.1f}" y1="{top}" x2="{x(m.t):.1f}" y2="{height - bottom + 4}" '
                   f'stroke="{m.colour}" stroke-width="2"><title>{html.escape(m.label)}</title></line>')
    out.append(f'<line x1="{LABEL_W}" y1="{height - bottom + 4}" x2="{LABEL_W + CHART_W}" '
               f'y2="{height - bottom + 4}" stroke="#5f6368"/>')
    out.append("</svg>")
    return "\n".join(out)


def _timeline_row(log: RunLog, d: dict[str, Any], depth: int, y: float, row_h: int, width: int,
                  x: Any, total: float) -> list[str]:
    out = [f'<g class="row"><rect class="bg" x="0" y="{y}" width="{width}" height="{row_h}" fill="none"/>',
           f'<text x="{6 + 14 * depth}" y="{y + row_h * 0.68:.1f}">'
           f"{html.escape(KIND_SYMBOL.get(d.get('kind', 'leaf'), '•') + ' ' + d['name'])}</text>"]
    hist = log.history(d["path"])
    for j, c in enumerate(hist):
        status = str(c["status"])
        if status == "INVALID":
            continue
        t0 = float(c["t"])
        t1 = float(hist[j + 1]["t"]) if j + 1 < len(hist) else total
        x0, x1 = x(t0), max(x(t1), x(t0) + 3.0)
        h = row_h - 6 if status == "RUNNING" else (row_h - 6) / 2
        yy = y + (row_h - h) / 2
        answer = guard_answer(status) if d.get("guard") is True else None  # a guard's answer, in grey
        tip = f"{d['name']}: {answer or status} {t0:.3f}–{t1:.3f} s" + (
            f" — {c['feedback']}" if c.get("feedback") else "")
        out.append(f'<rect x="{x0:.1f}" y="{yy:.1f}" width="{x1 - x0:.1f}" height="{h:.1f}" rx="2" '
                   f'fill="{"#9aa0a6" if answer else COLOURS[status]}"><title>{html.escape(tip)}</title></rect>')
    out.append("</g>")
    return out


def _param(log: RunLog, node_type: str, key: str) -> float | None:
    """The first value of parameter ``key`` on a node of ``node_type`` (SI), if any."""
    for _, d in log.nodes():
        v = (d.get("params") or {}).get(key) if d.get("node_type") == node_type else None
        if isinstance(v, int | float):
            return float(v)
    return None


def _channel(log: RunLog, name: str, index: int, scale: float = 1.0) -> list[tuple[float, float | None]]:
    out: list[tuple[float, float | None]] = []
    for s in log.samples:
        v = s.get(name)
        out.append((float(s["t"]), float(v[index]) * scale if isinstance(v, list) and len(v) > index else None))
    return out


def _lateral(log: RunLog) -> list[tuple[float, float | None]]:
    out: list[tuple[float, float | None]] = []
    for s in log.samples:
        w = s.get("wrench")
        out.append((float(s["t"]), math.hypot(w[0], w[1]) if isinstance(w, list) and len(w) >= 2 else None))
    return out


def charts_html(log: RunLog) -> str:
    """The force and height charts under the timeline, and the x/y path, or a note without samples."""
    if not log.samples:
        return "<p class=meta>No sensor channels in this log (written without samples).</p>"
    total, marks = max(log.sim_time, 1e-3), markers(log)
    levels = []
    for label, v, colour in (("f_z", _param(log, "ApproachUntilForce", "f_z"), "#2f6fdf"),
                             ("f_catch", _param(log, "Align", "f_catch"), "#8e44ad")):
        if v is not None:
            levels.append(Level(f"{label} {v:g} N", v, colour))
    safety = (log.header.get("config") or {}).get("safety") or {}
    if safety.get("enabled", False) and isinstance(safety.get("force_limit"), int | float):
        levels.append(Level(f"safety {safety['force_limit']:g} N", float(safety["force_limit"]), "#d43c3c"))
    force = time_chart("Contact force", "N (+ = pushed up)",
                       [Series("F_z", "#202124", _channel(log, "wrench", 2)),
                        Series("lateral |F_xy|", "#e08a1e", _lateral(log))], total, levels=levels, markers=marks)
    parts = [force]
    if any(v is not None for _, v in _channel(log, "tcp", 2)):
        parts += [_height_chart(log, total, marks), _path_chart(log)]
    return "\n".join(parts)


def _height_chart(log: RunLog, total: float, marks: list[Marker], window: float = 0.015) -> str:
    """Tool height near the peg: within ``window`` m of the contact height (all of it without one)."""
    bb = log.blackboard()
    contact = bb.get("/approach/contact_height")
    top = bb.get("/approach/peg_top_z", contact)
    levels = []
    points = _channel(log, "tcp", 2, 1e3)
    title = "Tool height"
    if isinstance(contact, int | float):
        levels.append(Level(f"contact {contact * 1e3:.2f} mm", contact * 1e3, "#2f6fdf"))
        lo, hi = (contact - window) * 1e3, (contact + window) * 1e3
        points = [(t, v if v is not None and lo <= v <= hi else None) for t, v in points]
        title = f"Tool height within {window * 1e3:g} mm of the contact"
    h_t = _param(log, "LowerTo", "h_t")
    if isinstance(top, int | float) and h_t is not None:
        levels.append(Level(f"h_t: {h_t * 1e3:g} mm below the peg top", (top - h_t) * 1e3, "#2e9e44"))
    return time_chart(title, "mm (tcp z in W)", [Series("tcp z", "#202124", points)], total,
                      levels=levels, markers=marks)


def _path_chart(log: RunLog, near: float = 0.003) -> str:
    """The tool's x/y relative to the peg estimate of the moment (mm), within ``near`` m of it."""
    pts = [(-o[0] * 1e3, -o[1] * 1e3) for s in log.samples
           if isinstance(o := s.get("peg_offset"), list) and math.hypot(o[0], o[1]) < near]
    if not pts:
        return f"<p class=meta>The tool never came within {near * 1e3:g} mm of a peg estimate.</p>"
    return xy_chart("x/y path over the peg (tool minus peg estimate)", [Series("tool (mm)", "#2f6fdf", pts)],
                    circles=[(0.15, "0.15 mm: the bore's radial play")])


def outcome_card(log: RunLog) -> str:
    """The outcome at a glance, first on the page: status, why, what was achieved (seated,
    meshed, lateral error), the forces (physical contact and the wrist's reading, told apart),
    recoveries, faults, simulated and wall time (the summary's figures, from the log's end line)."""
    end = log.end
    status = str(end["status"]) if end is not None else "INCOMPLETE"
    colour = COLOURS.get(status, "#9aa0a6")
    facts = outcome_facts(log)
    rows = "".join(f"<div><dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd></div>" for k, v in facts)
    why = html.escape(outcome_reason(log))
    return (f'<section id="outcome" class="card" style="border-color:{colour}">'
            f'<div class="band" style="background:{colour}"></div>'
            f'<div class="status" style="color:{colour}">{STATUS_SYMBOL.get(status, "")} {html.escape(status)}</div>'
            + (f'<div class="reason">{why}</div>' if why else "")
            + f'<dl class="facts">{rows}</dl></section>')


def _yes(v: Any) -> str:
    return "-" if v is None else "yes" if v else "no"


def outcome_reason(log: RunLog) -> str:
    """Why the run ended as it did ("" on success), or what is known of an incomplete log."""
    end = log.end
    if end is None:
        return "the log has no end line (the run did not finish writing it)" + (
            f"; its last line was cut off ({log.torn} bytes)" if log.torn else "")
    return str(end.get("reason") or "")


def outcome_facts(log: RunLog) -> list[tuple[str, str]]:
    """(label, value) pairs of the outcome card, shared by the page and ``taskctl view``."""
    end = log.end or {}
    got = end.get("outcome") or {}
    res = got.get("result") or {}
    out: list[tuple[str, str]] = []
    if got:
        lat = res.get("lateral_error_mm")
        out += [("seated", _yes(res.get("seated"))), ("meshed", _yes(res.get("meshed"))),
                ("lateral error", "-" if lat is None else f"{float(lat):.3f} mm")]
        contact, wrist = got.get("peak_contact_force_n"), got.get("peak_force_n")
        out += [("peak contact force", "-" if contact is None else f"{float(contact):.1f} N"),
                ("peak wrist reading", "-" if wrist is None else f"{float(wrist):.1f} N")]
        out.append(("recoveries", str(int(got.get("recoveries", 0)))))
        faults, fired = list(got.get("faults") or []), len(got.get("fault_events") or [])
        out.append(("faults", (", ".join(map(str, faults)) + f" ({fired} event{'s' if fired != 1 else ''})")
                    if faults else "none"))
    if end:
        out.append(("simulated", f"{float(end['sim_time']):.2f} s"))
        wall = got.get("wall_time_s", end.get("wall_time"))
        if wall is not None:
            out.append(("wall", f"{float(wall):.1f} s"))
    seed = log.header.get("seed")
    if seed is not None:
        out.append(("seed", str(seed)))
    return out


def outcome_title(log: RunLog) -> str:
    """The page title: the outcome, not the root node's name."""
    end = log.end
    if end is None:
        return "INCOMPLETE run"
    res = (end.get("outcome") or {}).get("result") or {}
    bits = [str(end["status"])]
    if res.get("seated") is not None:
        bits.append(("seated" if res.get("seated") else "not seated")
                    + (", meshed" if res.get("meshed") else ", not meshed"))
        if res.get("lateral_error_mm") is not None:
            bits.append(f"lateral error {float(res['lateral_error_mm']):.3f} mm")
    if end.get("reason"):
        bits.append(str(end["reason"]))
    return " · ".join(bits)


def render_html(log: RunLog) -> str:
    """The whole page as one string (inline CSS and SVG, no external resources)."""
    name = log.tree["name"]
    end = log.end
    meta = f"tree {html.escape(name)}"
    if end is not None:
        meta += f" · {int(end.get('ticks', 0))} ticks"
    swatches = "".join(f'<span><i style="background:{COLOURS[s]}"></i>{s.lower()}</span>'
                       for s in ("RUNNING", "SUCCESS", "FAILURE"))
    swatches += "".join(f'<span><i style="background:{c}"></i>{k}</span>' for k, c in EVENT_COLOURS.items())
    return printable(f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>{html.escape(outcome_title(log))} · taskctl run</title>
<style>{_CSS}</style></head>
<body>
{outcome_card(log)}
<div class="meta">{meta} · {html.escape(log.path.name)}</div>
<h2>Stages</h2>
{stages_html(log)}
{provenance_html(log)}
<h2>Tree (final status)</h2>
<div class="meta">{html.escape(legend())}</div>
<ul class="tree">{_tree_html(log, log.tree)}</ul>
<h2>Timeline</h2>
<div class="legend meta">{swatches}<span>tall bar: running; short bar: finished with that status</span></div>
{_timeline_svg(log)}
{charts_html(log)}
<h2>Frames</h2>
{images_html(log)}
<h2>Events</h2>
{events_html(log)}
<h2>Blackboard</h2>
{blackboard_html(log)}
</body></html>
""")
