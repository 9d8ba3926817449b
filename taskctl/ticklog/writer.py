"""The tick log: one JSON line per node status change, and the stage table.

A log file (JSON Lines, UTF-8) holds::

    {"event": "start", "tree": {...nested structure...}, "seed": 3, "config": {...}, "blackboard": {...}}
    {"t": 0.0, "tick": 1, "node": "Grasp", "path": "GearAssembly/Grasp", "type": "Grasp",
     "status": "RUNNING", "feedback": "closing", "blackboard": {"/grasp/gear_in_hand": true}}
    ...
    {"event": "sample", "t": 0.02, "wrench": [fx, fy, fz, tx, ty, tz], "tcp": [x, y, z, yaw], ...}
    {"event": "fault" | "recovery" | "safety", "t": 6.1, "message": "..."}
    {"event": "image", "t": 3.9, "node": "Detect", "path": ..., "jpeg": "<base64>", "detection": {...}}
    {"event": "action", "t": 6.6, "node": "Align", "path": ..., "value": [dx, dy]}
    {"event": "end", "status": "SUCCESS", "reason": "", "sim_time": 14.2, "wall_time": 3.1,
     "ticks": 3550, "stages": [{"name": ..., "status": ..., "sim_time_s": ..., "start_s": ..., "end_s": ...}]}

Status lines are written on change only, so a 15 s run at 250 Hz is some dozens of them, not
3750 x nodes. ``sample`` lines hold the sensor channels (:mod:`taskctl.ticklog.channels`; the start
line's ``channels`` names their fields and units, its ``mounts`` the frames fixed to the robot,
such as the camera's in the tool frame) at a fixed rate and at every status change;
an ``image`` line holds a frame a leaf obtained (every one: Detect's and each policy step's), as
a small JPEG, with the detection made on it. The gear assembly's log is about 10 kB per
simulated second and 3 kB per frame.
``t`` is simulated seconds since the run started; the status holds from ``t`` until the
node's next line. ``blackboard`` carries the keys whose value changed since the previous line
(values as JSON: numpy arrays become lists, large ones a summary). ``path`` is the node's
names from the root joined by ``/``; a name repeated among siblings gets ``#2``, ``#3``.

Every line is ASCII JSON (``\\uXXXX`` escapes), so any node name or message round-trips,
line separators such as U+2028 and surrogate-escaped file names included, and a reader
splits lines on ``\\n`` only. The file is written to ``<path>.tmp`` (flushed every ``flush_every`` lines, so a crashed run
leaves a readable partial log) and renamed to ``<path>`` on :meth:`TickLog.close`.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status

from taskctl.bt.nodes import node_info, node_kind
from taskctl.core import config, keys
from taskctl.core.io import create_exclusive

Behaviour = py_trees.behaviour.Behaviour

#: Arrays with more elements than this are logged as a summary, not element by element.
MAX_ARRAY_ELEMENTS = 64


@dataclass(frozen=True)
class StatusChange:
    """A node whose status changed between two ticks: its path, the node, the old status."""

    path: str
    node: Behaviour
    old: Status

    @property
    def new(self) -> Status:
        return self.node.status


@dataclass(frozen=True)
class StageRecord:
    """One stage (a direct child of the task's top composite) of a finished run.

    ``status``: the last status the stage had other than INVALID (``RUNNING`` if the run was
    stopped while in it, ``INVALID`` if it never ran); ``sim_time_s``: simulated seconds it
    was RUNNING; ``start_s``/``end_s``: when it was first entered and last finished (or was
    stopped), s since the run started, None if never.
    """

    name: str
    status: str
    sim_time_s: float
    start_s: float | None
    end_s: float | None


def jsonable(value: Any) -> Any:
    """``value`` as JSON-able data: numpy to lists, dataclasses to dicts, NaN/inf to None."""
    if value is None or isinstance(value, bool | str | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, np.ndarray):
        if value.size > MAX_ARRAY_ELEMENTS:
            summary: dict[str, Any] = {"shape": list(value.shape), "dtype": str(value.dtype)}
            if np.issubdtype(value.dtype, np.number) and value.size:
                summary.update(min=jsonable(value.min()), max=jsonable(value.max()),
                               mean=jsonable(value.astype(float).mean()))
            return summary
        # a numeric array's list holds only Python ints, bools and (here finite) floats, which
        # are their own JSON form: no walk over its elements (the blackboard is read every tick)
        kind = value.dtype.kind
        if kind in "biu" or (kind == "f" and np.isfinite(value).all()):
            return value.tolist()
        return jsonable(value.tolist())
    # lists and dicts before the Mapping ABC's (slower) isinstance: neither is the other
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    if isinstance(value, dict | Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return jsonable(config.to_dict(value))
    text = repr(value)
    return text if len(text) <= 200 else text[:197] + "..."


def node_paths(root: Behaviour) -> list[tuple[str, Behaviour]]:
    """Every node with its unique path (pre-order, the order the tree prints in)."""
    out: list[tuple[str, Behaviour]] = []

    def walk(node: Behaviour, path: str) -> None:
        out.append((path, node))
        for name, child in zip(unique_names(node.children), node.children, strict=True):
            walk(child, f"{path}/{name}")

    walk(root, root.name)
    return out


def unique_names(nodes: Sequence[Behaviour]) -> list[str]:
    """Sibling names made unique: the second ``Wait`` is ``Wait#2``."""
    seen: dict[str, int] = {}
    names = []
    for n in nodes:
        seen[n.name] = seen.get(n.name, 0) + 1
        names.append(n.name if seen[n.name] == 1 else f"{n.name}#{seen[n.name]}")
    return names


def tree_dict(root: Behaviour) -> dict[str, Any]:
    """The tree's structure as nested JSON-able dicts (for the log header and the HTML view)."""

    def walk(node: Behaviour, path: str) -> dict[str, Any]:
        info = node_info(node)
        d: dict[str, Any] = {
            "name": node.name, "path": path, "type": type(node).__name__, "kind": node_kind(node),
        }
        if info is not None:
            d["node_type"] = info.type
            d["params"] = jsonable(info.params)
        if getattr(type(node), "condition", False):
            d["guard"] = True  # a guard condition: its FAILURE is an answer ("no"), shown neutrally
        d["children"] = [walk(c, f"{path}/{n}")
                         for n, c in zip(unique_names(node.children), node.children, strict=True)]
        return d

    return walk(root, root.name)


def blackboard_snapshot() -> dict[str, Any]:
    """Every blackboard key with its value as JSON-able data (but the clock, which is ``t``)."""
    return {k: jsonable(v) for k, v in sorted(py_trees.blackboard.Blackboard.storage.items())
            if k != keys.SIM_TIME}


class TreeObserver:
    """Notices which nodes changed status, and which blackboard keys changed value, between calls.

    A large array (more than :data:`MAX_ARRAY_ELEMENTS`) that is still the same object as at
    the previous call is not summarised again (an image on the blackboard would cost
    milliseconds a tick): assign a new array rather than writing into the old one.
    """

    def __init__(self, root: Behaviour) -> None:
        self.root = root
        self.nodes = node_paths(root)
        self._status: dict[str, Status] = {p: n.status for p, n in self.nodes}
        self._large: dict[str, tuple[Any, Any]] = {}  # key -> (array object, its summary)
        self._blackboard = self._snapshot()

    def _snapshot(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        large: dict[str, tuple[Any, Any]] = {}
        for k, v in sorted(py_trees.blackboard.Blackboard.storage.items()):
            if k == keys.SIM_TIME:
                continue
            if isinstance(v, np.ndarray) and v.size > MAX_ARRAY_ELEMENTS:
                prev = self._large.get(k)
                large[k] = prev if prev is not None and prev[0] is v else (v, jsonable(v))
                out[k] = large[k][1]
            else:
                out[k] = jsonable(v)
        self._large = large
        return out

    @property
    def blackboard(self) -> dict[str, Any]:
        """The blackboard as of the last :meth:`blackboard_changes` call."""
        return dict(self._blackboard)

    def status_changes(self) -> list[StatusChange]:
        """Each node whose status differs from the previous call, in tree order."""
        changed = []
        last = self._status
        for path, node in self.nodes:
            status = node.status
            if status is not last[path]:  # enum members are singletons: identity is equality
                changed.append(StatusChange(path, node, last[path]))
                last[path] = status
        return changed

    def blackboard_changes(self) -> dict[str, Any]:
        """Keys whose value changed since the previous call (a removed key maps to None)."""
        now = self._snapshot()
        changed = {k: v for k, v in now.items() if k not in self._blackboard or self._blackboard[k] != v}
        changed.update({k: None for k in self._blackboard if k not in now})
        self._blackboard = now
        return changed


class TickLog:
    """JSONL writer for one run: a start line, status-change lines, an end line.

    Use as a context manager or call :meth:`close`; the file appears under ``path`` only
    once closed (until then it is ``<path>.tmp``).
    """

    def __init__(self, path: str | Path, *, seed: int | None = None, config: Any = None,
                 flush_every: int = 50) -> None:
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".tmp")
        self.seed = seed
        self.config = config
        self.flush_every = max(1, int(flush_every))
        self.lines = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # O_EXCL | O_NOFOLLOW: a link planted at <path>.tmp is removed, never written through
        self._file: Any = open(create_exclusive(self.tmp_path, "tick log's temporary file"),  # noqa: SIM115
                               "w", encoding="utf-8")
        self._pending_blackboard: dict[str, Any] = {}

    @property
    def closed(self) -> bool:
        return self._file is None

    def write(self, record: Mapping[str, Any]) -> None:
        """Append one JSON line."""
        if self._file is None:
            raise ValueError(f"{self.path}: the tick log is closed")
        self._file.write(json.dumps(jsonable(record), allow_nan=False, ensure_ascii=True, separators=(",", ":")) + "\n")
        self.lines += 1
        if self.lines % self.flush_every == 0:
            self._file.flush()

    def start(self, root: Behaviour, **extra: Any) -> None:
        """The header: tree structure, seed, config, the blackboard at start, and ``extra``."""
        self.write({"event": "start", "tree": tree_dict(root), "seed": self.seed,
                    "config": self.config, "blackboard": blackboard_snapshot(), **extra})
        self.flush()  # on disk at once: a run that dies in its first ticks still has its start line

    def blackboard(self, changes: Mapping[str, Any]) -> None:
        """Blackboard changes to attach to the next line written by :meth:`change` or :meth:`end`."""
        self._pending_blackboard.update(changes)

    def change(self, *, t: float, tick: int, path: str, node: Behaviour) -> None:
        """One node's new status (and feedback) at simulated time ``t``."""
        bb, self._pending_blackboard = self._pending_blackboard, {}
        self.write({
            "t": round(t, 9), "tick": tick, "node": node.name, "path": path, "type": type(node).__name__,
            "status": node.status.value, "feedback": node.feedback_message, "blackboard": bb,
        })

    def event(self, kind: str, *, t: float, **fields: Any) -> None:
        """One event line (``sample``, ``fault``, ``recovery``, ``safety``, ``image``, ``action``)."""
        self.write({"event": kind, "t": round(t, 9), **fields})

    def flush(self) -> None:
        """Make what was written visible to a reader (``taskctl view --follow``)."""
        if self._file is not None:
            self._file.flush()

    def end(self, *, status: Status, reason: str, sim_time: float, wall_time: float, ticks: int,
            stages: Sequence[StageRecord], outcome: Mapping[str, Any] | None = None) -> None:
        """The end line: status, times and stages, and ``outcome`` (what the run achieved) if given."""
        bb, self._pending_blackboard = self._pending_blackboard, {}
        self.write({"event": "end", "status": status.value, "reason": reason,
                    "sim_time": round(sim_time, 9), "wall_time": round(wall_time, 6), "ticks": ticks,
                    "stages": [dataclasses.asdict(s) for s in stages], "blackboard": bb,
                    **({"outcome": dict(outcome)} if outcome is not None else {})})

    def close(self) -> None:
        """Flush, fsync and move ``<path>.tmp`` to ``<path>``. Idempotent."""
        if self._file is None:
            return
        f, self._file = self._file, None
        f.flush()
        os.fsync(f.fileno())
        f.close()
        os.replace(self.tmp_path, self.path)

    def __enter__(self) -> TickLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_log(path: str | Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """(line number, record) for each line of a tick log; the caller checks the content."""
    with open(path, encoding="utf-8", newline="\n") as f:
        for i, line in enumerate(f, start=1):
            if line.strip():
                yield i, json.loads(line)


def stage_status(status: str) -> str:
    """A stage record's status in the one vocabulary of :mod:`taskctl.bt.display`: a stage still
    RUNNING when the run ended was STOPPED; one that never ran (INVALID) is NOT RUN."""
    return {"RUNNING": "STOPPED", "INVALID": "NOT RUN"}.get(status, status)


def _fmt_s(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def stage_table(stages: Sequence[StageRecord | Mapping[str, Any]]) -> str:
    """A plain-text table: stage, final status, simulated seconds running, start and end."""
    rows = [s if isinstance(s, Mapping) else dataclasses.asdict(s) for s in stages]
    header = ("stage", "status", "sim s", "start s", "end s")
    body = [(str(r["name"]), stage_status(str(r["status"])), f"{float(r['sim_time_s']):.3f}",
             _fmt_s(r.get("start_s")), _fmt_s(r.get("end_s"))) for r in rows]
    total = sum(float(r["sim_time_s"]) for r in rows)
    body.append(("total", "", f"{total:.3f}", "", ""))
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]

    def fmt(row: Sequence[str]) -> str:
        cells = [row[0].ljust(widths[0]), row[1].ljust(widths[1])]
        cells += [c.rjust(w) for c, w in zip(row[2:], widths[2:], strict=True)]
        return "  ".join(cells).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([fmt(header), rule, *(fmt(r) for r in body[:-1]), rule, fmt(body[-1])])
