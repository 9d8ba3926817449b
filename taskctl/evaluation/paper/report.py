"""report.md: our numbers beside the paper's, and a discussion written from them."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from taskctl.evaluation.paper.published import PAPER, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import LABELS


def percent(x: float | None) -> str:
    """A fraction as a whole percentage; a dash when there is none."""
    return "—" if x is None else f"{x * 100:.0f} %"


def number(x: float | None, unit: str = "", nd: int = 2) -> str:
    """A number with ``nd`` decimals and its unit; a dash when there is none."""
    return "—" if x is None else f"{x:.{nd}f}{unit}"


def _stage2(results: Mapping[str, Any]) -> list[str]:
    lines = ["## Stage 2 (alignment) from random starts", "",
             "| method | SR (paper) | SR (ours) | time mean [95 % CI] (s) | median / p95 (s) | paper time | "
             "ATS, 12 starts (paper) | ATS 12 (ours) | ATS all successes |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m, s in results["methods"].items():
        psr = PAPER["success_rate"].get(m)
        pt = PAPER["time_s"].get(m)
        pa = PAPER["ats_12"].get(m)
        if not s.get("available", True) or not s.get("n"):
            lines.append(f"| {s['label']} | {percent(psr)} | {s.get('reason', 'not run')} | | | "
                         f"{number(pt, ' s', 0)} | {number(pa, '', 1)} | | |")
            continue
        t = s["time_s"]
        lines.append(
            f"| {s['label']} | {percent(psr)} | **{percent(s['success_rate'])}** ({s['successes']}/{s['n']}) | "
            f"{t['mean']:.2f} [{t['ci95_low']:.2f}, {t['ci95_high']:.2f}] | {t['median']:.2f} / {t['p95']:.2f} | "
            f"{number(pt, ' s', 0)} | {number(pa, '', 1)} | {number(s['ats_12'])} ({s['ats_12_n']} of {TRAJ_STARTS} "
            f"succeeded) | {number(s['ats'])} |")
    return lines + ["", "Times are simulated seconds of Align (failures count the full budget, as in the paper); "
                    "ATS = path length / straight distance to the peg axis over successful trials.", ""]


def _pipeline(pipe: Mapping[str, Any]) -> list[str]:
    if not pipe.get("n"):
        return []
    lines = ["## Whole pipeline", "",
             f"`run_assembly` on `{pipe['config']}` with `{pipe['policy']}` over {pipe['n']} seeds "
             f"(platform pose and viewing pose drawn per seed); times over {pipe['over']}.", "",
             "| quantity | paper | ours: mean [95 % CI] | median / p95 |", "| --- | --- | --- | --- |",
             f"| success (seated and meshed) | — | {percent(pipe['success_rate'])} | |"]
    for key, label, paper in (("assembly_s", "stage 1 + stage 2 (s)", PAPER["pipeline_s"]),
                              ("stage1_s", "stage 1: Return + Detect + ApproachUntilForce (s)", PAPER["stage1_s"]),
                              ("stage2_s", "stage 2: Align + LowerTo + RotateToMesh (s)", None),
                              ("sim_time_s", "whole run incl. grasp, release, retreat (s)", None),
                              ("sim_wall_s", "wall time of a run on this machine (s)", None)):
        t = pipe[key]
        lines.append(f"| {label} | {number(paper, ' s', 0)} | {t['mean']:.2f} [{t['ci95_low']:.2f}, "
                     f"{t['ci95_high']:.2f}] | {t['median']:.2f} / {t['p95']:.2f} |")
    lines += ["", "Mean simulated time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in pipe["stages_mean_s"].items()) + ".", ""]
    if pipe["failures"]:
        lines += ["Failed runs: " + "; ".join(f"seed {f['seed']}: {f['status']} {f['reason']}" for f in pipe["failures"]), ""]
    return lines


def _perturbations(results: Mapping[str, Any]) -> list[str]:
    if not results["perturbations"]:
        return []
    ms, a = results["methods"], results["arguments"]
    lines = ["## Robustness beyond the paper: perturbed cell", "",
             f"Success rate on the first {a['perturb_starts']} starts (nominal: all {a['starts']}).", ""]
    cols = [m for m in a["methods"] if ms[m].get("available", True)]
    lines += ["| perturbation | " + " | ".join(LABELS[m] for m in cols) + " | what it changes |",
              "| --- | " + " | ".join("---" for _ in cols) + " | --- |",
              "| nominal | " + " | ".join(percent(ms[m].get("success_rate")) for m in cols) + " | |"]
    for k, row in results["perturbations"].items():
        lines.append(f"| `{k}` | " + " | ".join(
            f"{percent(row[m]['success_rate'])} ({row[m]['time_mean_s']:.1f} s)" if isinstance(row.get(m), dict)
            and "success_rate" in row[m] else "—" for m in cols) + f" | {row['what']} |")
    return lines + [""]


def report_markdown(results: Mapping[str, Any]) -> str:
    """report.md: our numbers beside the paper's, a discussion generated from them, the command, figures."""
    a = results["arguments"]
    lines = ["# The paper's experiments, rerun in the physics sim", "",
             f"{a['starts']} random starts (seed {a['seed']}), {a['budget_s']:g} s budget for stage 2, "
             "the same starts for every method; stage 2 runs ApproachUntilForce from the start offset and then "
             "Align, in the pybullet cell (the paper's \"real world\" is our physics sim; its offline grid env is "
             "the same kind of offline env). Fine-tuned = fine-tuned in the physics sim with the sparse reward.", ""]
    if not results.get("complete", True):
        r = results.get("runs", {})
        lines += [f"**Incomplete: {r.get('done')} of {r.get('total')} runs finished.** Rerun the command below to "
                  "resume.", ""]
    lines += _stage2(results) + _pipeline(results["pipeline"]) + _perturbations(results)
    lines += ["## Discussion (generated from the numbers above)", ""] + [f"- {d}" for d in discussion(results)] + [""]
    figs = results.get("figures", {})
    if figs:
        lines += ["## Figures", ""] + [f"- [{n}]({f})" for n, f in figs.items()] + [""]
        lines += [f"![{n}]({f})" for n, f in figs.items()] + [""]
    lines += ["## Reproduce", "", "```", results.get("command", ""), "```", "",
              "Per-trial records (start, seed, result, path) are in `trials.jsonl`; rerunning the same command "
              "resumes it and skips the finished runs.", ""]
    return "\n".join(lines)


