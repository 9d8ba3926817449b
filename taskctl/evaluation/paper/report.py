"""report.md of one evaluation: our rows beside the paper's numbers, and a discussion written from them.

Each policy has two rows: policy only (the paper's system: its offsets alone) and assisted
(Align's local search when the policy stops). The paper's numbers stand beside the policy-only
rows; the assisted rows have no counterpart in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from behaviors.align import AlignParams
from taskctl.evaluation.paper.aggregate import STEP_LIMIT
from taskctl.evaluation.paper.published import PAPER, TRAJ_STARTS
from taskctl.evaluation.paper.tasks import (
    LABELS,
    METHODS,
    POLICY_ONLY,
    is_policy_only,
    row_label,
    row_method,
)


def percent(x: float | None) -> str:
    """A fraction as a whole percentage; a dash when there is none."""
    return "—" if x is None else f"{x * 100:.0f} %"


def number(x: float | None, unit: str = "", nd: int = 2) -> str:
    """A number with ``nd`` decimals and its unit; a dash when there is none."""
    return "—" if x is None else f"{x:.{nd}f}{unit}"


def sr_ci(s: Mapping[str, Any]) -> str:
    """``63 % [53, 72] (63/100)``: the success rate, its Wilson 95 % interval and the counts."""
    lo, hi = s["success_ci95"]
    return f"{s['success_rate'] * 100:.0f} % [{lo * 100:.0f}, {hi * 100:.0f}] ({s['successes']}/{s['n']})"


def paper_numbers(row: str, kept: Mapping[str, str]) -> tuple[str, str, str]:
    """The paper's (SR, stage-2 time, ATS of 12 starts) for a row, as text.

    The paper's system is the policy alone, so its numbers go to the policy-only rows (and the
    spiral); a fine-tune that kept its parent lends the paper's fine-tuned figures to the parent's
    row, marked. Assisted rows have no counterpart in the paper.
    """
    m = row_method(row)
    if METHODS[m][1] is not None and not is_policy_only(row):
        return "—", "—", "—"
    twins = [m, *(f for f, parent in kept.items() if parent == m)]
    out = []
    for table, fmt in (("success_rate", percent), ("time_s", lambda v: f"~{v:.0f} s"),
                       ("ats_12", lambda v: f"{v:g}")):
        vals = [(k, PAPER[table][k]) for k in twins if k in PAPER[table]]
        out.append("; ".join(fmt(v) + ("" if k == m else f" ({LABELS[k].split()[0].lower()})") for k, v in vals)
                   or "—")
    return out[0], out[1], out[2]


#: The names of ``found_by`` in a whole run.
FOUND_WORDS = {"policy": "the policy", "local_search": "the local search", "spiral": "the fallback spiral",
               "rest": "no search (dropped as the push settled)"}


def found_words(found: Mapping[str, int]) -> str:
    """``the policy 4, the local search 15, the fallback spiral 1``."""
    return ", ".join(f"{FOUND_WORDS.get(k, k)} {v}" for k, v in sorted(found.items(), key=lambda kv: -kv[1])) or "—"


def attribution_cells(s: Mapping[str, Any]) -> tuple[str, str, str]:
    """(found by policy / local search, local searches per trial, local-search share of the travel)."""
    a = s.get("attribution")
    if not a or s.get("policy_only"):
        return "—", "—", "—"
    found = a["found_by"]
    other = sum(v for k, v in found.items() if k not in ("policy", "local_search"))
    by = f"{found.get('policy', 0)} / {found.get('local_search', 0)}" + (f" (+{other} other)" if other else "")
    return by, number(a["local_searches_mean"]), percent(a["local_travel_share"])


STAGE2_HEAD = ("| row | SR [95 % CI] | paper SR | time mean / median / p95 (s) | paper time | "
               "**ATS measured** (all successes; first 12) | paper ATS (12) | ATS set-points | "
               "found by policy / local search | local searches per trial | local-search share of travel | "
               "failures (slid off) |")


def stage2_rows(results: Mapping[str, Any]) -> list[str]:
    """The stage-2 table's rows (header included)."""
    kept = results.get("kept_parent", {})
    lines = [STAGE2_HEAD, "| " + " | ".join("---" for _ in range(STAGE2_HEAD.count("|") - 1)) + " |"]
    for row, s in results["methods"].items():
        if s.get("kept_parent"):  # one line per fine-tune, not one per row
            if not is_policy_only(row):
                lines.append(f"| {LABELS[row_method(row)]} | {s['reason']} | | | | | | | | | | |")
            continue
        psr, pt, pa = paper_numbers(row, kept)
        if not s.get("n"):
            lines.append(f"| {s['label']} | {s.get('reason', 'not run')} | {psr} | | {pt} | | {pa} | | | | | |")
            continue
        t = s["time_s"]
        by, searches, share = attribution_cells(s)
        fails = s["n"] - s["successes"]
        lines.append(
            f"| {s['label']} | **{sr_ci(s)}** | {psr} | {t['mean']:.2f} / {t['median']:.2f} / {t['p95']:.2f} | {pt} | "
            f"**{number(s['ats_measured'])}**; {number(s['ats_measured_12'])} | {pa} | {number(s['ats'])} | {by} | "
            f"{searches} | {share} | {fails} ({s.get('stopped_slid_off', 0)}) |")
    return lines


