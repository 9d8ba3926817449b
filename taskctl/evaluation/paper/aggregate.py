"""results.json from the finished records: per report row, per perturbation, and the whole pipeline.

A row is a method as run: a policy alone (``ppo_policy_only``), the policy assisted by Align's
local search (``ppo``) or the spiral. Every row gets its success rate with the Wilson 95 %
interval, the time statistics, the traveling score on the measured tool path (the main one)
and on the set-points (the second, labelled), and who found the hole: the policy or the local
search, how many local searches a trial took and what share of the measured travel they were.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np

from taskctl.core.errors import ConfigError
from taskctl.core.io import MAX_MANIFEST_BYTES, load_json, read_bounded
from taskctl.core.metrics import ats, time_stats, wilson_interval
from taskctl.evaluation.align import summarise
from taskctl.evaluation.paper.log import RecordKey
from taskctl.evaluation.paper.published import GRASP, PAPER, STAGE1, STAGE2, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import (
    LABELS,
    METHODS,
    PaperArgs,
    is_policy_only,
    pipeline_policy,
    row_label,
    row_method,
)
from taskctl.evaluation.perturbations import PERTURBATIONS, parse_perturbation
from taskctl.models import resolve

#: The measured-path phase of Align's local search (behaviors.align.Phase.LOCAL_SPIRAL's value).
LOCAL_PHASE = "local spiral"


def _mean(values: list[float], nd: int = 4) -> float | None:
    return round(float(np.mean(values)), nd) if values else None


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 3) if values else None


def attribution(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Who found the hole in the successful trials, and what the local search cost in all of them.

    ``share_*``: of the successes; ``local_searches_mean``, ``policy_steps_mean``: per trial;
    ``local_travel_share``: the measured travel in local-search phases over all measured travel
    (every trial, up to its end, probing included).
    """
    good = [t for t in trials if t["success"]]
    found: dict[str, int] = {}
    for t in good:
        found[str(t.get("found_by"))] = found.get(str(t.get("found_by")), 0) + 1
    travel = [t.get("travel_mm_by_phase") or {} for t in trials]
    total = sum(sum(p.values()) for p in travel)
    local = sum(p.get(LOCAL_PHASE, 0.0) for p in travel)
    return {
        "found_by": found,
        "share_policy": round(found.get("policy", 0) / len(good), 4) if good else None,
        "share_local_search": round(found.get("local_search", 0) / len(good), 4) if good else None,
        "found_while_yielding": sum(bool(t.get("found_while_yielding")) for t in good),
        "local_searches_mean": _mean([float(t.get("local_searches", 0)) for t in trials], 3),
        "with_local_search": sum(int(t.get("local_searches", 0)) > 0 for t in trials),
        "policy_steps_mean": _mean([float(t.get("policy_steps", 0)) for t in trials], 3),
        "travel_mm_mean": _mean([sum(p.values()) for p in travel], 3),
        "local_travel_mm_mean": _mean([p.get(LOCAL_PHASE, 0.0) for p in travel], 3),
        "local_travel_share": round(local / total, 4) if total > 0 else None,
    }


STEP_LIMIT = "the policy's step limit ran out"
#: How a trial failed, from Align's last message (the first pattern found in it).
CAUSES = (("stopped: the gear slid off", "slid off the peg top (stopped at once)"),
          ("dropped, but not onto the peg", "slid off the peg's edge (Align's probes found no peg)"),
          ("no drop after", STEP_LIMIT),
          ("above the safety limit", "force above the safety limit"),
          ("spiral search exhausted", "the spiral ended without a drop"),
          ("approach failed", "the approach failed"),
          ("dropped onto the peg", "Align saw a drop the simulator does not confirm"))


def failure_cause(note: str) -> str:
    """A failed trial's cause in words; a message of a search still running means the budget ran out."""
    return next((cause for pattern, cause in CAUSES if pattern in note), "the time budget ran out")


