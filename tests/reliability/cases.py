"""The red-team cases of issue 14: hostile or careless input, one class of it per ``part``.

Each :class:`Case` builds its files in a fresh folder and gives the ``taskctl`` arguments;
a case is handled when the command exits with ``code``, writes exactly one line to stderr
(naming ``needle``) and no traceback, leaves no temporary or lock file behind, writes no
output it was not asked to, and its own ``after`` check finds nothing wrong (a device, FIFO
or symlink still what it was). ``tests/reliability/test_cases.py`` runs them in-process;
``scripts/redteam.py`` runs them (and the signal scenarios) as real processes and prints
handled/total.

Most runs use the kinematic backend (``configs/kinematic_smoke.yaml``), so a case takes
well under a second in-process.
"""

from __future__ import annotations

import io
import json
import os
import stat
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tests.paths import CONFIGS, ROOT

KIN = CONFIGS / "kinematic_smoke.yaml"
KIN_TASK = CONFIGS / "tasks" / "kinematic_smoke.yaml"
POLICY = ROOT / "taskctl" / "models" / "policies" / "ppo"
DETECTOR = ROOT / "taskctl" / "models" / "detector"


@dataclass(frozen=True)
class Case:
    id: str
    part: str  # the class: outputs, bounds, validation, models, paper-log
    argv: Callable[[Path], list[str]]  # builds its inputs in the folder, returns taskctl's arguments
    needle: str  # the one stderr line contains this ("" for a run that succeeds quietly)
    code: int = 2
    after: Callable[[Path], str] | None = None  # a further check: what is wrong ("" if nothing)
    limit_fsize: int | None = None  # bytes: run with RLIMIT_FSIZE (a disk that fills up)
    hold_lock: str | None = None  # a file (in the folder) whose output lock another process holds
    old_code_ok: bool = True  # False: hangs or exhausts memory on code without the fixes (not run there)
    inline_ok: bool = True  # False: needs a second process (the red-team script runs it; pytest does not inline)


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def kin(folder: Path, extra: str = "", task: str | None = None, *flags: str) -> list[str]:
    """``taskctl run`` of a kinematic config in ``folder`` with ``extra`` YAML (and its own task)."""
    task_line = f"task: {KIN_TASK}"
    if task is not None:
        write(folder, "task.yaml", task)
        task_line = "task: task.yaml"
    budget = "" if "max_sim_time:" in extra else "max_sim_time: 8\n"
    text = f"base: {KIN}\n{task_line}\n{budget}{extra}"
    return ["run", str(write(folder, "kin.yaml", text)), "--quiet", *flags]


def leaf_task(leaf: str) -> str:
    return f"tree:\n  sequence: T\n  children:\n    - {leaf}\n"


def alias_bomb(levels: int = 8, width: int = 9) -> str:
    """``levels`` anchors, each a list of ``width`` aliases of the one before (a few hundred bytes)."""
    lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]")
    return "\n".join(lines) + "\n"


def tree_alias_bomb(levels: int = 10) -> str:
    """A task whose ``description`` anchors a tree of 4**levels leaves in some 400 bytes."""
    parts = ["&t0 Succeed"] + [f"&t{i} {{sequence: S{i}, children: [*t{i - 1}, *t{i - 1}, *t{i - 1}, *t{i - 1}]}}"
                               for i in range(1, levels + 1)]
    return f"description: [{', '.join(parts)}]\ntree: *t{levels}\n"


def include_bomb(folder: Path, levels: int = 14) -> str:
    """Files each including the next twice: 2**levels leaves without one alias."""
    write(folder, f"inc{levels}.yaml", "tree: Succeed\n")
    for i in range(levels - 1, -1, -1):
        write(folder, f"inc{i}.yaml", f"tree:\n  sequence: L{i}\n  children:\n"
                                     f"    - include: inc{i + 1}.yaml\n    - include: inc{i + 1}.yaml\n")
    return f"tree:\n  include: {folder / 'inc0.yaml'}\n"


def policy_dir(folder: Path, edit: Callable[[dict], None], name: str = "pol") -> Path:
    d = folder / name
    d.mkdir()
    (d / "policy.safetensors").write_bytes((POLICY / "policy.safetensors").read_bytes())
    m = json.loads((POLICY / "manifest.json").read_text())
    edit(m)
    (d / "manifest.json").write_text(json.dumps(m))
    return d


def detector_dir(folder: Path, edit: Callable[[dict], None]) -> Path:
    d = folder / "det"
    d.mkdir()
    (d / "weights.safetensors").write_bytes((DETECTOR / "weights.safetensors").read_bytes())
    m = json.loads((DETECTOR / "manifest.json").read_text())
    edit(m)
    (d / "manifest.json").write_text(json.dumps(m))
    return d


