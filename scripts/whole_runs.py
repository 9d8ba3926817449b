"""Aggregate `taskctl run --summary` files of whole runs into one JSON record.

    python scripts/whole_runs.py --json OUT.json SUMMARY.json [SUMMARY.json ...]

The record lists each run (seed, status, seated, meshed, stage-1 + stage-2 simulated time, who
found the hole, the decodings that acted) and the totals the README's headline row quotes.
Stages 1 and 2 are the paper's: grasp to the end of the alignment, before lowering and meshing.
"""

from __future__ import annotations

import argparse
import json
import sys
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
            "stages_1_2_s": round(sum(stages.get(n, 0.0) for n in STAGES_1_2), 4),
            "found_by": align.get("found_by"), "decoded_by": align.get("decoded_by", []),
            "policy_steps": align.get("policy_steps"),
            "decoding": next((m.get("decoding") for m in summary["provenance"]["methods"] if m.get("policy")), None)}


def aggregate(paths: list[Path]) -> dict[str, Any]:
    runs = [one(json.loads(p.read_text(encoding="utf-8"))) for p in paths]
    ok = [r for r in runs if r["status"] == "SUCCESS" and r["seated"] and r["meshed"]]
    found: dict[str, int] = {}
    for r in ok:
        found[str(r["found_by"])] = found.get(str(r["found_by"]), 0) + 1
    return {"runs": len(runs), "seated_and_meshed": len(ok), "found_by": found,
            "mean_stages_1_2_s": round(sum(r["stages_1_2_s"] for r in ok) / len(ok), 3) if ok else None,
            "mean_sim_time_s": round(sum(r["sim_time_s"] for r in ok) / len(ok), 3) if ok else None,
            "per_run": runs}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("summaries", type=Path, nargs="+")
    args = ap.parse_args(argv)
    out = aggregate(args.summaries)
    args.json.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"{out['seated_and_meshed']}/{out['runs']} seated and meshed, stages 1 + 2 {out['mean_stages_1_2_s']} s, "
          f"found by {out['found_by']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
