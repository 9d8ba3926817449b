"""The resumable trial log ``DIR/trials.jsonl``: a header line (the arguments), then one record a line.

A record is appended and flushed as soon as its run finishes, so a killed evaluation loses at
most the line it was writing; a rerun with the same header skips what is recorded.

Every record carries the run's identity, ``run`` (a hash of the header), and ``check`` (a
hash of the run's identity and the record itself). On resume each line is validated against
the record schema (:func:`problem`); a torn, malformed, foreign (another run's ``run``),
stale (written before records carried an identity) or edited (``check`` no longer matches)
line is reported with its line number and rerun, the lines after it kept: the file is
rewritten without it, so nothing bad is ever mixed into the results.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from taskctl.core.errors import ConfigError, shown
from taskctl.core.io import atomic_write_text, json_text

#: (kind, method, perturbation key, index): what identifies a run in the log.
RecordKey = tuple[str, str, str, int]
#: Hex digits kept of each hash (64 bits: an accidental match is out of the question).
HASH_CHARS = 16


def record_key(rec: Mapping[str, Any]) -> RecordKey:
    """The key of a task or of its record."""
    return (rec["kind"], rec["method"], rec["perturb"], int(rec["index"]))


def run_id(header: Mapping[str, Any]) -> str:
    """The identity of an evaluation: a hash of its header (the arguments that shape its runs)."""
    return hashlib.sha256(json.dumps(header, sort_keys=True).encode()).hexdigest()[:HASH_CHARS]


def _check(rec: Mapping[str, Any]) -> str:
    body = {k: v for k, v in rec.items() if k != "check"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:HASH_CHARS]


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


#: Fields of every record, of a trial's result, of a pipeline run's result: name -> test.
_COMMON: dict[str, Callable[[Any], bool]] = {
    "kind": lambda v: v in ("trial", "pipeline"), "method": lambda v: isinstance(v, str),
    "perturb": lambda v: isinstance(v, str), "index": lambda v: _int(v) and v >= 0, "seed": _int,
    "policy_id": lambda v: isinstance(v, str), "result": lambda v: isinstance(v, dict),
    "run": lambda v: isinstance(v, str), "check": lambda v: isinstance(v, str),
}
_TRIAL: dict[str, Callable[[Any], bool]] = {
    "success": lambda v: isinstance(v, bool), "time_s": lambda v: _number(v) and v >= 0,
    "path_mm": lambda v: isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and all(_number(x) for x in p) for p in v),
}
_PIPELINE: dict[str, Callable[[Any], bool]] = {
    "success": lambda v: isinstance(v, bool), "status": lambda v: isinstance(v, str),
    "reason": lambda v: isinstance(v, str), "sim_time_s": _number, "assembly_s": _number,
    "stage1_s": _number, "stage2_s": _number,
    "stages": lambda v: isinstance(v, dict) and all(_number(x) for x in v.values()),
}


def problem(rec: Any, rid: str) -> str:
    """What is wrong with one parsed line as a record of run ``rid`` ("" if nothing)."""
    if not isinstance(rec, dict):
        return f"not a record (a JSON {type(rec).__name__})"
    for key, ok in _COMMON.items():
        if key in ("run", "check") and "run" not in rec and "check" not in rec:
            return "written without the run's identity (by an older taskctl)"
        if key not in rec or not ok(rec[key]):
            return f"field {key!r} missing or of the wrong type"
    if rec["run"] != rid:
        return "from another evaluation (its run identity differs)"
    if rec["check"] != _check(rec):
        return "edited after it was written (its check does not match)"
    trial = rec["kind"] == "trial"
    start = rec.get("start_mm")
    if trial and not (isinstance(start, list) and len(start) == 2 and all(_number(x) for x in start)):
        return "field 'start_mm' missing or of the wrong type"
    for key, ok in (_TRIAL if trial else _PIPELINE).items():
        if key not in rec["result"] or not ok(rec["result"][key]):
            return f"field 'result.{key}' missing or of the wrong type"
    return ""


def _warn(message: str) -> None:
    print(f"taskctl: warning: {shown(message)}", file=sys.stderr, flush=True)  # it names the file


def open_log(path: Path, header: dict[str, Any], fresh: bool,
             report: Callable[[str], None] = _warn) -> dict[RecordKey, dict[str, Any]]:
    """Records already in ``path`` (its header must equal ``header``); start the file when new or ``fresh``.

    Lines that are not valid records of this run are reported (``report``: count and line
    numbers, one line) and removed from the file, so their runs are done again.
    """

    line0 = json.dumps({"header": header}, sort_keys=True) + "\n"
    if fresh or not path.exists():
        atomic_write_text(path, line0)
        return {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the trial log ({exc.__class__.__name__}); "
                          "pass --fresh to start over") from None
    try:
        old = json.loads(lines[0])["header"] if lines else None
    except (json.JSONDecodeError, KeyError, TypeError):
        old = None
    if not isinstance(old, dict):
        raise ConfigError(f"{path}: not a trial log of `taskctl eval paper` (no header line); pass --fresh to start over")
    if old != header:
        diff = sorted(k for k in set(old) | set(header) if old.get(k) != header.get(k))
        raise ConfigError(f"{path} was written with other arguments ({', '.join(f'{k}: {old.get(k)!r} now {header.get(k)!r}' for k in diff)}); "
                          "rerun with the same arguments to resume, use another --out, or pass --fresh to discard it")
    rid = run_id(header)
    done: dict[RecordKey, dict[str, Any]] = {}
    good = [lines[0]]
    rejected: dict[str, list[int]] = {}
    for number, ln in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(ln)
        except json.JSONDecodeError:
            rec, why = None, "torn or not JSON"
        else:
            why = problem(rec, rid)
        if why:
            rejected.setdefault(why, []).append(number)
            continue
        done[record_key(rec)] = rec
        good.append(ln if ln.endswith("\n") else ln + "\n")
    if rejected:
        n = sum(len(v) for v in rejected.values())
        report(f"{path}: {n} line(s) are not valid records of this evaluation and will be rerun: "
               + "; ".join(f"{why} (line{'s' if len(ns) > 1 else ''} {_ranges(ns)})" for why, ns in rejected.items()))
    if len(good) != len(lines) or not lines[-1].endswith("\n"):
        atomic_write_text(path, "".join(good))
    return done


def _ranges(numbers: list[int]) -> str:
    """``[2, 3, 4, 9]`` -> ``"2-4, 9"``: line numbers short enough for one line."""
    out: list[str] = []
    start = prev = numbers[0]
    for n in [*numbers[1:], None]:
        if n is not None and n == prev + 1:
            prev = n
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        if n is not None:
            start = prev = n
    return ", ".join(out[:20]) + (", ..." if len(out) > 20 else "")


def append_record(log: IO[str], rec: Mapping[str, Any], rid: str) -> dict[str, Any]:
    """Append one record of run ``rid`` (stamped with its identity and check) and flush it at once.

    NaN and infinities become null (strict JSON); the stamped record, as it will read back, is returned.
    """
    clean: dict[str, Any] = json.loads(json_text({**rec, "run": rid}, indent=None))
    clean.pop("check", None)
    clean["check"] = _check(clean)
    log.write(json.dumps(clean, sort_keys=True) + "\n")
    log.flush()
    return clean
