"""The red-team cases of issue 34 (reliability round 3), beside issue 14's in
:mod:`tests.reliability.cases`: planted links, control characters, inputs that are not
bounded regular files, unbounded counts and nesting, lost or mixed outputs, logs view cannot
read, the arm after a stop. Same :class:`~tests.reliability.cases.Case` contract; the cases
that need more than one process (a closed stdout, two writers, a killed parent, a signal at
a moment) are :data:`SCENARIOS` in :mod:`tests.reliability.scenarios3`.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tests.paths import CONFIGS
from tests.reliability.cases import Case, align, grid_npz, kin, policy_dir, train_on

SECRET = "precious: do not touch\n"
_IN_PROCESS = threading.Lock()


# -- helpers ------------------------------------------------------------------------------------------


def planted(folder: Path, *names: str) -> None:
    """A victim file outside the output for each name, and a symlink to it at that name."""
    (folder / "victims").mkdir(exist_ok=True)
    for i, n in enumerate(names):
        v = folder / "victims" / f"v{i}"
        v.write_text(SECRET)
        (folder / n).parent.mkdir(parents=True, exist_ok=True)
        (folder / n).symlink_to(v)


def victims_untouched(folder: Path) -> str:
    bad = [v.name for v in sorted((folder / "victims").iterdir()) if v.read_text() != SECRET]
    return f"written through planted links: {', '.join(bad)}" if bad else ""


def _all(*checks: Callable[[Path], str]) -> Callable[[Path], str]:
    return lambda t: next((w for w in (c(t) for c in checks) if w), "")


def no_raw_controls(name: str) -> Callable[[Path], str]:
    def check(t: Path) -> str:
        text = (t / name).read_text(encoding="utf-8", errors="replace") if (t / name).exists() else ""
        return "raw control characters in " + name if any(c in text for c in "\x1b\r\x00\x07") else ""
    return check


def deep_json(levels: int = 100_000) -> str:
    return "[" * levels + "]" * levels


def policy_with(folder: Path, weights: Callable[[Path], None], extra: str | None = None) -> Path:
    """A copy of the PPO policy whose weights file (or, with ``extra``, another *.safetensors) is replaced."""
    d = policy_dir(folder, lambda m: None)
    weights(d / (extra or "policy.safetensors"))
    return d


def fifo(p: Path) -> None:
    if p.exists():
        p.unlink()
    os.mkfifo(p)


def zero_link(p: Path) -> None:
    if p.exists():
        p.unlink()
    p.symlink_to("/dev/zero")


def sparse(size: int) -> Callable[[Path], None]:
    def make(p: Path) -> None:
        with open(p, "r+b" if p.exists() else "wb") as fh:
            fh.truncate(size)
    return make


def manifest_edit(folder: Path, text: str) -> Path:
    d = policy_dir(folder, lambda m: None)
    (d / "manifest.json").write_text(text)
    return d


def zip_bomb(folder: Path, inflated: int = 100 << 20) -> Path:
    """A valid grid whose images member inflates ``inflated`` bytes of zeros from some 100 kB."""
    src = grid_npz(folder)
    side = int((inflated // (30 * 35 * 3)) ** 0.5)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "|u1", "fortran_order": False,
                                                  "shape": (30, 35, side, side, 3)})
    body = 30 * 35 * side * side * 3
    out = folder / "bomb.npz"
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as dst:
        for info in z.infolist():
            if info.filename != "images.npy":
                dst.writestr(info.filename, z.read(info))
        with dst.open("images.npy", "w", force_zip64=True) as fh:
            fh.write(header.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(body // len(chunk)):
                fh.write(chunk)
            fh.write(bytes(body % len(chunk)))
    return out


def deep_tree(levels: int) -> str:
    lines = ["tree:"]
    for i in range(levels):
        pad = "  " * (2 * i + 1)
        lines += [f"{pad}sequence: S{i}", f"{pad}children:", f"{pad}  -"]
    return "\n".join(lines) + " Succeed\n"


def deep_tree_flow(levels: int) -> str:
    return "tree: " + "".join(f"{{sequence: S{i}, children: [" for i in range(levels)) + "Succeed" + "]}" * levels + "\n"


def log_lines(folder: Path, edit: Callable[[list[dict]], list[str]]) -> Path:
    """A real kinematic run's tick log, its records edited into other lines."""
    from taskctl.cli import main

    base = folder / "base"
    base.mkdir(exist_ok=True)
    # one at a time: the red-team script builds cases in threads, and py_trees' blackboard is global
    with _IN_PROCESS, contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        main([*kin(base), "--log", str(base / "ticks.jsonl")])
    recs = [json.loads(ln) for ln in (base / "ticks.jsonl").read_text().splitlines()]
    p = folder / "ticks.jsonl"
    p.write_text("\n".join(edit(recs)) + "\n")
    return p


