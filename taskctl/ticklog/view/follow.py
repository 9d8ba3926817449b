"""``taskctl view LOG --follow``: the tree and the latest channels in a terminal, as the log grows.

The runner writes ``<log>.tmp`` until the run ends and then renames it to ``<log>``; this
follows whichever exists (the open file survives the rename) and stops at the end line, or
when no end line came within ``timeout`` seconds. On a terminal each refresh redraws the
screen, cut to the terminal's size, and a running timeout counts down; elsewhere (a pipe, a
test) a frame is printed at each status change only.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from taskctl.bt.display import TreeRow, printable, tree_lines
from taskctl.core.errors import ConfigError, DatasetError
from taskctl.core.io import open_regular
from taskctl.ticklog.view.reader import LogReader, RunLog
from taskctl.ticklog.view.text import headline, tree_rows

CLEAR = "\x1b[H\x1b[2J"
#: The longest --timeout: 30 days.
MAX_TIMEOUT_S = 30 * 86400.0


def channels_text(log: RunLog) -> str:
    """The latest sample in words: forces, tool position, gripper, offset to the peg estimate."""
    if not log.samples:
        return "channels: none yet"
    s = log.samples[-1]
    parts = [f"t={float(s['t']):.3f}"]
    w = s.get("wrench")
    if isinstance(w, list) and len(w) >= 3:
        parts.append(f"F_z {w[2]:+.2f} N, |F_xy| {math.hypot(w[0], w[1]):.2f} N")
    p = s.get("tcp")
    if isinstance(p, list) and len(p) >= 3:
        parts.append(f"tcp [{p[0] * 1e3:.1f}, {p[1] * 1e3:.1f}, {p[2] * 1e3:.1f}] mm")
    g = s.get("gripper")
    if isinstance(g, list) and g:
        parts.append(f"gripper {g[0] * 1e3:.1f} mm")
    o = s.get("peg_offset")
    if isinstance(o, list) and len(o) == 2:
        parts.append(f"peg offset ({o[0] * 1e3:+.2f}, {o[1] * 1e3:+.2f}) mm")
    return "channels: " + " · ".join(parts)


def live_rows(log: RunLog) -> list[TreeRow]:
    """The tree rows with a moving countdown: a RUNNING timeout says how much of its budget is
    left at the log's latest time (its logged feedback is from the tick it started)."""
    rows = tree_rows(log)
    if log.end is not None:
        return rows
    now = log.sim_time
    out = []
    for row, (_, d) in zip(rows, log.nodes(), strict=True):
        params = d.get("params") or {}
        if row.status == "RUNNING" and d.get("node_type") == "timeout" and isinstance(params.get("seconds"), int | float):
            hist = log.history(d["path"])
            started = next((float(c["t"]) for c in reversed(hist) if c.get("status") == "RUNNING"), now)
            left = max(0.0, float(params["seconds"]) - (now - started))
            row = dataclasses.replace(row, feedback=f"{left:.1f} s of {float(params['seconds']):g} s left")
        out.append(row)
    return out


def fit(lines: list[str], columns: int, rows: int) -> list[str]:
    """``lines`` cut to a terminal of ``columns`` x ``rows``: each line at most ``columns - 1``
    characters, and at most ``rows - 1`` lines (the last says how many were left out)."""
    width = max(columns - 1, 10)
    cut = [ln if len(ln) <= width else ln[: width - 1] + "…" for ln in lines]
    height = max(rows - 1, 3)
    if len(cut) <= height:
        return cut
    more = f"… {len(cut) - height + 1} more lines (a taller terminal shows them)"
    return [*cut[: height - 1], more if len(more) <= width else more[: width - 1] + "…"]


def frame_text(log: RunLog, events: int = 5, size: tuple[int, int] | None = None) -> str:
    """One screen: the headline, the tree with current statuses (collapsed to what ran), the
    channels, the last events; cut to ``size`` (columns, rows) when given."""
    lines = [headline(log) if log.end is not None else f"{log.tree['name']}: running, t={log.sim_time:.3f} s",
             *tree_lines(live_rows(log), collapse=size is not None), channels_text(log)]
    recent = [e for e in log.events if e["event"] in ("fault", "recovery", "safety")][-events:]
    lines += [f"  t={float(e['t']):.3f} {e['event']}: {e.get('message', '')}" for e in recent]
    if size is not None:
        lines = fit(lines, *size)
    return printable("\n".join(lines))


def _open(path: Path, deadline: float, sleep: Callable[[float], None], interval: float) -> Any:
    tmp = path.with_name(path.name + ".tmp")
    while True:
        for p in (path, tmp):
            try:
                return open_regular(p, None, "tick log", DatasetError)  # never a FIFO's blocking open
            except DatasetError:
                if p.exists() or p.is_symlink():
                    raise
                continue
        if time.monotonic() >= deadline:
            raise DatasetError(f"{path}: no tick log (nor {tmp.name}) appeared; start `taskctl run --log {path}`")
        sleep(interval)


def _still_there(f: Any, path: Path) -> None:
    """Refuse to wait on a log that was deleted (no link left: nothing will ever append) or
    truncated under the reader (the lines read so far are no longer the file's)."""
    st = os.fstat(f.fileno())
    if st.st_nlink == 0:
        raise DatasetError(f"{path}: the tick log was deleted (or replaced) while followed; nothing more will come")
    if st.st_size < f.tell():
        raise DatasetError(f"{path}: the tick log was truncated while followed (now {st.st_size} bytes, "
                           f"{f.tell()} read); follow it again from the start")


def follow(path: str | Path, out: TextIO, *, interval: float = 0.5, timeout: float = 3600.0,
           tty: bool = False, sleep: Callable[[float], None] = time.sleep) -> RunLog:
    """Show the log at ``path`` as it grows until its end line (or ``timeout`` s without one)."""
    p = Path(path)
    if not (math.isfinite(timeout) and 0 < timeout <= MAX_TIMEOUT_S):
        raise ConfigError(f"--timeout {timeout}: must be a number of seconds in (0, {MAX_TIMEOUT_S:g}]")
    deadline = time.monotonic() + timeout
    reader = LogReader(p)
    shown = (-1, -1)
    with _open(p, deadline, sleep, interval) as f:
        while True:
            chunk = f.read()
            reader.feed(chunk.decode("utf-8", "surrogateescape"), final=False)
            log = reader.log
            if log is not None:
                state = (len(log.changes), len(log.events)) if not tty else (len(log.samples), len(log.changes))
                if state != shown or log.end is not None:
                    shown = state
                    size = tuple(shutil.get_terminal_size((100, 40))) if tty else None
                    out.write((CLEAR if tty else "\n") + frame_text(log, size=size) + "\n")  # type: ignore[arg-type]
                    out.flush()
                if log.end is not None:
                    return log
            if time.monotonic() >= deadline:
                reader.feed("", final=True)
                return reader.result()
            if not chunk:
                _still_there(f, p)
                sleep(interval)
