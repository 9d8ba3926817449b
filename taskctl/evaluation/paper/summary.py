"""docs/results/report.md: the evaluations of several worlds side by side, with the paper's numbers.

Reads each world's results.json (written by ``taskctl eval paper``), puts the rows side by side
(policy-only rows first: the paper's system), then the attribution of the assisted rows, the
whole pipeline, and a few sentences on what Align's local search is and what it contributes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from taskctl.core.errors import ConfigError
from taskctl.core.io import atomic_write_text
from taskctl.evaluation.paper.published import PAPER
from taskctl.evaluation.paper.report import (
    attribution_cells,
    contribution,
    found_words,
    local_search_words,
    number,
    paper_numbers,
    sr_ci,
)
from taskctl.evaluation.paper.tasks import (
    LABELS,
    METHODS,
    is_policy_only,
    policy_id,
    row_method,
)

#: The two worlds in words (the magnitudes and their sources: hw/pybullet/world.py).
WORLDS = ("**realistic** (the default): each trial a re-calibrated cell, drawn from its seed: hand-eye calibration "
          "residual 0.5 mm and 0.2 deg per axis (std), fixture yaw 0.3 deg, peg position 0.1 mm, RGB read noise and "
          "exposure, the D415's depth noise, wrist F/T noise and bias drift; the controller keeps the nominal "
          "calibration, as a real one would. **ideal**: exact calibration, noiseless sensors (the world of "
          "the earlier report). Sources of the magnitudes: `hw/pybullet/world.py`. In both, the paper's image-only "
          "policies (DQN, PPO) were trained offline on the paper's 1 mm grid sampled in the ideal cell; the feeling "
          "PPO and DQN (image + wrench) on the touch records of realistic cells (`configs/train/ppo_touch.yaml`, "
          "`configs/train/dqn_touch.yaml`), never on the evaluation's cells. A cell marked *not the shipped policy* "
          "was run with other weights than the method's policy folder holds now: it does not describe the shipped "
          "model.")


def load_results(folder: Path) -> dict[str, Any]:
    """A world's results.json; a ConfigError naming the file when it is missing or not an evaluation's."""
    path = folder / "results.json"
    try:
        res = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: not readable as the results of `taskctl eval paper` ({e})") from None
    if not isinstance(res, dict) or "methods" not in res or "arguments" not in res:
        raise ConfigError(f"{path}: not the results of `taskctl eval paper` (no methods/arguments)")
    return res


def _order(runs: Sequence[Mapping[str, Any]]) -> list[str]:
    """Rows in the order of the first run, policy-only rows first, then assisted, then the rest."""
    rows = list(dict.fromkeys(r for res in runs for r in res["methods"]))
    return sorted(rows, key=lambda r: (not is_policy_only(r), "spiral" in r, rows.index(r)))


def _cell(s: Mapping[str, Any] | None, shipped: str | None = None) -> str:
    """One world's figures for a row; ``shipped``: the digest of the method's weights now (None:
    unknown), to mark a row run with others."""
    if not s or not s.get("n"):
        return (s or {}).get("reason", "not run") if s else "not run"
    t = s["time_s"]
    ran = s.get("policy_id")
    stale = (f"; *not the shipped policy* (tensors {ran[:8]}, shipped {shipped[:8]})"
             if ran and shipped and ran != shipped else "")
    return (f"{sr_ci(s)}; {t['mean']:.1f} / {t['median']:.1f} / {t['p95']:.1f} s; **{number(s['ats_measured'])}** / "
            f"{number(s['ats'])}{stale}")


def shipped_policies() -> dict[str, str | None]:
    """Each method's digest of the weights its policy folder holds now (None where unavailable)."""
    return {m: policy_id(m)[0] for m in METHODS}


def _table(worlds: Sequence[str], runs: Sequence[Mapping[str, Any]],
           shipped: Mapping[str, str | None] | None = None) -> list[str]:
    kept = runs[0].get("kept_parent", {})
    lines = ["| row | paper: SR, time, ATS (12 starts) | " + " | ".join(
        f"{w}: SR [95 % CI]; time mean / median / p95; **ATS measured** / ATS set-points" for w in worlds) + " |",
             "| --- | --- | " + " | ".join("---" for _ in worlds) + " |"]
    for row in _order(runs):
        ss = [res["methods"].get(row) for res in runs]
        label = next((s["label"] for s in ss if s), row)
        if any(s and s.get("kept_parent") for s in ss):  # one line per fine-tune
            if not is_policy_only(row):
                parent = next(s["kept_parent"] for s in ss if s and s.get("kept_parent"))
                lines.append(f"| {LABELS[row_method(row)]} | | " + " | ".join(
                    f"kept its parent (tensors identical to {LABELS[parent]}'s)" for _ in worlds) + " |")
            continue
        psr, pt, pa = paper_numbers(row, kept)
        paper = "—" if (psr, pt, pa) == ("—", "—", "—") else f"{psr}; {pt}; {pa}"
        now = (shipped or {}).get(row_method(row))
        lines.append(f"| {label} | {paper} | " + " | ".join(_cell(s, now) for s in ss) + " |")
    return lines


