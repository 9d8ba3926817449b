"""Read a tick log (:mod:`taskctl.ticklog.writer`) into a :class:`RunLog`, whole or as it grows.

Lines are split on ``\\n`` only (a message may hold U+2028 or other characters that
``str.splitlines`` would split on). A last line without its ``\\n`` that is not JSON is a
torn write (the run was killed while writing it, or is writing it now): the log reads as
incomplete, never as an error. A malformed first line (the start line, which holds the
tree) is one-line :class:`DatasetError` naming the file; any later line that is not a
record of the expected form (not JSON, not an object, an unknown event, a value of the
wrong type) is skipped and counted (:attr:`RunLog.skipped`), so ``view``, ``--html`` and
``--mcap`` show what the rest of the log holds.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskctl.bt.display import word
from taskctl.core.errors import DatasetError
from taskctl.core.io import MAX_LOG_BYTES, load_json, read_bounded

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
    skipped: list[tuple[int, str]] = field(default_factory=list)  # (line number, why) of lines not read

    def skipped_text(self) -> str:
        """One line naming the lines that were skipped ("" if none)."""
        if not self.skipped:
            return ""
        whys: dict[str, list[int]] = {}
        for n, why in self.skipped:
            whys.setdefault(why, []).append(n)
        parts = [f"{why} (line{'s' if len(ns) > 1 else ''} {', '.join(map(str, ns[:5]))}{', ...' if len(ns) > 5 else ''})"
                 for why, ns in whys.items()]
        return f"{self.path}: {len(self.skipped)} line(s) could not be read and were skipped: " + "; ".join(parts)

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
            if self.log is not None:
                self.log.skipped.append((n, f"not JSON ({exc.msg})"))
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
        why = _problem(rec)
        if why:
            log.skipped.append((n, why))
            return
        event = rec.get("event")
        if event == "end":
            log.end = rec
        elif event is None:
            log.changes.append(rec)
            log.__dict__.pop("_by_path", None)
        elif event == "sample":
            log.samples.append(rec)
        else:
            log.events.append(rec)

    def result(self) -> RunLog:
        if self.log is None:
            raise _fail(self.path, "line 1", "the file is empty")
        return self.log


def _str(v: Any, optional: bool = True) -> bool:
    return isinstance(v, str) or (optional and v is None)


def _numbers(v: Any) -> bool:
    """A channel's value: null, or a list of numbers (a NaN logged as null)."""
    return v is None or (isinstance(v, list) and all(x is None or _number(x) for x in v))


def _opt_number(v: Any) -> bool:
    return v is None or _number(v)


def _problem(rec: Any) -> str:
    """Why a line after the start line is no record a reader can use ("" if it is one)."""
    if not isinstance(rec, dict):
        return f"not a JSON object ({type(rec).__name__})"
    event = rec.get("event")
    if event == "end":
        if not (_str(rec.get("status"), False) and _number(rec.get("sim_time")) and isinstance(rec.get("stages"), list)):
            return "an end line without status, sim_time and stages of the right types"
        for st in rec["stages"]:
            if not (isinstance(st, dict) and _str(st.get("name"), False) and _str(st.get("status"), False)
                    and _number(st.get("sim_time_s")) and _opt_number(st.get("start_s"))
                    and _opt_number(st.get("end_s"))):
                return "an end line whose stages are not {name, status, sim_time_s, start_s, end_s}"
        if not (_str(rec.get("reason")) and _opt_number(rec.get("wall_time"))
                and _opt_number(rec.get("ticks")) and isinstance(rec.get("blackboard") or {}, dict)):
            return "an end line with a reason, wall_time, ticks or blackboard of the wrong type"
        return ""
    if not _number(rec.get("t")):
        return "no number of seconds 't'"
    if event is None:
        if rec.get("status") not in STATUSES:
            return f"a status line whose status is not one of {', '.join(STATUSES)}"
        if not (_str(rec.get("path"), False) and _str(rec.get("node")) and _str(rec.get("type"))
                and _str(rec.get("feedback")) and isinstance(rec.get("blackboard") or {}, dict)
                and _opt_number(rec.get("tick"))):
            return "a status line with a path, node, type, feedback, tick or blackboard of the wrong type"
        return ""
    if event == "sample":
        ok = all(_numbers(v) for k, v in rec.items() if k not in ("event", "t"))
        return "" if ok else "a sample whose channels are not lists of numbers"
    if event == "image":
        ok = (_str(rec.get("jpeg"), False) and _str(rec.get("node")) and _str(rec.get("path"))
              and all(_opt_number(rec.get(k)) for k in ("width", "height", "scale"))
              and (rec.get("detection") is None or (isinstance(rec["detection"], dict)
                                                    and _numbers(rec["detection"].get("box"))
                                                    and _opt_number(rec["detection"].get("confidence")))))
        return "" if ok else "an image line with fields of the wrong type"
    if event == "action":
        ok = _numbers(rec.get("value")) and _str(rec.get("node")) and _str(rec.get("path"))
        return "" if ok else "an action line whose value is not a list of numbers"
    if event in EVENTS:
        return "" if _str(rec.get("message")) else f"a {event} line whose message is not text"
    return f"an unknown event {str(event)[:40]!r}"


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
