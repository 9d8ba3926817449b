"""Collect whole runs of `taskctl run configs/franka_sim.yaml --seed S --out DIR/sS` into one record.

    python scripts/franka_whole_runs.py DIR --json docs/results/franka/whole_runs.json [--markdown]

DIR holds one folder per run (``sS/summary.json``) and ``index.jsonl``, one line per run written by
the shell loop that started it: seed, loopback address, exit code, wall time, the processes left
with that seed and the simulated robot's ports still bound once it had exited. Per run: status and
reason, seated / meshed, simulated and wall time, the adapter's joint tracking error, libfranka
faults (where and what), the simulated robot's missed command packets (ticks of a running motion
without a new one), the longest run of them and the runs of 20 (a real Franka's
``communication_constraints_violation``), the server's tick wall times, the gripper calls; and
the totals. ``--markdown`` prints the README's table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def one(summary: dict[str, Any], index: dict[str, Any]) -> dict[str, Any]:
    rec = summary.get("driver_record") or {}
    srv = rec.get("server") or {}
    res = summary.get("result") or {}
    mean, mx = rec.get("tracking_mean_rad"), rec.get("tracking_max_rad")
    return {
        "seed": summary["seed"], "status": summary["status"], "reason": summary.get("reason"),
        "seated": res.get("seated"), "meshed": res.get("meshed"), "lateral_error_mm": res.get("lateral_error_mm"),
        "sim_time_s": summary["sim_time_s"], "wall_time_s": index.get("wall_s"), "exit_code": index.get("rc"),
        "stages": {s["name"]: s["status"] for s in summary["stages"]},
        "tracking_mean_mrad": None if mean is None else round(mean * 1e3, 3),
        "tracking_max_mrad": None if mx is None else round(mx * 1e3, 2),
        # faults of the run (a safety stop's cause); the shutdown's own notes apart (the stopping motion's bound)
        "libfranka_faults": [f for f in rec.get("faults", []) if f.get("where") not in ("stop", "shutdown")],
        "shutdown_notes": [f for f in rec.get("faults", []) if f.get("where") in ("stop", "shutdown")],
        "late_periods": rec.get("late_periods"),
        "missed_command_ticks": srv.get("missed_commands"), "motion_ticks": srv.get("motion_ticks"),
        "command_success_rate": srv.get("command_success_rate"), "longest_miss_run": srv.get("longest_miss_run"),
        "communication_constraint_violations": srv.get("communication_constraint_violations"),
        "server_tick_mean_ms": srv.get("tick_wall_mean_ms"), "server_tick_max_ms": srv.get("tick_wall_max_ms"),
        "gripper": rec.get("gripper"), "host": index.get("host"),
        "processes_left": index.get("processes_left"), "ports_still_bound": index.get("ports_still_bound"),
        "provenance_driver": (summary.get("provenance") or {}).get("driver"),
    }


def collect(folder: Path) -> dict[str, Any]:
    index = {}
    for line in (folder / "index.jsonl").read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            index[row["seed"]] = row
    runs, missing = [], []
    for seed in sorted(index):
        path = folder / f"s{seed}" / "summary.json"
        if path.exists():
            runs.append(one(json.loads(path.read_text()), index[seed]))
        else:
            missing.append({"seed": seed, **index[seed]})
    ok = [r for r in runs if r["seated"] and r["meshed"]]
    faults = sum(len(r["libfranka_faults"]) for r in runs)
    return {"runs": runs, "not_finished": missing,
            "totals": {"runs": len(runs) + len(missing), "seated_and_meshed": len(ok),
                       "success_sim_time_s": [r["sim_time_s"] for r in ok],
                       "wall_time_s": [r["wall_time_s"] for r in runs],
                       "libfranka_faults": faults,
                       "communication_constraint_violations": sum(r["communication_constraint_violations"] or 0
                                                                  for r in runs),
                       "processes_left": sum(r["processes_left"] or 0 for r in runs),
                       "ports_still_bound": sum(r["ports_still_bound"] or 0 for r in runs)}}


def markdown(doc: dict[str, Any]) -> str:
    head = ("| seed | status | seated | meshed | sim s | wall s | tracking mean / max (mrad) | libfranka faults | "
            "command success | longest miss run | runs of 20 missed | server tick mean / max (ms) | left behind | reason |")
    rows = [head, "|" + "---|" * 14]
    for r in doc["runs"]:
        faults = "; ".join(f"{f.get('where')}: {f['error']}" for f in r["libfranka_faults"]) or "0"
        rows.append(f"| {r['seed']} | {r['status']} | {r['seated']} | {r['meshed']} | {r['sim_time_s']} | "
                    f"{r['wall_time_s']:.0f} | {r['tracking_mean_mrad']} / {r['tracking_max_mrad']} | {faults} | "
                    f"{r['command_success_rate']} | {r['longest_miss_run']} | {r['communication_constraint_violations']} | "
                    f"{r['server_tick_mean_ms']} / {r['server_tick_max_ms']} | "
                    f"{r['processes_left']} processes, {r['ports_still_bound']} ports | {r['reason'] or '-'}"
                    + "".join(f" (at shutdown: {n['error']})" for n in r["shutdown_notes"]) + " |")
    for m in doc["not_finished"]:
        rows.append(f"| {m['seed']} | (no summary) | | | | {m.get('wall_s')} | | | | | | | | exit {m.get('rc')} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("folder", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    doc = collect(args.folder)
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    print(markdown(doc) if args.markdown else json.dumps(doc["totals"], indent=1))


if __name__ == "__main__":
    main()