def local_search_words(align_set: list[str] | None = None) -> str:
    """What Align's local search is, from AlignParams' defaults (and any ``--set`` changing them)."""
    p = AlignParams()
    note = f" (changed here by {', '.join(align_set)})" if align_set else ""
    return (f"Align's local search is a small Archimedean spiral (pitch {p.micro_pitch * 1e3:.1f} mm, below the "
            f"0.3 mm diametral play; {p.micro_speed * 1e3:.0f} mm/s) that Align runs where the policy stopped: when "
            f"its offset is under {p.arrive_tol * 1e3:.1f} mm, or it comes back to a point it visited (then centred "
            f"on the cycle; for a feeling policy, which resolves the play itself, under {p.fine_arrive_tol * 1e3:.2f} mm "
            f"and within {p.fine_arrive_tol * 1e3:.2f} mm of a point it touched), at the "
            f"{'first' if p.local_patience == 1 else f'{p.local_patience}th'} such stall. The first spiral has a "
            f"radius of {p.micro_radius * 1e3:.1f} mm, each further one "
            f"{p.micro_growth:g} times the last, up to {p.micro_radius_max * 1e3:.0f} mm; when one ends without a "
            f"drop the policy takes over again{note}. When the probes after a drop meet nothing (the gear slid off "
            f"the peg's edge), the same safety net lifts the gear clear of the peg top, sets it down "
            f"{p.slide_back * 1e3:.0f} mm back against the step that slid it off and lets the policy go on, "
            f"{'once' if p.recoveries == 1 else f'{p.recoveries} times'} a run; a hole found after that is counted "
            f"as the local search's. Policy-only rows run without either and without any decoding: the network's "
            f"own action (the PPO's mean, the DQN's argmax) is executed until a drop or {p.max_steps} steps (the "
            "compliance to the peg's edge and the probes after a drop stay: they are the arm's and the check's, not "
            "a search). A row that names a decoding (the step schedule: each reversal shrinks the later offsets; "
            "the revisit rule: a DQN sent back to a point takes its best action that goes on) runs the policy's "
            "manifest's decoding between the network and the servo; where it changed an action, a hole found is "
            "credited to the policy and the decoding together (found_by policy+schedule, ...).")


def revisit_words(results: Mapping[str, Any]) -> str | None:
    """Which rows ran with Align's revisit rule (``decode: [revisits]``), and how often it chose."""
    rows = [(s["label"], s.get("revisits_avoided") or {}) for s in results["methods"].values()
            if "revisits" in ((s.get("align") or {}).get("decode") or []) and s.get("n")]
    if not rows:
        return None
    each = "; ".join(f"{label}: {r.get('steps', 0)} steps in {r.get('trials', 0)} trials" for label, r in rows)
    return ("Rows with the revisit rule (`decode: [revisits]`), a hand-written memory the network does not have: "
            "where the DQN's best action would send the gear back to a point it was at, it takes its best action "
            f"that does not; the steps it changed: {each}. A hole found after such a step is credited to "
            "policy+revisits, not to the policy alone.")


