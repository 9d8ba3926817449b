"""The table and image sections of the run page: provenance, frames, events, blackboard, stages."""

from __future__ import annotations

import html
import json
from typing import Any

from taskctl.ticklog.view.reader import RunLog
from taskctl.ticklog.writer import stage_status


def _badge(status: str) -> str:
    from_colour = {"RUNNING": "#2f6fdf", "SUCCESS": "#2e9e44", "FAILURE": "#d43c3c", "STOPPED": "#e08a1e"}
    return (f'<span class="badge" style="background:{from_colour.get(status, "#9aa0a6")}">'
            f"{html.escape(status)}</span>")


def _short(v: Any) -> Any:
    """Floats to 6 significant digits (the log keeps them whole)."""
    if isinstance(v, float):
        return float(f"{v:.6g}")
    if isinstance(v, list):
        return [_short(x) for x in v]
    if isinstance(v, dict):
        return {k: _short(x) for k, x in v.items()}
    return v


def _value(v: Any, limit: int = 240) -> str:
    text = json.dumps(_short(v), ensure_ascii=False)
    return html.escape(text if len(text) <= limit else text[: limit - 3] + "...")


def provenance_html(log: RunLog) -> str:
    """What ran: config and its sha256, overrides and the nodes they hit, method, models, world, code."""
    prov = log.header.get("provenance")
    if not isinstance(prov, dict):
        return ""
    rows = []
    cfg = prov.get("config") or {}
    if cfg:
        rows.append(("config", f"{cfg.get('path')} (sha256 {str(cfg.get('sha256', ''))[:16]}…)"))
    for o in prov.get("overrides") or []:
        hit = ", ".join(o.get("nodes") or []) or o.get("target", "")
        rows.append(("--set", f"{o.get('override')} → {hit}"))
    for m in prov.get("methods") or []:
        rows.append(("method", f"{m.get('path')}: {m.get('method')}"))
    for m in prov.get("models") or []:
        rows.append(("model", f"{m.get('folder')} (weights sha256 {str(m.get('sha256', ''))[:16]}…)"))
    world = prov.get("world")
    if world:
        rows.append(("world", json.dumps(world, ensure_ascii=False)))
    for name, fault in (prov.get("faults") or {}).items():
        if isinstance(fault, dict):  # the fault config as the run applied it (SI)
            rows.append(("fault", f"{name}: {json.dumps(fault, ensure_ascii=False)}"))
    code = prov.get("code") or {}
    rows.append(("code", f"taskctl {code.get('version')}" + (f", commit {code['commit'][:12]}" if code.get("commit")
                                                             else "") + (" (modified)" if code.get("dirty") else "")))
    body = "".join(f'<tr class="prov"><th>{html.escape(k)}</th><td class=val>{html.escape(str(v))}</td></tr>' for k, v in rows)
    return f"<h2>Provenance</h2><table>{body}</table>"


def _frame(img: dict[str, Any]) -> str:
    scale = float(img.get("scale", 1.0))
    w, h = round(float(img.get("width", 0)) * scale), round(float(img.get("height", 0)) * scale)
    box = ""
    det = img.get("detection")
    caption = f"{img.get('node')} at t={float(img['t']):.3f} s"
    if isinstance(det, dict) and isinstance(det.get("box"), list) and len(det["box"]) == 4:
        x0, y0, x1, y1 = (float(v) * scale for v in det["box"])
        box = (f'<rect x="{x0:.1f}" y="{y0:.1f}" width="{x1 - x0:.1f}" height="{y1 - y0:.1f}" fill="none" '
               f'stroke="#ffd400" stroke-width="2"/>')
        caption += f", detection confidence {float(det.get('confidence', 0.0)):.2f}"
    elif "detection" in img:
        caption += ", no detection"
    data = html.escape(str(img.get("jpeg", "")))
    return (f'<figure><svg width="{2 * w}" height="{2 * h}" viewBox="0 0 {w} {h}" role="img" '
            f'aria-label="{html.escape(caption)}"><image href="data:image/jpeg;base64,{data}" x="0" y="0" '
            f'width="{w}" height="{h}"/>{box}</svg><figcaption>{html.escape(caption)}</figcaption></figure>')


def images_html(log: RunLog) -> str:
    """The last frame Detect used (with its box) and the first frame of the first Align."""
    images = log.of_kind("image")
    detect = [i for i in images if i.get("detection") is not None or "detect" in str(i.get("node", "")).lower()]
    align = [i for i in images if i not in detect]
    chosen = ([detect[-1]] if detect else []) + ([align[0]] if align else [])
    if not chosen:
        return "<p class=meta>No camera frames in this log.</p>"
    return '<div class="frames">' + "".join(_frame(i) for i in chosen) + "</div>"


def events_html(log: RunLog) -> str:
    """Faults injected, recoveries taken and a safety trip, in time order."""
    rows = [e for e in log.events if e["event"] in ("fault", "recovery", "safety")]
    if not rows:
        return "<p class=meta>No faults, recoveries or safety stops.</p>"
    body = "".join(f'<tr class="ev"><td class="num">{float(e["t"]):.3f}</td><td>{html.escape(e["event"])}</td>'
                   f'<td class=val>{html.escape(str(e.get("message", "")))}</td></tr>' for e in rows)
    return f'<table><tr class="ev"><th>t (s)</th><th>event</th><th>what</th></tr>{body}</table>'


def blackboard_html(log: RunLog) -> str:
    """Every key: its final value, how often and when it was last written."""
    writes: dict[str, list[float]] = {}
    for t, k, _ in log.blackboard_writes():
        writes.setdefault(k, []).append(t)
    final = log.blackboard()
    keys = sorted(set(final) | set(writes))
    if not keys:
        return "<p class=meta>The blackboard stayed empty.</p>"
    body = "".join(
        f'<tr class="bb"><td>{html.escape(k)}</td><td class=val>{_value(final.get(k))}</td>'
        f'<td class="num">{len(writes.get(k, []))}</td>'
        f'<td class="num">{(f"{writes[k][-1]:.3f}" if writes.get(k) else "start")}</td></tr>' for k in keys)
    return ('<table><tr class="bb"><th>key</th><th>final value (SI)</th><th>writes</th><th>last write (s)</th></tr>'
            f"{body}</table>")


def stages_html(log: RunLog) -> str:
    if log.end is None or not log.end["stages"]:
        return "<p class=meta>No stage records (the log has no end line).</p>"
    stages = log.end["stages"]
    longest = max((float(s.get("sim_time_s", 0.0)) for s in stages), default=0.0) or 1.0
    rows = []

    def cell(v: Any) -> str:
        return "-" if v is None else f"{float(v):.3f}"

    for s in stages:
        sim = float(s.get("sim_time_s", 0.0))
        rows.append(f"<tr><td>{html.escape(str(s.get('name')))}</td><td>{_badge(stage_status(str(s.get('status'))))}</td>"
                    f'<td class="num">{sim:.3f}</td><td class="num">{cell(s.get("start_s"))}</td>'
                    f'<td class="num">{cell(s.get("end_s"))}</td>'
                    f'<td><span class="bar" style="width:{240 * sim / longest:.0f}px"></span></td></tr>')
    total = sum(float(s.get("sim_time_s", 0.0)) for s in stages)
    rows.append(f'<tr><th>total</th><th></th><th class="num">{total:.3f}</th><th></th><th></th><th></th></tr>')
    return ("<table><tr><th>stage</th><th>status</th><th>sim s (running)</th><th>start s</th><th>end s</th>"
            "<th></th></tr>" + "".join(rows) + "</table>")
