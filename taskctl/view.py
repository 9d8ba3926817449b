"""Read a tick log (:mod:`taskctl.treelog`) and render it as one self-contained HTML page.

The page has no external URL: CSS and SVG are inline, so it opens from a file on a machine
without network. It shows the run's outcome, the tree with each node's final status, a
timeline (one row per node, a bar per status over simulated seconds) and the stage table.
"""

from __future__ import annotations

import functools
import html
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskctl.errors import DatasetError
from taskctl.io import atomic_write_text
from taskctl.treelog import stage_table

STATUSES = ("INVALID", "RUNNING", "SUCCESS", "FAILURE")
COLOURS = {
    "RUNNING": "#2f6fdf", "SUCCESS": "#2e9e44", "FAILURE": "#d43c3c",
    "STOPPED": "#e08a1e", "NOT RUN": "#9aa0a6", "INVALID": "#9aa0a6",
}
KIND_SYMBOL = {"sequence": "→", "selector": "?", "parallel": "⇉", "decorator": "◇",
               "composite": "□", "leaf": "•"}


@dataclass
class RunLog:
    """A parsed tick log: the start line, the status changes in order, the end line (if any)."""

    path: Path
    header: dict[str, Any]
    changes: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None

    @property
    def tree(self) -> dict[str, Any]:
        return self.header["tree"]  # type: ignore[no-any-return]

    def nodes(self) -> Iterator[tuple[int, dict[str, Any]]]:
        """(depth, node dict) in tree order."""

        def walk(d: dict[str, Any], depth: int) -> Iterator[tuple[int, dict[str, Any]]]:
            yield depth, d
            for c in d.get("children", []):
                yield from walk(c, depth + 1)

        return walk(self.tree, 0)

    @property
    def sim_time(self) -> float:
        if self.end is not None:
            return float(self.end["sim_time"])
        return max((float(c["t"]) for c in self.changes), default=0.0)

    def history(self, path: str) -> list[dict[str, Any]]:
        """The node's status-change lines, in order."""
        return self._by_path.get(path, [])

    @functools.cached_property
    def _by_path(self) -> dict[str, list[dict[str, Any]]]:
        out: dict[str, list[dict[str, Any]]] = {}
        for c in self.changes:
            out.setdefault(c["path"], []).append(c)
        return out

    def final_status(self, path: str) -> str:
        """The node's outcome: its last status other than INVALID (a parent's reset to INVALID
        hides nothing), ``STOPPED`` if that was RUNNING (halted, or pre-empted by a timeout or
        a parent), ``NOT RUN`` if it never ran."""
        hist = self.history(path)
        ran = [str(c["status"]) for c in hist if c["status"] != "INVALID"]
        if not ran:
            return "NOT RUN"
        return "STOPPED" if ran[-1] == "RUNNING" and hist[-1]["status"] == "INVALID" else ran[-1]


def _fail(path: Path, where: str, msg: str) -> DatasetError:
    return DatasetError(f"{path}: {where}: {msg}; expected a tick log written by `taskctl run --log FILE`")


def load_log(path: str | Path) -> RunLog:
    """Parse and check a tick log; any problem is one-line :class:`DatasetError`."""
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: file not found; pass a tick log written by `taskctl run --log FILE`")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{p}: cannot read ({type(exc).__name__})") from None
    records: list[tuple[int, Any]] = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append((i, json.loads(line)))
        except json.JSONDecodeError as exc:
            raise _fail(p, f"line {i}", f"not JSON ({exc.msg} at column {exc.colno})") from None
    if not records:
        raise _fail(p, "line 1", "the file is empty")
    n, first = records[0]
    if not (isinstance(first, dict) and first.get("event") == "start" and isinstance(first.get("tree"), dict)):
        raise _fail(p, f"line {n}", 'the first line must be the start line {"event": "start", "tree": {...}}')
    _check_tree(p, first["tree"])
    log = RunLog(path=p, header=first)
    for n, rec in records[1:]:
        if not isinstance(rec, dict):
            raise _fail(p, f"line {n}", f"expected a JSON object, got {type(rec).__name__}")
        event = rec.get("event")
        if event == "end":
            for k in ("status", "sim_time", "stages"):
                if k not in rec:
                    raise _fail(p, f"line {n}", f"the end line lacks {k!r}")
            if not isinstance(rec["stages"], list):
                raise _fail(p, f"line {n}", "'stages' must be a list")
            log.end = rec
        elif event is None:
            t, status, node_path = rec.get("t"), rec.get("status"), rec.get("path")
            if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
                raise _fail(p, f"line {n}", f"'t' must be a number of seconds, got {t!r}")
            if status not in STATUSES:
                raise _fail(p, f"line {n}", f"'status' must be one of {', '.join(STATUSES)}, got {status!r}")
            if not isinstance(node_path, str):
                raise _fail(p, f"line {n}", f"'path' must be a string, got {node_path!r}")
            log.changes.append(rec)
        else:
            raise _fail(p, f"line {n}", f"unknown event {event!r}; allowed: start (first line), end, or none")
    return log