def align(folder: Path, policy: Path) -> list[str]:
    return kin(folder, task=leaf_task(f"Align: {{policy: {policy}}}"))


def grid_npz(folder: Path, images: np.ndarray | None = None, forged_shape: tuple[int, ...] | None = None) -> Path:
    """A grid file; ``forged_shape``: its images' .npy header claims that shape over 64 bytes."""
    def npy(a: np.ndarray | np.generic) -> bytes:
        b = io.BytesIO()
        np.save(b, a)
        return b.getvalue()

    if forged_shape is not None:
        b = io.BytesIO()
        np.lib.format.write_array_header_1_0(b, {"descr": "|u1", "fortran_order": False, "shape": forged_shape})
        img = b.getvalue() + b"\0" * 64
    else:
        img = npy(images if images is not None else np.zeros((6, 7, 32, 32, 3), np.uint8))
    p = folder / "grid.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("version.npy", npy(np.int64(1)))
        z.writestr("images.npy", img)
        z.writestr("pitch.npy", npy(np.float64(0.001)))
        z.writestr("target_rc.npy", npy(np.array([3, 3], np.int64)))
        z.writestr("meta.npy", npy(np.array("{}")))
    return p


def train_on(folder: Path, grid: Path) -> list[str]:
    return ["train", "ppo", "--set", f"grid={grid}", "--out", str(folder / "out"), "--no-progress", "--steps", "8"]


def mknod(folder: Path, name: str, minor: int) -> Path:
    """A private copy of a memory device (3: /dev/null, 7: /dev/full), so old code can only break this one."""
    p = folder / name
    os.mknod(p, stat.S_IFCHR | 0o666, os.makedev(1, minor))
    return p


def still(path: Path, kind: Callable[[int], bool], what: str) -> str:
    mode = os.lstat(path).st_mode
    return "" if kind(mode) else f"{path.name} is no longer a {what}"


def fifo_with_reader(folder: Path) -> Path:
    """A FIFO with a thread reading it into ``fifo.out``."""
    p = folder / "fifo"
    os.mkfifo(p)

    def read() -> None:
        with open(p, "rb") as fh:
            (folder / "fifo.part").write_bytes(fh.read())
        os.replace(folder / "fifo.part", folder / "fifo.out")  # appears whole

    threading.Thread(target=read, daemon=True).start()
    return p


def symlinked(folder: Path) -> Path:
    (folder / "real").mkdir()
    link = folder / "link.json"
    link.symlink_to(folder / "real" / "summary.json")
    return link


def _symlink_kept(folder: Path) -> str:
    if not (folder / "link.json").is_symlink():
        return "the symlink was replaced by a file"
    return "" if json.loads((folder / "real" / "summary.json").read_text())["status"] else "no summary behind the link"


def _fifo_kept(folder: Path) -> str:
    for _ in range(100):  # the reader thread finishes just after the writer closes
        if (folder / "fifo.out").exists():
            break
        time.sleep(0.05)
    return still(folder / "fifo", stat.S_ISFIFO, "FIFO") or (
        "" if json.loads((folder / "fifo.out").read_text())["status"] == "SUCCESS" else "the reader got no summary")


def _paper_log(folder: Path) -> list[str]:
    """An `eval paper` folder whose log has a foreign, an edited and a malformed record in the middle."""
    from taskctl.evaluation.paper.log import append_record, run_id
    from taskctl.evaluation.paper.tasks import PaperArgs

    args = PaperArgs(starts=2, methods=("spiral",), pipeline_seeds=0, budget_s=2.0)
    out = folder / "paper"
    out.mkdir()
    rec: dict[str, Any] = {"kind": "trial", "method": "spiral", "perturb": "", "index": 0, "start_mm": [1.0, 2.0], "seed": 5,
           "policy_id": "", "result": {"success": True, "time_s": 1.0, "path_mm": [[1.0, 2.0]], "note": "n"}}
    buf = io.StringIO()
    buf.write(json.dumps({"header": args.header()}, sort_keys=True) + "\n")
    append_record(buf, rec, "0" * 16)  # another evaluation's
    append_record(buf, {**rec, "index": 1}, run_id(args.header()))
    text = buf.getvalue().replace('"success": true', '"success": false', 1)  # the foreign one, edited too
    text += '{"kind": "trial", "index": "seven"}\n'
    append_record(tail := io.StringIO(), {**rec, "index": 1, "result": {**rec["result"], "success": False}},
                  run_id(args.header()))
    text += tail.getvalue().replace('"success": false', '"success": true')  # edited after writing
    (out / "trials.jsonl").write_text(text)
    return ["eval", "paper", "--out", str(out), "--starts", "2", "--methods", "spiral", "--pipeline-seeds", "0",
            "--budget-s", "2", "--max-trials", "0", "--no-progress"]


