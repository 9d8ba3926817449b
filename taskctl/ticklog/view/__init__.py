"""Views of a tick log: parse it (:mod:`.log`), as text (:mod:`.text`), as one HTML page
(:mod:`.html`), live in a terminal (:mod:`.follow`) and as an MCAP recording (:mod:`.mcap`)."""

from __future__ import annotations

from pathlib import Path

from taskctl.core.io import atomic_write_text
from taskctl.ticklog.view.html import render_html
from taskctl.ticklog.view.reader import STATUSES, LogReader, RunLog, load_log
from taskctl.ticklog.view.text import summary_text


def write_html(log: RunLog | str | Path, html_path: str | Path) -> Path:
    """Render a tick log (parsed, or its path) to ``html_path``, atomically; returns the path."""
    return atomic_write_text(html_path, render_html(log if isinstance(log, RunLog) else load_log(log)))


__all__ = ["STATUSES", "LogReader", "RunLog", "load_log", "render_html", "summary_text", "write_html"]