def _check_tree(p: Path, d: Any) -> None:
    if not isinstance(d, dict) or not isinstance(d.get("name"), str) or not isinstance(d.get("path"), str):
        raise _fail(p, "line 1", "'tree' must be nested {name, path, kind, children} objects")
    for c in d.get("children", []):
        _check_tree(p, c)


# -- text ----------------------------------------------------------------------------------


def summary_text(log: RunLog) -> str:
    """The outcome, the tree with final statuses, and the stage table, as plain text."""
    end = log.end
    head = (f"{log.tree['name']}: {end['status']}" + (f" ({end['reason']})" if end.get("reason") else "")
            + f" after {float(end['sim_time']):.3f} s simulated, {int(end.get('ticks', 0))} ticks"
            if end is not None else f"{log.tree['name']}: incomplete log (no end line)")
    lines = [head]
    for depth, d in log.nodes():
        lines.append(f"{'    ' * depth}{KIND_SYMBOL.get(d.get('kind', 'leaf'), '•')} {d['name']} "
                     f"[{log.final_status(d['path'])}]")
    if end is not None and end["stages"]:
        lines += ["", stage_table(end["stages"])]
    return "\n".join(lines)


# -- HTML ----------------------------------------------------------------------------------

_CSS = """
body { font: 14px/1.4 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 24px; color: #202124; }
h1 { font-size: 20px; margin: 0 0 4px 0; } h2 { font-size: 16px; margin: 24px 0 8px 0; }
.meta { color: #5f6368; } .badge { display: inline-block; padding: 1px 8px; border-radius: 10px;
  color: #fff; font-weight: 600; font-size: 12px; }
ul.tree, ul.tree ul { list-style: none; margin: 0; padding-left: 20px; }
ul.tree { padding-left: 0; } ul.tree li { margin: 2px 0; }
.sym { display: inline-block; width: 16px; color: #5f6368; } .ntype { color: #80868b; font-size: 12px; }
.fb { color: #5f6368; font-size: 12px; margin-left: 6px; }
table { border-collapse: collapse; } th, td { padding: 3px 10px; text-align: left; border-bottom: 1px solid #e0e0e0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.bar { height: 10px; background: #2f6fdf; display: inline-block; vertical-align: middle; }
svg text { font: 12px system-ui, sans-serif; fill: #202124; } svg .axis { fill: #5f6368; }
svg g.row:hover rect.bg { fill: #f1f3f4; }
.legend span { margin-right: 14px; } .legend i { display: inline-block; width: 12px; height: 12px;
  margin-right: 4px; vertical-align: -1px; }
"""


def _badge(status: str) -> str:
    return f'<span class="badge" style="background:{COLOURS.get(status, "#9aa0a6")}">{html.escape(status)}</span>'


def _nice_step(span: float, target: int = 8) -> float:
    raw = max(span, 1e-9) / target
    mag = 10 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)


def _tree_html(log: RunLog, d: dict[str, Any]) -> str:
    hist = log.history(d["path"])
    fb = next((c.get("feedback") for c in reversed(hist) if c.get("feedback")), "")
    node_type = d.get("node_type", d.get("type", ""))
    params = d.get("params") or {}
    title = ", ".join(f"{k}={json.dumps(v)}" for k, v in params.items()) if isinstance(params, dict) else ""
    s = (f'<li title="{html.escape(title)}"><span class="sym">{KIND_SYMBOL.get(d.get("kind", "leaf"), "•")}</span>'
         f'{html.escape(d["name"])} ' + (f'<span class="ntype">{html.escape(str(node_type))}</span> '
                                         if node_type and node_type != d["name"] else "")
         + _badge(log.final_status(d["path"]))
         + (f'<span class="fb">{html.escape(str(fb))}</span>' if fb else ""))
    children = d.get("children", [])
    if children:
        s += "<ul>" + "".join(_tree_html(log, c) for c in children) + "</ul>"
    return s + "</li>"