def _retype(key: str, value: object, event: str | None = None) -> Callable[[list[dict]], list[str]]:
    """Every record (of ``event``, or status lines when None) with ``key`` set to ``value``."""
    def edit(recs: list[dict]) -> list[str]:
        out = []
        for r in recs:
            if r.get("event") == event and (event is not None or "status" in r):
                r = {**r, key: value}
            out.append(json.dumps(r))
        return out
    return edit


def _insert(record: dict) -> Callable[[list[dict]], list[str]]:
    """The log with ``record`` added after its third line."""
    return lambda recs: [json.dumps(r) for r in recs[:3]] + [json.dumps(record)] + [json.dumps(r) for r in recs[3:]]


def _log_whole(folder: Path) -> str:
    """A run that failed in set-up: its log (if written) has its start line first and its end line last."""
    log = folder / "ticks.jsonl"
    if not log.exists():
        return ""
    lines = log.read_text().splitlines()
    events = [json.loads(ln).get("event") for ln in lines[:1] + lines[-1:]] if lines else []
    return "" if events == ["start", "end"] else f"the log's first and last lines are {events}"


def _read_whole(pid: str, target: str, size: int) -> bool:
    """Whether process ``pid`` holds ``target`` open with its position at ``size`` (read it all)."""
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            if os.readlink(f"/proc/{pid}/fd/{fd}") == target:
                pos = Path(f"/proc/{pid}/fdinfo/{fd}").read_text().split("\n", 1)[0].split()
                if pos[:1] == ["pos:"] and int(pos[1]) >= size:
                    return True
    except (OSError, ValueError, IndexError):
        pass
    return False


def _opened(path: Path, timeout: float = 120.0) -> bool:
    """Whether a process (this one, or the command started beside it) opened ``path`` and read
    it to its end within ``timeout`` s (Linux: its descriptors in /proc); elsewhere, True after 5 s."""
    target, size, t0 = str(path.resolve()), path.stat().st_size, time.monotonic()
    if not Path("/proc/self/fd").exists():
        time.sleep(5.0)
        return True
    while time.monotonic() - t0 < timeout:
        if any(_read_whole(pid, target, size) for pid in os.listdir("/proc") if pid.isdigit()):
            return True
        time.sleep(0.1)
    return False


def _follow_then(folder: Path, change: Callable[[Path], object]) -> list[str]:
    """``view --follow`` of a live run's log (start line, no end line); ``change`` done to it once
    the follower has the log open (so the change comes while it is followed, under any load)."""
    log = log_lines(folder, lambda recs: [json.dumps(r) for r in recs if r.get("event") != "end"][:20])

    def later() -> None:
        if _opened(log):
            time.sleep(0.3)
            change(log)

    threading.Thread(target=later, daemon=True).start()
    return ["view", str(log), "--follow", "--timeout", "60"]


def _fast_return(folder: Path, extra: str) -> list[str]:
    """A pybullet run of one fast Return (the arm up to 1.3 rad/s), with ``extra`` YAML."""
    (folder / "task.yaml").write_text("tree:\n  sequence: Fast\n  children:\n    - Return: {view_mm: [400, -250, 250]}\n")
    cfg = folder / "fast.yaml"
    cfg.write_text(f"base: {CONFIGS / 'gear_assembly.yaml'}\ntask: task.yaml\nmax_sim_time: 10\n{extra}")
    return ["run", str(cfg), "--quiet", "--summary", str(folder / "summary.json")]


def _at_rest(folder: Path) -> str:
    s = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else {}
    if not s.get("reason", "").startswith("safety"):
        return f"not a safety stop: {s.get('reason')!r}"
    return "" if s.get("at_rest") is True else f"the arm was not at rest ({s.get('final_joint_speed')} rad/s)"


def view_all(t: Path, log: Path) -> list[str]:
    return ["view", str(log), "--html", str(t / "page.html"), "--mcap", str(t / "rec.mcap")]


def _written(*names: str) -> Callable[[Path], str]:
    return lambda t: next((f"{n} was not written" for n in names if not (t / n).exists()), "")