def _stage2(results: Mapping[str, Any]) -> list[str]:
    return ["## Stage 2 (alignment) from random starts", "", *stage2_rows(results), "",
            "SR: success rate with its Wilson 95 % interval. Times: simulated seconds of Align; failures count the "
            "full budget, as in the paper. **ATS measured** (the main traveling score): length of the tool's "
            "measured x/y path (forward kinematics of the joint state at the control rate, from Align's start to the "
            "drop: policy moves, local searches, yielding, everything) over the straight distance to the peg axis, "
            "mean over the successes (all of them; then over those of the first 12 starts, the paper's). ATS "
            "set-points: the same on the set-points Align records, which leave the local searches' and the servo's "
            "motion out (a lower bound on the measured one). Found by: which search was running at the drop, "
            "over the successes. Local-search share: the measured travel in local-search phases over all measured "
            "travel (every trial). Slid off: failures stopped at once because the gear had left the peg top (the "
            "simulator's truth, read by the evaluation only), in the rows whose Align does not recover from there "
            "(policy only, the spiral); an assisted policy row is not stopped: its safety net sets the gear back.", "", local_search_words(results["arguments"].get("align_set")), "",
            *([w, ""] if (w := revisit_words(results)) else [])]


def _pipeline(pipe: Mapping[str, Any]) -> list[str]:
    if not pipe.get("n"):
        return []
    al = pipe.get("align", {})
    found = al.get("found_by", {})
    lines = ["## Whole pipeline", "",
             f"`run_assembly` on `{pipe['config']}` with `{pipe['policy']}` over {pipe['n']} seeds "
             f"(platform pose, viewing pose and, in the realistic world, the cell's errors drawn per seed); times "
             f"over {pipe['over']}.", "",
             "| quantity | paper | ours: mean [95 % CI] | median / p95 |", "| --- | --- | --- | --- |",
             f"| success (seated and meshed) [95 % CI] | — | {sr_ci(pipe)} | |"]
    for key, label, paper in (("assembly_s", "stage 1 + stage 2 (s)", PAPER["pipeline_s"]),
                              ("stage1_s", "stage 1: Return + Detect + ApproachUntilForce (s)", PAPER["stage1_s"]),
                              ("stage2_s", "stage 2: Align + LowerTo + RotateToMesh (s)", None),
                              ("sim_time_s", "whole run incl. grasp, release, retreat (s)", None),
                              ("sim_wall_s", "wall time of a run on this machine (s)", None)):
        t = pipe[key]
        lines.append(f"| {label} | {number(paper, ' s', 0)} | {t['mean']:.2f} [{t['ci95_low']:.2f}, "
                     f"{t['ci95_high']:.2f}] | {t['median']:.2f} / {t['p95']:.2f} |")
    n_pol = al.get("policy_runs", al.get("recorded", 0))
    lines += [f"| Align: policy steps per run ({n_pol} runs without the fallback) | — | "
              f"{number(al.get('policy_steps_mean'))} | |",
              f"| Align: local searches per run (runs with one) | — | {number(al.get('local_searches_mean'))} "
              f"({al.get('with_local_search', 0)} of {n_pol}) | |",
              f"| successes found by | — | {found_words(found)} | |"]
    lines += ["", "Mean simulated time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in pipe["stages_mean_s"].items())
              + ". Align's attribution is the run summary's `align` field, the tree's last Align run: after a "
              "fallback it is the fallback spiral's, so the policy's steps are averaged over the other runs.", ""]
    if pipe["failures"]:
        lines += ["Failed runs: " + "; ".join(f"seed {f['seed']}: {f['status']} {f['reason']}" for f in pipe["failures"]), ""]
    return lines


def _offline(results: Mapping[str, Any]) -> list[str]:
    off = results.get("offline") or {}
    if not off:
        return []
    lines = ["## Offline (the grid env)", "",
             "From the policies' manifests (their best exact evaluation during training). For the image-only "
             "policies, the offline grid env from every start cell of the grid the policy was trained on: "
             "**training cells, not held-out positions** (the paper's grid has images only at its 1 mm nodes; "
             "`docs/results/offline_heldout/` gives them on other cells' grids). For a feeling policy, a touch record of a cell it "
             "never trained on, from starts drawn off the record's nodes: **held out**. The physics-sim rows "
             "above are the test that counts (continuous starts, a re-calibrated cell per trial).", "",
             "| policy | evaluated on | starts | SR | ATS | mean steps |", "| --- | --- | --- | --- | --- | --- |"]
    for m, v in off.items():
        where = f"held-out cell `{v['eval_grid']}`, off-node starts" if v.get("held_out") else "its training grid's cells"
        lines.append(f"| {LABELS[m]} | {where} | {v.get('n_starts')} | {percent(v.get('success_rate'))} | "
                     f"{number(v.get('ats'))} | {number(v.get('mean_steps'), nd=1)} |")
    return lines + [""]


