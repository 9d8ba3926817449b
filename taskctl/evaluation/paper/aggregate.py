"""results.json from the finished records: per method, per perturbation, and the whole pipeline."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from taskctl.evaluation.align import summarise
from taskctl.evaluation.paper.log import RecordKey
from taskctl.evaluation.paper.published import PAPER, STAGE1, STAGE2, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import LABELS, PaperArgs, pipeline_policy
from taskctl.evaluation.perturbations import PERTURBATIONS, parse_perturbation
from taskctl.metrics import ats, time_stats


def _method_summary(method: str, recs: list[dict[str, Any]], budget_s: float) -> dict[str, Any]:
    """One method's trials: success rate, time statistics, traveling scores (all and first 12), failures."""
    trials = [{"start_mm": r["start_mm"], **r["result"]} for r in sorted(recs, key=lambda r: r["index"])]
    s = summarise(method, trials)
    s.pop("trials")
    first = [t for t, r in zip(trials, sorted(recs, key=lambda r: r["index"]), strict=True) if r["index"] < TRAJ_STARTS]
    good12 = [{"success": True, "path_xy": t["path_mm"]} for t in first if t["success"] and len(t["path_mm"]) >= 2]
    a12 = ats(good12)
    return {
        "label": LABELS[method], "available": True, "n": len(trials), "success_rate": s["success_rate"],
        "successes": sum(bool(t["success"]) for t in trials), "time_s": s["time_s"], "ats": s["ats"],
        "ats_12": None if a12 is None else round(a12, 4), "ats_12_n": len(good12),
        "success_12": sum(bool(t["success"]) for t in first),
        "time_success_s": (None if not any(t["success"] for t in trials)
                           else round(float(np.mean([t["time_s"] for t in trials if t["success"]])), 4)),
        "wall_s_mean": round(float(np.mean([r["result"].get("wall_s", 0.0) for r in recs])), 3),
        "failures": [{"index": r["index"], "start_mm": r["start_mm"], "note": r["result"].get("note", "")}
                     for r in sorted(recs, key=lambda r: r["index"]) if not r["result"]["success"]],
    }


def _perturbations(args: PaperArgs, by: Mapping[tuple[str, str], list[dict[str, Any]]],
                   unavailable: Mapping[str, str]) -> dict[str, Any]:
    """Perturbation key -> what it changes and each method's success rate, mean time and ATS under it."""
    perturbations: dict[str, Any] = {}
    for p in args.perturb:
        key = parse_perturbation(p).key
        row: dict[str, Any] = {"what": PERTURBATIONS[key.split("=")[0]]}
        for m in args.methods:
            recs = by.get((m, key), [])
            if m in unavailable:
                row[m] = {"available": False}
            elif recs:
                s = _method_summary(m, recs, args.budget_s)
                row[m] = {"n": s["n"], "success_rate": s["success_rate"], "time_mean_s": s["time_s"]["mean"],
                          "ats": s["ats"]}
        perturbations[key] = row
    return perturbations


def _pipeline(args: PaperArgs, records: Mapping[RecordKey, dict[str, Any]]) -> dict[str, Any]:
    """The whole-pipeline runs: success rate, time by stage (over the successful runs), failures."""
    pipe = [r["result"] | {"seed": r["seed"]} for (k, *_), r in sorted(records.items()) if k == "pipeline"]
    pipeline: dict[str, Any] = {"n": len(pipe)}
    if not pipe:
        return pipeline
    pipe.sort(key=lambda r: r["seed"])
    good = [r for r in pipe if r["success"]]
    pipeline |= {
        "policy": pipeline_policy(args), "config": args.pipeline_config,
        "success_rate": round(len(good) / len(pipe), 4),
        "failures": [{"seed": r["seed"], "status": r["status"], "reason": r["reason"]} for r in pipe if not r["success"]],
    }
    for name in ("assembly_s", "stage1_s", "stage2_s", "sim_time_s", "sim_wall_s"):
        vals = [r[name] for r in (good or pipe)]
        pipeline[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in time_stats(vals).items()}
    order = ("Grasp", *STAGE1, *STAGE2, "Release", "Retreat")
    stage_names = sorted(dict.fromkeys(n for r in pipe for n in r["stages"]),
                         key=lambda n: (order.index(n) if n in order else len(order), n))
    pipeline["stages_mean_s"] = {n: round(float(np.mean([r["stages"].get(n, 0.0) for r in (good or pipe)])), 4)
                                 for n in stage_names}
    pipeline["over"] = "successful runs" if good else "all runs (none succeeded)"
    pipeline["runs"] = [{k: r[k] for k in ("seed", "success", "status", "sim_time_s", "assembly_s", "stage1_s",
                                           "stage2_s", "stages", "sim_wall_s")} for r in pipe]
    return pipeline


def aggregate(args: PaperArgs, records: Mapping[RecordKey, dict[str, Any]],
              available: Mapping[str, str], unavailable: Mapping[str, str]) -> dict[str, Any]:
    """results.json's content from the finished records."""

    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for (kind, method, perturb, _), rec in records.items():
        if kind == "trial":
            by.setdefault((method, perturb), []).append(rec)
    methods: dict[str, Any] = {}
    for m in args.methods:
        if m in unavailable:
            methods[m] = {"label": LABELS[m], "available": False, "reason": f"not available: {unavailable[m]}"}
        elif by.get((m, "")):
            methods[m] = {**_method_summary(m, by[(m, "")], args.budget_s), "policy_id": available[m]}
        else:
            methods[m] = {"label": LABELS[m], "available": True, "n": 0, "reason": "no trial finished yet"}
    return {"paper": PAPER, "arguments": args.header(), "methods": methods, "pipeline": _pipeline(args, records),
            "perturbations": _perturbations(args, by, unavailable)}