def discussion(results: Mapping[str, Any]) -> list[str]:
    """Plain sentences comparing our numbers with the paper's (ahead / behind / level)."""
    ms = results["methods"]
    out: list[str] = []
    for m, p in PAPER["success_rate"].items():
        s = ms.get(m, {})
        if not s.get("n"):
            continue
        d = (s["success_rate"] - p) * 100
        where = "level with" if abs(d) < 3 else ("ahead of" if d > 0 else "behind")
        out.append(f"{s['label']}: success {s['success_rate'] * 100:.0f} % vs the paper's {p * 100:.0f} % "
                   f"({where} it, {d:+.0f} points).")
    for m, p in PAPER["time_s"].items():
        s = ms.get(m, {})
        if not s.get("n"):
            continue
        t = s["time_s"]["mean"]
        where = "faster than" if t < p * 0.9 else ("slower than" if t > p * 1.1 else "about as fast as")
        out.append(f"{s['label']}: stage 2 takes {t:.1f} s on average (median {s['time_s']['median']:.1f} s), "
                   f"{where} the paper's ~{p:.0f} s (simulated seconds vs real ones).")
    for m, p in PAPER["ats_12"].items():
        s = ms.get(m, {})
        if not s.get("n") or s.get("ats_12") is None:
            continue
        where = "straighter than" if s["ats_12"] < p else "less straight than"
        out.append(f"{s['label']}: ATS {s['ats_12']:.2f} over its {s['ats_12_n']} successes of the first "
                   f"{TRAJ_STARTS} starts, {where} the paper's {p:g}.")
    sp = ms.get("spiral", {})
    if sp.get("n") and sp.get("failures"):
        far = [math.hypot(*f["start_mm"]) for f in sp["failures"]]
        out.append(f"Spiral search fails from the farther starts (the nearest failure {min(far):.1f} mm from the axis): "
                   "its radius grows with the square root of time, so the budget bounds the reachable distance; the "
                   "paper saw the same sensitivity to the distance.")
    for m in ("dqn", "dqn_finetuned", "ppo", "ppo_finetuned"):
        s = ms.get(m, {})
        if s.get("n") and s.get("failures"):
            notes = sorted({f["note"].split(":")[0][:70] for f in s["failures"]})
            out.append(f"{s['label']} failed {len(s['failures'])} of {s['n']}: " + "; ".join(notes) + ".")
    for s in ms.values():
        if not s.get("available", True):
            out.append(f"{s['label']}: {s['reason']}; its row is empty.")
    pipe = results["pipeline"]
    if pipe.get("n"):
        t, t1 = pipe["assembly_s"]["mean"], pipe["stage1_s"]["mean"]
        out.append(f"Whole pipeline: stages 1 + 2 take {t:.1f} s on average (paper ~{PAPER['pipeline_s']:.0f} s), "
                   f"stage 1 {t1:.1f} s (paper ~{PAPER['stage1_s']:.0f} s); {pipe['success_rate'] * 100:.0f} % of "
                   f"{pipe['n']} runs seated and meshed the gear. Our stage 2 here includes LowerTo and the rotary "
                   "mesh search, which the paper's stage-2 time does not separate.")
    out.append("Caveats: the physics sim is not the paper's real cell (no camera noise or calibration error unless "
               "perturbed, idealised contact); times are simulated seconds; starts lie within 15 mm of the peg axis "
               "(farther out the 20-tooth gear cannot rest on the peg top, so there is no stage 2 to evaluate).")
    return out