def _perturbations(results: Mapping[str, Any]) -> list[str]:
    if not results["perturbations"]:
        return []
    ms, a = results["methods"], results["arguments"]
    lines = ["## Robustness beyond the paper: perturbed cell", "",
             f"Success rate on the first {a['perturb_starts']} starts (nominal: all {a['starts']}).", ""]
    cols = [r for r, s in ms.items() if s.get("n")]
    lines += ["| perturbation | " + " | ".join(row_label(r) for r in cols) + " | what it changes |",
              "| --- | " + " | ".join("---" for _ in cols) + " | --- |",
              "| nominal | " + " | ".join(percent(ms[r].get("success_rate")) for r in cols) + " | |"]
    for k, entry in results["perturbations"].items():
        lines.append(f"| `{k}` | " + " | ".join(
            f"{percent(entry[r]['success_rate'])} ({entry[r]['time_mean_s']:.1f} s)" if isinstance(entry.get(r), dict)
            and "success_rate" in entry[r] else "—" for r in cols) + f" | {entry['what']} |")
    return lines + [""]


def report_markdown(results: Mapping[str, Any]) -> str:
    """report.md: our numbers beside the paper's, a discussion generated from them, the command, figures."""
    a = results["arguments"]
    world = a.get("world", "realistic")
    what = ("the realistic cell: per-trial hand-eye calibration residuals, an imperfectly known fixture, RGB, "
            "depth and F/T noise" if world == "realistic" else "the ideal cell: exact calibration, noiseless sensors")
    lines = [f"# The paper's experiments, rerun in the physics sim: {world} world", "",
             f"{a['starts']} random starts (seed {a['seed']}), {a['budget_s']:g} s budget for stage 2, the same starts "
             f"(and the same cell per start) for every row; stage 2 runs ApproachUntilForce from the start offset and "
             f"then Align, in the pybullet cell, {what}. The paper's \"real world\" is our physics sim.", ""]
    if not results.get("complete", True):
        r = results.get("runs", {})
        lines += [f"**Incomplete: {r.get('done')} of {r.get('total')} runs finished.** Rerun the command below to "
                  "resume.", ""]
    lines += _stage2(results) + _pipeline(results["pipeline"]) + _offline(results) + _perturbations(results)
    lines += ["## Discussion (generated from the numbers above)", ""] + [f"- {d}" for d in discussion(results)] + [""]
    figs = results.get("figures", {})
    if figs:
        lines += ["## Figures", ""] + [f"![{n}]({f})" for n, f in figs.items()] + [""]
    lines += ["## Reproduce", "", "```", results.get("command", ""), "```", "",
              "Per-trial records (start, seed, cell, result, set-point path, attribution, travel by phase; the "
              "measured path for the first 12 starts) are in `trials.jsonl`; rerunning the same command resumes it "
              "and skips the finished runs.", ""]
    return "\n".join(lines)


def contribution(results: Mapping[str, Any], method: str) -> str | None:
    """One sentence: what Align's local search adds to ``method`` (policy-only vs assisted, attribution)."""
    ms = results["methods"]
    po, asst = ms.get(method + POLICY_ONLY, {}), ms.get(method, {})
    if not (po.get("n") and asst.get("n") and asst.get("attribution")):
        return None
    at = asst["attribution"]
    d = (asst["success_rate"] - po["success_rate"]) * 100
    return (f"{LABELS[method]}: alone it succeeds {sr_ci(po)}; with the local search {sr_ci(asst)} ({d:+.0f} points). "
            f"Of the assisted successes the policy's own move found the hole in {percent(at['share_policy'])} and "
            f"the local search in {percent(at['share_local_search'])}; {at['with_local_search']} of {asst['n']} "
            f"trials needed one ({number(at['local_searches_mean'])} per trial on average), and the local searches "
            f"were {percent(at['local_travel_share'])} of the measured travel."
            + (f" Alone, {po['failure_causes'].get(STEP_LIMIT, 0)} of its {po['n'] - po['successes']} failures used "
               f"up the {AlignParams().max_steps} policy steps, ending a median "
               f"{po['step_limit_end_mm_median']:.2f} mm from the axis (the bore's radial play is 0.15 mm)."
               if po.get("step_limit_end_mm_median") is not None else ""))