def _paper_log_cleaned(folder: Path) -> str:
    lines = (folder / "paper" / "trials.jsonl").read_text().splitlines()
    return "" if len(lines) == 2 and '"index": 1' in lines[1] else f"the log kept {len(lines)} lines"


def _not_written(name: str) -> Callable[[Path], str]:
    return lambda f: f"{name} was written" if (f / name).exists() else ""


CASES: list[Case] = [
    # -- 2. output files ----------------------------------------------------------------------
    Case("summary-is-a-folder", "outputs", lambda t: [*kin(t), "--summary", str(t)], "is a folder"),
    Case("log-is-a-folder", "outputs", lambda t: [*kin(t), "--log", str(t)], "--log"),
    Case("json-parent-is-a-file", "outputs", lambda t: ["eval", "faults", "--json", str(write(t, "f", "") / "x.json"),
                                                      "--only", "nan_wrench", "--seeds", "1"], "is not a folder"),
    Case("summary-in-unwritable-folder", "outputs", lambda t: [*kin(t), "--summary", "/proc/taskctl-red-team/s.json"],
         "cannot write in /proc"),
    Case("dot-parent-is-a-file", "outputs", lambda t: ["tree", str(KIN), "--dot", str(write(t, "f", "") / "t.dot")],
         "is not a folder"),
    Case("html-is-a-folder", "outputs", lambda t: ["view", str(t / "none.jsonl"), "--html", str(t)], "--html"),
    Case("paper-out-is-a-file", "outputs", lambda t: ["eval", "paper", "--out", str(write(t, "f", ""))],
         "is not a folder"),
    Case("synth-into-a-full-folder", "outputs",
         lambda t: ["synth", "--out", str(write(t, "mine/notes.txt", "keep").parent), "--count", "2"], "--add"),
    Case("log-and-summary-the-same", "outputs",
         lambda t: [*kin(t), "--summary", str(t / "x.json"), "--log", str(t / "x.json")], "same file",
         after=_not_written("x.json")),
    Case("log-written-by-another-run", "outputs", lambda t: [*kin(t), "--log", str(t / "ticks.jsonl")],
         "another taskctl process", hold_lock="ticks.jsonl", after=_not_written("ticks.jsonl")),
    Case("summary-through-a-symlink", "outputs", lambda t: [*kin(t), "--summary", str(symlinked(t))], "", code=0,
         after=_symlink_kept),
    Case("summary-into-a-fifo", "outputs", lambda t: [*kin(t), "--summary", str(fifo_with_reader(t))], "", code=0,
         after=_fifo_kept),
    Case("summary-into-a-device", "outputs", lambda t: [*kin(t), "--summary", str(mknod(t, "null", 3))], "", code=0,
         after=lambda t: still(t / "null", stat.S_ISCHR, "device")),
    Case("log-into-a-device", "outputs", lambda t: [*kin(t), "--log", str(mknod(t, "null", 3))], "device or FIFO",
         after=lambda t: still(t / "null", stat.S_ISCHR, "device")),
    Case("summary-on-a-full-device", "outputs", lambda t: [*kin(t), "--summary", str(mknod(t, "full", 7))],
         "disk is full", code=1, after=lambda t: still(t / "full", stat.S_ISCHR, "device")),
    Case("dot-on-a-full-disk", "outputs", lambda t: ["tree", str(CONFIGS / "gear_assembly.yaml"), "--dot",
                                                     str(t / "t.dot")], "too large", code=1, limit_fsize=512,
         after=_not_written("t.dot")),
    # -- 3. resource bounds --------------------------------------------------------------------
    Case("config-alias-bomb", "bounds", lambda t: kin(t, alias_bomb()), "expands to more than", old_code_ok=False),
    Case("tree-alias-bomb", "bounds", lambda t: kin(t, task=tree_alias_bomb()), "expands to more than",
         old_code_ok=False),
    Case("tree-include-bomb", "bounds", lambda t: kin(t, task=include_bomb(t)), "more than 10000 nodes"),
    Case("recursive-alias", "bounds", lambda t: kin(t, "motion: &m {x: *m}\n"), "recursive alias"),
    Case("deep-nesting", "bounds", lambda t: kin(t, "junk: " + "[" * 20000 + "]" * 20000 + "\n"), "kin.yaml"),
    Case("duplicate-key", "bounds", lambda t: kin(t, "seed: 1\nseed: 2\n"), "duplicate key 'seed'"),
    Case("config-too-large", "bounds", lambda t: kin(t, "# " + "x" * (2 << 20) + "\n"), "larger than"),
    Case("integer-too-large", "bounds", lambda t: kin(t, "seed: 123456789012345678901234567890\n"),
         "outside the supported range"),
    Case("tick-rate-tiny", "bounds", lambda t: kin(t, "rate_hz: 1.0e-7\n"), "ticks less than once", old_code_ok=False),
    Case("sim-time-huge", "bounds", lambda t: kin(t, "max_sim_time: 1.0e+9\n"), "max_sim_time"),
    Case("trajectory-samples", "bounds", lambda t: [*kin(t), "--set", "ApproachUntilForce.speed_mm=0.001"],
         "would take", code=1, old_code_ok=False),
    # -- 4. validation at load -----------------------------------------------------------------
    Case("speed-scale-5", "validation", lambda t: kin(t, "motion: {speed_scale: 5}\n"), "speed_scale: 5 is above 1"),
    Case("negative-xy-range", "validation",
         lambda t: kin(t, task=leaf_task("Return: {xy_range_mm: [-5, 5]}")), "xy_range_mm[0]: must be >= 0"),
    Case("negative-platform-range", "validation",
         lambda t: ["run", str(CONFIGS / "gear_assembly.yaml"), "--quiet", "--set",
                    "backend.scene.platform.xy_range_mm=[-40, 40]"], "xy_range_mm[0]: must be >= 0"),
    Case("run-seed-negative", "validation", lambda t: [*kin(t), "--seed", "-1"], "seed: must be >= 0"),
    Case("eval-seed-negative", "validation",
         lambda t: ["eval", "detector", "--scenes", "1", "--seed", "-1", "--json", str(t / "o.json")],
         "--seed -1: must be >= 0"),
    Case("policy-nan-max-step", "validation",
         lambda t: align(t, policy_dir(t, lambda m: m["action"].update(max_step_m=float("nan")))), "max_step_m"),
    Case("fault-seed-negative", "validation", lambda t: kin(t, "faults: {seed: -3, wrench: {}}\n"),
         "faults.seed: must be >= 0"),
    Case("fault-fraction-above-one", "validation",
         lambda t: kin(t, "faults: {depth_holes: {fraction: 5, at: Return}}\n"), "faults.depth_holes.fraction"),
    # -- 5. model folders ------------------------------------------------------------------------
    Case("policy-weights-outside-folder", "models", lambda t: align(t, policy_dir(
        t, lambda m: m["weights"].update(file=f"../{policy_dir(t, lambda _m: None, 'other').name}/policy.safetensors"))),
        "outside the policy folder"),
    Case("policy-weights-not-an-object", "models",
         lambda t: align(t, policy_dir(t, lambda m: m.update(weights="policy.safetensors"))), "key 'weights'"),
    Case("policy-architecture-a-list", "models",
         lambda t: align(t, policy_dir(t, lambda m: m.update(architecture=[]))), "key 'architecture'"),
    Case("policy-obs-too-small", "models",
         lambda t: align(t, policy_dir(t, lambda m: m.update(obs_shape=[4, 4, 3]))), "cannot take 4 x 4"),
    Case("policy-absurd-width", "models", lambda t: align(t, policy_dir(
        t, lambda m: m["architecture"].update(features_dim=10**9))), "architecture.features_dim",
        old_code_ok=False),
    Case("detector-widths-not-integers", "models", lambda t: kin(t, task=leaf_task(
        f"Detect: {{weights: {detector_dir(t, lambda m: m['architecture'].update(widths=[8.7, 16, 32, 64]))}}}")),
        "widths must be a list"),
    Case("grid-images-too-small", "models",
         lambda t: train_on(t, grid_npz(t, np.zeros((6, 7, 4, 4, 3), np.uint8))), "smaller than the 8 x 8"),
    Case("grid-header-absurd", "models", lambda t: train_on(t, grid_npz(t, forged_shape=(30, 35, 10**5, 10**5, 3))),
         "the header claims"),
    # -- 6. resumable evaluation logs --------------------------------------------------------------
    Case("paper-log-poisoned", "paper-log", _paper_log, "3 line(s) are not valid records", code=0,
         after=_paper_log_cleaned),
]


__all__ = ["CASES", "Case", "KIN", "kin", "leaf_task", "write"]
