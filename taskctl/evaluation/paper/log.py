"""The resumable trial log ``DIR/trials.jsonl``: a header line (the arguments), then one record a line.

A record is appended and flushed as soon as its run finishes, so a killed evaluation loses at
most the line it was writing; a rerun with the same header skips what is recorded.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

from taskctl.errors import ConfigError
from taskctl.io import atomic_write_text

#: (kind, method, perturbation key, index): what identifies a run in the log.
RecordKey = tuple[str, str, str, int]


def record_key(rec: Mapping[str, Any]) -> RecordKey:
    """The key of a task or of its record."""
    return (rec["kind"], rec["method"], rec["perturb"], int(rec["index"]))


def open_log(path: Path, header: dict[str, Any], fresh: bool) -> dict[RecordKey, dict[str, Any]]:
    """Records already in ``path`` (its header must equal ``header``); start the file when new or ``fresh``.

    A torn last line (a run killed while writing) is dropped from the file.
    """

    line0 = json.dumps({"header": header}, sort_keys=True) + "\n"
    if fresh or not path.exists():
        atomic_write_text(path, line0)
        return {}
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    try:
        old = json.loads(lines[0])["header"] if lines else None
    except (json.JSONDecodeError, KeyError, TypeError):
        old = None
    if old is None:
        raise ConfigError(f"{path}: not a trial log of `taskctl eval paper` (no header line); pass --fresh to start over")
    if old != header:
        diff = sorted(k for k in set(old) | set(header) if old.get(k) != header.get(k))
        raise ConfigError(f"{path} was written with other arguments ({', '.join(f'{k}: {old.get(k)!r} now {header.get(k)!r}' for k in diff)}); "
                          "rerun with the same arguments to resume, use another --out, or pass --fresh to discard it")
    done: dict[RecordKey, dict[str, Any]] = {}
    good = [lines[0]]
    for ln in lines[1:]:
        try:
            rec = json.loads(ln)
            done[record_key(rec)] = rec
            good.append(ln if ln.endswith("\n") else ln + "\n")
        except (json.JSONDecodeError, KeyError, TypeError):
            break  # torn write: this and anything after it is rerun
    if len(good) != len(lines) or not lines[-1].endswith("\n"):
        atomic_write_text(path, "".join(good))
    return done


def append_record(log: IO[str], rec: Mapping[str, Any]) -> None:
    """Append one record to the open log and flush it at once."""
    log.write(json.dumps(rec, sort_keys=True) + "\n")
    log.flush()