def discussion(results: Mapping[str, Any]) -> list[str]:
    """Plain sentences: the local search's contribution, then the rows against the paper's numbers."""
    ms = results["methods"]
    kept = results.get("kept_parent", {})
    out = [c for c in (contribution(results, m) for m in ("ppo_touch", "dqn_touch", "ppo", "dqn", "ppo_finetuned", "dqn_finetuned")) if c]
    for row, s in ms.items():
        m = row_method(row)
        if not s.get("n") or (METHODS[m][1] is not None and not is_policy_only(row)) or m not in PAPER["success_rate"]:
            continue
        p = PAPER["success_rate"][m]
        lo, hi = s["success_ci95"]
        where = "consistent with" if lo <= p <= hi else ("above" if lo > p else "below")
        out.append(f"{s['label']}: success {s['success_rate'] * 100:.0f} % (95 % CI {lo * 100:.0f}-{hi * 100:.0f} %) "
                   f"vs the paper's {p * 100:.0f} %: {where} it.")
    for f, parent in kept.items():
        base = ms.get(parent + POLICY_ONLY, ms.get(parent, {}))
        bits = []
        if f in PAPER["time_s"] and base.get("n"):
            bits.append(f"stage 2 takes {base['time_s']['mean']:.1f} s on average (median "
                        f"{base['time_s']['median']:.1f} s) vs the paper's ~{PAPER['time_s'][f]:.0f} s")
        if f in PAPER["ats_12"] and base.get("n") and base.get("ats_measured_12") is not None:
            bits.append(f"measured ATS {base['ats_measured_12']:.2f} over its {base['ats_measured_12_n']} successes of "
                        f"the first {TRAJ_STARTS} starts vs the paper's {PAPER['ats_12'][f]:g}")
        out.append(f"{LABELS[f]}: the fine-tune kept its parent (identical tensors), so it has no rows of its own"
                   + (f"; {LABELS[parent]} policy only: " + "; ".join(bits) if bits else "") + ".")
    sp = ms.get("spiral", {})
    if sp.get("n") and sp.get("failures"):
        far = [math.hypot(*f["start_mm"]) for f in sp["failures"]]
        out.append(f"Spiral search fails {len(far)} of {sp['n']} (the nearest failure {min(far):.1f} mm from the axis): "
                   "its radius grows with the square root of time, so the budget bounds the reachable distance, and "
                   "from the farther starts it carries the gear over the peg's edge; the paper saw the same "
                   "sensitivity to the distance.")
    for s in ms.values():
        if s.get("n") and s.get("failures"):
            causes = s.get("failure_causes") or {}
            out.append(f"{s['label']} failed {len(s['failures'])} of {s['n']}: "
                       + "; ".join(f"{c} {n}" for c, n in causes.items()) + ".")
        elif not s.get("available", True):
            out.append(f"{s['label']}: {s['reason']}; its row is empty.")
    pipe = results["pipeline"]
    if pipe.get("n"):
        t, t1 = pipe["assembly_s"]["mean"], pipe["stage1_s"]["mean"]
        out.append(f"Whole pipeline: {sr_ci(pipe)} seated and meshed; stages 1 + 2 take {t:.1f} s on average (paper "
                   f"~{PAPER['pipeline_s']:.0f} s), stage 1 {t1:.1f} s (paper ~{PAPER['stage1_s']:.0f} s); Align's "
                   f"policy took {number(pipe.get('align', {}).get('policy_steps_mean'), nd=1)} steps per run. Our "
                   "stage 2 includes LowerTo and the rotary mesh search, which the paper's stage-2 time does not "
                   "separate.")
    out.append("Caveats: the physics sim is not the paper's real cell; times are simulated seconds; starts lie within "
               "15 mm of the peg axis (farther out the 20-tooth gear cannot rest on the peg top, so there is no "
               "stage 2 to evaluate); the trial's approach starts from the true peg position plus the start offset, "
               "so stage 2's start does not carry the detection's error (the whole-pipeline runs do).")
    return out
