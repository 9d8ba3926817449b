"""Read a tick log (:mod:`taskctl.treelog`) into a :class:`RunLog`, whole or as it grows.

Lines are split on ``\\n`` only (a message may hold U+2028 or other characters that
``str.splitlines`` would split on). A last line without its ``\\n`` that is not JSON is a
torn write (the run was killed while writing it, or is writing it now): the log reads as
incomplete, never as an error. Anything else malformed is one-line :class:`DatasetError`
naming the file and the line.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskctl.display import word
from taskctl.errors import DatasetError
from taskctl.io import MAX_LOG_BYTES, load_json, read_bounded

STATUSES = ("INVALID", "RUNNING", "SUCCESS", "FAILURE")
#: Event lines a log may hold besides start and end; anything else is refused.
EVENTS = ("sample", "fault", "recovery", "safety", "image", "action")


@dataclass
class RunLog:
    """A parsed tick log: the start line, status changes, samples, events, the end line (if any).

    ``torn``: bytes of a last line that was cut off mid-write (0 if none).
    """

    path: Path
    header: dict[str, Any]
    changes: list[dict[str, Any]] = field(default_factory=list)
    samples: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)  # fault, recovery, safety, image, action
    end: dict[str, Any] | None = None
    torn: int = 0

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
        times = [float(c["t"]) for c in (*self.changes, *self.samples, *self.events)]
        return max(times, default=0.0)

    def of_kind(self, kind: str) -> list[dict[str, Any]]:
        """The event lines of one kind (``fault``, ``image``, ...), in order."""
        return [e for e in self.events if e["event"] == kind]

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
            return word("INVALID")
        return word("INVALID", was_running=True) if ran[-1] == "RUNNING" and hist[-1]["status"] == "INVALID" else ran[-1]

    def blackboard(self) -> dict[str, Any]:
        """The blackboard at the end: the start line's values with every logged change applied."""
        bb = dict(self.header.get("blackboard") or {})
        for rec in (*self.changes, *([self.end] if self.end else [])):
            for k, v in (rec.get("blackboard") or {}).items():
                if v is None:
                    bb.pop(k, None)
                else:
                    bb[k] = v
        return bb

    def blackboard_writes(self) -> list[tuple[float, str, Any]]:
        """(t, key, value) of every logged blackboard change, in order (the end line's at the end)."""
        out = []
        for rec in (*self.changes, *([self.end] if self.end else [])):
            t = float(rec.get("t", rec.get("sim_time", 0.0)))
            out += [(t, k, v) for k, v in (rec.get("blackboard") or {}).items()]
        return out


def _fail(path: Path, where: str, msg: str) -> DatasetError:
    return DatasetError(f"{path}: {where}: {msg}; expected a tick log written by `taskctl run --log FILE`")


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


class LogReader:
    """Parses a tick log line by line; :meth:`feed` takes more text as the file grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.log: RunLog | None = None
        self.line_no = 0
        self._rest = ""  # an unfinished last line

    def feed(self, text: str, *, final: bool) -> None:
        """Parse the complete lines of ``self._rest + text``; with ``final``, the last one too
        (a torn last line then marks the log incomplete)."""
        lines = (self._rest + text).split("\n")
        self._rest = lines.pop()
        for line in lines:
            self.line_no += 1
            self._line(line, torn_ok=False)
        if final and self._rest:
            self.line_no += 1
            rest, self._rest = self._rest, ""
            self._line(rest, torn_ok=True)

    def _line(self, line: str, torn_ok: bool) -> None:
        if not line.strip():
            return
        n = self.line_no
        try:
            rec = load_json(line)
        except json.JSONDecodeError as exc:
            if torn_ok and self.log is not None:
                self.log.torn = len(line.encode("utf-8", "surrogateescape"))
                return
            raise _fail(self.path, f"line {n}", f"not JSON ({exc.msg} at column {exc.colno})") from None
        if self.log is None:
            if not (isinstance(rec, dict) and rec.get("event") == "start" and isinstance(rec.get("tree"), dict)):
                raise _fail(self.path, f"line {n}",
                            'the first line must be the start line {"event": "start", "tree": {...}}')
            _check_tree(self.path, rec["tree"])
            self.log = RunLog(path=self.path, header=rec)
            return
        self._record(self.log, n, rec)

    def _record(self, log: RunLog, n: int, rec: Any) -> None:
        p = self.path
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
            return
        t = rec.get("t")
        if not _number(t):
            raise _fail(p, f"line {n}", f"'t' must be a number of seconds, got {t!r}")
        if event is None:
            status, node_path = rec.get("status"), rec.get("path")
            if status not in STATUSES:
                raise _fail(p, f"line {n}", f"'status' must be one of {', '.join(STATUSES)}, got {status!r}")
            if not isinstance(node_path, str):
                raise _fail(p, f"line {n}", f"'path' must be a string, got {node_path!r}")
            log.changes.append(rec)
            log.__dict__.pop("_by_path", None)
        elif event == "sample":
            log.samples.append(rec)
        elif event in EVENTS:
            log.events.append(rec)
        else:
            raise _fail(p, f"line {n}", f"unknown event {event!r}; allowed: start (first line), end, "
                        f"{', '.join(EVENTS)}, or none (a status line)")

    def result(self) -> RunLog:
        if self.log is None:
            raise _fail(self.path, "line 1", "the file is empty")
        return self.log


def _read_text(p: Path) -> str:
    if not p.is_file():
        raise DatasetError(f"{p}: {'not a regular file' if p.exists() else 'file not found'}; "
                           "pass a tick log written by `taskctl run --log FILE`")
    try:
        return read_bounded(p, MAX_LOG_BYTES, "tick log", DatasetError).decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{p}: cannot read ({type(exc).__name__})") from None


def load_log(path: str | Path) -> RunLog:
    """Parse and check a whole tick log; any problem is one-line :class:`DatasetError`."""
    p = Path(path)
    reader = LogReader(p)
    reader.feed(_read_text(p), final=True)
    return reader.result()


def _check_tree(p: Path, d: Any) -> None:
    if not isinstance(d, dict) or not isinstance(d.get("name"), str) or not isinstance(d.get("path"), str):
        raise _fail(p, "line 1", "'tree' must be nested {name, path, kind, children} objects")
    for c in d.get("children", []):
        _check_tree(p, c)