def _attribution(worlds: Sequence[str], runs: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = ["| assisted row | " + " | ".join(f"{w}: found by policy / local search; local searches per trial; "
                                             "local-search share of travel" for w in worlds) + " |",
             "| --- | " + " | ".join("---" for _ in worlds) + " |"]
    for row in _order(runs):
        ss = [res["methods"].get(row) or {} for res in runs]
        if is_policy_only(row) or not any(s.get("attribution") for s in ss) or any(s.get("policy_only") for s in ss):
            continue
        label = next(s["label"] for s in ss if s.get("label"))
        lines.append(f"| {label} | " + " | ".join("; ".join(attribution_cells(s)) if s.get("n") else "not run"
                                                  for s in ss) + " |")
    return lines


def _pipeline(worlds: Sequence[str], runs: Sequence[Mapping[str, Any]]) -> list[str]:
    pipes = [res["pipeline"] for res in runs]
    if not any(p.get("n") for p in pipes):
        return []

    def cell(p: Mapping[str, Any]) -> str:
        if not p.get("n"):
            return "not run"
        al = p.get("align", {})
        return (f"{sr_ci(p)}; stages 1 + 2 {p['assembly_s']['mean']:.1f} s (stage 1 {p['stage1_s']['mean']:.1f} s); "
                f"policy steps {number(al.get('policy_steps_mean'), nd=1)} per run; found by "
                f"{found_words(al.get('found_by', {}))}")

    return ["## Whole pipeline", "", "| | paper | " + " | ".join(worlds) + " |",
            "| --- | --- | " + " | ".join("---" for _ in worlds) + " |",
            f"| `{pipes[0].get('policy', '')}` | stages 1 + 2 ~{PAPER['pipeline_s']:.0f} s (stage 1 "
            f"~{PAPER['stage1_s']:.0f} s) | " + " | ".join(cell(p) for p in pipes) + " |", ""]


def summary_markdown(worlds: Sequence[str], runs: Sequence[Mapping[str, Any]], links: Sequence[str],
                     command: str = "", shipped: Mapping[str, str | None] | None = None) -> str:
    """The side-by-side report of the worlds' results (``links``: each world's report, relative;
    ``command``: the ``taskctl eval paper-summary`` line that wrote it; ``shipped``: each method's
    weights now, :func:`shipped_policies`, to mark the rows run with other weights)."""
    a = runs[0]["arguments"]
    lines = ["# The paper's experiments in the physics sim: " + " and ".join(worlds) + " worlds", "",
             f"{a['starts']} random starts per row (seed {a['seed']}), {a['budget_s']:g} s budget, "
             f"{a['pipeline_seeds']} whole-pipeline runs per world. Each world's full report: "
             + ", ".join(f"[{w}]({link})" for w, link in zip(worlds, links, strict=True)) + ".", ""]
    lines += [WORLDS, ""]
    for w, res in zip(worlds, runs, strict=True):
        if not res.get("complete", True):
            r = res.get("runs", {})
            lines += [f"**{w}: incomplete, {r.get('done')} of {r.get('total')} runs finished.**", ""]
    lines += ["## Stage 2 from random starts (policy only first: the paper's system)", "", *_table(worlds, runs, shipped), "",
              "SR with its Wilson 95 % interval; times in simulated seconds (failures count the full budget); **ATS "
              "measured**: the traveling score on the tool's measured path (everything the tool did, at the control "
              "rate), the main figure; ATS set-points: on the set-points Align records (leaves the local searches "
              "out). The paper's numbers stand beside the policy-only rows: its system is the policy alone.", "",
              "## What the local search is and how much it contributes", "",
              local_search_words(a.get("align_set")), "", *_attribution(worlds, runs), ""]
    for w, res in zip(worlds, runs, strict=True):
        for m in ("ppo_touch", "dqn_touch", "ppo", "dqn", "ppo_finetuned", "dqn_finetuned"):
            c = contribution(res, m)
            if c:
                lines.append(f"- {w}: {c}")
    lines += ["", *_pipeline(worlds, runs)]
    lines += ["## Reproduce", "", "```", *(res.get("command", "") for res in runs), command, "```", ""]
    return "\n".join(lines)


def write_summary(folders: Sequence[Path], out: Path) -> str:
    """Write ``out`` from the evaluations in ``folders`` (one per world); returns its text."""
    if not folders:
        raise ConfigError("paper-summary: give at least one evaluation folder (--runs DIR ...)")
    runs = [load_results(f) for f in folders]
    worlds = [str(r.get("world") or r["arguments"].get("world", "realistic")) for r in runs]
    links = [os.path.relpath(f / "report.md", out.parent) for f in folders]
    command = "taskctl eval paper-summary --runs " + " ".join(str(f) for f in folders) + f" --out {out}"
    text = summary_markdown(worlds, runs, links, command, shipped_policies())
    atomic_write_text(out, text)
    return text