CASES3: list[Case] = [
    # -- 1. planted links: nothing is written through them ------------------------------------------
    Case("link-at-ticks-tmp", "links", lambda t: (planted(t, "out/ticks.jsonl.tmp"), [*kin(t), "--out", str(t / "out")])[1],
         "", code=0, after=victims_untouched),
    Case("link-at-ticks-lock", "links", lambda t: (planted(t, "out/.ticks.jsonl.lock"),
                                                   [*kin(t), "--out", str(t / "out")])[1],
         "", code=0, after=victims_untouched),
    Case("link-at-trials-lock", "links", lambda t: (planted(t, "paper/.trials.jsonl.lock"), [
        "eval", "paper", "--out", str(t / "paper"), "--starts", "1", "--methods", "spiral", "--pipeline-seeds", "0",
        "--budget-s", "1", "--max-trials", "0", "--no-progress"])[1], "", code=0, after=victims_untouched),
    Case("link-at-json-lock", "links", lambda t: (planted(t, ".a.json.lock"), [
        "eval", "align", "--method", "ppo", "--offline", "--grid", str(grid_npz(t)), "--starts", "1",
        "--json", str(t / "a.json")])[1], "policy input must be", after=victims_untouched),
    Case("json-another-writer", "outputs3", lambda t: ["eval", "align", "--method", "ppo", "--offline", "--grid",
                                                       str(grid_npz(t)), "--starts", "1", "--json", str(t / "a.json")],
         "another taskctl process", hold_lock="a.json", old_code_ok=False),
    Case("failed-set-up-log-whole", "outputs3", lambda t: kin(t, task="tree:\n  sequence: T\n  children:\n"
                                                                 "    - Return: {view_mm: [550, 100, 360]}\n"
                                                                 "    - Align: {method: ppo, policy: nowhere}\n"),
         "policy manifest not found", after=_log_whole),
    # -- 2. control characters --------------------------------------------------------------------------
    Case("esc-in-a-node-name", "controls", lambda t: kin(t, task="tree:\n  sequence: T\n  children:\n"
                                                             "    - Succeed: {}\n      name: \"a\\e[2Jb\"\n"),
         "control characters"),
    Case("cr-in-a-node-name", "controls", lambda t: kin(t, task="tree:\n  sequence: \"T\\rX\"\n  children: [Succeed]\n"),
         "control characters"),
    Case("osc8-in-a-file-name", "controls", lambda t: ["run", str(t / "x\x1b]8;;http://evil\x07y.yaml")],
         "x\\x1b]8;;http:/evil\\x07y.yaml"),
    Case("newline-in-a-file-name", "controls", lambda t: ["run", str(t / "a\nb.yaml")], "a\\nb.yaml"),
    Case("esc-in-set-text", "controls", lambda t: [*kin(t), "--set", "Nope\x1b[2J.speed_mm=1"], "\\x1b[2J"),
    Case("esc-in-a-logged-name", "controls", lambda t: [
        "view", str(log_lines(t, lambda rs: [json.dumps(r).replace('"Return"', '"Ret\\u001b[2Jurn\\r"')
                                             for r in rs])), "--html", str(t / "p.html")],
         "", code=0, after=no_raw_controls("p.html")),
    # -- 3. inputs that are not bounded regular files ---------------------------------------------------
    Case("fifo-as-policy-weights", "unbounded", lambda t: align(t, policy_with(t, fifo)), "not a regular file",
         old_code_ok=False),
    Case("dev-zero-as-policy-weights", "unbounded", lambda t: align(t, policy_with(t, zero_link)),
         "policy.safetensors", old_code_ok=False),
    # the policy loads (Align then fails in the kinematic cell, which has no peg: exit 1, quiet)
    Case("fifo-beside-the-weights", "unbounded", lambda t: [*align(t, policy_with(t, fifo, "extra.safetensors")), "--summary", str(t / "s.json")],
         "", code=1, old_code_ok=False),
    Case("dev-zero-beside-the-weights", "unbounded",
         lambda t: [*align(t, policy_with(t, zero_link, "extra.safetensors")), "--summary", str(t / "s.json")], "", code=1, old_code_ok=False),
    Case("sparse-2gib-weights", "unbounded", lambda t: align(t, policy_with(t, sparse(2 << 30))), "bytes",
         old_code_ok=False),
    Case("huge-manifest", "unbounded", lambda t: align(t, manifest_edit(t, " " * (8 << 20) + "{}")), "more than",
         old_code_ok=False),
    Case("fifo-as-manifest", "unbounded", lambda t: (lambda d: (fifo(d / "manifest.json"), align(t, d))[1])(
        policy_dir(t, lambda m: None)), "manifest", old_code_ok=False),
    Case("fifo-as-config", "unbounded", lambda t: (fifo(t / "c.yaml"), ["run", str(t / "c.yaml")])[1],
         "not a regular file"),
    Case("fifo-as-log-for-view", "unbounded", lambda t: (fifo(t / "l.jsonl"), ["view", str(t / "l.jsonl")])[1],
         "not a regular file", old_code_ok=False),
    Case("zip-bomb-grid", "unbounded", lambda t: train_on(t, zip_bomb(t)), "zip bomb", old_code_ok=False),
    Case("follow-timeout-nan", "unbounded", lambda t: ["view", str(t / "none.jsonl"), "--follow", "--timeout", "nan"],
         "--timeout nan", old_code_ok=False),
    # -- 4. bounds on counts, nesting and names -----------------------------------------------------------
    Case("starts-a-billion", "bounds3", lambda t: ["eval", "align", "--method", "spiral", "--starts", "1000000000",
                                                   "--json", str(t / "a.json")], "--starts", old_code_ok=False),
    Case("perturb-yaw-1e308", "bounds3", lambda t: ["eval", "align", "--method", "spiral", "--starts", "1",
                                                    "--perturb", "platform_yaw_deg=1e308", "--json", str(t / "a.json")],
         "platform_yaw_deg"),
    Case("paper-starts-a-billion", "bounds3", lambda t: ["eval", "paper", "--out", str(t / "p"), "--starts",
                                                         "1000000000", "--no-progress"], "--starts",
         old_code_ok=False),
    Case("deep-json-manifest", "bounds3", lambda t: align(t, manifest_edit(t, deep_json())), "manifest"),
    Case("deep-json-grid-meta", "bounds3", lambda t: train_on(t, _deep_meta_grid(t)), "meta"),
    Case("deep-json-log-line", "bounds3", lambda t: ["view", str(log_lines(
        t, lambda rs: [json.dumps(r) for r in rs[:3]] + [deep_json()] + [json.dumps(r) for r in rs[3:]]))],
         "were skipped", code=0),
    Case("tree-400-levels", "bounds3", lambda t: kin(t, task=deep_tree_flow(400)), "levels deep"),
    Case("tree-400-levels-block", "bounds3", lambda t: kin(t, task=deep_tree(400)), "levels deep"),
    Case("set-dunder-class", "bounds3", lambda t: ["eval", "align", "--method", "spiral", "--starts", "1",
                                                   "--set", "Align.__class__=1", "--json", str(t / "a.json")],
         "__class__"),
    Case("set-dunder-class-run", "bounds3", lambda t: [*kin(t), "--set", "Return.__class__=1"], "__class__"),
    # -- 3b. view --follow stops when the followed log goes away or shrinks ---------------------------------
    Case("follow-a-log-deleted", "unbounded", lambda t: _follow_then(t, lambda log: log.unlink()), "was deleted",
         inline_ok=False),
    Case("follow-a-log-truncated", "unbounded", lambda t: _follow_then(t, lambda log: log.write_text("")),
         "was truncated", inline_ok=False),
    # -- 7. a safety stop in fast motion ends with the arm at rest (physics) ---------------------------------
    Case("safety-stop-in-fast-motion", "at-rest", lambda t: _fast_return(t, "safety: {velocity_factor: 0.3}\n"),
         "", code=1, after=_at_rest),
    # -- 6. view and the exports survive any log line ---------------------------------------------------
    *[Case(f"log-{name}", "logs", (lambda e: lambda t: view_all(t, log_lines(t, e)))(edit), "were skipped", code=0,
           after=_written("page.html", "rec.mcap"))
      for name, edit in [
          ("t-a-string", _retype("t", "soon")),
          ("status-a-number", _retype("status", 7)),
          ("feedback-a-list", _retype("feedback", ["x"])),
          ("blackboard-a-list", _retype("blackboard", [1, 2])),
          ("wrench-strings", _retype("wrench", ["a", "b", "c", "d", "e", "f"], "sample")),
          ("tcp-an-object", _retype("tcp", {"x": 1}, "sample")),
          ("jpeg-a-number", _insert({"event": "image", "t": 0.5, "node": "Return", "path": "KinematicSmoke/Return",
                                     "jpeg": 5, "width": "w", "detection": [1]})),
          ("message-an-object", _insert({"event": "fault", "t": 0.5, "message": {"m": 1}})),
          ("an-unknown-event", _insert({"event": "explode", "t": 0.5})),
          ("stages-wrong", _retype("stages", [{"name": 3, "status": None, "sim_time_s": "x"}], "end")),
          ("sim-time-a-string", _retype("sim_time", "long", "end")),
          ("a-line-not-an-object", lambda rs: [json.dumps(rs[0]), "[1, 2]", "42", *map(json.dumps, rs[1:])]),
          ("a-torn-line-inside", lambda rs: [json.dumps(rs[0]), '{"t": 1.0, "sta', *map(json.dumps, rs[1:])]),
      ]],
]


def _deep_meta_grid(folder: Path) -> Path:
    p = grid_npz(folder)
    b = io.BytesIO()
    np.save(b, np.array(deep_json(50_000)))
    with zipfile.ZipFile(p) as src:
        members = {i.filename: src.read(i) for i in src.infolist()}
    members["meta.npy"] = b.getvalue()
    with zipfile.ZipFile(p, "w") as z:
        for k, v in members.items():
            z.writestr(k, v)
    return p


__all__ = ["CASES3", "SECRET", "planted", "victims_untouched"]
