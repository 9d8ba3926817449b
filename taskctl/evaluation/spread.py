"""``taskctl eval spread``: the spread over training seeds of one design's policies.

Each input is the JSON of one ``taskctl eval align`` run (one seed's policy). The runs must be
comparable: the same method, starts, start seed, world and policy-only setting (the same
trials, policy apart); the spread is the mean and sample standard deviation (ddof 1) over the
seeds of the success rate, the stage-2 mean time (failures count the budget) and the ATS on
the measured path (over each run's successes).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from taskctl.core.errors import ConfigError

#: what makes two eval align runs the same trials (the policy aside)
SAME = ("method", "mode", "starts", "seed", "world", "policy_only")
FIGURES = ("success_rate", "time_mean_s", "ats_measured")


def _load(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found (an `taskctl eval align --json` output)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: not a readable JSON file ({e})") from None
    missing = [k for k in (*SAME, "success_rate", "time_s") if not isinstance(data, dict) or k not in data]
    if missing:
        raise ConfigError(f"{path}: not a sim `taskctl eval align --json` output (missing {', '.join(missing)})")
    return data


def _stat(values: Sequence[float | None]) -> dict[str, Any]:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": None, "sd": None, "n": 0}
    return {"mean": round(float(np.mean(v)), 4), "sd": round(float(np.std(v, ddof=1)), 4) if len(v) > 1 else None,
            "n": len(v)}


def seed_spread(paths: Sequence[Path], labels: Sequence[str] | None = None) -> dict[str, Any]:
    """Mean +- sd over the runs in ``paths`` (one per training seed); ConfigError if they differ
    in anything but the policy."""
    if len(paths) < 2:
        raise ConfigError("eval spread: give at least two runs (--runs A.json B.json ...)")
    if labels is not None and len(labels) != len(paths):
        raise ConfigError(f"eval spread: {len(labels)} labels for {len(paths)} runs")
    runs = [_load(p) for p in paths]
    for p, r in zip(paths[1:], runs[1:], strict=True):
        diff = [k for k in SAME if r[k] != runs[0][k]]
        if diff:
            raise ConfigError(f"{p}: not the same trials as {paths[0]} ({', '.join(f'{k} {r[k]!r} vs {runs[0][k]!r}' for k in diff)})")
    rows = []
    for i, (p, r) in enumerate(zip(paths, runs, strict=True)):
        rows.append({"label": labels[i] if labels else (r.get("policy") or p.stem), "file": str(p),
                     "success_rate": r["success_rate"], "success_ci95": r.get("success_ci95"),
                     "time_mean_s": r["time_s"]["mean"], "time_median_s": r["time_s"]["median"],
                     "ats_measured": r.get("ats_measured"), "found_by": r.get("found_by", {})})
    head = {k: runs[0][k] for k in SAME}
    return {**head, "runs": rows, "spread": {f: _stat([row[f] for row in rows]) for f in FIGURES}}


def spread_markdown(res: dict[str, Any]) -> str:
    def pm(s: dict[str, Any], scale: float = 1.0, digits: int = 2) -> str:
        if s["mean"] is None:
            return "-"
        sd = "" if s["sd"] is None else f" +- {s['sd'] * scale:.{digits}f}"
        return f"{s['mean'] * scale:.{digits}f}{sd}"

    mode = "policy only" if res["policy_only"] else "assisted (policy + local search)"
    lines = [f"{res['method']}, {mode}, {res['world']} world: {res['starts']} starts (seed {res['seed']}) per policy",
             "", "| policy | SR [95 % CI] | time mean / median (s) | ATS measured | found by |",
             "| --- | --- | --- | --- | --- |"]
    for r in res["runs"]:
        ci = r["success_ci95"] or [math.nan, math.nan]
        ats = "-" if r["ats_measured"] is None else f"{r['ats_measured']:.2f}"
        found = ", ".join(f"{k} {v}" for k, v in sorted(r["found_by"].items())) or "-"
        lines.append(f"| {r['label']} | {r['success_rate'] * 100:.0f} % [{ci[0] * 100:.0f}, {ci[1] * 100:.0f}] | "
                     f"{r['time_mean_s']:.2f} / {r['time_median_s']:.2f} | {ats} | {found} |")
    s = res["spread"]
    lines.append(f"| **mean +- sd over {len(res['runs'])} seeds** | {pm(s['success_rate'], 100, 0)} % | "
                 f"{pm(s['time_mean_s'])} | {pm(s['ats_measured'])} | |")
    return "\n".join(lines) + "\n"