def _method_summary(row: str, recs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row's trials: success rate (Wilson 95 %), times, traveling scores, attribution, failures."""
    recs = sorted(recs, key=lambda r: r["index"])
    trials = [{"start_mm": r["start_mm"], **r["result"]} for r in recs]
    s = summarise(row, trials)
    first = [t for t, r in zip(trials, recs, strict=True) if r["index"] < TRAJ_STARTS]
    good12 = [{"success": True, "path_xy": t["path_mm"]} for t in first if t["success"] and len(t["path_mm"]) >= 2]
    a12 = ats(good12)
    m12 = [t["measured_ats"] for t in first if t["success"] and t.get("measured_ats") is not None]
    return {
        "label": row_label(row), "method": row_method(row), "policy_only": is_policy_only(row),
        "available": True, "n": len(trials), "success_rate": s["success_rate"], "success_ci95": s["success_ci95"],
        "successes": sum(bool(t["success"]) for t in trials), "time_s": s["time_s"],
        "ats_measured": s["ats_measured"], "ats_measured_12": _mean(m12), "ats_measured_12_n": len(m12),
        "ats": s["ats"], "ats_12": None if a12 is None else round(a12, 4), "ats_12_n": len(good12),
        "success_12": sum(bool(t["success"]) for t in first),
        "time_success_s": _mean([t["time_s"] for t in trials if t["success"]]),
        "wall_s_mean": round(float(np.mean([r["result"].get("wall_s", 0.0) for r in recs])), 3),
        "stopped_slid_off": sum(bool(t.get("stopped")) for t in trials),
        "revisits_avoided": s["revisits_avoided"],
        # where the failures that ran out of policy steps ended: the last set-point's distance to the axis
        "step_limit_end_mm_median": _median([float(np.hypot(*t["path_mm"][-1])) for t in trials
                                             if not t["success"] and t["path_mm"]
                                             and failure_cause(str(t.get("note", ""))) == STEP_LIMIT]),
        "failure_causes": dict(sorted(Counter(failure_cause(str(t.get("note", ""))) for t in trials
                                              if not t["success"]).items(), key=lambda kv: -kv[1])),
        "attribution": attribution(trials) if METHODS[row_method(row)][1] is not None else None,
        "failures": [{"index": r["index"], "start_mm": r["start_mm"], "note": r["result"].get("note", "")}
                     for r in recs if not r["result"]["success"]],
    }


def _perturbations(args: PaperArgs, by: Mapping[tuple[str, str], list[dict[str, Any]]],
                   unavailable: Mapping[str, str]) -> dict[str, Any]:
    """Perturbation key -> what it changes and each row's success rate, mean time and ATS under it."""
    perturbations: dict[str, Any] = {}
    for p in args.perturb:
        key = parse_perturbation(p).key
        entry: dict[str, Any] = {"what": PERTURBATIONS[key.split("=")[0]]}
        for row in args.rows():
            recs = by.get((row, key), [])
            if row_method(row) in unavailable:
                entry[row] = {"available": False}
            elif recs:
                s = _method_summary(row, recs)
                entry[row] = {"n": s["n"], "success_rate": s["success_rate"], "success_ci95": s["success_ci95"],
                              "time_mean_s": s["time_s"]["mean"], "ats_measured": s["ats_measured"], "ats": s["ats"]}
        perturbations[key] = entry
    return perturbations


def _pipeline_align(pipe: list[dict[str, Any]]) -> dict[str, Any]:
    """Align's attribution over the whole runs (the summaries' "align" field).

    The summary keeps the LAST Align run's record: in a run that fell back, that is the tree's
    fallback spiral (``found_by`` ``spiral``; its step count is millimetres of spiral), so the
    policy's steps and local searches are averaged over the other runs only. ``rest``: the gear
    dropped while the push settled, before any search.
    """
    aligns = [r.get("align") or {} for r in pipe]
    found: dict[str, int] = {}
    for r, a in zip(pipe, aligns, strict=True):
        if r["success"]:
            found[str(a.get("found_by"))] = found.get(str(a.get("found_by")), 0) + 1
    policy = [a for a in aligns if a and a.get("found_by") != "spiral"]
    return {"found_by": found, "recorded": sum(bool(a) for a in aligns), "policy_runs": len(policy),
            "fell_back": sum(a.get("found_by") == "spiral" for a in aligns),
            "policy_steps_mean": _mean([float(a.get("policy_steps", 0)) for a in policy], 3),
            "local_searches_mean": _mean([float(a.get("local_searches", 0)) for a in policy], 3),
            "with_local_search": sum(int(a.get("local_searches", 0)) > 0 for a in policy)}


def _pipeline(args: PaperArgs, records: Mapping[RecordKey, dict[str, Any]]) -> dict[str, Any]:
    """The whole-pipeline runs: success rate, time by stage (over the successful runs), Align's attribution."""
    pipe = [r["result"] | {"seed": r["seed"]} for (k, *_), r in sorted(records.items()) if k == "pipeline"]
    pipeline: dict[str, Any] = {"n": len(pipe)}
    if not pipe:
        return pipeline
    pipe.sort(key=lambda r: r["seed"])
    good = [r for r in pipe if r["success"]]
    lo, hi = wilson_interval(len(good), len(pipe))
    pipeline |= {
        "policy": pipeline_policy(args), "config": args.pipeline_config,
        "success_rate": round(len(good) / len(pipe), 4), "success_ci95": [round(lo, 4), round(hi, 4)],
        "successes": len(good), "align": _pipeline_align(pipe),
        "failures": [{"seed": r["seed"], "status": r["status"], "reason": r["reason"]} for r in pipe if not r["success"]],
    }
    for name in ("assembly_s", "stage1_s", "stage2_s", "sim_time_s", "sim_wall_s"):
        vals = [r[name] for r in (good or pipe)]
        pipeline[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in time_stats(vals).items()}
    order = (*GRASP, *STAGE1, *STAGE2, "Release", "Retreat")
    stage_names = sorted(dict.fromkeys(n for r in pipe for n in r["stages"]),
                         key=lambda n: (order.index(n) if n in order else len(order), n))
    pipeline["stages_mean_s"] = {n: round(float(np.mean([r["stages"].get(n, 0.0) for r in (good or pipe)])), 4)
                                 for n in stage_names}
    pipeline["over"] = "successful runs" if good else "all runs (none succeeded)"
    pipeline["runs"] = [{k: r.get(k) for k in ("seed", "success", "status", "sim_time_s", "assembly_s", "stage1_s",
                                               "stage2_s", "stages", "sim_wall_s", "align")} for r in pipe]
    return pipeline


def offline_metrics(methods: tuple[str, ...]) -> dict[str, Any]:
    """The policies' offline figures from their manifests: the grid env over every start cell of
    the grid they were trained on (training cells, not held-out positions)."""
    out: dict[str, Any] = {}
    for m in methods:
        folder = METHODS[m][1]
        if folder is None or m.endswith("_finetuned"):
            continue
        path = resolve(folder) / "manifest.json"
        if path.is_file():
            try:
                manifest = load_json(read_bounded(path, MAX_MANIFEST_BYTES, "policy manifest"))
            except (ConfigError, ValueError):
                continue
            if not isinstance(manifest, dict):
                continue
            metrics = manifest.get("metrics") or {}
            # a feeling policy's exact evaluations ran on a cell it never trained on (config.eval_grid),
            # from starts drawn off the record's nodes; an image-only one's on its training grid's cells
            eval_grid = (manifest.get("config") or {}).get("eval_grid")
            out[m] = {**{k: metrics.get(k) for k in ("n_starts", "success_rate", "ats", "mean_steps")},
                      "held_out": bool(eval_grid and manifest.get("obs_wrench")), "eval_grid": eval_grid}
    return out


def aggregate(args: PaperArgs, records: Mapping[RecordKey, dict[str, Any]], available: Mapping[str, str],
              unavailable: Mapping[str, str], kept: Mapping[str, str] | None = None) -> dict[str, Any]:
    """results.json's content from the finished records; ``kept``: fine-tunes equal to their parent."""

    kept = dict(kept or {})
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for (kind, row, perturb, _), rec in records.items():
        if kind == "trial":
            by.setdefault((row, perturb), []).append(rec)
    methods: dict[str, Any] = {}
    for row in args.rows():
        m = row_method(row)
        head = {"label": row_label(row), "method": m, "policy_only": is_policy_only(row)}
        if m in unavailable:
            methods[row] = head | {"available": False, "reason": f"not available: {unavailable[m]}"}
        elif m in kept:
            methods[row] = head | {"available": True, "n": 0, "kept_parent": kept[m],
                                   "reason": f"the fine-tune kept its parent (tensors identical to "
                                             f"{LABELS[kept[m]]}'s): see that row"}
        elif by.get((row, "")):
            methods[row] = {**_method_summary(row, by[(row, "")]), "policy_id": available[m],
                            "align": args.align_overrides(row)}
        else:
            methods[row] = head | {"available": True, "n": 0, "reason": "no trial finished yet"}
    return {"paper": PAPER, "arguments": args.header(), "world": args.world, "methods": methods,
            "kept_parent": kept, "pipeline": _pipeline(args, records),
            "perturbations": _perturbations(args, by, unavailable), "offline": offline_metrics(args.methods)}