def _timeline_svg(log: RunLog) -> str:
    nodes = list(log.nodes())
    total = max(log.sim_time, 1e-3)
    label_w, chart_w, row_h, top, bottom = 280, 840, 22, 8, 34
    height = top + row_h * len(nodes) + bottom
    width = label_w + chart_w + 20

    def x(t: float) -> float:
        return label_w + chart_w * min(max(t, 0.0), total) / total

    out = [f'<svg width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
           f'aria-label="status timeline">']
    step = _nice_step(total)
    k = 0
    while k * step <= total + 1e-9:
        tx = x(k * step)
        out.append(f'<line x1="{tx:.1f}" y1="{top}" x2="{tx:.1f}" y2="{height - bottom + 4}" stroke="#e8eaed"/>')
        out.append(f'<text class="axis" x="{tx:.1f}" y="{height - bottom + 18}" text-anchor="middle">'
                   f"{k * step:g}</text>")
        k += 1
    out.append(f'<text class="axis" x="{label_w + chart_w / 2}" y="{height - 4}" text-anchor="middle">'
               "simulated time (s)</text>")
    for i, (depth, d) in enumerate(nodes):
        y = top + i * row_h
        out.append(f'<g class="row"><rect class="bg" x="0" y="{y}" width="{width}" height="{row_h}" fill="none"/>')
        out.append(f'<text x="{6 + 14 * depth}" y="{y + row_h * 0.68:.1f}">'
                   f"{html.escape(KIND_SYMBOL.get(d.get('kind', 'leaf'), '•') + ' ' + d['name'])}</text>")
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
            tip = f"{d['name']}: {status} {t0:.3f}–{t1:.3f} s" + (f" — {c['feedback']}" if c.get("feedback") else "")
            out.append(f'<rect x="{x0:.1f}" y="{yy:.1f}" width="{x1 - x0:.1f}" height="{h:.1f}" rx="2" '
                       f'fill="{COLOURS[status]}"><title>{html.escape(tip)}</title></rect>')
        out.append("</g>")
    out.append(f'<line x1="{label_w}" y1="{height - bottom + 4}" x2="{label_w + chart_w}" '
               f'y2="{height - bottom + 4}" stroke="#5f6368"/>')
    out.append("</svg>")
    return "\n".join(out)


def _stages_html(log: RunLog) -> str:
    if log.end is None or not log.end["stages"]:
        return "<p class=meta>No stage records (the log has no end line).</p>"
    stages = log.end["stages"]
    longest = max((float(s.get("sim_time_s", 0.0)) for s in stages), default=0.0) or 1.0
    rows = []
    for s in stages:
        sim = float(s.get("sim_time_s", 0.0))

        def cell(v: Any) -> str:
            return "-" if v is None else f"{float(v):.3f}"

        rows.append(f"<tr><td>{html.escape(str(s.get('name')))}</td><td>{_badge(str(s.get('status')))}</td>"
                    f'<td class="num">{sim:.3f}</td><td class="num">{cell(s.get("start_s"))}</td>'
                    f'<td class="num">{cell(s.get("end_s"))}</td>'
                    f'<td><span class="bar" style="width:{240 * sim / longest:.0f}px"></span></td></tr>')
    total = sum(float(s.get("sim_time_s", 0.0)) for s in stages)
    rows.append(f'<tr><th>total</th><th></th><th class="num">{total:.3f}</th><th></th><th></th><th></th></tr>')
    return ("<table><tr><th>stage</th><th>status</th><th>sim s (running)</th><th>start s</th><th>end s</th>"
            "<th></th></tr>" + "".join(rows) + "</table>")


def render_html(log: RunLog) -> str:
    """The whole page as one string (inline CSS and SVG, no external resources)."""
    name = log.tree["name"]
    end = log.end
    if end is not None:
        outcome = _badge(str(end["status"])) + (f" {html.escape(str(end['reason']))}" if end.get("reason") else "")
        meta = (f"{float(end['sim_time']):.3f} s simulated · {float(end.get('wall_time', 0.0)):.2f} s wall · "
                f"{int(end.get('ticks', 0))} ticks")
    else:
        outcome, meta = _badge("INCOMPLETE"), "the log has no end line (the run did not finish writing it)"
    seed = log.header.get("seed")
    meta += f" · seed {html.escape(str(seed))}" if seed is not None else ""
    legend = "".join(f'<span><i style="background:{COLOURS[s]}"></i>{s.lower()}</span>'
                     for s in ("RUNNING", "SUCCESS", "FAILURE"))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>taskctl run: {html.escape(name)}</title>
<style>{_CSS}</style></head>
<body>
<h1>{html.escape(name)} {outcome}</h1>
<div class="meta">{meta} · {html.escape(log.path.name)}</div>
<h2>Tree (final status)</h2>
<ul class="tree">{_tree_html(log, log.tree)}</ul>
<h2>Timeline</h2>
<div class="legend meta">{legend}<span>tall bar: running; short bar: finished with that status</span></div>
{_timeline_svg(log)}
<h2>Stages</h2>
{_stages_html(log)}
</body></html>
"""


def write_html(log: RunLog | str | Path, html_path: str | Path) -> Path:
    """Render a tick log (parsed, or its path) to ``html_path``, atomically; returns the path."""
    return atomic_write_text(html_path, render_html(log if isinstance(log, RunLog) else load_log(log)))
