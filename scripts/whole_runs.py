"""Whole runs: run them (one `taskctl run` process per seed) and/or aggregate their summaries
into one JSON record.

    python scripts/whole_runs.py --json OUT.json SUMMARY.json [SUMMARY.json ...]
    python scripts/whole_runs.py --json OUT.json --config configs/gear_assembly_mujoco.yaml \
        --seeds 3101-3120 --out DIR [--workers 2] [--set Align.policy=runs/candidate ...]

With ``--seeds`` each seed runs ``taskctl run CONFIG --seed S --summary DIR/seed_S.json --quiet``
(its output in DIR/seed_S.log; a summary already in DIR is kept, so an interrupted batch
resumes), then every summary of those seeds is aggregated. The record lists each run (seed,
status, seated, meshed, stage-1 + stage-2 simulated time, who found the hole, the decodings
that acted), the config and the backend it ran on, and the totals the README's headline row
quotes. Stages 1 and 2 are the paper's: grasp to the end of the alignment, before lowering and
meshing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

#: The tree's top-level stages that make up the paper's stages 1 and 2 (grasp .. align), as the
#: shipped tree names them and as it did before its wrappers had names of their own.
STAGES_1_2 = ("GraspGear", "Return", "DetectPlatform", "ApproachOrRedetect", "AlignOrSearch",
              "Grasp", "Detect", "ApproachUntilForce", "Align")


def one(summary: dict[str, Any]) -> dict[str, Any]:
    stages = {s["name"]: s["sim_time_s"] for s in summary["stages"]}
    align = summary.get("align") or {}
    res = summary.get("result") or {}
    return {"seed": summary["seed"], "status": summary["status"], "seated": res.get("seated"),
            "meshed": res.get("meshed"), "sim_time_s": summary["sim_time_s"],
            "lateral_error_mm": res.get("lateral_error_mm"), "reason": summary.get("reason"),
            "stages_1_2_s": round(sum(stages.get(n, 0.0) for n in STAGES_1_2), 4),
            "found_by": align.get("found_by"), "decoded_by": align.get("decoded_by", []),
            "policy_steps": align.get("policy_steps"),
            "decoding": next((m.get("decoding") for m in summary["provenance"]["methods"] if m.get("policy")), None)}


def aggregate(paths: list[Path]) -> dict[str, Any]:
    summaries = [json.loads(p.read_text(encoding="utf-8")) for p in paths]
    runs = [one(s) for s in summaries]
    ok = [r for r in runs if r["status"] == "SUCCESS" and r["seated"] and r["meshed"]]
    found: dict[str, int] = {}
    for r in ok:
        found[str(r["found_by"])] = found.get(str(r["found_by"]), 0) + 1
    backends = sorted({str(((s.get("provenance") or {}).get("world") or {}).get("backend") or "pybullet") for s in summaries})
    return {"runs": len(runs), "seated_and_meshed": len(ok), "found_by": found, "backends": backends,
            "mean_stages_1_2_s": round(sum(r["stages_1_2_s"] for r in ok) / len(ok), 3) if ok else None,
            "mean_sim_time_s": round(sum(r["sim_time_s"] for r in ok) / len(ok), 3) if ok else None,
            "per_run": runs}


def seeds(text: str) -> list[int]:
    """``3101-3120`` or ``1,4,7`` (or both: ``1,3101-3103``)."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def run_seed(config: Path, seed: int, out: Path, overrides: list[str] | None = None) -> Path:
    """One whole run in its own process (``overrides``: its ``--set`` arguments); its summary
    (kept if already there)."""
    summary = out / f"seed_{seed}.json"
    if not summary.is_file():
        env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH", str(Path(__file__).resolve().parents[1])))
        with open(out / f"seed_{seed}.log", "w", encoding="utf-8") as log:
            subprocess.run([str(Path(sys.executable).with_name("taskctl")), "run", str(config), "--seed", str(seed),
                            "--summary", str(summary), "--quiet",
                            *[a for kv in (overrides or []) for a in ("--set", kv)]], stdout=log, stderr=subprocess.STDOUT, env=env,
                           check=False)
    return summary


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--config", type=Path, default=None, help="with --seeds: the run config (e.g. configs/gear_assembly_mujoco.yaml)")
    ap.add_argument("--seeds", default=None, help="run these seeds first: 3101-3120 or 1,4,7")
    ap.add_argument("--out", type=Path, default=None, help="with --seeds: the folder for the summaries and logs")
    ap.add_argument("--workers", type=int, default=1, help="with --seeds: runs at a time (default 1)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="with --seeds: an override every run takes (taskctl run --set)")
    ap.add_argument("summaries", type=Path, nargs="*")
    args = ap.parse_args(argv)
    paths = list(args.summaries)
    if args.seeds is not None:
        if args.config is None or args.out is None or not args.config.is_file():
            ap.error("--seeds needs --config (an existing run config) and --out")
        args.out.mkdir(parents=True, exist_ok=True)
        with ThreadPoolExecutor(max(1, args.workers)) as pool:
            done = list(pool.map(lambda s: run_seed(args.config, s, args.out, args.set), seeds(args.seeds)))
        missing = [p for p in done if not p.is_file()]
        for p in missing:
            print(f"{p}: no summary (the run crashed: see {p.with_suffix('.log')})", file=sys.stderr)
        paths += [p for p in done if p.is_file()]
    if not paths:
        ap.error("no summaries: give SUMMARY.json files or --seeds")
    out = aggregate(paths)
    if args.config is not None:
        out["config"] = str(args.config)
    if args.set:
        out["overrides"] = list(args.set)
    args.json.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"{out['seated_and_meshed']}/{out['runs']} seated and meshed, stages 1 + 2 {out['mean_stages_1_2_s']} s, "
          f"found by {out['found_by']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
